"""Image import: unreadable files are skipped by name, working copies downscaled, bad folders refused."""

import numpy as np
import pytest
from PIL import Image

from occlusar.errors import InputError
from occlusar.sfm.images import ImportConfig, run_image_import, scan_photos
from occlusar.workspace import Workspace


def _photo(path, w=400, h=300, seed=0):
    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 255, (h, w, 3), dtype=np.uint8)).save(path, quality=90)


def test_scan_skips_corrupt_and_non_images(tmp_path):
    _photo(tmp_path / "a.jpg")
    _photo(tmp_path / "b.jpg", seed=1)
    good = (tmp_path / "b.jpg").read_bytes()
    (tmp_path / "c.jpg").write_bytes(good[: len(good) // 2])  # truncated JPEG
    (tmp_path / "notes.txt").write_text("hello")
    photos, skipped = scan_photos(tmp_path)
    assert [p.name for p in photos] == ["a.jpg", "b.jpg"]
    reasons = dict(skipped)
    assert reasons["notes.txt"] == "not an image"
    assert reasons["c.jpg"].startswith("corrupt or truncated")


def test_import_downscales_and_binds(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    _photo(photos / "a.jpg", 800, 600)
    _photo(photos / "b.jpg", 800, 600, seed=1)
    ws = Workspace(tmp_path / "ws")
    res = run_image_import(ws, ImportConfig(str(photos), max_image_size=400))
    assert [(i.width, i.height, i.scale) for i in res.images] == [(400, 300, 0.5)] * 2
    assert Image.open(ws.images_dir / "a.jpg").size == (400, 300)
    assert ws.source["kind"] == "photos"
    assert run_image_import(ws, ImportConfig(str(photos), max_image_size=400)).skipped


@pytest.mark.parametrize(
    "setup, message",
    [
        (lambda d: None, "does not exist"),
        (lambda d: d.mkdir(), "is empty"),
        (lambda d: (d.mkdir(), (d / "x.txt").write_text("x")), "no readable images"),
        (lambda d: (d.mkdir(), _photo(d / "one.jpg")), "only one readable image"),
    ],
)
def test_bad_folders(tmp_path, setup, message):
    d = tmp_path / "photos"
    setup(d)
    with pytest.raises(InputError, match=message):
        run_image_import(Workspace(tmp_path / "ws"), ImportConfig(str(d)))
