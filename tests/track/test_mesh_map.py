"""Tracking with a mesh alone: `occlusar track FRAMES --mesh MESH` (no workspace) against the true poses, the
map reused on a second run, and the one-line refusal of meshes without appearance."""

import numpy as np
import pytest

from occlusar.geometry import invert, rotation_error_deg
from occlusar.poses_io import read_tum
from tests.track.conftest import error_line, run_occlusar

N_FRAMES = 24


@pytest.fixture(scope="module")
def mesh_and_frames(synth, tmp_path_factory):
    """The textured test scene as an OBJ (MTL + PNGs) and the first frames of its video as PNGs."""
    import cv2

    from occlusar.synth.textured import write_textured_obj

    root = tmp_path_factory.mktemp("mesh_alone")
    obj = write_textured_obj(list(synth.scene.geometry.items()), root / "mesh")
    (root / "frames").mkdir()
    for i, rgb in enumerate(synth.frames[:N_FRAMES]):
        cv2.imwrite(str(root / "frames" / f"{i:06d}.png"), rgb[..., ::-1])
    return root, obj


@pytest.fixture(scope="module")
def mesh_tracked(synth, mesh_and_frames):
    """One `occlusar track FRAMES --mesh MESH` run (it builds the map): its arguments and (rc, stdout, stderr)."""
    root, obj = mesh_and_frames
    K = synth.K
    args = [
        "track",
        root / "frames",
        "--mesh",
        obj,
        "--poses",
        root / "poses.txt",
        "--map-directions",
        "10",
        "--intrinsics",
        f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
    ]
    return args, run_occlusar(*args)


@pytest.mark.slow
def test_track_with_mesh_alone_matches_truth_and_reuses_map(synth, mesh_and_frames, mesh_tracked):
    root, obj = mesh_and_frames
    args, (rc, out, err) = mesh_tracked
    assert rc == 0, err
    assert "mesh alone" in out and "built from" in out and "intrinsics from" in out and "--intrinsics" in out
    maps = list((root / "mesh" / "scene_occlusar_map" / "tracking").glob("mesh_map_*.npz"))
    assert len(maps) == 1
    _, wfc = read_tum(root / "poses.txt")
    assert len(wfc) == N_FRAMES
    ok = [i for i in range(N_FRAMES) if np.all(np.isfinite(wfc[i]))]
    assert len(ok) >= 0.98 * N_FRAMES
    true = [invert(T) for T in synth.video_cfw]  # world_from_cam; the mesh's frame is the truth's
    rot = [rotation_error_deg(wfc[i][:3, :3], true[i][:3, :3]) for i in ok]
    pos = [np.linalg.norm(wfc[i][:3, 3] - true[i][:3, 3]) for i in ok]
    assert np.median(rot) < 0.3
    assert np.median(pos) < 0.01 * synth.distance

    mtime = maps[0].stat().st_mtime_ns
    rc, out, err = run_occlusar(*args[:5], root / "poses2.txt", *args[6:])  # same mesh and options: the map is loaded
    assert rc == 0, err
    assert "reused" in out and maps[0].stat().st_mtime_ns == mtime
    _, wfc2 = read_tum(root / "poses2.txt")
    assert np.allclose(np.nan_to_num(wfc2), np.nan_to_num(wfc))


@pytest.mark.slow
def test_composite_with_mesh_alone(synth, mesh_and_frames, mesh_tracked):
    """composite --mesh without a workspace: tracked against the map the track run built (the last one built
    for this mesh), the mesh as occluder; an object standing on the middle box is drawn in every frame."""
    import cv2
    import trimesh

    root, obj = mesh_and_frames
    assert mesh_tracked[1][0] == 0, mesh_tracked[1][2]
    box = trimesh.creation.box((0.2, 0.2, 0.2))
    box.apply_translation([0.0, 0.0, 0.9])  # on the middle box (its top at z = 0.8), seen from the whole arc
    box.visual.face_colors = [230, 40, 30, 255]
    (root / "virtual").mkdir()
    box.export(root / "virtual" / "cube.obj")
    K = synth.K
    rc, out, err = run_occlusar(
        "composite",
        root / "frames",
        "--mesh",
        obj,
        "--virtual",
        root / "virtual" / "cube.obj",
        "--intrinsics",
        f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
        "-o",
        root / "out.mp4",
        "--masks",
        root / "masks",
        "--poses",
        root / "composite_poses.txt",
        cwd=root,
    )
    assert rc == 0, err
    assert f"{N_FRAMES}/{N_FRAMES}" in out and "intrinsics from" in out
    _, wfc = read_tum(root / "composite_poses.txt")
    _, tracked = read_tum(root / "poses.txt")
    assert np.allclose(wfc[:, :3, 3], tracked[:, :3, 3], atol=0.01 * synth.distance)  # the same map, same poses
    masks = sorted((root / "masks").glob("*.png"))
    assert len(masks) == N_FRAMES and all(cv2.imread(str(m), cv2.IMREAD_GRAYSCALE).any() for m in masks)


