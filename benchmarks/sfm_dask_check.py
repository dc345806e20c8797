"""`occlusar reconstruct --until sfm` of PHOTOS locally (twice: the control) and with --executor dask (a
LocalCluster of 2 worker processes: features in chunks); compares the feature databases table by table and the
models (registered photos, points, camera centres), and prints the wall times.

    python benchmarks/sfm_dask_check.py data/sample_scene/photos OUT
"""

import pathlib
import sqlite3
import subprocess
import sys
import time

import numpy as np


def tables(db):
    con = sqlite3.connect(str(db))
    t = {
        n: sorted(con.execute(f"SELECT * FROM {n}").fetchall())
        for n in ("cameras", "images", "rigs", "frames", "frame_data", "pose_priors", "keypoints", "descriptors")
    }
    con.close()
    return t


def centres(ws):
    from occlusar.sfm import colmap_adapter

    m = colmap_adapter.read_model(ws / "sparse")
    return {im.name: -im.cam_from_world[:3, :3].T @ im.cam_from_world[:3, 3] for im in m.images.values()}, len(
        m.point_ids
    )


def run(photos, ws, extra):
    t0 = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "occlusar",
            "reconstruct",
            str(photos),
            "-w",
            str(ws),
            "--until",
            "sfm",
            "--frame",
            "none",
        ]
        + extra,
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - t0


if __name__ == "__main__":
    import distributed

    photos, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as c:
        walls = {
            "local_a": run(photos, out / "local_a", []),
            "local_b": run(photos, out / "local_b", []),
            "dask": run(photos, out / "dask", ["--executor", "dask", "--scheduler", c.scheduler_address]),
        }
    ref = tables(out / "local_a" / "database.db")
    for k in ("local_b", "dask"):
        t = tables(out / k / "database.db")
        print(k, "database equal to local_a:", {n: t[n] == ref[n] for n in t})
    ca, pa = centres(out / "local_a")
    for k in ("local_b", "dask"):
        cb, pb = centres(out / k)
        d = max(np.linalg.norm(ca[n] - cb[n]) for n in ca) if set(ca) == set(cb) else float("nan")
        print(k, f"registered {len(cb)} vs {len(ca)}, points {pb} vs {pa}, max centre difference {d:.3g}")
    print("wall s", {k: round(v, 1) for k, v in walls.items()})
