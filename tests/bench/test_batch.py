"""Batch runs: job file validation, continuing past a failing job, state file, resume; report rendering."""

import json
import subprocess
import sys

import pytest

from occlusar.bench.batch import read_jobs, run_batch
from occlusar.bench.jobs import Job
from occlusar.bench.report import markdown_table, write_html
from occlusar.bench.runner import run_cli
from occlusar.errors import InputError


def test_read_jobs_rejects_bad_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    for text in ("jobs: [", "jobs: []", "jobs:\n  - {name: a}\n", "jobs:\n  - {name: a, kind: photos}\n  - {name: a, kind: rgbd}\n",
                 "jobs:\n  - {name: a, kind: nope}\n", "jobs:\n  - {name: a, kind: rgbd, colour: red}\n"):
        bad.write_text(text)
        with pytest.raises(InputError):
            read_jobs(bad)
    with pytest.raises(InputError):
        read_jobs(tmp_path / "missing.yaml")


def test_missing_command_is_recorded_not_raised(tmp_path):
    out = run_cli(["no-such-command"], tmp_path / "x.log")
    assert out.status == "missing" and "does not exist" in out.error


def _jobs_file(tmp_path):
    (tmp_path / "empty").mkdir()
    f = tmp_path / "jobs.yaml"
    f.write_text("out: results\njobs:\n"
                 "  - {name: broken, kind: photos, dataset: empty, steps: [reconstruct]}\n"
                 "  - {name: nothing_to_do, kind: rgbd, dataset: empty, steps: [none]}\n")
    return f


def test_batch_continues_past_failure_and_resumes(tmp_path):
    jobs, doc = read_jobs(_jobs_file(tmp_path))
    out = tmp_path / "results"
    state = run_batch(jobs, out)
    assert state["broken"]["status"] == "failed" and "reconstruct" in state["broken"]["error"]
    assert state["nothing_to_do"]["status"] == "done"
    res = json.loads((out / "broken.json").read_text())
    assert res["steps"]["reconstruct"]["status"] == "failed" and res["steps"]["reconstruct"]["rc"] != 0
    saved = json.loads((out / "batch_state.json").read_text())
    assert saved["broken"]["status"] == "failed"
    # resume: the done job is skipped, the failed one runs again
    state = run_batch(jobs, out)
    assert state["nothing_to_do"].get("skipped_this_run") and not state["broken"].get("skipped_this_run")


def test_batch_cli_exit_code_and_report(tmp_path):
    f = _jobs_file(tmp_path)
    p = subprocess.run([sys.executable, "-m", "occlusar", "batch", str(f)], capture_output=True, text=True)
    assert p.returncode != 0
    assert "1 of 2 jobs failed: broken" in p.stderr and "Traceback" not in p.stderr
    assert (tmp_path / "results" / "report.html").exists()
    assert "| broken |" in p.stdout


def test_table_and_report_show_the_json_numbers(tmp_path):
    r = {"name": "synthetic", "status": "done", "steps": {"track": {"status": "ok", "wall_s": 3.0, "peak_rss_mb": 512.0}},
         "sfm": {"registered": 23, "mean_reprojection_error_px": 0.4567}, "scene": {"photos": 24},
         "cameras": {"median_rotation_error_deg": 0.0321, "median_center_error_rel": 0.0045,
                     "per_item": {"a": {"rotation_error_deg": 0.1, "center_error_m": 0.01}}},
         "tracking": {"frames": 4, "lost": 1, "median_rotation_error_deg": 0.2, "median_center_error_m": 0.012,
                      "rotation_error_deg_per_frame": [0.1, None, 0.2, 0.3],
                      "center_error_m_per_frame": [0.01, None, 0.012, 0.02]},
         "occlusion": {"composite": {"pooled_iou": 0.9312, "boundary_iou": 0.71, "iou_per_frame": [0.9, 0.95]}},
         "speed": {"sfm_over_bare": 1.234}, "stage_times_s": {"features": 1.0, "mapping": 2.0}}
    table = markdown_table([r])
    for text in ("23/24", "0.457", "0.032", "0.45", "1/4", "1.20", "0.931", "0.710", "1.23", "512"):
        assert text in table, text
    html = write_html([r], tmp_path, "test").read_text()
    assert "0.931" in html and "synthetic.json" in html
    assert (tmp_path / "figures" / "synthetic_tracking.png").exists()
    assert (tmp_path / "figures" / "synthetic_times.png").exists()


def test_unknown_kind_is_an_input_error():
    with pytest.raises(InputError):
        Job("x", "video")
