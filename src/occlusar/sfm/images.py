"""Image import stage: scan the photo folder, skip unreadable files, write downscaled working copies.

The working copies in `ws.images_dir` keep the photos' names; every later stage reads only them. EXIF
(camera make/model, focal length) is read from the originals and kept in `ws.image_list_path`.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from PIL import Image, ImageOps, UnidentifiedImageError

from ..atomic import atomic_path, write_json
from ..console import progress
from ..errors import InputError
from ..workspace import Workspace, fingerprint_files
from .colmap_adapter import infer_focal_from_exif

log = logging.getLogger(__name__)

STAGE = "image_import"
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".webp"}
_EXIF_MAKE, _EXIF_MODEL, _EXIF_IFD = 271, 272, 0x8769
_EXIF_FOCAL_MM, _EXIF_FOCAL_35MM = 37386, 41989


@dataclass(frozen=True)
class ImportConfig:
    """Options of the image import stage."""

    photos_dir: str
    """Folder of photos (not searched recursively)."""
    max_image_size: int = 1600
    """Working copies are downscaled so that their longer side is at most this (0: keep full size)."""


@dataclass(frozen=True)
class ImageInfo:
    """One imported photo. Sizes in pixels; focal_px is the EXIF focal prior in working-copy pixels."""

    name: str
    source: str
    width: int
    height: int
    source_width: int
    source_height: int
    scale: float
    make: str
    model: str
    focal_mm: float | None
    focal_px: float | None


@dataclass(frozen=True)
class ImportResult:
    images: tuple[ImageInfo, ...]
    skipped_files: tuple[tuple[str, str], ...]
    """(file name, reason) of every file that was not imported."""
    images_dir: Path
    fingerprint: str
    skipped: bool = False
    """True when the stage was already done (nothing rerun)."""


def scan_photos(folder: Path) -> tuple[list[Path], list[tuple[str, str]]]:
    """Readable photos of `folder` (sorted by name) and (name, reason) for every other file.

    A file counts as a photo when PIL can decode it fully (truncated JPEGs fail here; a JPEG is decoded at 1/8
    scale in the DCT, which still reads every coded byte, at about half the CPU).
    """
    if not folder.exists():
        raise InputError(f"photo folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        raise InputError(f"photo folder {folder} is empty")
    good, skipped = [], []
    with ThreadPoolExecutor(_threads()) as pool:  # PIL decodes with the GIL released
        reasons = list(pool.map(_unreadable_reason, files))
    for p, reason in zip(files, reasons):
        if reason:
            skipped.append((p.name, reason))
        else:
            good.append(p)
    return good, skipped


def _threads() -> int:
    return max(1, min(4, len(os.sched_getaffinity(0))))


def _unreadable_reason(path: Path) -> str | None:
    try:
        with Image.open(path) as im:
            if im.format == "JPEG":  # decoded at 1/8 scale (in the DCT): every coded byte is still read
                im.draft(im.mode, (max(1, im.width // 8), max(1, im.height // 8)))
            im.load()
    except UnidentifiedImageError:
        return "not an image"
    except (OSError, SyntaxError, ValueError) as e:
        return f"corrupt or truncated image ({e})"
    return None


def run_image_import(ws: Workspace, cfg: ImportConfig, force: bool = False, bind: bool = True) -> ImportResult:
    """Import the photos of `cfg.photos_dir` into `ws.images_dir`; binds the workspace to this photo set
    (`bind` False: the photos are a stage's output, e.g. a video's keyframes, and the source is bound already)."""
    folder = Path(cfg.photos_dir)
    photos, skipped = scan_photos(folder)
    for name, reason in skipped:
        log.warning("skipping %s: %s", name, reason)
    if not photos:
        raise InputError(f"no readable images in {folder} ({len(skipped)} files skipped)")
    if len(photos) < 2:
        raise InputError(f"only one readable image in {folder} ({photos[0].name}); SfM needs at least 2")
    fingerprint = fingerprint_files(photos)
    if bind:
        ws.bind_source("photos", folder, fingerprint, force=force)
    inputs = {"photos": fingerprint}
    with ws.run_stage(STAGE, cfg, inputs, force=force) as st:
        if st.skipped:
            return ImportResult(_load_infos(ws), tuple(skipped), ws.images_dir, fingerprint, skipped=True)
        infos = []
        with atomic_path(ws.images_dir) as tmp:
            tmp.mkdir()
            with ThreadPoolExecutor(_threads()) as pool:  # one photo per thread, results in name order
                jobs = pool.map(lambda p: _import_one(p, tmp, cfg.max_image_size), photos)
                infos.extend(progress(jobs, total=len(photos), desc="import", unit="img"))
        write_json(ws.image_list_path, [asdict(i) for i in infos])
        st.outputs = {"images": ws.images_dir, "list": ws.image_list_path}
        st.stats = {"imported": len(infos), "skipped": [list(s) for s in skipped]}
    return ImportResult(tuple(infos), tuple(skipped), ws.images_dir, fingerprint)


def _import_one(src: Path, out_dir: Path, max_size: int) -> ImageInfo:
    """Write the working copy of one photo (EXIF orientation applied, downscaled) and describe it."""
    with Image.open(src) as im:
        exif = im.getexif()
        sw, sh = im.size
        oriented = ImageOps.exif_transpose(im, in_place=True) or im  # no copy when nothing turns
        ow, oh = oriented.size
        scale = min(1.0, max_size / max(ow, oh)) if max_size > 0 else 1.0
        dst = out_dir / src.name
        if scale == 1.0 and oriented.size == (sw, sh):
            shutil.copy2(src, dst)
        else:
            w, h = max(1, round(ow * scale)), max(1, round(oh * scale))
            small = oriented.resize((w, h), Image.LANCZOS) if scale < 1.0 else oriented
            if small.mode not in ("RGB", "L"):
                small = small.convert("RGB")
            small.save(dst, quality=95) if dst.suffix.lower() in (".jpg", ".jpeg") else small.save(dst)
        w, h = max(1, round(ow * scale)), max(1, round(oh * scale))
    sub = exif.get_ifd(_EXIF_IFD) if exif else {}
    focal_mm = _float(sub.get(_EXIF_FOCAL_MM))
    focal_px = _focal_prior_px(src, sub, (ow, oh), (sw, sh)) if focal_mm or sub.get(_EXIF_FOCAL_35MM) else None
    return ImageInfo(
        src.name,
        str(src.resolve()),
        w,
        h,
        sw,
        sh,
        round(scale, 6),
        str(exif.get(_EXIF_MAKE, "")).strip("\x00 "),
        str(exif.get(_EXIF_MODEL, "")).strip("\x00 "),
        focal_mm,
        None if focal_px is None else round(focal_px * scale, 3),
    )


def _focal_prior_px(src: Path, exif_sub, oriented: tuple[int, int], stored: tuple[int, int]) -> float | None:
    """Focal length in pixels of the full-size oriented photo.

    First COLMAP's guess (EXIF focal in mm and its sensor-width database), then the 35 mm-equivalent
    focal length (36 mm film width across the longer side).
    """
    f = infer_focal_from_exif(src)
    if f is not None:
        return f * max(oriented) / max(stored)  # COLMAP measured it on the stored (unrotated) size
    f35 = _float(exif_sub.get(_EXIF_FOCAL_35MM))
    if f35:
        return f35 / 36.0 * max(oriented)
    return None


def _float(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if f > 0 else None


def _load_infos(ws: Workspace) -> tuple[ImageInfo, ...]:
    return tuple(ImageInfo(**d) for d in json.loads(ws.image_list_path.read_text()))
