"""The scene's light in the exports: Blender lamps and world (rendered by Cycles against light.json's own
shading model), glTF's KHR_lights_punctual, and `--light`'s bad input.

The Blender check is skipped without `blender` (CI sets OCCLUSAR_REQUIRE_BLENDER=1: a failure there).
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from occlusar.export.gltf import read_lights
from occlusar.light.model import KeyLight, SceneLight, shade, write_light
from occlusar.light.sh import gradient_sh
from tests.export.conftest import export

HERE = Path(__file__).parent
SUN = np.array([0.5, -0.4, 0.77])
LAMP_AT = np.array([-0.8, -1.2, 2.1])


def two_keys_light() -> SceneLight:
    """An ambient brighter from above (bluish), a warm sun and a lamp."""
    sh = gradient_sh([0.10, 0.11, 0.13], [0.26, 0.28, 0.32])
    d = SUN / np.linalg.norm(SUN)
    ref = float(np.linalg.norm(LAMP_AT))
    keys = (
        KeyLight("directional", tuple(d), (1.0, 0.9, 0.75), 0.9, size=0.02),
        KeyLight("point", tuple(LAMP_AT / ref), (1.0, 1.0, 0.9), 0.4, tuple(LAMP_AT), ref, size=0.1),
    )
    return SceneLight(sh, keys, "test").with_relative()


@pytest.fixture(scope="module")
def light_file(tracked_scene):
    path = Path(tracked_scene["root"]) / "light.json"
    write_light(path, two_keys_light())
    return path


def test_gltf_carries_the_key_lights_and_the_ambient(tracked_scene, light_file, tmp_path):
    import pygltflib

    glb = tmp_path / "lit.glb"
    assert export(tracked_scene, "--gltf", glb, "--light", light_file) == 0
    got = read_lights(glb)
    assert [g["type"] for g in got] == ["directional", "point"]
    light = two_keys_light()
    for g, key in zip(got, light.keys):
        assert np.allclose(g["direction"], key.direction, atol=1e-6) or g["type"] == "point"
        assert np.allclose(g["color"], key.colour)
    assert np.isclose(got[0]["intensity"], np.pi * 0.9)
    assert np.allclose(got[1]["position"], LAMP_AT)
    assert np.isclose(got[1]["intensity"], np.pi * 0.4 * np.sum(LAMP_AT**2))
    gltf = pygltflib.GLTF2.load(str(glb))
    assert "KHR_lights_punctual" in gltf.extensionsUsed
    extras = gltf.scenes[gltf.scene or 0].extras["occlusar_light"]
    assert np.allclose(extras["ambient_mean"], [0.18, 0.195, 0.225])


def test_gltf_without_a_light_has_no_lights(tracked_scene, tmp_path):
    """--light auto with no light.json in the workspace: no KHR_lights_punctual."""
    glb = tmp_path / "plain.glb"
    assert export(tracked_scene, "--gltf", glb) == 0
    assert read_lights(glb) == []


@pytest.mark.parametrize(
    "content, message",
    [(None, "does not exist"), ("{not json", "is not JSON"), ('{"ambient": {"sh": [1, 2]}}', "ambient.sh")],
)
def test_a_bad_light_file_is_one_line(tracked_scene, tmp_path, capsys, content, message):
    path = tmp_path / "light.json"
    if content is not None:
        path.write_text(content)
    assert export(tracked_scene, "--gltf", tmp_path / "x.glb", "--light", path) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "x.glb").exists()


@pytest.mark.slow
def test_blenders_render_of_the_exported_light_matches_light_json(blender, tracked_scene, light_file, tmp_path, capsys):
    """A white diffuse plane rendered by Cycles under the exported lamps and world shows the radiance that
    light.json's model gives (`light.model.shade`) at several normals and points, within 4 %."""
    blend = tmp_path / "scene.blend"
    assert export(tracked_scene, "--blender", tmp_path / "scene.py", "--save-blend", blend, "--light", light_file) == 0
    probes = [
        ((0.3, 0.2, 0.0), (0.0, 0.0, 1.0)),
        ((0.3, 0.2, 0.0), (1.0, 0.0, 0.0)),
        ((-0.2, 0.1, 0.5), (0.0, -1.0, 0.0)),
        ((0.0, 0.0, 0.3), (0.3, -0.5, 0.2)),
        ((0.1, 0.0, 0.6), (0.0, 0.0, -1.0)),
    ]
    out = tmp_path / "probe.json"
    args = [",".join(map(str, v)) for p in probes for v in p]
    cmd = [
        blender,
        "--background",
        str(blend),
        "--python-exit-code",
        "1",
        "--python",
        str(HERE / "blender_light_probe.py"),
        "--",
        str(out),
        *args,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    got = np.array(json.loads(out.read_text()))
    pts = np.array([p for p, _ in probes], float)
    nrm = np.array([n for _, n in probes], float)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    want = shade(np.ones((len(pts), 3)), nrm, pts, two_keys_light())
    rel = np.abs(got - want) / want
    with capsys.disabled():
        print(f"\nexported light in Cycles vs light.json's shading: max relative difference {rel.max():.4f}")
    assert rel.max() < 0.04, (np.round(got, 4).tolist(), np.round(want, 4).tolist())
