"""Unattended batch runs: a YAML list of jobs, a state file, resume, and one outcome per job.

JOBS.yaml::

    out: batch_results            # optional; --out overrides it
    jobs:
      - name: synth_rich          # unique; names the job's folder and OUT/<name>.json
        kind: synthetic           # synthetic | scene | photos | rgbd (occlusar.bench.jobs)
        options: {seed: 0, photos: 20, frames: 60}
        gates: {min_registered: 20, min_iou: 0.9}     # occlusar.bench.gates: limits that fail the job
      - name: sample
        kind: scene
        dataset: sample_scene     # paths are relative to the jobs file
        steps: [reconstruct, track, composite]
      - name: temple
        kind: photos
        dataset: ../shared/datasets/temple_sparse_ring
        steps: [reconstruct, bare]
      - {name: tum_rpy, kind: rgbd, dataset: ../shared/datasets/tum_fr1_rpy, options: {max_frames: 300}}

The state file (OUT/batch_state.json) records each job's status (running / done / failed: a step or a
gate failed), whether its steps all ran (`run_status`), its spec and wall time. A rerun skips jobs whose
steps ran with the same spec (gates are not part of it) and checks their gates again on the stored
result, so a killed batch resumes where it stopped and a changed limit needs no rerun. One failing job
never stops the others.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

from ..atomic import write_json
from ..errors import InputError
from ..executors import Executor, ExecutorConfig
from ..workspace import digest
from .jobs import Job, apply_gates, run_job

log = logging.getLogger(__name__)


def read_jobs(path: Path) -> tuple[list[Job], dict]:
    """Parse JOBS.yaml into Jobs (paths relative to the file); one-line InputError on a bad file."""
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise InputError(f"cannot read jobs file {path}: {e.strerror}") from e
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise InputError(f"jobs file {path} is not valid YAML: {str(e).splitlines()[0]}") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), list) or not doc["jobs"]:
        raise InputError(f"jobs file {path} needs a non-empty list `jobs:`")
    jobs, seen = [], set()
    for i, j in enumerate(doc["jobs"]):
        if not isinstance(j, dict) or "name" not in j or "kind" not in j:
            raise InputError(f"{path}: job {i + 1} needs at least `name` and `kind`")
        name = j["name"]
        if not isinstance(name, (str, int)) or isinstance(name, bool) or not _plain_name(str(name)):
            raise InputError(
                f"{path}: job {i + 1}: `name` must be a plain file name (no / or ..), got {repr(name)[:60]}"
            )
        unknown = set(j) - {"name", "kind", "dataset", "steps", "options", "gates"}
        if unknown:
            raise InputError(f"{path}: job {name}: unknown keys {sorted(map(str, unknown))}")
        name = str(name)
        if name in seen:
            raise InputError(f"{path}: job name {name!r} appears twice")
        seen.add(name)
        ds = str(j.get("dataset", ""))
        if "\x00" in ds:
            raise InputError(f"{path}: job {name}: `dataset` holds a NUL character")
        if ds and not Path(ds).is_absolute():
            ds = str((path.parent / ds).resolve())
        if j["kind"] != "synthetic" and not Path(ds).exists():
            log.warning("job %s: dataset %s does not exist (the job will fail)", j["name"], ds)
        for key, typ in (("steps", list), ("options", dict), ("gates", dict)):
            if j.get(key) is not None and not isinstance(j[key], typ):
                raise InputError(f"{path}: job {j['name']}: `{key}` must be a {'list' if typ is list else 'mapping'}")
        jobs.append(
            Job(
                str(j["name"]),
                str(j["kind"]),
                ds,
                list(j.get("steps") or []),
                dict(j.get("options") or {}),
                dict(j.get("gates") or {}),
            )
        )
    return jobs, doc


def _plain_name(name: str) -> bool:
    """A job's name names its folder and result file inside OUT: one path component, nothing above OUT, no
    control character (it is printed in one-line messages)."""
    return bool(name.strip()) and name not in (".", "..") and not any(c in "/\\" or not c.isprintable() for c in name)


def run_batch(jobs: list[Job], out_dir: Path, force: bool = False, executor: Executor | None = None) -> dict:
    """Run every job not already done (same spec) into out_dir; returns the state {name: record}.

    executor : where the jobs run, one task per job (default: one after the other in this process). With
    Dask, OUT must be on the workers' shared filesystem; the state file is written here as jobs finish.
    """
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    state_path = out_dir / "batch_state.json"
    state = _load_state(state_path)
    todo = {}
    for job in jobs:
        spec = job_spec(job)
        rec = state.get(job.name, {})
        result_path = out_dir / f"{job.name}.json"
        if not force and rec.get("run_status") == "done" and rec.get("spec") == spec and result_path.exists():
            log.info("job %s: done before, skipped (gates checked again)", job.name)
            res = apply_gates(job, json.loads(result_path.read_text()))
            write_json(result_path, res)
            state[job.name] = {
                **rec,
                "status": res["status"],
                "error": "; ".join(res["failed_gates"]),
                "skipped_this_run": True,
            }
            continue
        state[job.name] = {"status": "running", "spec": spec, "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        todo[job.name] = job
    write_json(state_path, state)

    def finished(name: str, rec: dict) -> None:
        state[name] = {**rec, "spec": job_spec(todo[name])}
        write_json(state_path, state)

    ex = executor or Executor(ExecutorConfig("local", workers=1))
    write_json(out_dir / ".batch_probe.json", {})  # lets Dask workers prove they see OUT
    ex.map(
        _job_task,
        list(todo),
        (todo, out_dir),
        desc="batch jobs",
        on_done=finished,
        workspace=None if ex.cfg.kind == "local" else out_dir / ".batch_probe.json",
    )
    return state


def _job_task(name: str, jobs: dict, out_dir: Path) -> dict:
    """Run one job; never raises (one broken job must not stop the batch): returns its state record."""
    t0 = time.perf_counter()
    try:
        res = run_job(jobs[name], out_dir)
        status, run_status = res["status"], res["run_status"]
        err = "; ".join([", ".join(res["failed_steps"])] * bool(res["failed_steps"]) + res["failed_gates"])
    except Exception as e:  # noqa: BLE001
        log.exception("job %s crashed", name)
        status, run_status, err = "failed", "failed", f"{e.__class__.__name__}: {e}"[:300]
    return {
        "status": status,
        "run_status": run_status,
        "error": err,
        "result": f"{name}.json",
        "wall_s": round(time.perf_counter() - t0, 1),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }


def job_spec(job: Job) -> str:
    """Digest of what a job runs (kind, dataset, steps, options); its gates are checked, not run."""
    spec = asdict(job)
    spec.pop("gates")
    return digest(spec)


def _load_state(path: Path) -> dict:
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        log.warning("batch state %s unreadable; starting over", path)
        return {}


def load_results(jobs: list[Job], out_dir: Path) -> list[dict]:
    """The result JSONs of these jobs that exist in out_dir, in job order."""
    out = []
    for j in jobs:
        p = Path(out_dir) / f"{j.name}.json"
        if p.exists():
            out.append(json.loads(p.read_text()))
        else:
            out.append({"name": j.name, "status": "failed", "failed_steps": ["(no result)"], "steps": {}})
    return out
