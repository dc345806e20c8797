"""Alignment stage: the SfM model in the scene frame, the frame every later stage works in.

Mapping writes its model in SfM's own arbitrary frame to `ws.sparse_dir` and this stage never touches it.
It always runs after mapping: it estimates the similarity `scene_from_sfm` (4x4, X_scene = s R X_sfm + t)
by one of the modes below, applies it once (sfm/colmap_adapter.transform_model) and writes the moved model
to `ws.sparse_scene_dir` plus the transform to `ws.scene_frame_path`. Undistortion, depth, mesh and
tracking read the model this stage recorded, so the files always match the manifest, whatever the order
of runs with and without a reference.

Modes (`source` in scene_frame.json):
  none      identity: the scene frame is SfM's frame.
  auto      upright frame estimated from the model (sfm/scene_frame.py): z up, floor at z = 0, x along the
            dominant wall, origin on the floor under the middle of the scene; metres when `marker_size` is
            given and an ArUco marker of that size is seen in >= 2 photos (source "marker"; a marker lying
            flat on the floor also fixes the floor), else reconstruction units.
  gcp       ground control points (sfm/gcp.py): each point triangulated from its pixel measures with the
            SfM cameras, the similarity onto their given positions (Umeyama) is the frame; then a bundle
            adjustment with the points held at their positions and their measures as observations refines
            poses, points, focal length and distortion (sfm/gcp_bundle.py; `gcp_bundle`). That reshapes the
            model, so scene_from_sfm is then the similarity closest to it (over the tie points), and the
            control points' own similarity is kept in the stats (gcp_similarity_scene_from_sfm).
  align-to  like COLMAP's `model_aligner`: the similarity that best maps the reconstructed camera centres
            onto known reference centres (Umeyama, least squares). The model then has metric scale and the
            reference's axes, so virtual objects modelled in that frame (e.g. the synthetic truth's
            `virtual/*.obj`) land where they belong.

Reference files: JSON `{photo name: 4x4 world_from_cam}` (the generator's `truth/photos_world_from_cam.json`)
or text lines `name x y z` (COLMAP's reference-images format: camera centres).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_json
from ..errors import InputError, StageFailed
from ..geometry import umeyama
from ..workspace import Workspace, config_dict, fingerprint_files
from . import colmap_adapter as colmap
from .frame_modes import auto_frame, gcp_bundle, gcp_frame

log = logging.getLogger(__name__)

STAGE = "alignment"
UPSTREAM = ("mapping",)
MODES = ("none", "align-to", "auto", "gcp")


@dataclass(frozen=True)
class AlignConfig:
    mode: str = "none"
    """How the scene frame is found: one of MODES."""
    reference: str | None = None
    """align-to: path of the reference camera centres (JSON world_from_cam per photo, or `name x y z` lines)."""
    min_images: int = 3
    marker_size: float = 0.0
    """auto: side in metres of the ArUco markers in the scene (0: none; the frame stays in model units)."""
    marker_dict: str = "4x4_50"
    """auto: OpenCV ArUco dictionary of the markers (sfm/markers.py DICTIONARIES)."""
    gcp: str | None = None
    """gcp: control point positions (text `name x y z` or MicMac DicoAppuisFlottant XML)."""
    gcp_pixels: str | None = None
    """gcp: their pixel measures (text `photo point u v` or MicMac SetOfMesureAppuisFlottants XML)."""
    gcp_bundle: bool = True
    """gcp: adjust the model with the control points held at their positions (off: the similarity alone).
    Not with `known_distance`, whose scale the held points would contradict."""
    known_distance: tuple[float, ...] | None = None
    """Any mode: (ax, ay, az, bx, by, bz, metres), two points in SfM's frame and the distance between them in
    metres: the frame found by the mode is then scaled about its origin so that they lie that far apart."""


@dataclass(frozen=True)
class SceneFrame:
    """The similarity from SfM's frame to the scene frame and how it was found."""

    scene_from_sfm: np.ndarray
    """(4, 4) float64: [s R | t; 0 0 0 1], X_scene = s R X_sfm + t."""
    scale: float
    source: str
    stats: dict


@dataclass(frozen=True)
class AlignResult:
    sparse_dir: Path
    """The model in the scene frame (what downstream stages read)."""
    frame: SceneFrame
    skipped: bool = False

    @property
    def num_used(self) -> int:
        return int(self.frame.stats.get("num_used", 0))

    @property
    def scale(self) -> float:
        return self.frame.scale

    @property
    def rmse(self) -> float:
        return float(self.frame.stats.get("rmse", 0.0))


