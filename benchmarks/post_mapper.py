"""The mapping stage's steps after COLMAP's mapper, timed on a finished model: the principal point test, the
distortion test and the final adjustment, as `sfm.mapping.run_mapping` chains them, with the principal point
test's adjustment with the point held handed on to the distortion test (`reuse`) and without (`again`: the
chain before that reuse), alternated.

    python benchmarks/post_mapper.py MODEL [--k1 K] [--rounds 3]
    python benchmarks/post_mapper.py WS/sparse --k1 -0.000318   # the 300-photo room as its mapper left it

MODEL is a COLMAP model folder (a workspace's `sparse`). A finished model's distortion is already 0 where the
stage dropped it, so the distortion test would stop at "all 0": `--k1` puts the mapper's own term back first
(the stage's stats hold it: `mapping.stats.distortion.cameras.*.extra_params`). Prints wall and CPU seconds
of each step and the final model's mean reprojection error per run.
"""

from __future__ import annotations

import argparse
import json
import os
import time

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm import distortion_select, intrinsics_refine
from occlusar.sfm.mapping import MappingConfig


def chain(model: str, k1: float | None, reuse: bool) -> dict:
    """One run of the three steps on a fresh copy of `model`: {step: (wall s, CPU s)}, error_px, the reasons."""
    pycolmap = colmap._pycolmap()
    rec = pycolmap.Reconstruction(model)
    if k1 is not None:
        for cam in rec.cameras.values():
            params = list(cam.params)
            params[list(cam.extra_params_idxs())[0]] = k1
            cam.params = params
    cfg, out = MappingConfig(), {}

    def timed(name, fn, *args, **kw):
        w, c = time.perf_counter(), time.process_time()
        res = fn(*args, **kw)
        out[name] = (round(time.perf_counter() - w, 2), round(time.process_time() - c, 2))
        return res

    w, c = time.perf_counter(), time.process_time()
    pp = timed("principal_point", intrinsics_refine.refine_principal_point, rec, cfg.refine_principal_point)
    refined = bool(pp.stats["refined"])
    handed = pp.fixed if reuse and pp.reconstruction is rec else None
    dist = timed(
        "distortion",
        distortion_select.select_distortion,
        pp.reconstruction,
        cfg.refine_distortion,
        refine_principal_point=refined,
        free_fit=handed,
    )
    final = timed(
        "final",
        intrinsics_refine.final_adjustment,
        dist.reconstruction,
        cfg.final_loss_noise,
        refine_principal_point=refined,
        zero_extra_params=not dist.stats["kept"],
    )
    out["all"] = (round(time.perf_counter() - w, 2), round(time.process_time() - c, 2))
    out["error_px"] = float(final.reconstruction.compute_mean_reprojection_error())
    out["reasons"] = [pp.stats["reason"], dist.stats["reason"]]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--k1", type=float, help="the camera's first distortion term set to this first")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    for i in range(args.rounds):
        for name, reuse in (("again", False), ("reuse", True)) if i % 2 == 0 else (("reuse", True), ("again", False)):
            with colmap.colmap_log(os.devnull):  # COLMAP's and Ceres' console output
                res = chain(args.model, args.k1, reuse)
            print(name, json.dumps(res), flush=True)


if __name__ == "__main__":
    main()
