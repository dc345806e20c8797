"""--light / --light-dir resolution: the workspace's light.json, a file, the headlight, one-line errors."""

from pathlib import Path

import numpy as np
import pytest

from occlusar.composite.light_pass import resolve_light
from occlusar.errors import InputError
from occlusar.light.model import KeyLight, SceneLight, write_light
from occlusar.light.sh import constant_sh


def test_auto_reads_the_workspace_light_and_falls_back_to_the_headlight(tmp_path):
    assert resolve_light("auto", None, tmp_path) == (None, "headlight")
    key = KeyLight("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.6)
    write_light(tmp_path / "light.json", SceneLight(constant_sh([0.2] * 3), (key,)))
    light, source = resolve_light("auto", None, tmp_path)
    assert source.endswith("light.json") and light.keys[0].intensity == pytest.approx(0.6)
    assert resolve_light("headlight", None, tmp_path) == (None, "headlight")


def test_light_dir_replaces_or_adds_the_key(tmp_path):
    light, _ = resolve_light("headlight", "0,-1,1", None)
    assert len(light.keys) == 1 and np.allclose(light.keys[0].direction, np.array([0, -1, 1]) / np.sqrt(2))
    assert light.keys[0].relative_to_ambient == pytest.approx(2.0, rel=1e-3)
    key = KeyLight("point", (0.0, 0.0, 1.0), (1.0, 0.9, 0.8), 0.6, (0.0, 0.0, 3.0), 3.0)
    write_light(tmp_path / "l.json", SceneLight(constant_sh([0.2] * 3), (key,)))
    light, source = resolve_light(str(tmp_path / "l.json"), "1,0,1", None)
    assert light.keys[0].kind == "directional" and light.keys[0].colour == (1.0, 0.9, 0.8)
    assert "--light-dir" in source


@pytest.mark.parametrize(
    "spec, direction, message",
    [
        ("{missing}", None, "cannot read light file"),
        ("{bad}", None, "is not JSON"),
        ("{other}", None, "no ambient.sh"),
        ("headlight", "0,0,0", "--light-dir"),
        ("headlight", "1,2", "--light-dir"),
    ],
)
def test_bad_input_is_one_line(tmp_path, spec, direction, message):
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "other.json").write_text('{"frames": 3}')
    spec = spec.format(missing=tmp_path / "none.json", bad=tmp_path / "bad.json", other=tmp_path / "other.json")
    with pytest.raises(InputError, match=message) as e:
        resolve_light(spec, direction, None)
    assert "\n" not in str(e.value)


SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample_scene"


@pytest.mark.parametrize(
    "option, message",
    [
        (["--light", "{tmp}/none.json"], "cannot read light file"),
        (["--light", "{tmp}/bad.json"], "is not JSON"),
        (["--light-dir", "1,2"], "--light-dir must be three numbers"),
        (["--light-dir", "0,0,0"], "--light-dir must be three numbers"),
    ],
)
def test_composite_with_a_bad_light_is_one_line_and_writes_nothing(cli, tmp_path, option, message, capsys):
    (tmp_path / "bad.json").write_text("{not json")
    out = tmp_path / "out" / "composite.mp4"
    code = cli(
        "composite",
        SAMPLE / "video.mp4",
        "--virtual",
        SAMPLE / "virtual" / "object_front.obj",
        "--mesh",
        SAMPLE / "truth" / "scene.ply",
        "--poses-in",
        SAMPLE / "truth" / "video_world_from_cam.txt",
        "--intrinsics",
        "500,500,320,240",
        "-o",
        out,
        *[o.format(tmp=tmp_path) for o in option],
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()