def read_reference_centres(path: str | Path) -> dict[str, np.ndarray]:
    """Reference camera centres {photo name: (3,)} from JSON world_from_cam or `name x y z` text."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read reference file {path}: {e.strerror}") from e
    except UnicodeDecodeError as e:
        raise InputError(f"reference file {path} is not UTF-8 text (byte {e.start})") from e
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
            out = {Path(k).name: np.asarray(v, float).reshape(4, 4)[:3, 3] for k, v in data.items()}
        except (ValueError, TypeError, AttributeError, OverflowError) as e:
            raise InputError(f"{path}: expected JSON {{photo name: 4x4 world_from_cam}} ({e})") from e
        bad = [k for k, v in out.items() if not np.all(np.isfinite(v))]
        if bad:
            raise InputError(f"{path}: the camera centre of {bad[0]} is not finite")
        return out
    out = {}
    for ln, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 4:
            raise InputError(f"{path}:{ln}: expected 'name x y z'")
        try:
            out[Path(parts[0]).name] = np.array([float(v) for v in parts[1:]])
        except ValueError as e:
            raise InputError(f"{path}:{ln}: expected 'name x y z' ({e})") from e
        if not np.all(np.isfinite(out[Path(parts[0]).name])):
            raise InputError(f"{path}:{ln}: expected 'name x y z' with finite numbers")
    return out


def similarity_to_reference(
    model_centres: dict[str, np.ndarray], reference: dict[str, np.ndarray], min_images: int = 3
) -> tuple[float, np.ndarray, np.ndarray, float, int]:
    """(s, R, t, rmse, n) with reference ≈ s R model + t over the photos present in both (pure function)."""
    names = sorted(set(model_centres) & set(reference))
    if len(names) < min_images:
        raise StageFailed(
            f"alignment needs at least {min_images} registered photos with a reference centre; found {len(names)}"
        )
    src = np.array([model_centres[n] for n in names])
    dst = np.array([reference[n] for n in names])
    s, R, t = umeyama(src, dst)
    rmse = float(np.sqrt(np.mean(np.sum((s * src @ R.T + t - dst) ** 2, axis=1))))
    return s, R, t, rmse, len(names)


def similarity_matrix(s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) matrix of X' = s R X + t."""
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R, float)
    T[:3, 3] = t
    return T


