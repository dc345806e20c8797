"""Ground control points: file formats, pixel conventions, and the similarity that fixes the scene frame.

Two files, each format detected by its content:

- points: a name and a 3D position per control point, in the ground frame the scene should have
  (metres, say). Text: one ``name x y z`` a line (spaces or commas; ``#`` starts a comment), or MicMac's
  XML ``DicoAppuisFlottant`` (``OneAppuisDAF``: ``NamePt``, ``Pt``).
- pixel measures: where the points appear in the photos. Text: one ``photo point u v`` a line, or
  MicMac's XML ``SetOfMesureAppuisFlottants`` (``MesureAppuiFlottant1Im``: ``NameIm``, then
  ``OneMesureAF1I``: ``NamePt``, ``PtIm``).

Pixel positions, in both formats, are in the photo file AS STORED (before its EXIF orientation is
applied, as MicMac measures them) with the centre of the top-left pixel at (0, 0): a pixel's column and
row indices, what an image viewer shows. They are moved here to the working copies (oriented, downscaled)
in COLMAP's convention (that centre at (0.5, 0.5)).

Each point with measures in at least two registered photos is triangulated with the SfM cameras; the
similarity ground = s R sfm + t (Umeyama) over those points is the scene frame.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, StageFailed
from ..geometry import umeyama
from .model import SparseModel
from .triangulation import normalized_from_pixels, triangulate

log = logging.getLogger(__name__)

MIN_POINTS = 3


def _read(path: str | Path, what: str) -> str:
    try:
        return Path(path).read_text(errors="replace")
    except OSError as e:
        raise InputError(f"cannot read {what} {path}: {e.strerror}") from e


def _xml_root(text: str, path, what: str):
    try:
        return ET.fromstring(text)
    except ET.ParseError as e:
        raise InputError(f"{path}: unreadable XML for {what} ({e})") from e


def _numbers(text: str | None, n: int, path, where: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in (text or "").split()], float)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise InputError(f"{path}: {where}: expected {n} numbers, got {text!r}")
    return v


def _text_rows(text: str, path, n_numbers: int, layout: str) -> list[tuple[list[str], np.ndarray]]:
    rows = []
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        parts = line.split()
        n_names = len(parts) - n_numbers
        try:
            nums = np.array([float(v) for v in parts[n_names:]], float)
        except ValueError:
            nums = np.zeros(0)
        if n_names < 1 or nums.shape != (n_numbers,) or not np.all(np.isfinite(nums)):
            raise InputError(f"{path}:{ln}: expected '{layout}'")
        rows.append((parts[:n_names], nums))
    return rows


def read_points(path: str | Path) -> dict[str, np.ndarray]:
    """Control points {name: (3,) ground frame} of a text or MicMac DicoAppuisFlottant file."""
    text = _read(path, "control points")
    if text.lstrip().startswith("<"):
        root = _xml_root(text, path, "control points")
        if root.tag != "DicoAppuisFlottant":
            raise InputError(f"{path}: expected MicMac DicoAppuisFlottant XML for control points, got <{root.tag}>")
        out = {}
        for e in root.iter("OneAppuisDAF"):
            name = (e.findtext("NamePt") or "").strip()
            out[name] = _numbers(e.findtext("Pt"), 3, path, f"point {name!r}")
    else:
        out = {}
        for names, xyz in _text_rows(text, path, 3, "name x y z"):
            if len(names) != 1:
                raise InputError(f"{path}: expected 'name x y z' lines, got a name of {len(names)} words")
            out[names[0]] = xyz
    if not out:
        raise InputError(f"{path}: no control points")
    return out


def read_measures(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Pixel measures {photo name: {point name: (2,) stored-image pixels, centre of top-left pixel at 0}}."""
    text = _read(path, "control point measures")
    out: dict[str, dict[str, np.ndarray]] = {}
    if text.lstrip().startswith("<"):
        root = _xml_root(text, path, "control point measures")
        if root.tag != "SetOfMesureAppuisFlottants":
            raise InputError(
                f"{path}: expected MicMac SetOfMesureAppuisFlottants XML for pixel measures, got <{root.tag}>"
            )
        for im in root.iter("MesureAppuiFlottant1Im"):
            photo = Path((im.findtext("NameIm") or "").strip()).name
            for m in im.iter("OneMesureAF1I"):
                name = (m.findtext("NamePt") or "").strip()
                out.setdefault(photo, {})[name] = _numbers(m.findtext("PtIm"), 2, path, f"{photo} {name!r}")
    else:
        for names, uv in _text_rows(text, path, 2, "photo point u v"):
            if len(names) != 2:
                raise InputError(f"{path}: expected 'photo point u v' lines")
            out.setdefault(Path(names[0]).name, {})[names[1]] = uv
    if not out:
        raise InputError(f"{path}: no pixel measures")
    return out


def oriented_pixels(uv: np.ndarray, stored_size: tuple[int, int], orientation: int) -> np.ndarray:
    """Pixels (N, 2) of a stored image -> the same points once its EXIF orientation is applied.

    Continuous coordinates with the origin at the top-left corner of the image (so a pixel's centre is
    at +0.5), which every flip and rotation maps exactly. `orientation` is the EXIF tag 1..8, applied as
    PIL's ImageOps.exif_transpose applies it; stored_size = (width, height) as stored.
    """
    u, v = np.asarray(uv, float).reshape(-1, 2).T
    W, H = stored_size
    table = {
        1: (u, v),
        2: (W - u, v),
        3: (W - u, H - v),
        4: (u, H - v),
        5: (v, u),
        6: (H - v, u),
        7: (H - v, W - u),
        8: (v, W - u),
    }
    if orientation not in table:
        orientation = 1
    a, b = table[orientation]
    return np.stack([a, b], axis=1)


