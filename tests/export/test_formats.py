"""Exports read back: glTF camera matrices, Nuke .chan, nerfstudio transforms.json, the Blender script's data."""

import json

import numpy as np
import pygltflib

from occlusar.export.cameras import Y_UP_FROM_Z_UP, R_from_euler_zxy_deg, scene_world_from_cam_of_y_up
from occlusar.export.gltf import CAMERA_NODE, FRAME_NODE, read_camera_keys
from occlusar.export.nuke_chan import read_chan
from occlusar.geometry import invert, opengl_from_opencv_pose
from tests.export.conftest import LOST, H, K, N, W


def _truth(tracked_scene):
    keep = [i for i in range(N) if i != LOST]
    return keep, [invert(tracked_scene["cfw"][i]) for i in keep]


def test_gltf_camera_matrices_round_trip(tracked_scene, exported):
    times, T_gl = read_camera_keys(exported["gltf"])
    keep, truth = _truth(tracked_scene)
    assert np.allclose(times, np.array(keep) / 10.0, atol=1e-7)
    back = np.array([scene_world_from_cam_of_y_up(T) for T in T_gl])
    diff = np.abs(back - np.array(truth)).max()
    print(f"glTF camera matrices: {len(keep)} keys, max |difference| {diff:.3g}")
    assert diff < 1e-6


def test_gltf_is_y_up_with_the_scene_mesh_and_camera_intrinsics(tracked_scene, exported):
    gltf = pygltflib.GLTF2.load(str(exported["gltf"]))
    frame = next(n for n in gltf.nodes if n.name == FRAME_NODE)
    M = np.array(frame.matrix, float).reshape(4, 4).T  # glTF matrices are column-major
    assert np.allclose(M, Y_UP_FROM_Z_UP)
    children = {gltf.nodes[c].name for c in frame.children}
    assert {"scene_mesh", "virtual_virt"} <= children
    cam = next(c for c in gltf.cameras if c.name == CAMERA_NODE)
    assert np.isclose(cam.perspective.yfov, 2 * np.arctan(H / 2 / K[1, 1]))
    assert np.isclose(cam.perspective.aspectRatio, (W / K[0, 0]) / (H / K[1, 1]))
    assert cam.extras["intrinsics_colmap"]["cx"] == K[0, 2]
    assert np.allclose(cam.extras["frames_without_pose_s"], [LOST / 10.0])


def test_chan_rows_are_the_camera_in_nukes_y_up_zxy_convention(tracked_scene, exported):
    rows = read_chan(exported["chan"])
    keep, truth = _truth(tracked_scene)
    assert rows[:, 0].astype(int).tolist() == [i + 1 for i in keep]  # frame numbers from 1, lost frame left out
    for r, T in zip(rows, truth):
        M = np.eye(4)
        M[:3, :3] = R_from_euler_zxy_deg(*r[4:7])
        M[:3, 3] = r[1:4]
        assert np.abs(scene_world_from_cam_of_y_up(M) - T).max() < 1e-7
    assert np.allclose(rows[:, 7], np.degrees(2 * np.arctan(H / 2 / K[1, 1])))
    # y up: the camera stands above the floor (scene z = 1.1 m or so) and looks down (its -z has a negative y)
    assert np.all(rows[:, 2] > 0.8)


def test_transforms_json_is_opengl_camera_to_world(tracked_scene, exported):
    data = json.loads(exported["transforms"].read_text())
    keep, truth = _truth(tracked_scene)
    assert (data["fl_x"], data["fl_y"], data["cx"], data["cy"], data["w"], data["h"]) == (
        K[0, 0],
        K[1, 1],
        K[0, 2],
        K[1, 2],
        W,
        H,
    )
    assert [f["file_path"] for f in data["frames"]] == [f"images/frame_{i + 1:05d}.png" for i in keep]
    for f, T in zip(data["frames"], truth):
        assert np.allclose(f["transform_matrix"], opengl_from_opencv_pose(T), atol=1e-8)  # TUM: 9 decimals
        assert (exported["transforms"].parent / f["file_path"]).is_file()


def embedded_data(script) -> dict:
    """The JSON data a Blender script written by export carries."""
    text = script.read_text()
    start = text.index("DATA = json.loads(") + len("DATA = json.loads(")
    return json.loads(eval(text[start : text.index("\n", start)].rstrip(")")))  # the embedded string literal


def test_blender_script_holds_every_frame_and_the_lens(exported):
    data = embedded_data(exported["blender"])
    assert [f[0] for f in data["frames"]] == list(range(1, N + 1))
    assert [f[1] for f in data["frames"]] == [i != LOST for i in range(N)]
    lens = data["lens"]
    assert np.isclose(lens["lens_mm"], K[0, 0] * 36.0 / W)
    assert np.isclose(lens["shift_x"], (W / 2 - K[0, 2]) / W)
    assert np.isclose(lens["pixel_aspect_y"] / lens["pixel_aspect_x"], K[0, 0] / K[1, 1])


def test_the_texture_stages_mesh_is_exported_when_it_ran(tracked_scene, tmp_path):
    import trimesh
    from PIL import Image

    from occlusar.export.scene import TEXTURE_STAGE, TEXTURED_MESH, scene_mesh
    from occlusar.workspace import Workspace
    from tests.export.conftest import export

    ws_dir = tmp_path / "ws"
    (ws_dir / "mesh").mkdir(parents=True)
    for f in ("scene.obj", "scene.ply"):
        (ws_dir / "mesh" / f).write_bytes((tracked_scene["ws"] / "mesh" / f).read_bytes())
    ws = Workspace(ws_dir)
    assert scene_mesh(ws, None) == (ws.scene_obj, False)
    box = trimesh.creation.box([6.0, 6.0, 0.1])
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    tex = Image.fromarray(np.random.default_rng(1).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=tex)
    textured = ws_dir / "mesh" / "scene_textured.obj"
    box.export(textured)
    with ws.run_stage(TEXTURE_STAGE, {"test": 1}, {}) as st:
        st.outputs = {TEXTURED_MESH: textured}
    assert scene_mesh(Workspace(ws_dir), None) == (textured, True)
    s = dict(tracked_scene, ws=ws_dir)
    assert export(s, "--blender", tmp_path / "scene.py", "--gltf", tmp_path / "scene.glb") == 0
    data = embedded_data(tmp_path / "scene.py")
    assert data["mesh"] == str(textured.resolve()) and data["mesh_textured"]
    gltf = pygltflib.GLTF2.load(str(tmp_path / "scene.glb"))
    assert len(gltf.images) >= 1 and len(gltf.textures) >= 1  # the photo texture travels inside the .glb
