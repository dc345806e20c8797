"""RGB-D sequence readers: the TUM RGB-D layout and the Redwood/Open3D layout.

TUM layout (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)::

    RGBD/rgb.txt, depth.txt      "timestamp filename" per line, '#' comments
    RGBD/rgb/*.png, depth/*.png  8-bit colour; 16-bit depth, metres = value / 5000, 0 = no reading
    default intrinsics: freiburg1 fx 517.3, fy 516.5, cx 318.6, cy 255.3 (at 640x480)

Colour and depth are paired by nearest timestamp within `max_dt` (0.02 s, as TUM's associate.py), each
used once. Redwood/Open3D layout::

    RGBD/color/*.jpg|png, depth/*.png   paired by file stem (else by sorted order); 16-bit, metres = value / 1000
    default intrinsics: PrimeSense fx 525, fy 525, cx 319.5, cy 239.5 (at 640x480); 30 fps timestamps

Either layout may hold `intrinsics.json` (any format of `occlusar.camera.parse_intrinsics`: {"K": 3x3},
Open3D's {"intrinsic_matrix": 9 column-major}, ...), used when `--intrinsics` is not given. Intrinsics of
RGB-D data are in OpenCV's pixel convention (TUM's, Open3D's) unless a JSON file says otherwise; the
sequence hands out both (`RGBDSequence.camera`). Default intrinsics are scaled when the images are not
640x480 (`Camera.scaled_to`'s aspect policy).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..camera import OPENCV, Camera, read_intrinsics_file
from ..errors import InputError
from ..timestamps import associate
from ..workspace import fingerprint_files

log = logging.getLogger(__name__)

DEFAULT_INTRINSICS = {"tum": (517.3, 516.5, 318.6, 255.3), "redwood": (525.0, 525.0, 319.5, 239.5)}
"""fx, fy, cx, cy at 640x480, OpenCV's pixel convention."""
DEFAULT_DEPTH_SCALE = {"tum": 5000.0, "redwood": 1000.0}
_IMAGE_EXT = {".png", ".jpg", ".jpeg"}


class FrameError(ValueError):
    """One frame cannot be used (unreadable, wrong dtype or size, no depth); the caller skips it."""


@dataclass(frozen=True)
class RGBDFrame:
    """One associated colour/depth pair."""

    index: int
    timestamp: float
    rgb_path: Path
    depth_path: Path

    @property
    def name(self) -> str:
        return self.depth_path.name


@dataclass
class RGBDSequence:
    """An opened RGB-D sequence: frames, camera (its size the images'), depth scale (units per metre)."""

    root: Path
    layout: str
    frames: list[RGBDFrame]
    camera: Camera
    width: int
    height: int
    depth_scale: float
    max_depth: float
    unpaired: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def K_opencv(self) -> np.ndarray:
        """(3, 3) K, OpenCV's pixel convention: depth back-projection, ICP, TSDF (Open3D)."""
        return self.camera.K_opencv

    @property
    def K_colmap(self) -> np.ndarray:
        """(3, 3) K, COLMAP's pixel convention: the renderer's."""
        return self.camera.K_colmap

    def fingerprint(self) -> str:
        """Cheap identity of the input files (names, sizes, mtimes)."""
        return fingerprint_files([f.depth_path for f in self.frames] + [f.rgb_path for f in self.frames])

    def read(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
        """Colour (H, W, 3) uint8 RGB and depth (H, W) float32 metres (0 = no reading, beyond max_depth = 0).

        Raises FrameError when the pair cannot be used.
        """
        rgb, depth_raw = self.read_raw(frame)
        return rgb, self.depth_metres(frame, depth_raw)

    def read_raw(self, frame: RGBDFrame) -> tuple[np.ndarray, np.ndarray]:
        """The decoded files: colour (H, W, 3) uint8 RGB and depth (H, W) uint16 in the sequence's units.

        Raises FrameError when the pair cannot be used.
        """
        depth_raw = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED)
        if depth_raw is None:
            raise FrameError(f"{frame.depth_path.name}: unreadable depth image")
        if depth_raw.dtype != np.uint16 or depth_raw.ndim != 2:
            raise FrameError(
                f"{frame.depth_path.name}: depth must be a 16-bit single-channel PNG, "
                f"got {depth_raw.dtype} with shape {depth_raw.shape}"
            )
        rgb = _read_rgb(frame.rgb_path)
        if rgb is None:
            raise FrameError(f"{frame.rgb_path.name}: unreadable colour image")
        if depth_raw.shape != (self.height, self.width) or rgb.shape[:2] != (self.height, self.width):
            raise FrameError(
                f"{frame.name}: size {depth_raw.shape[::-1]} / {rgb.shape[1::-1]} differs from the "
                f"sequence's {self.width}x{self.height}"
            )
        return rgb, depth_raw

    def depth_metres(self, frame: RGBDFrame, depth_raw: np.ndarray) -> np.ndarray:
        """(H, W) float32 metres of a frame's `read_raw` depth; FrameError when no reading is in range."""
        depth = depth_raw.astype(np.float32) / np.float32(self.depth_scale)
        depth[depth > self.max_depth] = 0.0
        if not np.any(depth > 0):
            raise FrameError(f"{frame.name}: empty depth frame (no reading within {self.max_depth} m)")
        return depth


