"""Score gates: limits on a job's figures (`gates: {min_iou: 0.9, ...}` in a job file) that fail the job.

Each gate reads one figure of the job's result JSON (see occlusar.bench.jobs) and compares it with its
limit; a figure that could not be measured (step failed, scoring error) fails its gate, so an accuracy
regression and a crash both fail the batch. Gates are checked after the job runs and again whenever a
done job is resumed, so changing a limit needs no rerun of the pipeline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import InputError


@dataclass(frozen=True)
class Gate:
    """A limit on the figure at `path` in a result (times `scale` for its unit); `op` is '>=' or '<='."""

    path: tuple[str, ...]
    op: str
    scale: float = 1.0
    what: str = ""


GATES = {
    "min_registered": Gate(("sfm", "registered"), ">=", what="registered photos"),
    "min_points": Gate(("sfm", "points"), ">=", what="SfM points"),
    "max_reproj_px": Gate(("sfm", "mean_reprojection_error_px"), "<=", what="mean reprojection error (px)"),
    "max_rot_err_deg": Gate(("cameras", "median_rotation_error_deg"), "<=", what="median camera rotation error (deg)"),
    "max_centre_err_pct": Gate(("cameras", "median_center_error_rel"), "<=", 100, "median camera centre error (%)"),
    "min_mesh_faces": Gate(("mesh_faces",), ">=", what="faces of mesh/scene.ply"),
    "max_mesh_acc_cm": Gate(("mesh", "accuracy_m"), "<=", 100, "mesh accuracy (cm)"),
    "min_fscore_2cm": Gate(("mesh", "fscore@2cm"), ">=", what="mesh F-score at 2 cm"),
    "max_track_lost": Gate(("tracking", "lost"), "<=", what="video frames without a pose"),
    "max_track_rot_deg": Gate(
        ("tracking", "median_rotation_error_deg"), "<=", what="median tracking rotation error (deg)"
    ),
    "max_track_centre_cm": Gate(("tracking", "median_center_error_m"), "<=", 100, "median tracking centre error (cm)"),
    "min_iou": Gate(("occlusion", "composite", "pooled_iou"), ">=", what="pooled mask IoU"),
    "min_boundary_iou": Gate(("occlusion", "composite", "boundary_iou"), ">=", what="boundary mask IoU"),
    "max_ate_cm": Gate(("rgbd", "ate_rmse_m"), "<=", 100, "RGB-D ATE RMSE (cm)"),
    # ground units, read as metres
    "max_gcp_rms_cm": Gate(("gcp", "rms"), "<=", 100, "RMS control point residual of the ground-control fit (cm)"),
    "max_gcp_loo_rms_cm": Gate(
        ("gcp", "loo_rms"), "<=", 100, "RMS control point residual, each point left out of the fit (cm)"
    ),
    "max_ref_centre_cm": Gate(
        ("reference", "rms_m"), "<=", 100, "RMS camera-centre residual vs the reference solution (cm)"
    ),
    "max_ref_ground_centre_cm": Gate(
        ("reference", "ground_max_m"), "<=", 100, "largest camera-centre distance from the reference, ground frame (cm)"
    ),
}


def validate_gates(job_name: str, gates: dict) -> dict[str, float]:
    """The gates of a job as {name: float limit}; InputError for an unknown name or a non-numeric limit."""
    out = {}
    for name, limit in (gates or {}).items():
        if name not in GATES:
            raise InputError(f"job {job_name}: unknown gate {name!r} (known: {', '.join(GATES)})")
        if isinstance(limit, bool) or not isinstance(limit, (int, float)):
            raise InputError(f"job {job_name}: gate {name} needs a number, got {repr(limit)[:40]}")
        if isinstance(limit, int) and abs(limit) > 1e300 or limit != limit:  # past float's range, or nan
            raise InputError(f"job {job_name}: gate {name} needs a number, got {repr(limit)[:40]}")
        out[name] = float(limit)
    return out


def figure(result: dict, gate: Gate) -> float | None:
    """The gate's figure in the gate's unit, or None when the result does not have it."""
    d = result
    for k in gate.path:
        if not isinstance(d, dict) or d.get(k) is None:
            return None
        d = d[k]
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d):
        return None
    return d * gate.scale


def check_gates(gates: dict[str, float], result: dict) -> dict[str, dict]:
    """{gate name: {limit, value, ok, what}} for each gate of a job against its result."""
    out = {}
    for name, limit in gates.items():
        g = GATES[name]
        v = figure(result, g)
        ok = v is not None and (v >= limit if g.op == ">=" else v <= limit)
        out[name] = {"limit": limit, "value": v, "ok": bool(ok), "what": g.what}
    return out


def describe_failures(checked: dict[str, dict]) -> list[str]:
    """One short text per failed gate: 'min_iou: 0.912 < 0.95' or 'min_iou: not measured'."""
    out = []
    for name, c in checked.items():
        if c["ok"]:
            continue
        if c["value"] is None:
            out.append(f"{name}: not measured")
        else:
            op = "<" if GATES[name].op == ">=" else ">"
            out.append(f"{name}: {c['value']:.4g} {op} {c['limit']:.4g}")
    return out
