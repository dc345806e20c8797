"""Sample photo sets published elsewhere: download the zip, check what it holds, put the photos in place.

`fetch_dataset("gravillon", ...)` downloads MicMac's Gravillon zip (or takes one already downloaded),
checks that it unpacks to the expected number of readable JPEG photos, and writes them, flat, into
`data/gravillon/photos/` (git-ignored) through a temporary folder renamed into place, so an interrupted
fetch leaves nothing half-written. No network, a missing page or a zip of something else is one
InputError line.
"""

from __future__ import annotations

import logging
import os
import shutil
import urllib.error
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from .atomic import atomic_path, tmp_sibling
from .console import progress
from .errors import InputError

log = logging.getLogger(__name__)

# MicMac's Gravillon sample as linked from MicMac's documentation (micmac.ensg.eu); the environment
# variable (or --url) overrides it, e.g. for a mirror or the loopback server of the tests.
GRAVILLON_URL = "https://micmac.ensg.eu/data/gravillon_dataset.zip"

REPO_DATA = Path(__file__).resolve().parents[2] / "data"
MAX_ZIP_BYTES = 1 << 30  # a photo sample is tens of MB; refuse to fill the disk with something else
JPEG_SUFFIXES = (".jpg", ".jpeg")


@dataclass(frozen=True)
class SampleSpec:
    """A downloadable sample: its zip URL (and the variable overriding it) and how many JPEGs it holds."""

    name: str
    url: str
    url_env: str
    n_photos: int
    site: str


SAMPLES = {
    "gravillon": SampleSpec(
        "gravillon", GRAVILLON_URL, "OCCLUSAR_GRAVILLON_URL", 4, "MicMac's web site (micmac.ensg.eu)"
    )
}


@dataclass(frozen=True)
class FetchResult:
    """Where the photos are, their names, where they came from, and whether they were there already."""

    photos_dir: Path
    photos: tuple[str, ...]
    source: str
    already_present: bool = False


def default_photos_dir(name: str) -> Path:
    """data/<name>/photos of this repository (of the working directory when occlusar is installed elsewhere)."""
    data = REPO_DATA if REPO_DATA.is_dir() else Path.cwd() / "data"
    return data / name / "photos"


def sample_url(spec: SampleSpec, url: str | None = None) -> str:
    """The URL to download: the explicit one, else the spec's environment variable, else the published one."""
    return url or os.environ.get(spec.url_env) or spec.url


def fetch_dataset(
    name: str,
    dest: Path | None = None,
    url: str | None = None,
    zip_path: Path | None = None,
    timeout_s: float = 60.0,
    force: bool = False,
) -> FetchResult:
    """Download (or take `zip_path`), check and place the photos of sample `name` in `dest`."""
    if name not in SAMPLES:
        raise InputError(f"unknown sample {name!r} (known: {', '.join(SAMPLES)})")
    spec = SAMPLES[name]
    dest = Path(dest) if dest else default_photos_dir(name)
    present = _jpegs(dest) if dest.is_dir() else []
    if len(present) == spec.n_photos and not force:
        return FetchResult(dest, tuple(p.name for p in present), str(dest), already_present=True)
    if zip_path is not None:
        return _place(spec, Path(zip_path), dest, str(zip_path))
    src = sample_url(spec, url)
    dl = tmp_sibling(dest.parent / f"{name}.zip")
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        download(src, dl, timeout_s, spec.site)
        return _place(spec, dl, dest, src)
    finally:
        dl.unlink(missing_ok=True)


def download(url: str, out: Path, timeout_s: float = 60.0, site: str = "its web site") -> Path:
    """Stream `url` into `out`; InputError (one line) when it cannot be reached or is not there."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r, open(out, "wb") as f:
            total = int(r.headers.get("Content-Length") or 0) or None
            got = 0
            with progress(total=total, desc="download", unit="B", unit_scale=True) as bar:
                while chunk := r.read(1 << 16):
                    got += len(chunk)
                    if got > MAX_ZIP_BYTES:
                        raise InputError(f"{url} is larger than {MAX_ZIP_BYTES >> 20} MB: not a photo sample")
                    f.write(chunk)
                    bar.update(len(chunk))
    except urllib.error.HTTPError as e:
        raise InputError(
            f"cannot download {url}: HTTP {e.code} {e.reason} (look for the zip on {site}, "
            f"then pass it with --zip FILE)"
        ) from e
    except (TimeoutError, urllib.error.URLError, ConnectionError, OSError) as e:
        reason = getattr(e, "reason", None) or e.strerror or e.__class__.__name__
        raise InputError(
            f"cannot download {url}: {reason} (no network? download the zip from {site} "
            f"elsewhere and pass it with --zip FILE)"
        ) from e
    log.info("downloaded %s (%d bytes)", url, out.stat().st_size)
    return out


def _place(spec: SampleSpec, zip_path: Path, dest: Path, source: str) -> FetchResult:
    """Check the zip's photos (count, readable JPEG) and write them flat into dest (renamed into place)."""
    members = zip_photo_members(zip_path)
    if len(members) != spec.n_photos:
        raise InputError(
            f"{source}: expected {spec.n_photos} JPEG photos in the zip, found {len(members)}"
            + (f" ({', '.join(PurePosixPath(m).name for m in members[:6])})" if members else "")
        )
    names = [PurePosixPath(m).name for m in members]
    if len(set(names)) != len(names):
        raise InputError(f"{source}: two photos in the zip have the same file name")
    with zipfile.ZipFile(zip_path) as zf, atomic_path(dest) as tmp:
        tmp.mkdir(parents=True)
        for m, n in zip(members, names):
            with zf.open(m) as src, open(tmp / n, "wb") as out:
                shutil.copyfileobj(src, out)
            _check_jpeg(tmp / n, source)
    return FetchResult(dest, tuple(sorted(names)), source)


def zip_photo_members(zip_path: Path) -> list[str]:
    """Names of the JPEG files in a zip, sorted, leaving out folders, macOS metadata and hidden files."""
    try:
        with zipfile.ZipFile(zip_path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as e:
        raise InputError(f"{zip_path} is not a readable zip file ({e})") from e
    out = []
    for n in names:
        p = PurePosixPath(n)
        if n.endswith("/") or "__MACOSX" in p.parts or p.name.startswith("."):
            continue
        if p.suffix.lower() in JPEG_SUFFIXES:
            out.append(n)
    return sorted(out)


def _check_jpeg(path: Path, source: str) -> None:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            fmt = im.format
            im.verify()
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise InputError(f"{source}: {path.name} is not a readable JPEG ({e})") from e
    if fmt != "JPEG":
        raise InputError(f"{source}: {path.name} is a {fmt} file, not a JPEG")


def _jpegs(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in JPEG_SUFFIXES)