def test_mesh_without_appearance_is_refused(mesh_and_frames, tmp_path):
    import trimesh

    from occlusar.errors import InputError
    from occlusar.track.mesh_map import build_mesh_map, open_map_dir

    root, _ = mesh_and_frames
    plain = trimesh.creation.box((1.0, 1.0, 1.0))
    plain.export(tmp_path / "plain.obj")
    rc, _, err = run_occlusar(
        "track",
        root / "frames",
        "--mesh",
        tmp_path / "plain.obj",
        "--poses",
        tmp_path / "p.txt",
        "--map-dir",
        tmp_path / "map",
        "--intrinsics",
        "500,500,320,240",
    )
    assert rc == 2 and "appearance" in error_line(err), err
    assert not (tmp_path / "p.txt").exists()
    grey = trimesh.creation.box((1.0, 1.0, 1.0))
    grey.visual.vertex_colors = np.tile([128, 128, 128, 255], (len(grey.vertices), 1))
    grey.export(tmp_path / "grey.ply")
    ws = open_map_dir(tmp_path / "grey.ply", tmp_path / "map")
    with pytest.raises(InputError, match="appearance"):
        build_mesh_map(tmp_path / "grey.ply", ws)
    with pytest.raises(InputError, match="does not exist"):
        build_mesh_map(tmp_path / "missing.obj", ws)
    rc, _, err = run_occlusar(
        "composite",
        root / "frames",
        "--mesh",
        tmp_path / "plain.obj",
        "--virtual",
        tmp_path / "plain.obj",
        "--at",
        "photo.jpg:10,10",
        "-o",
        tmp_path / "o.mp4",
    )
    assert rc == 2 and "x,y,z" in error_line(err)


def test_a_missing_texture_is_named(mesh_and_frames, tmp_path):
    """A texture the MTL names but that is missing is the error, by name (not "no appearance")."""
    import shutil

    from occlusar.errors import InputError
    from occlusar.track.mesh_map import build_mesh_map, open_map_dir

    _, obj = mesh_and_frames
    shutil.copytree(obj.parent, tmp_path / "mesh")
    gone = sorted((tmp_path / "mesh").glob("*.png"))[0]
    gone.unlink()
    mesh = tmp_path / "mesh" / obj.name
    with pytest.raises(InputError, match=f"names texture {gone.name}, which is missing"):
        build_mesh_map(mesh, open_map_dir(mesh, tmp_path / "map"))
    (tmp_path / "mesh" / "scene.mtl").unlink()
    with pytest.raises(InputError, match="material library scene.mtl, which is missing"):
        build_mesh_map(mesh, open_map_dir(mesh, tmp_path / "map"))


def test_a_mesh_too_blurred_to_track_says_so_in_one_line(tmp_path):
    """A vertex-coloured mesh whose colours vary only from vertex to vertex: the map's error says it is too
    blurred, with its vertex spacing, and names the textured mesh beside it."""
    import trimesh

    from occlusar.errors import StageFailed
    from occlusar.track.mesh_map import MeshMapConfig, build_mesh_map, open_map_dir

    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.visual.vertex_colors = np.random.default_rng(0).integers(0, 256, (len(box.vertices), 4)).astype(np.uint8)
    box.export(tmp_path / "scene.ply")
    (tmp_path / "scene_textured.obj").write_text("# the textured mesh a reconstruction writes beside it\n")
    with pytest.raises(StageFailed) as e:
        build_mesh_map(tmp_path / "scene.ply", open_map_dir(tmp_path / "scene.ply"), MeshMapConfig(directions=4))
    line = str(e.value)
    assert (
        "\n" not in line and "too blurred to track" in line and "one colour per 1 units (median vertex spacing" in line
    ), line
    assert str(tmp_path / "scene_textured.obj") in line


def test_the_map_of_a_reconstructions_vertex_coloured_mesh_comes_from_the_textured_one_beside_it(tmp_path):
    from occlusar.track.mesh_map import map_source

    coloured, textured = tmp_path / "scene.obj", tmp_path / "scene_textured.obj"
    coloured.write_text("v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\nf 1 2 3\n")
    assert map_source(coloured) == coloured  # nothing beside it
    textured.write_text("mtllib scene_textured.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    (tmp_path / "scene_textured.mtl").write_text("newmtl m\nmap_Kd scene_textured_0.jpg\n")
    assert map_source(coloured) == coloured  # its texture is missing: the mesh as given
    (tmp_path / "scene_textured_0.jpg").write_bytes(b"")
    assert map_source(coloured) == textured
    assert map_source(tmp_path / "scene.ply") == textured  # the PLY of the same reconstruction too
    assert map_source(textured) == textured
    own = tmp_path / "own.obj"
    own.write_text("mtllib own.mtl\n")  # a mesh with its own materials is used as given
    (tmp_path / "own_textured.obj").write_text(textured.read_text())
    assert map_source(own) == own
