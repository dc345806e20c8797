"""What the reconstruct fault tests share (SIGKILL at every stage, a full disk, a Dask cluster losing a worker):
the small generator scene they reconstruct, the command run as a subprocess, with Python source run in its
process before the CLI starts when a test injects a fault (`kill_hook.kill_at`, a full disk), and the
workspace read back: its stage records, temporaries and outputs."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from tests.faults.conftest import CliRun

N_PHOTOS = 8
MAIN = "\nimport sys\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"


def generate_photos(root: Path) -> Path:
    """The 8-photo 400x300 generator scene the reconstruct fault tests run on; returns its photo folder."""
    from occlusar.synth.generate import SynthConfig, generate_scene

    generate_scene(
        root,
        SynthConfig(
            n_photos=N_PHOTOS,
            n_frames=1,
            rgbd=False,
            video_frames=False,
            photo_width=400,
            photo_height=300,
            texture_px=512,
            truth_depth=False,
        ),
    )
    return root / "photos"


def fault_env() -> dict:
    """The environment of a command under test: no kill point from the caller's, EGL, no progress bars."""
    env = {k: v for k, v in os.environ.items() if k != "OCCLUSAR_KILL_AT"}
    return {**env, "PYOPENGL_PLATFORM": "egl", "OCCLUSAR_PROGRESS": "0"}


def reconstruct_argv(photos: Path, ws: Path, *extra, inject: str | None = None, quiet: bool = False) -> list[str]:
    """argv of `occlusar [-q] reconstruct PHOTOS -w WS --quality draft EXTRA...`; with `inject`, the Python
    source run in the command's process before the CLI."""
    start = ["-c", inject + MAIN] if inject else ["-m", "occlusar"]
    return [
        sys.executable,
        *start,
        *(["-q"] if quiet else []),
        "reconstruct",
        str(photos),
        "-w",
        str(ws),
        "--quality",
        "draft",
        *map(str, extra),
    ]


def run(argv: list[str], timeout: float = 600) -> tuple[CliRun, float]:
    """Run `argv` (from `reconstruct_argv`) to its end: (the run, its wall seconds)."""
    t0 = time.perf_counter()
    p = subprocess.run(argv, capture_output=True, text=True, env=fault_env(), timeout=timeout)
    args = argv[argv.index("reconstruct") - (1 if "-q" in argv else 0) :]
    return CliRun(args, p.returncode, p.stdout, p.stderr), time.perf_counter() - t0


def stages(ws: Path) -> dict:
    """The manifest's stage records."""
    return json.loads((ws / "manifest.json").read_text())["stages"]


def temporaries(*roots: Path) -> list[Path]:
    return [p for r in roots for p in r.rglob(".tmp-*")]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def sfm_inputs(ws: Path) -> dict:
    """What the SfM stages before matching wrote, in a form two runs can be compared by (byte-equal between
    runs): sha256 of each working image, of the image list and the cameras, and of each photo's keypoints and
    descriptors in the database."""
    import sqlite3

    con = sqlite3.connect(f"file:{ws / 'database.db'}?mode=ro", uri=True)
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        tables = {
            t: {names[i]: hashlib.sha256(d).hexdigest() for i, d in con.execute(f"SELECT image_id, data FROM {t}")}
            for t in ("keypoints", "descriptors")
        }
    finally:
        con.close()
    return {
        "images": {p.name: sha(p) for p in sorted((ws / "images").iterdir())},
        "lists": [sha(ws / n) for n in ("images.json", "cameras.json")],
        **tables,
    }


def raw_matches(ws: Path) -> dict[tuple[str, str], set[tuple[int, int]]]:
    """The database's raw (unverified) matches: {(name1, name2): {(keypoint in name1, keypoint in name2)}}."""
    import sqlite3

    import numpy as np

    con = sqlite3.connect(f"file:{ws / 'database.db'}?mode=ro", uri=True)
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        out = {}
        for pair_id, data in con.execute("SELECT pair_id, data FROM matches"):
            a, b = divmod(int(pair_id), 2147483647)  # COLMAP's pair id: id1 * 2^31 - 1 + id2, id1 < id2
            out[names[a], names[b]] = set(map(tuple, np.frombuffer(data or b"", np.uint32).reshape(-1, 2).tolist()))
        return out
    finally:
        con.close()


def outputs(ws: Path) -> dict:
    """What a reconstruct produced, in a form two runs can be compared by: the registered photos, the sparse
    model's and the depth maps' sha256 (byte-equal between runs), the mesh's face count and area (within
    Poisson's run-to-run tolerance)."""
    import trimesh

    from occlusar.sfm.colmap_adapter import read_model

    st = stages(ws)
    mesh = trimesh.load(ws / st["mesh"]["outputs"]["ply"], process=False)
    return {
        "registered": sorted(im.name for im in read_model(ws / st["alignment"]["outputs"]["sparse"]).images.values()),
        "sparse": [sha(ws / "sparse" / n) for n in ("cameras.bin", "images.bin", "points3D.bin")],
        "depth": {n: sha(ws / p) for n, p in st["depth_filter"]["outputs"]["depth"].items()},
        "faces": len(mesh.faces),
        "area": float(mesh.area),
    }
