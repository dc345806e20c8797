"""`python -m occlusar.bench.run --out DIR` (what `make bench` runs): the standard benchmark.

Jobs: one synthetic scene (always), plus the shared real sets when ../shared/datasets is present:
sceaux_castle and temple_sparse_ring (photos), tum_fr1_rpy (RGB-D). Writes DIR/<dataset>.json,
DIR/summary.md (printed) and DIR/report.html, and resumes a half-done run (see occlusar.bench.batch).
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path

from ..atomic import write_json
from ..errors import InputError
from .batch import load_results, run_batch
from .jobs import Job, derive_speed
from .report import markdown_table, write_html, write_summary

SHARED = Path(__file__).resolve().parents[4] / "shared" / "datasets"


def default_jobs(shared: Path = SHARED, quick: bool = False) -> list[Job]:
    """The benchmark's job list: the synthetic scene and whichever shared sets exist."""
    opts = (
        {"seed": 0, "photos": 12, "frames": 30, "width": 480, "height": 360}
        if quick
        else {"seed": 0, "photos": 24, "frames": 90, "fuse_timeout_s": 300}
    )
    jobs = [Job("synthetic", "synthetic", options=opts)]
    if (shared / "sceaux_castle").is_dir():
        jobs.append(Job("sceaux_castle", "photos", str(shared / "sceaux_castle"), options={"max_image_size": 1416}))
    if (shared / "temple_sparse_ring").is_dir():
        jobs.append(Job("temple_sparse_ring", "photos", str(shared / "temple_sparse_ring")))
    if (shared / "tum_fr1_rpy").is_dir():
        jobs.append(
            Job("tum_fr1_rpy", "rgbd", str(shared / "tum_fr1_rpy"), options={"max_frames": 150} if quick else {})
        )
    return jobs


def bench(
    out: Path, only: list[str] | None = None, quick: bool = False, force: bool = False, command: str = ""
) -> list[dict]:
    """Run (or resume) the benchmark into `out`; print the table; write summary.md and report.html."""
    available = default_jobs(quick=quick)
    unknown = sorted(set(only or ()) - {j.name for j in available})
    if unknown:  # before anything is written to `out`
        raise InputError(
            f"--only {', '.join(unknown)}: no such dataset here (available: {', '.join(j.name for j in available)})"
        )
    jobs = [j for j in available if not only or j.name in only]
    run_batch(jobs, out, force=force)
    results = [derive_speed(r) for r in load_results(jobs, out)]
    for r in results:
        if (out / f"{r['name']}.json").exists():
            write_json(out / f"{r['name']}.json", r)
    write_summary(results, out, command)
    write_html(results, out, command)
    print(markdown_table(results))
    print(f"\nresults: {out}/summary.md, {out}/report.html, {out}/<dataset>.json")
    return results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("bench_results"))
    ap.add_argument("--only", nargs="*", help="dataset names to run (default: all available)")
    ap.add_argument("--quick", action="store_true", help="smaller synthetic scene, 150 TUM frames")
    ap.add_argument("--force", action="store_true", help="rerun jobs that are already done")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("occlusar").setLevel(logging.INFO)
    cmd = "python -m occlusar.bench.run " + " ".join(map(shlex.quote, argv if argv is not None else sys.argv[1:]))
    results = bench(args.out, args.only, args.quick, args.force, cmd)
    return 0 if all(r.get("status") == "done" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
