"""A reconstruct killed with SIGKILL at any stage resumes: the rerun completes with the outputs of an
uninterrupted run, and no temporary of the killed run is left or read.

The kill comes from code injected into the command's process (`kill_hook.kill_at("<stage>@<n>")`): it
SIGKILLs the process just before that stage's n-th write-then-rename, so each kill leaves a complete
temporary beside its final name (the worst moment: outputs partly renamed, manifest still "running"); in
the per-view stages, whose files pool workers write, it kills once that many views are done (workers may finish
a few more before they notice), and the rerun computes no more views than were missing.
One workspace is killed at every stage in turn; each rerun must get past the stage it was killed in.

pycolmap's CPU matcher (faiss) is not bit-reproducible run to run: two runs from the same descriptors have
differed by 1-2 raw matches in a few pairs, and from such matches the sparse model and the depth maps differ.
So the killed workspace is compared with two references:
- a clean, uninterrupted `--until sfm` run: the working images, the cameras, the keypoints and descriptors byte
  for byte (the stages before matching); the raw matches within faiss's noise (`_matches_close`); the same photos registered;
- a copy of the killed workspace taken once its matching is done (killed as verification starts, before it
  computes anything), run on uninterrupted: from the same matches, the sparse model and the depth maps byte
  for byte (the stages from verification on), the mesh by face count and area (see below), the light closely.
"""

from __future__ import annotations

import shutil
import signal

import numpy as np
import pytest

from occlusar.atomic import is_temporary
from occlusar.light.model import read_light
from occlusar.pipeline.dense import DENSE_STAGES
from occlusar.sfm.pipeline import STAGES as SFM_STAGES
from tests.faults.kill_hook import kill_at
from tests.faults.reconstruct_runs import (
    N_PHOTOS,
    generate_photos,
    outputs,
    raw_matches,
    reconstruct_argv,
    run,
    sfm_inputs,
    stages,
    temporaries,
)

STAGES = tuple(s for s in SFM_STAGES if s != "keyframes") + DENSE_STAGES  # what a reconstruct of photos runs
KILL_POINTS = {s: f"{s}@1" for s in STAGES} | {"depth": "depth@3"}  # depth: killed after two of eight views
# Per-view stages whose files the executor's worker processes write: the hook counts the views they finish
# and kills this process between views, so what such a kill leaves is some views written, not a temporary.
VIEW_STAGES = {"depth": "depth", "depth_filter": "depth_filtered"}
REFERENCE_FROM = "verification"  # the first stage after matching: the reference copy is taken as it starts


def _reconstruct(photos, ws, *extra, kill: str | None = None):
    return run(reconstruct_argv(photos, ws, *extra, inject=kill_at(kill) if kill else None), timeout=300)


def _matches_close(got: dict, want: dict) -> list:
    """The pairs whose raw matches differ by more than faiss's run-to-run noise: more than 4 + 2 % of the
    pair's matches (as a symmetric set difference); a pair missing on either side counts as all different."""
    return [
        (pair, len(want.get(pair, ())), len(got.get(pair, set()) ^ want.get(pair, set())))
        for pair in sorted(set(got) | set(want))
        if len(got.get(pair, set()) ^ want.get(pair, set())) > 4 + 0.02 * len(want.get(pair, ()))
    ]


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    return generate_photos(tmp_path_factory.mktemp("kill_scene"))


