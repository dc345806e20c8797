"""A known distance between two points of the scene: the scale that makes a scene frame metric.

`reconstruct --known-distance A B METRES` (A, B as `PHOTO:u,v`: pixels of reconstructed photos ray cast
onto the scene mesh, as `composite --at` does, or `x,y,z` in scene coordinates) and the studio's two
clicks both end here. The two points are kept in SfM's own frame (mapping's model, which an alignment
rerun does not move), in WS/known_distance.json, so the request is resolved on the mesh once: a rerun
with the same A, B and METRES reuses them and changes nothing. The alignment stage applies it
(`sfm.align.with_known_distance`), so the scene frame, every later stage and the manifest agree.

known_distance.json, version 1::

    {"version": 1, "a": "photo_003.jpg:412.5,300.5", "b": "x,y,z", "metres": 1.25,
     "a_sfm": [x, y, z], "b_sfm": [x, y, z]}
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..dense.config import QUALITIES, dense_config_for_quality
from ..errors import InputError
from ..pipeline.names import DENSE_STAGES
from ..render.placement import parse_at
from ..workspace import Workspace, config_dict

# The mesh, the alignment and the dense stages are imported where they are used: `reconstruct` reads the
# recorded distance before SfM, and those modules (numba, Open3D, the composite's occluder) are not needed
# there.

log = logging.getLogger(__name__)

VERSION = 1
FILE_NAME = "known_distance.json"


def known_distance_path(ws: Workspace) -> Path:
    """WS/known_distance.json: the recorded known distance."""
    return ws.path(FILE_NAME)


@dataclass(frozen=True)
class KnownDistance:
    """Two points, as given (`a`, `b`: PHOTO:u,v or x,y,z text), in SfM's frame (3,) each, `metres` apart."""

    a: str
    b: str
    metres: float
    a_sfm: tuple[float, float, float]
    b_sfm: tuple[float, float, float]

    def as_config(self) -> tuple[float, ...]:
        """(ax, ay, az, bx, by, bz, metres): AlignConfig.known_distance."""
        return (*self.a_sfm, *self.b_sfm, float(self.metres))

    def to_json(self) -> dict:
        return {
            "version": VERSION,
            "a": self.a,
            "b": self.b,
            "metres": float(self.metres),
            "a_sfm": list(map(float, self.a_sfm)),
            "b_sfm": list(map(float, self.b_sfm)),
        }


def check_metres(metres: float) -> float:
    """`metres` as a float; InputError unless it is a positive finite number."""
    try:
        m = float(metres)
    except (TypeError, ValueError, OverflowError):
        m = float("nan")
    if not np.isfinite(m) or not m > 0:
        raise InputError(f"known distance: the distance must be a positive number of metres, got {metres!r}")
    return m


def read_known_distance(ws: Workspace) -> KnownDistance | None:
    """The recorded known distance (None when there is none); InputError naming the file when it is broken."""
    path = known_distance_path(ws)
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
        if d.get("version") != VERSION:
            raise InputError(f"{path}: version {d.get('version')!r}, this occlusar reads version {VERSION}")
        try:
            metres = check_metres(d["metres"])
        except InputError as e:
            raise InputError(f"{path}: {e}") from e
        return KnownDistance(str(d["a"]), str(d["b"]), metres, _triple(d["a_sfm"]), _triple(d["b_sfm"]))
    except (OSError, ValueError, KeyError, TypeError, AttributeError, OverflowError) as e:
        raise InputError(
            f"{path} is not a known-distance file ({type(e).__name__}: {e}); remove it or set the distance again"
        ) from e


