"""The studio's server under what pages can do to it: messages past the size limit or malformed, several
pages clicking at once, another studio saving the same placement, and the server killed mid-save."""

import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time

import msgspec
import numpy as np
import pytest
import zstandard

from occlusar.errors import InputError
from occlusar.render.placement_file import read_placement_file
from occlusar.studio.transport import MAX_MESSAGE_BYTES

from .browsing import OBJ, wait_for
from .conftest import UNITS


def _studio(root, synth_scene):
    from occlusar.studio.server import Studio

    st = Studio(root, [synth_scene / "virtual" / OBJ], port=0)
    st.start()
    st.gui_up.value = "z"
    return st


def _connect(st):
    """A raw websocket client speaking viser's protocol, as a page does: connected, its camera sent (viser
    knows a page as a client from its first camera message on)."""
    import viser
    from websockets.sync.client import connect

    ws = connect(
        f"ws://127.0.0.1:{st.server.get_port()}",
        subprotocols=[f"viser-v{viser.__version__}"],
        max_size=None,
        open_timeout=60,
    )
    camera = {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.0, -2.0, 1.0],
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 600,
        "image_width": 1100,
        "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0],
    }
    ws.send(msgspec.msgpack.encode(camera))
    return ws


def _click(x: float, y: float) -> bytes:
    """A page's click (viser's ScenePointerMessage): a ray straight down onto the floor at (x, y) metres."""
    message = {
        "type": "ScenePointerMessage",
        "event_type": "click",
        "ray_origin": [x * UNITS, y * UNITS, 2.0 * UNITS],
        "ray_direction": [0.0, 0.0, -1.0],
        "screen_pos": [[0.5, 0.5]],
        "modifier": None,
    }
    return msgspec.msgpack.encode(message)


def _scene_names(ws, seen: set, stop: threading.Event) -> None:
    """Collect the scene node names of every window of messages the server sends `ws` (viser's wire format:
    sizes, zstd msgpack, binary buffers), until the connection closes or `stop` is set."""
    dctx = zstandard.ZstdDecompressor()
    while not stop.is_set():
        try:
            raw = ws.recv(timeout=0.2)
        except TimeoutError:
            continue
        except Exception:  # noqa: BLE001 - closed
            return
        n, c = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        window = msgspec.msgpack.decode(dctx.decompress(raw[16 : 16 + c], max_output_size=n))
        seen.update(m["name"] for m in window["messages"] if isinstance(m.get("name"), str))


def _closed_code(ws, timeout: float = 60.0):
    """The close code the server sent `ws` (reading past what it sends before closing)."""
    from websockets.exceptions import ConnectionClosed

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            ws.recv(timeout=timeout)
        except ConnectionClosed as e:
            return e.rcvd.code if e.rcvd is not None else None
    raise AssertionError("the server did not close the connection")


def _http_status(st, headers: dict):
    """The status of a request with `headers` (with a body when they give its length), or "closed" when
    the server closed the connection without answering."""
    conn = http.client.HTTPConnection("127.0.0.1", st.server.get_port(), timeout=30)
    try:
        conn.request("POST" if "Content-Length" in headers else "GET", "/", headers=headers)
        return conn.getresponse().status
    except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
        return "closed"
    finally:
        conn.close()


def _serving(st) -> bool:
    conn = http.client.HTTPConnection("127.0.0.1", st.server.get_port(), timeout=30)
    conn.request("GET", "/")
    r = conn.getresponse()
    return r.status == 200 and b"<html" in r.read().lower()


def test_too_large_or_malformed_messages_end_that_page_only(units_workspace, synth_scene):
    root, _ = units_workspace
    st = _studio(root, synth_scene)
    try:
        big = _connect(st)
        big.send(b"\x80" * (MAX_MESSAGE_BYTES + 1))
        assert _closed_code(big) == 1009  # websockets' "message too big"
        wait_for(lambda: "larger than 1 MiB" in st.gui_status.content, "the refusal in the page")
        for bad, what in [(b"\xc1garbage", "msgpack"), ("a text message", "text")]:
            ws = _connect(st)
            ws.send(bad)
            assert _closed_code(ws) == 1003, what
            wait_for(lambda: "dropped a malformed message" in st.gui_status.content, what)
            st.gui_status.content = ""
        # an HTTP request with a body, and one with a header line past websockets' limit: refused unread
        for headers in [{"Content-Length": str(10**9)}, {"X-Long": "x" * 20000}]:
            assert _http_status(st, headers) in (400, "closed"), headers
        assert _serving(st)
        ws = _connect(st)  # a page opened after all that still places objects
        ws.send(_click(0.1, 0.1))
        wait_for(lambda: len(st.placements.items) == 1, "the click of the next page")
        ws.close()
    finally:
        st.stop()