def working_pixels(
    uv_stored: np.ndarray, stored_size: tuple[int, int], orientation: int, working_size: tuple[int, int]
) -> np.ndarray:
    """Stored-image pixel indices (N, 2) (top-left pixel centre at 0) -> working-copy pixels, COLMAP convention."""
    p = oriented_pixels(np.asarray(uv_stored, float) + 0.5, stored_size, orientation)
    ow, oh = (stored_size[1], stored_size[0]) if orientation in (5, 6, 7, 8) else stored_size
    return p * np.array([working_size[0] / ow, working_size[1] / oh])


@dataclass(frozen=True)
class GcpFit:
    """scene_from_sfm (4, 4) from control points, and the figures the manifest keeps.

    residuals : {point name: distance (ground units) between the triangulated, moved point and its given
    position}; reprojection_px : {point name: RMS reprojection error of its triangulation}.
    """

    scene_from_sfm: np.ndarray
    scale: float
    used: tuple[str, ...]
    residuals: dict
    reprojection_px: dict
    views: dict

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(np.square(list(self.residuals.values())))))


def triangulate_control(
    names: list[str], measures: dict[str, dict[str, np.ndarray]], model: SparseModel
) -> tuple[dict, dict, dict]:
    """Each named point triangulated from its measures in the registered photos of `model`.

    measures : {photo: {point: (2,) working-copy pixels, COLMAP convention}}. Returns (xyz {name: (3,) model
    frame}, reprojection {name: RMS px}, views {name: registered photos measuring it}); points measured in
    fewer than 2 registered photos are only in `views`.
    """
    by_name = {im.name: im for im in model.images.values()}
    tri, reproj, views = {}, {}, {}
    for name in names:
        obs = [(by_name[ph], m[name]) for ph, m in sorted(measures.items()) if name in m and ph in by_name]
        views[name] = len(obs)
        if len(obs) < 2:
            continue
        cams = [model.cameras[im.camera_id] for im, _ in obs]
        xn = np.array([normalized_from_pixels(c, uv)[0] for c, (_, uv) in zip(cams, obs)])
        t = triangulate(xn, np.array([im.cam_from_world for im, _ in obs]), np.array([c.K[0, 0] for c in cams]))
        tri[name] = t.xyz
        reproj[name] = float(np.sqrt(np.mean(t.errors_px**2)))
    return tri, reproj, views


def fit_ground_control(
    points: dict[str, np.ndarray],
    measures: dict[str, dict[str, np.ndarray]],
    model: SparseModel,
    min_points: int = MIN_POINTS,
) -> GcpFit:
    """Triangulate every control point seen in >= 2 registered photos, then fit ground = s R sfm + t.

    measures : {photo: {point: (2,) working-copy pixels, COLMAP convention}} (see `working_pixels`).
    Names without measures (or measures naming no point) are reported on one warning line each;
    fewer than `min_points` usable points (or collinear ones) raise StageFailed.
    """
    by_name = {im.name: im for im in model.images.values()}
    measured = {p for m in measures.values() for p in m}
    unmeasured = sorted(set(points) - measured)
    if unmeasured:
        log.warning("control points without pixel measures (not used): %s", ", ".join(unmeasured))
    unknown = sorted(measured - set(points))
    if unknown:
        log.warning("pixel measures of unknown control points (not used): %s", ", ".join(unknown))
    missing_photos = sorted(set(measures) - set(by_name))
    if missing_photos:
        log.warning("pixel measures in photos that are not registered (not used): %s", ", ".join(missing_photos))
    tri, reproj, views = triangulate_control(sorted(set(points) & measured), measures, model)
    used = sorted(tri)
    if len(used) < min_points:
        few = (
            ", ".join(
                f"{n} ({views.get(n, 0)} photo{'s' if views.get(n, 0) != 1 else ''})"
                for n in sorted(set(points) & measured)
            )
            or "none"
        )
        raise StageFailed(
            f"ground control needs at least {min_points} points measured in 2 or more registered "
            f"photos; usable: {len(used)} of {len(points)} ({few})"
        )
    src = np.array([tri[n] for n in used])
    dst = np.array([points[n] for n in used])
    if np.linalg.svd(dst - dst.mean(0), compute_uv=False)[1] < 1e-6 * max(1.0, np.abs(dst).max()):
        raise StageFailed(f"ground control points {', '.join(used)} are collinear: they cannot fix a frame")
    s, R, t = umeyama(src, dst)
    res = np.linalg.norm(s * src @ R.T + t - dst, axis=1)
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    med = float(np.median(res))
    bad = [n for n, r in zip(used, res) if r > 5 * med and r > 0]
    if bad and len(used) > min_points:
        log.warning("control points far off the fit (check their measures): %s", ", ".join(bad))
    return GcpFit(T, float(s), tuple(used), {n: float(r) for n, r in zip(used, res)}, reproj, views)
