"""End to end on a small generated sun scene: synth --light, the light estimate from its photos (true mesh and
poses, as the light stage runs it on a reconstruction), composite --light through the CLI: the key direction
and the shadow the composite draws against the truth frames."""

import json

import cv2
import numpy as np
import pytest

from occlusar.cli import main as cli_main
from occlusar.light.model import luminance, read_light, to_linear, write_light
from occlusar.light.stage import LightConfig, light_from_photos

pytestmark = pytest.mark.slow


def test_sun_scene_light_and_shadow(tmp_path):
    import trimesh

    from occlusar.synth import SynthConfig, generate_scene, read_truth

    scene = tmp_path / "scene"
    generate_scene(
        scene,
        SynthConfig(
            seed=3,
            light="sun",
            n_photos=16,
            photo_width=320,
            photo_height=240,
            n_frames=4,
            video_width=320,
            video_height=240,
            texture_px=256,
            rgbd=False,
            truth_depth=False,
        ),
    )
    tr = read_truth(scene)
    mesh = trimesh.load(tr.scene_ply, process=False)
    photos = [
        (tr.K_photos, np.linalg.inv(w), cv2.imread(str(scene / "photos" / n))[..., ::-1].copy(), None)
        for n, w in sorted(tr.photos_world_from_cam.items())
    ]
    est = light_from_photos(mesh.vertices, mesh.faces, photos, LightConfig(per_view=1200))
    truth = read_light(scene / "truth" / "light.json")
    assert est.stats["key_claimed"], est.stats
    angle = np.degrees(np.arccos(np.clip(np.dot(est.keys[0].direction, truth.keys[0].direction), -1, 1)))
    assert angle < 10, angle
    write_light(tmp_path / "light.json", est)

    K = tr.K_video
    out = tmp_path / "out"
    args = [
        "composite",
        str(scene / "video_frames"),
        "-o",
        str(out),
        "--masks",
        str(tmp_path / "masks"),
        "--mesh",
        str(tr.scene_ply),
        "--poses-in",
        str(scene / "truth" / "video_world_from_cam.txt"),
        "--intrinsics",
        f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
        "--light",
        str(tmp_path / "light.json"),
        "-w",
        str(tmp_path / "ws"),
    ]
    for obj in sorted((scene / "virtual").glob("*.obj")):
        args += ["--virtual", str(obj)]
    with pytest.raises(SystemExit) as e:
        cli_main(args)
        raise SystemExit(0)
    assert e.value.code == 0
    ious = []
    for fp in sorted((scene / "video_frames").glob("*.png")):
        plate, lit, comp = (
            luminance(to_linear(cv2.imread(str(p))[..., ::-1]))
            for p in (fp, scene / "truth" / "lit" / fp.name, out / fp.name)
        )
        objects = (cv2.imread(str(scene / "truth" / "masks" / fp.name), 0) > 0) | (
            cv2.imread(str(tmp_path / "masks" / fp.name), 0) > 0
        )
        dt, dc = (lit < 0.8 * plate) & ~objects, (comp < 0.8 * plate) & ~objects
        if (dt | dc).sum():
            ious.append((dt & dc).sum() / (dt | dc).sum())
    assert ious and np.median(ious) > 0.5, ious
    stats = json.loads((tmp_path / "ws" / "manifest.json").read_text())["stages"]["composite"]["stats"]
    assert stats["passes"]["light"]["shadows"] and stats["passes"]["light"]["key"]["kind"] == "directional"