def test_two_pages_clicking_at_once_lose_nothing_and_see_each_other(workspace_copy, synth_scene, monkeypatch):
    from occlusar.studio.objects import Instance

    placed = Instance.placed

    def slow_placed(self):  # widens the moment between taking a free name and storing the object
        time.sleep(0.01)
        return placed(self)

    monkeypatch.setattr(Instance, "placed", slow_placed)
    root, _ = workspace_copy
    st = _studio(root, synth_scene)
    pages, seen, stop = [], [set(), set()], threading.Event()
    try:
        pages = [_connect(st), _connect(st)]
        readers = [threading.Thread(target=_scene_names, args=(ws, s, stop)) for ws, s in zip(pages, seen)]
        for t in readers:
            t.start()
        n = 12
        for i in range(n):  # interleaved, as fast as the sockets take them: viser runs them on its 32 threads
            pages[0].send(_click(-0.3 + 0.05 * i, 0.2))
            pages[1].send(_click(-0.3 + 0.05 * i, -0.2))
        wait_for(lambda: len(st.placements.items) == 2 * n, f"{2 * n} objects", 240)
        st.save()
        names = {f"/objects/{name}" for name in st.placements.items}
        wait_for(lambda: names <= seen[0] and names <= seen[1], "every object in both pages", 120)
    finally:
        stop.set()
        for ws in pages:
            ws.close()
        st.stop()
    objects, _ = read_placement_file(root / "studio" / "placement.json")
    points = {tuple(np.round(o.matrix()[:2, 3] / UNITS, 3)) for o in objects}
    assert len(objects) == 2 * n and len({o.name for o in objects}) == 2 * n
    assert len(points) == 2 * n  # every click its own object, none moved onto another's place


def test_another_studio_saving_the_placement_is_a_conflict_then_seen(workspace_copy, synth_scene):
    root, _ = workspace_copy
    a, b = _studio(root, synth_scene), _studio(root, synth_scene)  # two terminals on one workspace
    path = root / "studio" / "placement.json"
    try:
        a.place("object_front", np.array([0.0, 0.0, 0.0]), "0.0,0.0,0.0")
        a.save()
        saved_by_a = path.read_bytes()
        b.place("object_front", np.array([0.1, 0.0, 0.0]), "0.1,0.0,0.0")
        b.place("object_front", np.array([0.2, 0.0, 0.0]), "0.2,0.0,0.0")
        with pytest.raises(InputError, match="was saved by another studio since this one read it"):
            b.save()
        assert path.read_bytes() == saved_by_a  # refused: a's file untouched
        wait_for(lambda: "saved by another studio" in b.gui_banner.content, "b's banner", 30)
        b.save()  # asked again: replaces it
        assert len(read_placement_file(path)[0]) == 2
        wait_for(lambda: "saved by another studio" in a.gui_banner.content, "a's banner", 30)
        a.place("object_front", np.array([0.3, 0.0, 0.0]), "0.3,0.0,0.0")
        with pytest.raises(InputError, match="saved by another studio"):
            a.save()
        a.load_saved()  # a now shows b's two objects
        assert sorted(a.placements.items) == sorted(b.placements.items)
        assert "saved by another studio" not in a.gui_banner.content
        a.save()
    finally:
        a.stop()
        b.stop()