def _read_rgb(path: Path) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB of an image file, None if unreadable. OpenCV >= 4.10 decodes to RGB directly: the
    copy that reverses BGR cost about 2 ms of a 640x480 frame's 8."""
    if hasattr(cv2, "IMREAD_COLOR_RGB"):
        return cv2.imread(str(path), cv2.IMREAD_COLOR_RGB)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else np.ascontiguousarray(bgr[:, :, ::-1])


def detect_layout(root: Path) -> str:
    """'tum' when rgb.txt/depth.txt or rgb/ exists, 'redwood' when color/ exists."""
    if (root / "rgb.txt").exists() or (root / "depth.txt").exists() or (root / "rgb").is_dir():
        return "tum"
    if (root / "color").is_dir():
        return "redwood"
    raise InputError(f"{root}: not an RGB-D folder (expected rgb.txt + depth.txt (TUM) or color/ + depth/ (Redwood))")


def open_rgbd(
    path: str | Path,
    layout: str = "auto",
    intrinsics: Camera | dict | None = None,
    depth_scale: float | None = None,
    max_depth: float = 4.0,
    max_dt: float = 0.02,
) -> RGBDSequence:
    """Open an RGB-D folder; `intrinsics`: a Camera (scaled to the images when its size is known; a
    dict is a Camera's recorded fields, as fuse's manifest config holds them), `depth_scale` in depth
    units per metre."""
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"RGB-D input {root} is not a folder")
    layout = detect_layout(root) if layout == "auto" else layout
    if layout not in DEFAULT_INTRINSICS:
        raise InputError(f"unknown RGB-D layout {layout!r} (use tum, redwood or auto)")
    frames, unpaired = _tum_frames(root, max_dt) if layout == "tum" else _redwood_frames(root)
    if not frames:
        raise InputError(f"{root}: no colour/depth pairs found")
    if unpaired:
        log.warning(
            "%d colour/depth images have no partner and are skipped: %s%s",
            len(unpaired),
            ", ".join(unpaired[:5]),
            " ..." if len(unpaired) > 5 else "",
        )
    if max_depth <= 0:
        raise InputError(f"--max-depth must be positive, got {max_depth}")
    width, height = _probe_size(frames[0])
    camera = _camera(root, layout, intrinsics, width, height)
    scale = float(depth_scale or DEFAULT_DEPTH_SCALE[layout])
    if scale <= 0:
        raise InputError(f"--depth-scale must be positive, got {scale}")
    return RGBDSequence(root, layout, frames, camera, width, height, scale, float(max_depth), unpaired)


