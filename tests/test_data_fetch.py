"""`occlusar fetch gravillon` against a zip built here and served on the loopback interface."""

import contextlib
import functools
import http.server
import io
import subprocess
import sys
import threading
import zipfile

import numpy as np
import pytest
from PIL import Image

from occlusar.data_fetch import fetch_dataset
from occlusar.errors import InputError


def _jpeg(seed: int) -> bytes:
    rgb = np.random.default_rng(seed).integers(0, 255, (24, 32, 3), np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG")
    return buf.getvalue()


def _zip(path, n_photos=4, extra=()):
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("Gravillon/", "")
        for i in range(n_photos):
            zf.writestr(f"Gravillon/IMG_{i:04d}.JPG", _jpeg(i))
        zf.writestr("Gravillon/readme.txt", "sample")
        zf.writestr("__MACOSX/Gravillon/._IMG_0000.JPG", b"junk")  # macOS metadata is not a photo
        for name, data in extra:
            zf.writestr(name, data)
    return path


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *a):
        pass


@contextlib.contextmanager
def serve(folder):
    """An HTTP server for `folder` on 127.0.0.1 (free port) in a thread; yields its base URL."""
    handler = functools.partial(_Quiet, directory=str(folder))
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()
        t.join(5)


def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_fetch_downloads_checks_and_places_the_photos(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    _zip(site / "gravillon.zip")
    dest = tmp_path / "data" / "gravillon" / "photos"
    with serve(site) as base:
        res = fetch_dataset("gravillon", dest, url=f"{base}/gravillon.zip", timeout_s=10)
    assert res.photos == ("IMG_0000.JPG", "IMG_0001.JPG", "IMG_0002.JPG", "IMG_0003.JPG")
    assert sorted(p.name for p in dest.iterdir()) == list(res.photos)  # flat, no readme, no metadata
    assert (dest / "IMG_0002.JPG").read_bytes() == _jpeg(2)
    assert not [p for p in dest.parent.iterdir() if p.name.startswith(".tmp")]  # the download is gone
    # a second call finds them and downloads nothing (the server is down now)
    again = fetch_dataset("gravillon", dest, url=f"{base}/gravillon.zip", timeout_s=2)
    assert again.already_present and again.photos == res.photos


@pytest.mark.parametrize(
    "n_photos, extra, message",
    [
        (3, (), "expected 4 JPEG photos in the zip, found 3"),
        (4, [("Gravillon/more/IMG_9.jpg", _jpeg(9))], "found 5"),
        (3, [("Gravillon/broken.jpg", b"not a jpeg")], "broken.jpg is not a readable JPEG"),
    ],
)
def test_fetch_refuses_a_zip_of_something_else(tmp_path, n_photos, extra, message):
    z = _zip(tmp_path / "other.zip", n_photos, extra)
    dest = tmp_path / "photos"
    with pytest.raises(InputError, match=message):
        fetch_dataset("gravillon", dest, zip_path=z)
    assert not dest.exists() and not list(tmp_path.glob(".tmp*"))


def test_fetch_without_network_or_page_is_one_line(tmp_path):
    with pytest.raises(InputError, match="cannot download .*no network"):
        fetch_dataset("gravillon", tmp_path / "p", url=f"http://127.0.0.1:{_closed_port()}/g.zip", timeout_s=5)
    (tmp_path / "site").mkdir()
    with serve(tmp_path / "site") as base, pytest.raises(InputError, match="HTTP 404"):
        fetch_dataset("gravillon", tmp_path / "p", url=f"{base}/missing.zip", timeout_s=5)
    (tmp_path / "site" / "bad.zip").write_bytes(b"<html>moved</html>")
    with serve(tmp_path / "site") as base, pytest.raises(InputError, match="not a readable zip"):
        fetch_dataset("gravillon", tmp_path / "p", url=f"{base}/bad.zip", timeout_s=5)
    assert not (tmp_path / "p").exists()


def test_fetch_command_uses_the_url_variable_and_prints_the_next_command(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    _zip(site / "g.zip")
    dest = tmp_path / "photos"
    cmd = [sys.executable, "-m", "occlusar", "fetch", "gravillon", "--out", str(dest), "--timeout", "10"]
    with serve(site) as base:
        p = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=120,
            env={**__import__("os").environ, "OCCLUSAR_GRAVILLON_URL": f"{base}/g.zip"},
        )
    assert p.returncode == 0, p.stderr
    assert f"occlusar reconstruct {dest} -w gravillon_ws" in p.stdout
    assert len(list(dest.glob("*.JPG"))) == 4
    # no network: one line on stderr, non-zero exit, no traceback
    p = subprocess.run(
        cmd + ["--force", "--url", f"http://127.0.0.1:{_closed_port()}/g.zip"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode != 0 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "cannot download" in p.stderr
