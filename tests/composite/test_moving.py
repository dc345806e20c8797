"""composite --moving: a mover hides the object (end to end on a generated scene), and the bad inputs."""

import hashlib

import cv2
import numpy as np
import pytest

from occlusar.metrics import pooled_iou
from occlusar.synth import SynthConfig, generate_scene

from .conftest import composite_args, run_cli


@pytest.fixture(scope="module")
def mover_scene(tmp_path_factory):
    """A generated scene with one mover walking in front of the objects (no photos: the true textured mesh
    is the scene, the true poses the tracking)."""
    root = tmp_path_factory.mktemp("moving")
    cfg = SynthConfig(
        seed=0,
        n_photos=0,
        n_frames=16,
        video_width=240,
        video_height=180,
        texture_px=256,
        rgbd=False,
        video_frames=False,
        movers=1,
    )
    generate_scene(root / "scene", cfg)
    return root


def _masks(folder):
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(folder.glob("*.png"))]


def _composite(root, mode, *extra):
    s = root / "scene"
    out = root / f"out_{mode}"
    args = [
        "composite",
        s / "video.mp4",
        "--mesh",
        s / "truth" / "textured" / "scene.obj",
        "--map-dir",
        root / "map",
        "--poses-in",
        s / "truth" / "video_world_from_cam.txt",
        "--intrinsics",
        s / "truth" / "intrinsics.json",
        "-o",
        out.with_suffix(".mp4"),
        "--masks",
        out,
        "--virtual",
        s / "virtual" / "object_behind.obj",
        "--virtual",
        s / "virtual" / "object_front.obj",
        "--moving",
        mode,
        *extra,
    ]
    return run_cli(*args), out


@pytest.mark.slow
def test_a_mover_in_front_hides_the_objects(mover_scene):
    root = mover_scene
    assert _composite(root, "off")[0] == 0
    code, out = _composite(root, "auto", "--moving-masks", root / "mattes")
    assert code == 0
    truth = _masks(root / "scene" / "truth" / "masks")
    movers = _masks(root / "scene" / "truth" / "mover_masks")
    front = [i for i, m in enumerate(movers) if (m == 255).sum() > 50]
    assert len(front) >= 3
    on, off = _masks(out), _masks(root / "out_off")
    iou_on = pooled_iou([on[i] for i in front], [truth[i] for i in front])
    iou_off = pooled_iou([off[i] for i in front], [truth[i] for i in front])
    drawn_over = sum(int(((p > 0) & (m == 255)).sum()) for p, m in zip(on, movers))
    print(
        f"IoU over the frames with a mover in front: auto {iou_on:.3f}, off {iou_off:.3f}; drawn over "
        f"{drawn_over} of {sum(int((m == 255).sum()) for m in movers)}"
    )
    # the true mesh's textures are albedo while the frames are lit (a reconstruction's texture bakes the light
    # in): a harder plate than a reconstruction's, at a quarter of the benchmark's pixels (its figures:
    # benchmarks/moving_occluders.py); 0.81 / 0.40 and 9 % drawn over when this test was written
    assert iou_off < 0.6 and iou_on > 0.75 and iou_on - iou_off > 0.3
    assert drawn_over < 0.15 * sum(int((m == 255).sum()) for m in movers)
    mattes = _masks(root / "mattes")
    assert len(mattes) == 16 and any((m > 127).any() for m in mattes) and not (mattes[0] > 0).any()


def _tree_digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


def test_a_missing_texture_is_one_line(small_scene, tmp_path, capsys):
    import trimesh

    folder = tmp_path / "mesh"
    folder.mkdir()
    m = trimesh.creation.box([4.0, 4.0, 0.1]).apply_translation([0, 0, -0.05])
    (folder / "scene.mtl").write_text("newmtl page0\nKd 1 1 1\nmap_Kd scene_0.jpg\n")
    lines = ["mtllib scene.mtl"] + [f"v {x} {y} {z}" for x, y, z in m.vertices] + ["usemtl page0"]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces]
    (folder / "scene.obj").write_text("\n".join(lines) + "\n")
    before = _tree_digest(small_scene["root"])
    out = tmp_path / "out"
    assert run_cli(*composite_args(small_scene, "--mesh", folder / "scene.obj", "-o", out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scene_0.jpg" in err[0] and "is missing" in err[0]
    assert not out.exists() and _tree_digest(small_scene["root"]) == before


def test_a_mesh_without_appearance_is_one_line_with_moving_on(small_scene, tmp_path, capsys):
    before = _tree_digest(small_scene["root"])
    out = tmp_path / "out"
    assert run_cli(*composite_args(small_scene, "--moving", "on", "-o", out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no appearance" in err[0]
    assert not out.exists() and _tree_digest(small_scene["root"]) == before


def test_an_unwritable_moving_masks_folder_is_one_line(small_scene, tmp_path, capsys):
    import trimesh

    coloured = tmp_path / "coloured.ply"
    m = trimesh.creation.box([4.0, 4.0, 0.1]).apply_translation([0, 0, -0.05])
    m.visual.vertex_colors = np.random.default_rng(0).integers(0, 255, (len(m.vertices), 4), np.uint8)
    m.export(coloured)
    (tmp_path / "a_file").write_text("not a folder")
    before = _tree_digest(small_scene["root"])
    out = tmp_path / "out"
    code = run_cli(
        *composite_args(small_scene, "--mesh", coloured, "-o", out, "--moving-masks", tmp_path / "a_file" / "mattes")
    )
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "moving masks folder" in err[0]
    assert not out.exists() and _tree_digest(small_scene["root"]) == before
