"""MicMac's own solution of a photo set as a reference: camera centres of `Orientation-<photo>.xml`.

MicMac (IGN/ENSG) exports one `ExportAPERO/OrientationConique` file per photo; `Externe/Centre` is the
camera centre in MicMac's ground frame. Only the centres are compared: they do not depend on the
camera axis convention, nor on whether the photo's EXIF rotation was applied before orienting it.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..metrics import align_similarity, scene_distance

_NAME = re.compile(r"^Orientation-(.+)\.xml$")


def read_micmac_centres(folder: str | Path) -> dict[str, np.ndarray]:
    """{photo name: camera centre (3,) float64, MicMac ground frame} of every Orientation-*.xml in folder."""
    out = {}
    for p in sorted(Path(folder).glob("Orientation-*.xml")):
        m = _NAME.match(p.name)
        if not p.is_file() or not m:  # a folder, or Orientation-.xml (no photo name)
            continue
        try:
            text = ET.parse(p).getroot().findtext(".//Externe/Centre")
            centre = np.array([float(v) for v in (text or "").split()], float)
        except (ET.ParseError, ValueError, LookupError) as e:  # LookupError: an unknown encoding declared
            raise InputError(f"{p}: not a MicMac orientation file ({' '.join(str(e).split())})") from e
        except OSError as e:
            raise InputError(f"cannot read {p}: {e.strerror}") from e
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise InputError(f"{p}: no Externe/Centre with 3 finite numbers")
        out[m.group(1)] = centre
    if not out:
        raise InputError(f"no Orientation-*.xml in {folder}")
    return out


def centre_agreement(est_centres: dict[str, np.ndarray], ref_centres: dict[str, np.ndarray]) -> dict:
    """Camera centres of a reconstruction against a reference solution after a similarity fit.

    est_centres, ref_centres: {photo name: (3,) centre}; the fit (metrics.align_similarity, ref ≈ s R est + t)
    uses the photos in both, so residuals are in the reference's units. `baseline_m` is the median distance
    of the reference centres from their centroid; `rms_rel` = RMS residual / baseline.
    """
    names = [n for n in ref_centres if n in est_centres]
    if len(names) < 3:
        return {"n_ref": len(ref_centres), "n_matched": len(names), "error": "fewer than 3 photos in both"}
    est = np.array([est_centres[n] for n in names])
    ref = np.array([ref_centres[n] for n in names])
    s, R, t = align_similarity(est, ref)
    res = np.linalg.norm(s * est @ R.T + t - ref, axis=1)
    base = scene_distance(ref)
    rms = float(np.sqrt(np.mean(res**2)))
    return {
        "n_ref": len(ref_centres),
        "n_matched": len(names),
        "rms_m": rms,
        "max_m": float(res.max()),
        "baseline_m": base,
        "rms_rel": rms / base if base > 0 else float("nan"),
        "scale": float(s),
        "per_item_m": {n: float(r) for n, r in zip(names, res)},
    }
