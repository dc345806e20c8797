"""One camera type: pinhole intrinsics, distortion, image size, and an explicit pixel convention.

Two pixel conventions meet in this project:

- COLMAP's (also pyrender's and occlusar's own): the centre of the top-left pixel is at (0.5, 0.5),
  so pixel (row r, col c) covers [c, c+1) x [r, r+1). Scaling an image by s scales K exactly.
- OpenCV's (also TUM's, Open3D's): the centre of the top-left pixel is at (0, 0). cv2 functions
  (solvePnP, remap, undistortPoints, SGBM rectification) and depth back-projection use it.

Both describe the same camera; only cx, cy differ, by 0.5 px. `Camera` stores COLMAP's values and
hands out either K by name (`K_colmap`, `K_opencv`); the shift is written here only
(`colmap_from_opencv`, `opencv_from_colmap`). Every `--intrinsics` option goes through
`parse_intrinsics`, which accepts the same formats everywhere; only the convention of bare numbers
(text, K.txt) differs per command and is said in its `--help`.

Accepted `--intrinsics` values:

- text ``fx,fy,cx,cy[,k1[,k2[,p1,p2]]]``;
- a JSON file ``{"K": 3x3, "width", "height"[, "dist": [k1, k2, p1, p2]][, "convention"]}``, the
  same under ``"video"`` (synth truth), or Open3D's ``{"intrinsic_matrix": [9 column-major], ...}``
  (TUM/Redwood RGB-D folders); a "convention" string starting with "OpenCV" or "COLMAP" overrides
  the command's convention;
- a text file holding a 3x3 K (9 numbers, row by row), e.g. ``K.txt``.

Aspect policy of `scaled_to`: each axis scales separately; an aspect mismatch above 1 % is
warned about (cropped or padded frames?), above 5 % it is an InputError asking for the frames' own
intrinsics.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import InputError

log = logging.getLogger(__name__)

Convention = Literal["colmap", "opencv"]
COLMAP: Convention = "colmap"
OPENCV: Convention = "opencv"
CONVENTIONS = (COLMAP, OPENCV)

ASPECT_WARN = 0.01
"""Relative aspect mismatch above which `scaled_to` warns."""
ASPECT_RAISE = 0.05
"""Relative aspect mismatch above which `scaled_to` raises InputError."""

CONVENTION_HELP = {
    COLMAP: "COLMAP pixel convention: centre of the top-left pixel at (0.5, 0.5)",
    OPENCV: "OpenCV pixel convention: centre of the top-left pixel at (0, 0)",
}
FORMATS_HELP = (
    'fx,fy,cx,cy[,k1,k2,p1,p2], a JSON file {"K","width","height"[,"dist"]} (also under "video", '
    "or Open3D's intrinsic_matrix), or a text file with a 3x3 K"
)


def intrinsics_help(convention: Convention, default: str) -> str:
    """--help text of an --intrinsics option: the formats, the convention of bare numbers, the default."""
    return f"Intrinsics: {FORMATS_HELP}; numbers in the {CONVENTION_HELP[convention]}. Default: {default}"


PIXEL_SHIFT = 0.5
"""COLMAP's pixel coordinates minus OpenCV's, on both axes."""


def opencv_from_colmap_px(xy: np.ndarray) -> np.ndarray:
    """(N, 2) pixel positions moved from COLMAP's convention to OpenCV's."""
    return np.asarray(xy) - PIXEL_SHIFT


def colmap_from_opencv_px(xy: np.ndarray) -> np.ndarray:
    """(N, 2) pixel positions moved from OpenCV's convention to COLMAP's."""
    return np.asarray(xy) + PIXEL_SHIFT


def opencv_from_colmap(K: np.ndarray) -> np.ndarray:
    """(3, 3) K with the principal point moved from COLMAP's pixel convention to OpenCV's (-0.5 px)."""
    out = np.array(K, dtype=np.float64, copy=True)
    out[:2, 2] -= PIXEL_SHIFT
    return out


def colmap_from_opencv(K: np.ndarray) -> np.ndarray:
    """(3, 3) K with the principal point moved from OpenCV's pixel convention to COLMAP's (+0.5 px)."""
    out = np.array(K, dtype=np.float64, copy=True)
    out[:2, 2] += PIXEL_SHIFT
    return out


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with OpenCV's radial-tangential distortion.

    fx, fy, cx, cy : pixels, COLMAP's convention (top-left pixel centre at (0.5, 0.5))
    width, height : image size the intrinsics are for; None when unknown (bare numbers, which then
        hold for whatever images they are used with: `scaled_to` adopts the size without scaling)
    dist : (k1, k2, p1, p2), OpenCV's model on normalised coordinates (convention-free)
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        vals = (self.fx, self.fy, self.cx, self.cy, *self.dist)
        if not np.all(np.isfinite(vals)):
            raise InputError(
                f"intrinsics must be finite numbers, got fx={self.fx} fy={self.fy} "
                f"cx={self.cx} cy={self.cy} dist={self.dist}"
            )
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics must have positive focal lengths, got fx={self.fx} fy={self.fy}")
        if (self.width is None) != (self.height is None) or (
            self.width is not None and (self.width <= 0 or self.height <= 0)
        ):
            raise InputError(f"camera size must be two positive integers, got {self.width}x{self.height}")
        if len(self.dist) != 4:
            raise InputError(f"distortion must be k1,k2,p1,p2 (4 numbers), got {self.dist}")

    # ---- construction ---------------------------------------------------------------------------

    @classmethod
    def from_K(
        cls,
        K: np.ndarray,
        width: int | None = None,
        height: int | None = None,
        dist=None,
        convention: Convention = COLMAP,
    ) -> Camera:
        """From a (3, 3) K in `convention`; dist: up to 4 numbers (k1, k2, p1, p2), missing ones 0."""
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or abs(K[1, 0]) > 1e-9:
            raise InputError(f"not a camera matrix (need a last row 0 0 1): {K.tolist()}")
        if convention == OPENCV:
            K = colmap_from_opencv(K)
        elif convention != COLMAP:
            raise ValueError(f"unknown pixel convention {convention!r}")
        d = np.zeros(4)
        given = np.asarray([] if dist is None else dist, dtype=np.float64).ravel()
        if len(given) > 4:
            raise InputError(f"distortion must be at most k1,k2,p1,p2 (4 numbers), got {len(given)}")
        d[: len(given)] = given
        size = (None, None) if width is None else (int(width), int(height))
        return cls(
            float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), *size, dist=tuple(float(v) for v in d)
        )

    @classmethod
    def from_params(
        cls,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        width: int | None = None,
        height: int | None = None,
        dist=None,
        convention: Convention = COLMAP,
    ) -> Camera:
        """From fx, fy, cx, cy in `convention`."""
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
        return cls.from_K(K, width, height, dist, convention)

    # ---- views ----------------------------------------------------------------------------------

    @property
    def K_colmap(self) -> np.ndarray:
        """(3, 3) K, COLMAP's pixel convention (pyrender, pycolmap, occlusar's renderer)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_opencv(self) -> np.ndarray:
        """(3, 3) K, OpenCV's pixel convention (cv2, depth back-projection, Open3D, TUM)."""
        return opencv_from_colmap(self.K_colmap)

    def K(self, convention: Convention) -> np.ndarray:
        """(3, 3) K in `convention`."""
        if convention not in CONVENTIONS:
            raise ValueError(f"unknown pixel convention {convention!r}")
        return self.K_colmap if convention == COLMAP else self.K_opencv

    def params(self, convention: Convention = COLMAP) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in `convention`."""
        K = self.K(convention)
        return float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])

    @property
    def dist_array(self) -> np.ndarray:
        """(4,) float64 k1, k2, p1, p2."""
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def size(self) -> tuple[int, int] | None:
        """(width, height), or None when unknown."""
        return None if self.width is None else (self.width, self.height)

    # ---- changes --------------------------------------------------------------------------------

    def with_size(self, width: int, height: int) -> Camera:
        """The same intrinsics, stated to be for images of width x height (no scaling)."""
        return replace(self, width=int(width), height=int(height))

    def with_focal(self, fx: float, fy: float | None = None) -> Camera:
        """The same camera with another focal length."""
        return replace(self, fx=float(fx), fy=float(fx if fy is None else fy))

    def scaled_by(self, sx: float, sy: float | None = None) -> Camera:
        """Intrinsics of the image resized by sx (and sy) about its top-left corner.

        Exact in COLMAP's convention (pixel edges at integers scale onto pixel edges); the size, when
        known, is rounded to integers.
        """
        sy = sx if sy is None else sy
        size = (
            {} if self.width is None else {"width": int(round(self.width * sx)), "height": int(round(self.height * sy))}
        )
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy, **size)

    def scaled_to(self, width: int, height: int, what: str = "the intrinsics") -> Camera:
        """This camera for images of width x height: each axis scaled separately.

        An unknown size is adopted as is. Aspect policy: a mismatch above ASPECT_WARN (1 %) is logged as
        a warning, above ASPECT_RAISE (5 %) it raises InputError (`what` names the source in messages).
        """
        width, height = int(width), int(height)
        if self.width is None:
            return self.with_size(width, height)
        if (self.width, self.height) == (width, height):
            return self
        sx, sy = width / self.width, height / self.height
        mismatch = abs(sx - sy) / max(sx, sy)
        msg = (
            f"{what} are for {self.width}x{self.height} images, the frames are {width}x{height} "
            f"(aspect ratios differ by {100 * mismatch:.1f} %)"
        )
        if mismatch > ASPECT_RAISE:
            raise InputError(f"{msg}; give the frames' own intrinsics with --intrinsics")
        if mismatch > ASPECT_WARN:
            log.warning("%s; scaling each axis separately (pass --intrinsics if the frames were cropped)", msg)
        return replace(self.scaled_by(sx, sy), width=width, height=height)

    # ---- projection -----------------------------------------------------------------------------

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates, COLMAP's convention, of (N, 3) camera-frame points (OpenCV axes,
        z forward), distortion applied."""
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        k1, k2, p1, p2 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=1)

    def to_json(self) -> dict:
        """{"K", "width", "height", "dist", "convention"}, readable by `parse_intrinsics`."""
        return {
            "K": self.K_colmap.tolist(),
            "width": self.width,
            "height": self.height,
            "dist": list(self.dist),
            "convention": "COLMAP",
        }


