"""`--gltf scene.glb`: the scene mesh, the placed objects and the animated camera in one binary glTF.

glTF is +y up with OpenGL cameras: the meshes hang under a node "occlusar_scene_frame" whose matrix turns
the scene frame (z up) to y up, so their vertices stay scene coordinates; the camera node
"occlusar_camera" is at the top level, animated (translation + rotation, LINEAR) with one key per frame
with a pose, at seconds from the first frame of the pose file. Frames without a pose have no key (players
interpolate across them); their times are listed in the camera's `extras`. A glTF camera has no principal
point: fx, fy, cx, cy (COLMAP's convention) and the image size are in the camera's `extras` too.
The scene's light (`--light`), when there is one: each key light a KHR_lights_punctual node under the
scene-frame node (`export.light` for its units), the ambient in the scene's `extras`.
Accessors are float32, as glTF asks: scene coordinates far from the origin lose precision there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..atomic import atomic_path
from ..errors import InputError
from .cameras import Y_UP_FROM_Z_UP, y_up_world_from_cam
from .light import ambient_extras, gltf_lights, rotation_towards
from .scene import ExportScene

CAMERA_NODE = "occlusar_camera"
LIGHTS_EXT = "KHR_lights_punctual"
FRAME_NODE = "occlusar_scene_frame"


def camera_keys(scene: ExportScene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """times (M,) s from the first frame, translations (M, 3) and quaternions xyzw (M, 4) of the glTF camera
    (y-up world, OpenGL axes) at the M frames with a pose; consecutive quaternions on one hemisphere, so
    linear interpolation takes the short way."""
    tr = scene.track
    keep = np.flatnonzero(tr.tracked)
    mats = np.array([y_up_world_from_cam(tr.world_from_cam[i]) for i in keep]).reshape(-1, 4, 4)
    q = Rotation.from_matrix(mats[:, :3, :3]).as_quat()
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return tr.seconds[keep], mats[:, :3, 3], q


def _trimesh_scene(scene: ExportScene):
    """A trimesh.Scene: the scene mesh and the objects, under one node turning scene z-up to glTF y-up."""
    import trimesh

    out = trimesh.Scene()
    out.graph.update(frame_to=FRAME_NODE, frame_from=out.graph.base_frame, matrix=Y_UP_FROM_Z_UP)
    parts = []
    if scene.mesh is not None:
        parts.append(("scene_mesh", scene.mesh, np.eye(4)))
    parts += [(f"virtual_{o.name}", o.path, o.world_from_object) for o in scene.objects]
    for name, path, T in parts:
        try:
            loaded = trimesh.load(str(path), force="scene", process=False)
        except Exception as e:  # trimesh raises many types on garbage
            raise InputError(f"cannot load {path} for the glTF: {type(e).__name__}: {e}") from e
        for gname, geom in loaded.geometry.items():
            if not isinstance(geom, trimesh.Trimesh):
                continue
            node = f"{name}" if len(loaded.geometry) == 1 else f"{name}_{gname}"
            out.add_geometry(geom, geom_name=node, node_name=node, parent_node_name=FRAME_NODE, transform=T)
    return out


def write_gltf(path: Path, scene: ExportScene) -> int:
    """Write the .glb atomically; returns the number of camera keys."""
    import pygltflib as g

    glb = _trimesh_scene(scene).export(file_type="glb")
    gltf = g.GLTF2.load_from_bytes(glb)
    times, trans, quats = camera_keys(scene)
    blob = bytearray(gltf.binary_blob() or b"")

    def accessor(values: np.ndarray, kind: str, with_bounds: bool = False) -> int:
        data = np.ascontiguousarray(values, dtype=np.float32)
        while len(blob) % 4:
            blob.append(0)
        gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=data.nbytes))
        blob.extend(data.tobytes())
        acc = g.Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=g.FLOAT, count=len(data), type=kind)
        if with_bounds:
            acc.min, acc.max = [float(data.min())], [float(data.max())]
        gltf.accessors.append(acc)
        return len(gltf.accessors) - 1

    cam = scene.track.camera
    fx, fy, cx, cy = cam.params()
    yfov = 2.0 * np.arctan2(cam.height / 2.0, fy)
    gltf.cameras.append(
        g.Camera(
            name=CAMERA_NODE,
            type="perspective",
            perspective=g.Perspective(
                yfov=float(yfov), aspectRatio=float(cam.width * fy / (cam.height * fx)), znear=0.01, zfar=None
            ),
            extras={
                "intrinsics_colmap": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
                "width": cam.width,
                "height": cam.height,
                "frames_without_pose_s": scene.track.seconds[~scene.track.tracked].tolist(),
            },
        )
    )
    gltf.nodes.append(
        g.Node(
            name=CAMERA_NODE, camera=len(gltf.cameras) - 1, translation=trans[0].tolist(), rotation=quats[0].tolist()
        )
    )
    node = len(gltf.nodes) - 1
    gltf.scenes[gltf.scene or 0].nodes.append(node)
    t_acc = accessor(times, "SCALAR", with_bounds=True)
    samplers = [
        g.AnimationSampler(input=t_acc, output=accessor(trans, "VEC3"), interpolation="LINEAR"),
        g.AnimationSampler(input=t_acc, output=accessor(quats, "VEC4"), interpolation="LINEAR"),
    ]
    channels = [
        g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=node, path="translation")),
        g.AnimationChannel(sampler=1, target=g.AnimationChannelTarget(node=node, path="rotation")),
    ]
    gltf.animations.append(g.Animation(name="occlusar_camera_track", samplers=samplers, channels=channels))
    if scene.light is not None:
        _add_lights(gltf, g, scene)
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    with atomic_path(path) as tmp:
        gltf.save_binary(str(tmp))
    return len(times)


def _add_lights(gltf, g, scene: ExportScene) -> None:
    """The key lights as KHR_lights_punctual nodes under the scene-frame node (so their direction and
    position are scene coordinates), the ambient in the scene's extras."""
    entries = gltf_lights(scene.light)
    frame = next(i for i, n in enumerate(gltf.nodes) if n.name == FRAME_NODE)
    if entries:
        gltf.extensionsUsed = sorted(set(gltf.extensionsUsed or []) | {LIGHTS_EXT})
        gltf.extensions = dict(gltf.extensions or {}, **{LIGHTS_EXT: {"lights": [e["light"] for e in entries]}})
    for i, e in enumerate(entries):
        q = Rotation.from_matrix(rotation_towards(e["direction"])).as_quat()
        node = g.Node(name=e["light"]["name"], rotation=q.tolist(), extensions={LIGHTS_EXT: {"light": i}})
        if e["position"] is not None:
            node.translation = e["position"]
        gltf.nodes.append(node)
        gltf.nodes[frame].children = list(gltf.nodes[frame].children or []) + [len(gltf.nodes) - 1]
    s = gltf.scenes[gltf.scene or 0]
    s.extras = dict(s.extras or {}, **ambient_extras(scene.light, scene.light_source))


