"""Ground control points in a final bundle adjustment, after the similarity of sfm/gcp.py.

The similarity alone moves SfM's cameras as one rigid, scaled block, so they keep SfM's own errors (on a
few photos of a shallow scene, mostly its focal length, which trades against depth). Here the control
points join the adjustment as 3D points held at their given ground positions, seen at their pixel measures
(one observation each, like a tie point): they fix position, orientation and scale, and pull the focal
length and distortion, free, to where the ground agrees. A SIMPLE_RADIAL camera gets a second radial term
for it (RADIAL): one term cannot follow a real lens's radial profile, and what it misses goes into the
focal length. The principal point stays where mapping left it (its own rule, sfm/intrinsics_refine.py,
frees it only where the photos constrain it): a few control points do not, and freeing it here made the
held-out residuals worse (figures in docs/photos.md).

The residual of a control point is the distance between its given position and where the adjusted
cameras triangulate its measures. Points inside the adjustment are fitted by it; `leave_one_out` gives
the honest figure: each point adjusted without, then triangulated.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import colmap_adapter as colmap
from .gcp import triangulate_control

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControlBundle:
    """The figures of one adjustment with control points.

    residuals : {point name: distance (ground units) between the point triangulated with the adjusted
    cameras and its given position}; reprojection_px : {point name: RMS reprojection error of that
    triangulation}; cameras : colmap.adjust_with_fixed_points' camera figures (params before and after).
    """

    used: tuple[str, ...]
    residuals: dict
    reprojection_px: dict
    cameras: dict
    usable: bool
    mean_reprojection_error_px: float

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(np.square(list(self.residuals.values())))))


def _fixed(points: dict, measures: dict, names) -> list:
    return [(points[n], [(ph, m[n]) for ph, m in sorted(measures.items()) if n in m]) for n in names]


def adjust_with_control(
    src_dir: str | Path,
    dst_dir: str | Path,
    points: dict[str, np.ndarray],
    measures: dict[str, dict[str, np.ndarray]],
    used: tuple[str, ...] | list[str],
    radial: bool = True,
    refine_principal_point: bool = False,
) -> ControlBundle:
    """Bundle-adjust the model of `src_dir` (already in the ground frame) with the control points `used`
    held at `points` {name: (3,) ground frame}, seen at `measures` {photo: {name: (2,) working-copy pixels,
    COLMAP convention}}; write it to `dst_dir`."""
    used = tuple(sorted(used))
    figures = colmap.adjust_with_fixed_points(
        src_dir, dst_dir, _fixed(points, measures, used), radial=radial, refine_principal_point=refine_principal_point
    )
    model = colmap.read_model(dst_dir, points=False)
    tri, reproj, _ = triangulate_control(list(used), measures, model)
    res = {n: float(np.linalg.norm(tri[n] - points[n])) for n in used if n in tri}
    return ControlBundle(
        used,
        res,
        reproj,
        figures["cameras"],
        figures["usable"],
        figures["mean_reprojection_error_px"],
    )


def leave_one_out(
    src_dir: str | Path,
    points: dict[str, np.ndarray],
    measures: dict[str, dict[str, np.ndarray]],
    used: tuple[str, ...] | list[str],
    radial: bool = True,
    refine_principal_point: bool = False,
    min_points: int = 3,
) -> dict[str, float]:
    """{point name: distance (ground units) from its given position of the point triangulated with the
    cameras of an adjustment without it}; one adjustment per point of `used` (>= min_points + 1 of them)."""
    used = sorted(used)
    if len(used) <= min_points:
        return {}
    out = {}
    tmp = Path(tempfile.mkdtemp(prefix="occlusar_gcp_"))
    try:
        for name in used:
            dst = tmp / name.replace("/", "_")
            rest = [n for n in used if n != name]
            colmap.adjust_with_fixed_points(
                src_dir,
                dst,
                _fixed(points, measures, rest),
                radial=radial,
                refine_principal_point=refine_principal_point,
            )
            tri, _, _ = triangulate_control([name], measures, colmap.read_model(dst, points=False))
            if name in tri:
                out[name] = float(np.linalg.norm(tri[name] - points[name]))
            shutil.rmtree(dst, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