def split_similarity(T: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) of a (4, 4) similarity matrix (inverse of `similarity_matrix`)."""
    T = np.asarray(T, float)
    s = float(np.cbrt(np.linalg.det(T[:3, :3])))
    return s, T[:3, :3] / s, T[:3, 3].copy()


def _identity_frame(model, cfg: AlignConfig, ws: Workspace | None = None) -> SceneFrame:
    return SceneFrame(np.eye(4), 1.0, "none", {})


def _reference_frame(model, cfg: AlignConfig, ws: Workspace | None = None) -> SceneFrame:
    if not cfg.reference:
        raise InputError("alignment mode align-to needs a reference file")
    reference = read_reference_centres(cfg.reference)
    centres = {im.name: im.center for im in model.images.values()}
    s, R, t, rmse, n = similarity_to_reference(centres, reference, cfg.min_images)
    log.info("aligned %d photos to %s: scale %.4g, centre RMSE %.3g", n, Path(cfg.reference).name, s, rmse)
    return SceneFrame(similarity_matrix(s, R, t), s, "align-to", {"num_used": n, "rmse": rmse})


def _auto_frame(model, cfg: AlignConfig, ws: Workspace) -> SceneFrame:
    T, source, stats = auto_frame(model, ws, cfg.marker_size, cfg.marker_dict)
    return SceneFrame(T, float(np.cbrt(np.linalg.det(T[:3, :3]))), source, stats)


def _gcp_frame(model, cfg: AlignConfig, ws: Workspace) -> SceneFrame:
    if not cfg.gcp or not cfg.gcp_pixels:
        raise InputError("ground control needs both --gcp (point positions) and --gcp-pixels (their pixel measures)")
    T, stats = gcp_frame(model, ws, cfg.gcp, cfg.gcp_pixels)
    return SceneFrame(T, float(np.cbrt(np.linalg.det(T[:3, :3]))), "gcp", stats)


_ESTIMATORS: dict[str, Callable] = {
    "none": _identity_frame,
    "align-to": _reference_frame,
    "auto": _auto_frame,
    "gcp": _gcp_frame,
}


def _inputs(cfg: AlignConfig) -> dict:
    """Fingerprints of the files the frame is estimated from, besides the mapped model."""
    inputs = {}
    if cfg.reference:
        inputs["reference"] = fingerprint_files([Path(cfg.reference)])
    if cfg.mode == "gcp" and cfg.gcp and cfg.gcp_pixels:
        inputs["gcp"] = fingerprint_files([Path(cfg.gcp), Path(cfg.gcp_pixels)])
    return inputs


def run_alignment(ws: Workspace, cfg: AlignConfig, force: bool = False) -> AlignResult:
    """Write the mapped model in the scene frame to ws.sparse_scene_dir and the transform to scene_frame.json."""
    if cfg.mode not in _ESTIMATORS:
        raise InputError(f"unknown alignment mode {cfg.mode!r}; choose one of {', '.join(_ESTIMATORS)}")
    with ws.run_stage(STAGE, _recorded_config(cfg), _inputs(cfg), force=force, upstream=UPSTREAM) as st:
        mapped = ws.output("mapping", "sparse", "the alignment stage")
        if st.skipped:
            return AlignResult(ws.path(st.record.outputs["sparse"]), read_scene_frame(ws), skipped=True)
        frame = _ESTIMATORS[cfg.mode](colmap.read_model(mapped), cfg, ws)
        if cfg.known_distance is not None:
            frame = with_known_distance(frame, cfg.known_distance)
        s, R, t = split_similarity(frame.scene_from_sfm)
        with atomic_path(ws.sparse_scene_dir) as tmp:
            colmap.transform_model(mapped, tmp, s, R, t)
            if frame.source == "gcp" and cfg.gcp_bundle and cfg.known_distance is None:
                adjusted_from_similarity, stats = gcp_bundle(tmp, ws, cfg.gcp, cfg.gcp_pixels, frame.stats)
                stats["gcp_similarity_scene_from_sfm"] = frame.scene_from_sfm.tolist()
                T = adjusted_from_similarity @ frame.scene_from_sfm
                frame = SceneFrame(T, split_similarity(T)[0], frame.source, stats)
        write_json(
            ws.scene_frame_path,
            {
                "source": frame.source,
                "scale": frame.scale,
                "scene_from_sfm": frame.scene_from_sfm.tolist(),
                "stats": frame.stats,
            },
        )
        st.outputs = {"sparse": ws.sparse_scene_dir, "scene_frame": ws.scene_frame_path}
        st.stats = {"source": frame.source, "scale": frame.scale, **frame.stats}
    return AlignResult(ws.sparse_scene_dir, frame)


def _recorded_config(cfg: AlignConfig) -> dict:
    """The config as the manifest records it: without `known_distance` when it is not given and without
    `gcp_bundle` outside the gcp mode, so workspaces aligned before those options existed keep their config
    hash (and their dense stages)."""
    d = config_dict(cfg)
    if cfg.known_distance is None:
        d.pop("known_distance")
    if cfg.mode != "gcp":
        d.pop("gcp_bundle")
    return d


def recorded_align_config(ws: Workspace) -> AlignConfig | None:
    """The AlignConfig of the workspace's last alignment run (None without one)."""
    rec = ws.stage(STAGE)
    if rec is None:
        return None
    d = dict(rec.config)
    if d.get("known_distance") is not None:
        d["known_distance"] = tuple(float(v) for v in d["known_distance"])
    return AlignConfig(**{k: v for k, v in d.items() if k in AlignConfig.__dataclass_fields__})


def with_known_distance(frame: SceneFrame, known: tuple[float, ...]) -> SceneFrame:
    """`frame` scaled about the scene origin so that the SfM points a, b of `known` (ax, ay, az, bx, by, bz,
    metres) lie `metres` apart: scene_from_sfm' = diag(k, k, k, 1) @ scene_from_sfm. The origin, the axes
    and the floor (z = 0) stay; only the units become metres."""
    vals = np.asarray(known, dtype=np.float64).reshape(-1)
    if vals.shape != (7,) or not np.all(np.isfinite(vals)) or not vals[6] > 0:
        raise InputError(f"known distance: expected two points and a positive distance in metres, got {known!r}")
    T = np.asarray(frame.scene_from_sfm, np.float64)
    a, b = (T[:3, :3] @ vals[i : i + 3] + T[:3, 3] for i in (0, 3))
    d = float(np.linalg.norm(a - b))
    if not d > 1e-12:
        raise InputError("known distance: the two points are the same point")
    k = float(vals[6]) / d
    S = np.diag([k, k, k, 1.0])
    stats = {
        **frame.stats,
        "units": "metres",
        "scale_source": "known distance",
        "known_distance_m": float(vals[6]),
        "known_distance_units_before": d,
        "frame_scale_before": frame.scale,
    }
    log.info("known distance: %.6g units -> %.6g m (scale x%.6g)", d, vals[6], k)
    return SceneFrame(S @ T, frame.scale * k, frame.source, stats)


def read_scene_frame(ws: Workspace) -> SceneFrame:
    """The scene frame the alignment stage recorded (identity for workspaces without one)."""
    rec = ws.stage(STAGE)
    if rec is None or rec.status != "done" or "scene_frame" not in rec.outputs:
        return SceneFrame(np.eye(4), 1.0, "none", {})
    d = json.loads(ws.path(rec.outputs["scene_frame"]).read_text())
    return SceneFrame(np.asarray(d["scene_from_sfm"], float), float(d["scale"]), d["source"], d.get("stats", {}))
