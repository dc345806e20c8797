"""`composite --preview FILE` replaces an image it wrote (a marker in the PNG) and refuses any other file
unless --overwrite."""

import numpy as np
from PIL import Image

from occlusar.composite.preview import PREVIEW_MARK, written_by_preview

from .conftest import composite_args, run_cli


def test_preview_replaces_its_own_image_and_refuses_others_unless_overwrite(small_scene, tmp_path, capsys):
    s = small_scene
    png = tmp_path / "preview.png"
    assert run_cli(*composite_args(s, "--preview", png)) == 0
    with Image.open(png) as im:
        assert im.info[PREVIEW_MARK[0]] == PREVIEW_MARK[1] and im.size == (96, 64)
        first = np.asarray(im).copy()
    assert (first[..., 0] > 150).sum() > 100  # the red box is drawn
    assert run_cli(*composite_args(s, "--preview", png, "--depth-bias", "0.01")) == 0  # its own: replaced
    assert written_by_preview(png)
    capsys.readouterr()

    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(png)  # now a PNG someone else wrote
    before = png.read_bytes()
    assert run_cli(*composite_args(s, "--preview", png)) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: preview image {png} exists; pass --overwrite") and err.count("\n") == 1
    assert png.read_bytes() == before
    assert run_cli(*composite_args(s, "--preview", png, "--overwrite")) == 0
    assert written_by_preview(png) and np.array_equal(np.asarray(Image.open(png)), first)

    other = tmp_path / "notes.txt"
    other.write_text("keep me")
    assert run_cli(*composite_args(s, "--preview", other)) == 2
    assert "give a .png name" in capsys.readouterr().err and other.read_text() == "keep me"
