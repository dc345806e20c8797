"""The container's display rotation: written by VideoWriter(rotation=...), applied by open_frames."""

import numpy as np
import pytest

from occlusar.video_io import VideoWriter, displayed, open_frames


def test_displayed_turns_counter_clockwise():
    img = np.arange(6).reshape(2, 3)[..., None].repeat(3, 2).astype(np.uint8)
    assert displayed(img, 0) is img
    assert displayed(img, 90)[0, 0, 0] == 2  # the top-right corner comes to the top-left
    assert displayed(img, 270).shape == (3, 2, 3)


@pytest.mark.parametrize("rotation", [90, 270])
def test_portrait_video_reads_back_as_shown(tmp_path, rotation):
    shown = np.zeros((64, 48, 3), np.uint8)  # portrait, as shown: a bright band at the top
    shown[:12] = 250
    path = tmp_path / "portrait.mp4"
    with VideoWriter(path, 30, 48, 64, rotation=rotation) as vw:
        for _ in range(3):
            vw.write(shown)
    src = open_frames(path)
    assert (src.width, src.height, src.rotation, src.count) == (48, 64, rotation, 3)
    frames = [f for _, _, f in src.frames()]
    assert frames[0].shape == (64, 48, 3)
    assert frames[0][:10].mean() > 200 and frames[0][-40:].mean() < 20
