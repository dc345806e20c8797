"""A reconstruct killed with SIGKILL at any stage resumes: the rerun completes with the outputs of an
uninterrupted run, and no temporary of the killed run is left or read.

The kill comes from code injected into the command's process (`kill_hook.kill_at("<stage>@<n>")`): it
SIGKILLs the process just before that stage's n-th write-then-rename, so each kill leaves a complete
temporary beside its final name (the worst moment: outputs partly renamed, manifest still "running"); in
the per-view stages, whose files pool workers write, it kills once that many views are done (workers may finish
a few more before they notice), and the rerun computes no more views than were missing.
Everything up to the depth maps is compared byte for byte; the mesh by face count and area (see below).
One workspace is killed at every stage in turn; each rerun must get past the stage it was killed in.
"""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from occlusar.atomic import is_temporary
from occlusar.pipeline.dense import DENSE_STAGES
from occlusar.sfm.pipeline import STAGES as SFM_STAGES
from tests.faults.kill_hook import kill_at

STAGES = tuple(s for s in SFM_STAGES if s != "keyframes") + DENSE_STAGES  # what a reconstruct of photos runs
KILL_POINTS = {s: f"{s}@1" for s in STAGES} | {"depth": "depth@3"}  # depth: killed after two of eight views
# Per-view stages whose files the executor's worker processes write: the hook counts the views they finish
# and kills this process between views, so what such a kill leaves is some views written, not a temporary.
VIEW_STAGES = {"depth": "depth", "depth_filter": "depth_filtered"}
N_PHOTOS = 8


def _reconstruct(photos: Path, ws: Path, kill: str | None = None) -> tuple[subprocess.CompletedProcess, float]:
    main = "\nimport sys\nfrom occlusar.cli import main\nmain(sys.argv[1:])\n"
    start = ["-c", kill_at(kill) + main] if kill else ["-m", "occlusar"]
    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, *start, "reconstruct", str(photos), "-w", str(ws), "--quality", "draft"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return p, time.perf_counter() - t0


def _stages(ws: Path) -> dict:
    return json.loads((ws / "manifest.json").read_text())["stages"]


def _temporaries(ws: Path) -> list[Path]:
    return [p for p in ws.rglob(".tmp-*")]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _outputs(ws: Path) -> dict:
    """What a reconstruct produced, in a form two runs can be compared by (see test docstring)."""
    import trimesh

    from occlusar.sfm.colmap_adapter import read_model

    st = _stages(ws)
    mesh = trimesh.load(ws / st["mesh"]["outputs"]["ply"], process=False)
    return {
        "registered": sorted(im.name for im in read_model(ws / st["alignment"]["outputs"]["sparse"]).images.values()),
        "sparse": [_sha(ws / "sparse" / n) for n in ("cameras.bin", "images.bin", "points3D.bin")],
        "depth": {n: _sha(ws / p) for n, p in st["depth_filter"]["outputs"]["depth"].items()},
        "faces": len(mesh.faces),
        "area": float(mesh.area),
    }


@pytest.fixture(scope="module")
def photos(tmp_path_factory) -> Path:
    from occlusar.synth.generate import SynthConfig, generate_scene

    root = tmp_path_factory.mktemp("kill_scene")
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


@pytest.mark.slow
def test_sigkill_at_every_stage_then_rerun_completes_with_same_outputs(photos, tmp_path):
    clean, _ = _reconstruct(photos, tmp_path / "clean")
    assert clean.returncode == 0, clean.stderr
    expected = _outputs(tmp_path / "clean")
    assert expected["faces"] > 1000 and len(expected["registered"]) == N_PHOTOS

    ws = tmp_path / "ws"
    rerun_s = {}  # seconds of the run after the kill at each stage (until the next kill, or the end)
    written = {}  # views on disk just after the kill in each per-view stage
    for i, stage in enumerate(STAGES):
        p, t = _reconstruct(photos, ws, kill=KILL_POINTS[stage])
        if i:
            rerun_s[STAGES[i - 1]] = t
        assert p.returncode == -signal.SIGKILL, f"not killed at {stage}: rc {p.returncode}\n{p.stderr[-2000:]}"
        st = _stages(ws)
        assert st[stage]["status"] == "running"
        assert [s for s in STAGES[:i] if st[s]["status"] != "done"] == []  # the rerun got past the last kill
        if stage in VIEW_STAGES:  # at least the hook's count of views is done; workers may finish a few more
            written[stage] = len([f for f in (ws / VIEW_STAGES[stage]).glob("*.npz") if not is_temporary(f.name)])
            at_least = int(KILL_POINTS[stage].rsplit("@", 1)[1])
            assert written[stage] >= at_least, f"the kill at {stage} left {written[stage]} views: it fired early"
        else:
            assert _temporaries(ws), f"the kill at {stage} left no temporary: the hook fired at the wrong point"
    p, rerun_s[STAGES[-1]] = _reconstruct(photos, ws)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert _temporaries(ws) == []  # the leftovers of every killed run are gone
    assert all(r["status"] == "done" for r in _stages(ws).values())
    for stage in VIEW_STAGES:  # resumed per view: the run after the kill computed at most the views then missing
        assert _stages(ws)[stage]["stats"]["computed"] <= N_PHOTOS - written[stage], stage

    got = _outputs(ws)
    assert got["registered"] == expected["registered"]
    assert got["sparse"] == expected["sparse"]
    assert got["depth"] == expected["depth"]
    # Poisson meshing runs multi-threaded: from the same depth maps two uninterrupted runs give the same
    # surface up to vertex order, a face or two and ~1e-6 of the area
    assert got["faces"] == pytest.approx(expected["faces"], rel=2e-3)
    assert got["area"] == pytest.approx(expected["area"], rel=1e-3)
    print("seconds of the run after the kill at each stage:", {k: round(v, 1) for k, v in rerun_s.items()})