KILLED_SAVE = r"""
import os, pathlib, sys, time
import numpy as np
import occlusar.atomic
from occlusar.studio.server import Studio

root, obj, marker, where = sys.argv[1:]
st = Studio(pathlib.Path(root), [pathlib.Path(obj)], port=0)
st.start()
st.gui_up.value = "z"
st.place("object_front", np.zeros(3), "0.0,0.0,0.0")
st.save()  # the placement that must survive
st.place("object_front", np.array([0.1, 0.0, 0.0]), "0.1,0.0,0.0")


def wait_to_be_killed():
    pathlib.Path(marker).write_text(str(os.getpid()))
    time.sleep(600)


write_text, replace = pathlib.Path.write_text, occlusar.atomic.replace


def half_then_wait(self, data, *args, **kwargs):  # the JSON half written to its temporary, on disk
    with open(self, "w") as f:
        f.write(data[: len(data) // 2])
        f.flush()
        os.fsync(f.fileno())
    wait_to_be_killed()


def wait_before_rename(src, dst):  # the temporary complete, not yet renamed onto the placement
    wait_to_be_killed()


if where == "mid-write":
    pathlib.Path.write_text = half_then_wait
else:
    occlusar.atomic.replace = wait_before_rename
st.save()
"""


@pytest.mark.parametrize("where", ["mid-write", "before-rename"])
def test_killed_mid_save_leaves_the_previous_placement(workspace_copy, synth_scene, tmp_path, where):
    from occlusar.studio.server import Studio

    root, _ = workspace_copy
    marker = tmp_path / "saving"
    obj = synth_scene / "virtual" / OBJ
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_SAVE, str(root), str(obj), str(marker), where],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        wait_for(lambda: marker.exists() or proc.poll() is not None, "the second save", 240)
        assert proc.poll() is None, proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    studio_dir = root / "studio"
    left = [p for p in studio_dir.iterdir() if p.name.startswith(".tmp-")]
    assert len(left) == 1 and left[0].name.endswith("placement.json")  # killed while writing it
    if where == "mid-write":
        with pytest.raises(json.JSONDecodeError):
            json.loads(left[0].read_text())
    objects, _ = read_placement_file(studio_dir / "placement.json")
    assert [o.name for o in objects] == ["object_front"]  # the first save, whole
    st = Studio(root, [obj], port=0)  # the next studio restores it and removes the dead one's temporary
    assert list(st.placements.items) == ["object_front"] and st.restored == []
    assert not [p for p in studio_dir.iterdir() if p.name.startswith(".tmp-")]


def test_a_request_that_fails_is_one_line_and_the_server_goes_on(workspace_copy, synth_scene):
    root, _ = workspace_copy
    st = _studio(root, synth_scene)
    try:
        ws = _connect(st)
        ws.send(_click(0.1, 0.1))
        wait_for(lambda: len(st.placements.items) == 1, "the first object")
        # a page sets the selected object's scale to nan (the field's own check is the page's): the studio's
        # edit callback fails on it
        bad = {"type": "GuiUpdateMessage", "uuid": st.gui_scale._impl.uuid, "updates": {"value": float("nan")}}
        ws.send(msgspec.msgpack.encode(bad))
        line = wait_for(lambda: st.gui_status.content.startswith("**error:** edit") and st.gui_status.content, "it")
        assert "\n" not in line and "Traceback" not in line, line
        assert st.placements.get("object_front").scale == 1.0  # the object as it was
        assert st.gui_scale.value == 1.0  # and the field back to its value: the next click must not inherit nan
        assert _serving(st)
        ws.send(_click(-0.1, 0.1))  # the same page goes on
        wait_for(lambda: len(st.placements.items) == 2, "the next object")
        ws.close()
    finally:
        st.stop()


def test_the_command_warns_when_listening_beyond_loopback(units_workspace):
    root, _ = units_workspace
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "occlusar", "studio", "-w", str(root), "--host", "0.0.0.0", "--port", "0"]
    # A shell starting a job in the background (CI runners may) sets SIGINT to "ignore", which children
    # inherit; the studio must see the Ctrl-C this test sends.
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        for line in proc.stdout:  # viser's banner, then the studio's line once it serves
            if line.startswith("occlusar studio: "):
                break
        assert line.startswith("occlusar studio: http://0.0.0.0:"), line
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0 and "studio stopped" in out, out + err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning: ")]
    assert warnings == [
        "warning: the studio listens on 0.0.0.0: anyone who can reach this machine can see the workspace and "
        "save placement files into it"
    ], err