def read_lights(path: Path) -> list[dict]:
    """The KHR_lights_punctual lights of a .glb this module wrote, in the scene frame (z up): [{"type",
    "color", "intensity", "direction" (3,) towards the light, "position" (3,) | None}] (for round trips)."""
    import pygltflib as g

    gltf = g.GLTF2.load(str(path))
    lights = ((gltf.extensions or {}).get(LIGHTS_EXT) or {}).get("lights", [])
    out = []
    for n in gltf.nodes:
        ext = (n.extensions or {}).get(LIGHTS_EXT)
        if ext is None:
            continue
        R = Rotation.from_quat(n.rotation or [0, 0, 0, 1]).as_matrix()
        lt = lights[ext["light"]]
        out.append(
            {
                "type": lt["type"],
                "color": lt.get("color", [1, 1, 1]),
                "intensity": lt.get("intensity", 1.0),
                "direction": R[:, 2].tolist(),
                "position": n.translation if lt["type"] == "point" else None,
            }
        )
    return out


def read_camera_keys(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times (M,), y-up world_from_cam (M, 4, 4), OpenGL axes) of the camera animation of a .glb this module
    wrote (for round trips)."""
    import pygltflib as g

    gltf = g.GLTF2.load(str(path))
    blob = gltf.binary_blob()

    def read(i: int, width: int) -> np.ndarray:
        acc = gltf.accessors[i]
        view = gltf.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        return np.frombuffer(blob, np.float32, acc.count * width, start).reshape(acc.count, width).astype(np.float64)

    node = next(i for i, n in enumerate(gltf.nodes) if n.name == CAMERA_NODE)
    anim = next(a for a in gltf.animations if any(c.target.node == node for c in a.channels))
    by_path = {c.target.path: anim.samplers[c.sampler] for c in anim.channels if c.target.node == node}
    times = read(by_path["translation"].input, 1)[:, 0]
    t = read(by_path["translation"].output, 3)
    q = read(by_path["rotation"].output, 4)
    T = np.tile(np.eye(4), (len(times), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = t
    return times, T