@pytest.mark.slow
def test_sigkill_at_every_stage_then_rerun_completes_with_same_outputs(photos, tmp_path):
    clean_ws, ref_ws = tmp_path / "clean", tmp_path / "ref"
    clean, _ = _reconstruct(photos, clean_ws, "--until", "sfm")
    assert clean.returncode == 0, clean.stderr

    ws = tmp_path / "ws"
    rerun_s = {}  # seconds of the run after the kill at each stage (until the next kill, or the end)
    written = {}  # views on disk just after the kill in each per-view stage
    last = None  # the stage of the last kill
    for i, stage in enumerate(STAGES):
        if stage == REFERENCE_FROM:  # matching is done: the reference goes on uninterrupted from ws's matches
            p, rerun_s[last] = _reconstruct(photos, ws, kill=REFERENCE_FROM)
            assert p.returncode == -signal.SIGKILL, (
                f"not killed as {stage} starts: rc {p.returncode}\n{p.stderr[-2000:]}"
            )
            assert stages(ws)[last]["status"] == "done" and temporaries(ws) == []
            shutil.copytree(ws, ref_ws)
            ref, _ = _reconstruct(photos, ref_ws)
            assert ref.returncode == 0, ref.stderr
            last = None  # the next run resumes from a kill that left nothing to clean up: not timed
        p, t = _reconstruct(photos, ws, kill=KILL_POINTS[stage])
        if last:
            rerun_s[last] = t
        last = stage
        assert p.returncode == -signal.SIGKILL, f"not killed at {stage}: rc {p.returncode}\n{p.stderr[-2000:]}"
        st = stages(ws)
        assert st[stage]["status"] == "running"
        assert [s for s in STAGES[:i] if st[s]["status"] != "done"] == []  # the rerun got past the last kill
        if stage in VIEW_STAGES:  # at least the hook's count of views is done; workers may finish a few more
            written[stage] = len([f for f in (ws / VIEW_STAGES[stage]).glob("*.npz") if not is_temporary(f.name)])
            at_least = int(KILL_POINTS[stage].rsplit("@", 1)[1])
            assert written[stage] >= at_least, f"the kill at {stage} left {written[stage]} views: it fired early"
        else:
            assert temporaries(ws), f"the kill at {stage} left no temporary: the hook fired at the wrong point"
    p, rerun_s[STAGES[-1]] = _reconstruct(photos, ws)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    assert temporaries(ws) == []  # the leftovers of every killed run are gone
    assert all(r["status"] == "done" for r in stages(ws).values())
    for stage in VIEW_STAGES:  # resumed per view: the run after the kill computed at most the views then missing
        assert stages(ws)[stage]["stats"]["computed"] <= N_PHOTOS - written[stage], stage

    # the stages up to matching against the clean run: byte for byte before matching, the matches within
    # faiss's noise, the same photos registered
    assert sfm_inputs(ws) == sfm_inputs(clean_ws)
    want_matches = raw_matches(clean_ws)
    assert sum(map(len, want_matches.values())) > 1000
    assert _matches_close(raw_matches(ws), want_matches) == []
    got, expected = outputs(ws), outputs(ref_ws)
    assert expected["faces"] > 1000 and len(expected["registered"]) == N_PHOTOS
    assert got["registered"] == expected["registered"] == _registered(clean_ws)
    # from verification on against the reference, which continued uninterrupted from the same matches
    assert raw_matches(ref_ws) == raw_matches(ws)
    assert got["sparse"] == expected["sparse"]
    assert got["depth"] == expected["depth"]
    # Poisson meshing runs multi-threaded: from the same depth maps two uninterrupted runs give the same
    # surface up to vertex order, a face or two and ~1e-6 of the area
    assert got["faces"] == pytest.approx(expected["faces"], rel=2e-3)
    assert got["area"] == pytest.approx(expected["area"], rel=1e-3)
    # the light stage (killed before light.json's rename) estimated again on that mesh: the same light, closely
    got_light, want_light = (read_light(w / "light.json") for w in (ws, ref_ws))
    assert len(got_light.keys) == len(want_light.keys)
    assert np.allclose(got_light.sh, want_light.sh, atol=0.02)
    print("seconds of the run after the kill at each stage:", {k: round(v, 1) for k, v in rerun_s.items()})


def _registered(ws) -> list[str]:
    from occlusar.sfm.colmap_adapter import read_model

    return sorted(
        im.name for im in read_model(ws / stages(ws)["alignment"]["outputs"]["sparse"], points=False).images.values()
    )