def camera_from_colmap(model: str, params, width: int, height: int) -> Camera:
    """Camera of a COLMAP camera model (its params in COLMAP's convention); InputError for fisheye and
    other models without an OpenCV (k1, k2, p1, p2) equivalent."""
    p = [float(v) for v in np.asarray(params, dtype=np.float64).ravel()]
    if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        f, cx, cy, dist = p[0], p[1], p[2], p[3:5]
        return Camera.from_params(f, f, cx, cy, width, height, dist)
    if model in ("PINHOLE", "OPENCV"):
        return Camera.from_params(*p[:4], width, height, p[4:8])
    if model == "FULL_OPENCV" and not any(p[8:]):  # k3..k6 zero: the same as OPENCV
        return Camera.from_params(*p[:4], width, height, p[4:8])
    raise InputError(
        f"camera model {model} is not supported (use SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL or OPENCV)"
    )


# ---- parsing ------------------------------------------------------------------------------------


def parse_intrinsics(value: str | Path, convention: Convention, what: str = "--intrinsics") -> Camera:
    """The Camera described by an --intrinsics value (text or file; formats in the module docstring).

    `convention` is the pixel convention of bare numbers (text, K.txt) and of JSON without a
    "convention" key. Bad input raises InputError naming `what` and the expected formats.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown pixel convention {convention!r}")
    text = str(value).strip()
    path = Path(text)
    looks_like_file = path.suffix.lower() in (".json", ".txt") or "/" in text
    if path.is_file():
        return read_intrinsics_file(path, convention, what)
    if looks_like_file and not _is_number_list(text):
        raise InputError(f"{what} {text}: no such file")
    return _parse_text(text, convention, what)


def read_intrinsics_file(path: str | Path, convention: Convention, what: str = "--intrinsics") -> Camera:
    """Camera from a JSON file or a 3x3 K text file; InputError when it is neither."""
    path = Path(path)
    try:
        raw = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{what} {path}: cannot read ({e})") from e
    if raw.lstrip().startswith("{") or path.suffix.lower() == ".json":
        return _from_json(path, raw, convention, what)
    try:
        K = np.array(raw.split(), dtype=np.float64).reshape(3, 3)
    except ValueError as e:
        raise InputError(f"{what} {path}: expected a 3x3 camera matrix (9 numbers) or JSON ({e})") from e
    return _checked(lambda: Camera.from_K(K, convention=convention), what, path)


def _from_json(path: Path, raw: str, convention: Convention, what: str) -> Camera:
    try:
        d = json.loads(raw)
        if isinstance(d.get("video"), dict):
            d = {"convention": d.get("convention"), **d["video"]}
        if "K" in d:
            K = np.asarray(d["K"], dtype=np.float64).reshape(3, 3)
        else:  # Open3D's PinholeCameraIntrinsic stores K column-major
            K = np.asarray(d["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        w, h = d.get("width"), d.get("height")
        size = (int(w), int(h)) if w is not None and h is not None else (None, None)
        dist = d.get("dist")
        if dist is not None:
            if not isinstance(dist, list):
                raise TypeError(f"dist must be a list of numbers, got {dist!r}")
            dist = np.asarray(dist, dtype=np.float64).ravel()
    except (ValueError, KeyError, TypeError, AttributeError, OverflowError) as e:
        raise InputError(
            f"{what} {path}: expected JSON with K (3x3), width, height, or Open3D's "
            f"intrinsic_matrix ({e.__class__.__name__}: {e})"
        ) from e
    conv = str(d.get("convention") or "").strip().lower()
    if conv.startswith("opencv"):
        convention = OPENCV
    elif conv.startswith("colmap"):
        convention = COLMAP
    return _checked(lambda: Camera.from_K(K, *size, dist=dist, convention=convention), what, path)


def _is_number_list(text: str) -> bool:
    try:
        [float(v) for v in text.replace(" ", "").split(",") if v != ""]
        return True
    except ValueError:
        return False


def _parse_text(text: str, convention: Convention, what: str) -> Camera:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError as e:
        raise InputError(f"{what} {text!r}: not numbers and not a file ({e}); expected {FORMATS_HELP}") from e
    if len(vals) not in (4, 5, 6, 8):
        raise InputError(
            f"{what} {text!r}: expected 4 (fx,fy,cx,cy) or up to 8 (+k1,k2,p1,p2) numbers, got {len(vals)}"
        )
    return _checked(lambda: Camera.from_params(*vals[:4], dist=vals[4:], convention=convention), what, text)


def _checked(make, what: str, source) -> Camera:
    """make(), with Camera's validation errors prefixed by the option and its value."""
    try:
        return make()
    except InputError as e:
        raise InputError(f"{what} {source}: {e}") from e
