"""MicMac's own solution of a photo set as a reference: camera centres of `Orientation-<photo>.xml`.

MicMac (IGN/ENSG) exports one `ExportAPERO/OrientationConique` file per photo; `Externe/Centre` is the
camera centre in MicMac's ground frame. Centres are compared: they do not depend on the camera axis
convention, nor on whether the photo's EXIF rotation was applied before orienting it.

`micmac_project` reads the whole orientation (to check it against the control points' measures): a
ground point P is p = R^T (P - C) in the camera, R the rows L1-L3 of `CodageMatr`, C the `Centre`; then
m = PP + F (p_x, p_y) / p_z, and the radial polynomial of `AutoCal*.xml` (convention DistM2C: from ideal
to measured pixels) m' = CDist + (m - CDist) (1 + k1 r^2 + k2 r^4 + ...), r = |m - CDist| in pixels, in
the photo as stored (EXIF rotation not applied). It reproduces MicMac's own `Verif/Appuis` pairs.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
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


@dataclass(frozen=True)
class MicmacCamera:
    """One photo's MicMac orientation: R (3, 3) rows L1-L3 of CodageMatr (camera axes in the ground frame as
    columns), centre (3,) ground frame, and the calibration: focal F, pp (2,), cdist (2,) stored pixels,
    radial coefficients (k,) in pixel units."""

    R: np.ndarray
    centre: np.ndarray
    focal: float
    pp: np.ndarray
    cdist: np.ndarray
    radial: np.ndarray


def _floats(root, path: str, n: int, where) -> np.ndarray:
    v = np.array([float(x) for x in (root.findtext(path) or "").split()], float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InputError(f"{where}: no {path} with {n} finite numbers")
    return v


def read_micmac_cameras(folder: str | Path) -> dict[str, MicmacCamera]:
    """{photo name: MicmacCamera} of the Orientation-*.xml in folder, with the one AutoCal*.xml beside them."""
    folder = Path(folder)
    cals = sorted(folder.glob("AutoCal*.xml"))
    if not cals:
        raise InputError(f"no AutoCal*.xml calibration in {folder}")
    try:
        cal = ET.parse(cals[0]).getroot()
        cams = {}
        for p in sorted(folder.glob("Orientation-*.xml")):
            m = _NAME.match(p.name)
            if not p.is_file() or not m:
                continue
            o = ET.parse(p).getroot()
            R = np.stack([_floats(o, f".//CodageMatr/L{i}", 3, p) for i in (1, 2, 3)])
            cams[m.group(1)] = MicmacCamera(
                R,
                _floats(o, ".//Externe/Centre", 3, p),
                float(_floats(cal, ".//F", 1, cals[0])[0]),
                _floats(cal, ".//PP", 2, cals[0]),
                _floats(cal, ".//CDist", 2, cals[0]),
                np.array([float(e.text) for e in cal.iter("CoeffDist")], float),
            )
    except (ET.ParseError, ValueError, TypeError) as e:
        raise InputError(f"{folder}: not a MicMac orientation ({' '.join(str(e).split())})") from e
    if not cams:
        raise InputError(f"no Orientation-*.xml in {folder}")
    return cams


def micmac_project(cam: MicmacCamera, points: np.ndarray) -> np.ndarray:
    """Ground points (N, 3) -> stored-photo pixels (N, 2) by MicMac's orientation (module docstring)."""
    p = (np.asarray(points, float).reshape(-1, 3) - cam.centre) @ cam.R  # rows: R^T (P - C)
    m = cam.pp + cam.focal * p[:, :2] / p[:, 2:3]
    d = m - cam.cdist
    r2 = np.sum(d * d, axis=1, keepdims=True)
    return cam.cdist + d * (1 + sum(k * r2 ** (i + 1) for i, k in enumerate(cam.radial)))


def verif_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(ground (N, 3), pixels (N, 2)) of an Orientation-*.xml's Verif/Appuis: MicMac's own projections."""
    root = ET.parse(path).getroot()
    ter = [[float(v) for v in (a.findtext("Ter") or "").split()] for a in root.iter("Appuis")]
    im = [[float(v) for v in (a.findtext("Im") or "").split()] for a in root.iter("Appuis")]
    return np.array(ter, float).reshape(-1, 3), np.array(im, float).reshape(-1, 2)


def ground_centre_distances(est_centres: dict[str, np.ndarray], ref_centres: dict[str, np.ndarray]) -> dict:
    """{photo: distance} between centres already in the same (ground) frame, no fit: for ground control."""
    return {
        n: float(np.linalg.norm(np.asarray(est_centres[n]) - ref_centres[n])) for n in ref_centres if n in est_centres
    }
