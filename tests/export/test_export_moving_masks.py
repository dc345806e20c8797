"""export --moving-masks: the mattes of composite --moving-masks reach the Blender scene's compositor."""

import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from tests.export.conftest import N, export


def _mattes(folder, n):
    folder.mkdir()
    for i in range(n):
        m = np.zeros((36, 48), np.uint8)
        m[10:20, 10 + i : 20 + i] = 255
        cv2.imwrite(str(folder / f"{i:06d}.png"), m)
    return folder


def test_the_mattes_are_checked_and_named_in_the_script(tracked_scene, tmp_path, capsys):
    script = tmp_path / "scene.py"
    assert export(tracked_scene, "--blender", script, "--moving-masks", tmp_path / "none") == 2
    assert "is not a folder" in capsys.readouterr().err and not script.exists()
    few = _mattes(tmp_path / "few", N - 2)
    assert export(tracked_scene, "--blender", script, "--moving-masks", few) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and f"holds {N - 2} mattes but the poses have {N} frames" in err[0]
    assert not script.exists()
    ok = _mattes(tmp_path / "ok", N)
    assert export(tracked_scene, "--blender", script, "--moving-masks", ok) == 0
    text = script.read_text()
    assert str((ok / "000000.png").resolve()) in text and "CompositorNodeImage" in text


@pytest.mark.slow
def test_blender_mixes_the_plate_in_where_the_matte_is(tracked_scene, tmp_path):
    exe = shutil.which("blender")
    if exe is None:
        if os.environ.get("OCCLUSAR_REQUIRE_BLENDER"):
            pytest.fail("blender is not installed but OCCLUSAR_REQUIRE_BLENDER is set (run make setup-blender)")
        pytest.skip("blender is not installed (make setup-blender)")
    script = tmp_path / "scene.py"
    ok = _mattes(tmp_path / "ok", N)
    assert export(tracked_scene, "--blender", script, "--moving-masks", ok) == 0
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import bpy\n"
        "t = bpy.context.scene.node_tree\n"
        "img = [n for n in t.nodes if n.bl_idname == 'CompositorNodeImage'][0]\n"
        "over = [n for n in t.nodes if n.bl_idname == 'CompositorNodeAlphaOver'][0]\n"
        "src = over.inputs[0].links[0].from_node\n"
        "print('PROBE', img.image.source, img.frame_duration, src.operation, src.inputs[1].links[0].from_node.name)\n"
    )
    r = subprocess.run(
        [exe, "--background", "--factory-startup", "--python", str(script), "--python", str(probe)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("PROBE")]
    assert line, r.stdout[-2000:] + r.stderr[-2000:]
    assert line[0].split()[1:4] == ["SEQUENCE", str(N), "SUBTRACT"]
