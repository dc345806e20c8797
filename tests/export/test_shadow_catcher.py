"""Blender's shadow catcher puts the objects' shadow where composite draws it.

The export tests' tracked scene (a floor and a pillar, a box standing on the floor) lit by a sun: composite
with shadows against the same without gives composite's shadow (pixels darkened by more than 20 % outside
the objects); Cycles renders the exported --shadow-catcher scene (tests/export/blender_shadow_render.py),
whose shadow is where the catcher's alpha (the share of the light the objects take away) exceeds 0.2
outside the objects. Skipped without `blender` (CI sets OCCLUSAR_REQUIRE_BLENDER=1: a failure there).
"""

import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from occlusar.light.model import KeyLight, SceneLight, luminance, to_linear, write_light
from occlusar.light.sh import gradient_sh
from tests.cli_runner import run_cli
from tests.export.conftest import PLACEMENT_ARGS, export

HERE = Path(__file__).parent
FRAME = 6
"""The frame compared (index; Blender's frame FRAME + 1)."""
SUN = np.array([-0.75, -0.35, 0.56])
"""Towards the sun: from the cameras' left, so the box's shadow falls to its right on the floor, in view."""


def sun_light() -> SceneLight:
    sh = gradient_sh([0.10, 0.11, 0.12], [0.22, 0.23, 0.25])
    key = KeyLight("directional", tuple(SUN / np.linalg.norm(SUN)), (1.0, 0.95, 0.85), 0.8, size=0.02)
    return SceneLight(sh, (key,), "test").with_relative()


def composite_frame(s, light: Path, out: Path, shadows: bool) -> tuple[np.ndarray, np.ndarray]:
    """Frame FRAME (H, W, 3) uint8 RGB and the objects' mask (H, W) bool of composite on the tracked scene."""
    code = run_cli(
        "composite",
        s["video"],
        "--virtual",
        s["virt"],
        "-w",
        s["ws"],
        "--poses-in",
        s["poses"],
        "--intrinsics",
        s["intr"],
        *PLACEMENT_ARGS,
        "--light",
        light,
        "--shadows" if shadows else "--no-shadows",
        "--moving",
        "off",
        "-o",
        out / "frames",
        "--masks",
        out / "masks",
    )
    assert code == 0
    name = f"{FRAME:06d}.png"
    rgb = cv2.imread(str(out / "frames" / name))[..., ::-1]
    return rgb, cv2.imread(str(out / "masks" / name), 0) > 0


@pytest.mark.slow
def test_blenders_shadow_catcher_shadow_falls_where_composite_draws_it(blender, tracked_scene, tmp_path, capsys):
    s = tracked_scene
    light = tmp_path / "light.json"
    write_light(light, sun_light())
    lit, mask = composite_frame(s, light, tmp_path / "shadows", True)
    plain, mask0 = composite_frame(s, light, tmp_path / "plain", False)
    objects = cv2.dilate((mask | mask0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    ours = (luminance(to_linear(lit)) < 0.8 * luminance(to_linear(plain))) & ~objects

    blend = tmp_path / "scene.blend"
    assert (
        export(s, "--blender", tmp_path / "scene.py", "--save-blend", blend, "--shadow-catcher", "--light", light) == 0
    )
    png = tmp_path / "cycles.png"
    cmd = [blender, "--background", str(blend), "--python-exit-code", "1"]
    cmd += ["--python", str(HERE / "blender_shadow_render.py"), "--", str(png), str(FRAME + 1), "16"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    alpha = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[..., 3].astype(np.float64) / 65535.0
    assert alpha.shape == ours.shape
    # the path-traced alpha is noisy at 16 samples: a 3 x 3 median before the threshold
    theirs = (cv2.medianBlur(np.float32(alpha), 3) > 0.2) & ~objects
    iou = (ours & theirs).sum() / max((ours | theirs).sum(), 1)
    with capsys.disabled():
        print(
            f"\nshadow: composite {ours.sum()} px, Cycles shadow catcher {theirs.sum()} px, IoU {iou:.3f} "
            f"(frame {FRAME})"
        )
    assert ours.sum() > 500, "composite drew no shadow to compare"
    assert iou >= 0.7