def _read_list(path: Path) -> list[tuple[float, str]]:
    if not path.exists():
        raise InputError(f"{path.parent}: {path.name} is missing (TUM layout needs rgb.txt and depth.txt)")
    try:
        text = path.read_text()
    except UnicodeDecodeError as e:
        raise InputError(f"{path} is not a text file (byte {e.start} is not UTF-8)") from e
    except OSError as e:
        raise InputError(f"cannot read {path}: {e.strerror}") from e
    out = []
    for ln, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            out.append((float(parts[0]), parts[1]))
        except (ValueError, IndexError):
            raise InputError(f"{path}:{ln}: expected 'timestamp filename', got {line!r}") from None
    return out


def _tum_frames(root: Path, max_dt: float) -> tuple[list[RGBDFrame], list[str]]:
    rgb = _read_list(root / "rgb.txt")
    depth = _read_list(root / "depth.txt")
    pairs = associate(np.array([t for t, _ in rgb]), np.array([t for t, _ in depth]), max_dt)
    if not pairs and rgb and depth:
        raise InputError(f"{root}: no colour timestamp lies within {max_dt} s of a depth timestamp")
    frames, missing = [], []
    for i, j in pairs:
        rp, dp = root / rgb[i][1], root / depth[j][1]
        if not rp.exists() or not dp.exists():
            missing.append(depth[j][1] if not dp.exists() else rgb[i][1])
            continue
        frames.append(RGBDFrame(len(frames), depth[j][0], rp, dp))
    paired_r, paired_d = {i for i, _ in pairs}, {j for _, j in pairs}
    unpaired = [rgb[i][1] for i in range(len(rgb)) if i not in paired_r]
    unpaired += [depth[j][1] for j in range(len(depth)) if j not in paired_d]
    return frames, unpaired + [f"{m} (file missing)" for m in missing]


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in _IMAGE_EXT) if folder.is_dir() else []


def _redwood_frames(root: Path) -> tuple[list[RGBDFrame], list[str]]:
    colors, depths = _images(root / "color"), _images(root / "depth")
    if not depths:
        raise InputError(f"{root}: depth/ is missing or holds no images (Redwood layout: color/ and depth/)")
    by_stem = {p.stem: p for p in colors}
    if all(d.stem in by_stem for d in depths):
        pairs = [(by_stem[d.stem], d) for d in depths]
    else:
        n = min(len(colors), len(depths))
        pairs = list(zip(colors[:n], depths[:n]))
    used = {c for c, _ in pairs} | {d for _, d in pairs}
    unpaired = [p.name for p in colors + depths if p not in used]
    return [RGBDFrame(i, i / 30.0, c, d) for i, (c, d) in enumerate(pairs)], unpaired


def _probe_size(frame: RGBDFrame) -> tuple[int, int]:
    d = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise InputError(f"{frame.depth_path}: unreadable depth image")
    if d.dtype != np.uint16 or d.ndim != 2:
        raise InputError(f"{frame.depth_path}: depth must be a 16-bit single-channel PNG, got {d.dtype} {d.shape}")
    return d.shape[1], d.shape[0]


def _camera(root: Path, layout: str, given, width: int, height: int) -> Camera:
    """The given camera, else the folder's intrinsics.json, else the layout's defaults; for width x height."""
    if isinstance(given, dict):
        given = Camera(**{**given, "dist": tuple(given.get("dist", (0.0,) * 4))})
    elif given is not None and not isinstance(given, Camera):  # (fx, fy, cx, cy): records of older versions
        given = Camera.from_params(*(float(v) for v in given), convention=OPENCV)
    if given is not None:
        return given.scaled_to(width, height, "--intrinsics")
    if (root / "intrinsics.json").exists():
        return read_intrinsics_file(root / "intrinsics.json", OPENCV).scaled_to(width, height, "intrinsics.json")
    if (width, height) != (640, 480):
        log.warning("no intrinsics given: scaling the %s defaults from 640x480 to %dx%d", layout, width, height)
    default = Camera.from_params(*DEFAULT_INTRINSICS[layout], 640, 480, convention=OPENCV)
    return default.scaled_to(width, height, f"the {layout} default intrinsics")
