"""`occlusar bench`: the standard benchmark (synthetic scene + shared real sets), table and report.html."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("bench")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=Path("bench_results"),
    show_default=True,
    help="Folder for <dataset>.json, summary.md, report.html and the runs' workspaces.",
)
@click.option("--only", multiple=True, help="Run only this dataset (repeatable): synthetic, sceaux_castle, ...")
@click.option("--quick", is_flag=True, help="Smaller synthetic scene and 150 TUM frames.")
@click.option("--force", is_flag=True, help="Rerun datasets already done in --out.")
def command(out, only, quick, force):
    """Run the pipeline on the benchmark datasets and score every stage against ground truth."""
    from ..bench.run import bench
    from ..errors import OcclusarError

    results = bench(
        out,
        list(only) or None,
        quick,
        force,
        "occlusar bench " + f"--out {out}" + "".join(f" --only {o}" for o in only) + (" --quick" if quick else ""),
    )
    failed = [r["name"] for r in results if r.get("status") != "done"]
    if failed:
        raise OcclusarError(f"{len(failed)} of {len(results)} datasets had failing steps: {', '.join(failed)}")