def _triple(v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite coordinates")
    return tuple(float(x) for x in a)


def save_known_distance(ws: Workspace, kd: KnownDistance) -> Path:
    """Write known_distance_path(ws) atomically; returns it."""
    write_json(known_distance_path(ws), kd.to_json())
    return known_distance_path(ws)


def scene_to_sfm(ws: Workspace, points) -> np.ndarray:
    """Scene-frame points (N, 3) in SfM's frame (N, 3), through the alignment stage's scene_from_sfm."""

    from ..sfm.align import read_scene_frame

    T = np.linalg.inv(np.asarray(read_scene_frame(ws).scene_from_sfm, np.float64))  # a similarity, not rigid
    P = np.asarray(points, np.float64).reshape(-1, 3)
    return P @ T[:3, :3].T + T[:3, 3]


def from_scene_points(
    ws: Workspace, a, b, metres: float, a_text: str | None = None, b_text: str | None = None
) -> KnownDistance:
    """A KnownDistance from two scene-frame points (3,) (e.g. two clicks on the mesh)."""
    m = check_metres(metres)
    pa, pb = scene_to_sfm(ws, [a, b])
    if np.linalg.norm(pa - pb) < 1e-12:
        raise InputError("known distance: the two points are the same point")
    fmt = lambda p: ",".join(f"{v:.9g}" for v in p)  # noqa: E731
    return KnownDistance(a_text or fmt(a), b_text or fmt(b), m, tuple(pa.tolist()), tuple(pb.tolist()))


def resolve_known_distance(ws: Workspace, a: str, b: str, metres: float) -> KnownDistance:
    """--known-distance A B METRES as SfM-frame points: the recorded ones when A, B and METRES are the same,
    else A and B found on the workspace's scene mesh (InputError naming what to run when it has none)."""

    m = check_metres(metres)
    at_a, at_b = parse_at(a), parse_at(b)
    old = read_known_distance(ws)
    if old is not None and (old.a, old.b, old.metres) == (str(at_a), str(at_b), m):
        return old
    if not ws.scene_ply.is_file():
        raise InputError(
            f"--known-distance {a} {b}: workspace {ws.root} has no scene mesh to find the points "
            "on; run `occlusar reconstruct` once without --known-distance first"
        )
    from ..composite.occluder import load_scene_mesh
    from ..composite.placement import anchor_point

    mesh, _ = load_scene_mesh(ws, None)
    pa, pb = (anchor_point(ws, at, mesh) for at in (at_a, at_b))
    return from_scene_points(ws, pa, pb, m, str(at_a), str(at_b))


def apply_known_distance(ws: Workspace, kd: KnownDistance, progress=None) -> dict:
    """Record `kd` and rerun the alignment stage with it (the mode and options of its last run), then the dense
    stages this workspace has, with their recorded settings, so the mesh is in metres too. `progress(text)`
    hears each step. Returns {"scale": the new frame's scale, "factor": new / old, "dense": stages rerun}."""
    from ..sfm.align import read_scene_frame, recorded_align_config, run_alignment

    cfg = recorded_align_config(ws)
    if cfg is None:
        raise InputError(f"workspace {ws.root} has no alignment stage (no SfM model) to make metric")
    say = progress or (lambda text: None)
    with ws.write_lock("studio"):
        before = read_scene_frame(ws).scale
        save_known_distance(ws, kd)
        say("alignment")
        res = run_alignment(ws, replace(cfg, known_distance=kd.as_config()))
        dense = _rerun_dense(ws, say)
    return {"scale": res.frame.scale, "factor": res.frame.scale / before, "dense": dense}


def _rerun_dense(ws: Workspace, say) -> list[str]:
    """The dense stages the workspace had, run again with their recorded quality, faces and texture."""
    from ..pipeline.dense import DenseRunConfig, run_dense

    had = [s for s in DENSE_STAGES if ws.stage(s) is not None]
    if not had:
        return []
    mesh = ws.stage("mesh")
    max_faces = mesh.config.get("max_faces") if mesh is not None else None
    cfg = DenseRunConfig(
        _recorded_quality(ws),
        until=had[-1],
        texture="texture" in had,
        **({"max_faces": int(max_faces)} if max_faces is not None else {}),
    )
    say(f"dense stages ({', '.join(had)}) at quality {cfg.quality}")
    run_dense(ws, cfg)
    return had


def _recorded_quality(ws: Workspace) -> str:
    """The --quality whose depth config the workspace recorded (normal when none matches)."""

    rec = ws.stage("depth")
    for q in QUALITIES:
        if rec is not None and config_dict(dense_config_for_quality(q)) == rec.config:
            return q
    log.warning("the workspace's depth settings match no --quality preset: rebuilding at normal")
    return "normal"
