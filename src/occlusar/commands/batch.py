"""`occlusar batch JOBS.yaml`: run many datasets unattended, resume a half-done batch, report outcomes."""

from __future__ import annotations

import time
from pathlib import Path

import click

from ..console import summary
from ..executors import EXECUTORS, Executor, ExecutorConfig


@click.command("batch")
@click.argument("jobs_file", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="Output folder (default: `out:` in the file, else batch_results next to it).",
)
@click.option("--force", is_flag=True, help="Rerun jobs already done.")
@click.option(
    "--executor",
    type=click.Choice(EXECUTORS),
    default="local",
    show_default=True,
    help="Where the jobs run, one task per job: local (--workers processes) or dask (--scheduler; OUT and "
    "the datasets on the workers' shared filesystem, at the same paths).",
)
@click.option(
    "--workers",
    type=click.IntRange(0),
    default=1,
    show_default=True,
    help="Local executor: jobs at a time (1: one after the other, here; 0: one per core).",
)
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT", help="Dask scheduler address (--executor dask).")
def command(jobs_file, out, force, executor, workers, scheduler):
    """Run the jobs of JOBS_FILE (YAML; format: occlusar.bench.batch); exit non-zero if a step or a gate failed."""
    from ..bench.batch import load_results, read_jobs, run_batch
    from ..bench.jobs import derive_speed
    from ..bench.report import markdown_table, write_html, write_summary
    from ..errors import OcclusarError

    jobs, doc = read_jobs(jobs_file)
    out = Path(out or (Path(jobs_file).parent / doc.get("out", "batch_results")))
    t0 = time.perf_counter()
    with Executor(ExecutorConfig(executor, workers, scheduler)) as ex:
        state = run_batch(jobs, out, force=force, executor=ex)
    results = [derive_speed(r) for r in load_results(jobs, out)]
    cmd = f"occlusar batch {jobs_file} --out {out}"
    write_summary(results, out, cmd)
    report = write_html(results, out, cmd)
    click.echo(markdown_table(results))
    rows = []
    for j in jobs:
        rec = state.get(j.name, {})
        text = rec.get("status", "?") + (" (steps done before, skipped)" if rec.get("skipped_this_run") else "")
        rows.append((j.name, text + (f": {rec['error']}" if rec.get("error") else "")))
    summary("batch", rows + [("time", f"{time.perf_counter() - t0:.0f} s"), ("report", str(report))])
    failed = [j.name for j in jobs if state.get(j.name, {}).get("status") != "done"]
    if failed:
        raise OcclusarError(
            f"{len(failed)} of {len(jobs)} jobs failed: {', '.join(failed)} (state: {out / 'batch_state.json'})"
        )
