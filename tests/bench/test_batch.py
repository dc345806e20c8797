"""Batch runs: job file validation, continuing past a failing job, state file, resume; report rendering."""

import json

import pytest

from occlusar.bench.batch import read_jobs, run_batch
from occlusar.bench.jobs import Job
from occlusar.bench.report import markdown_table, write_html
from occlusar.bench.runner import run_cli
from occlusar.errors import InputError


@pytest.mark.parametrize(
    "text",
    [
        "jobs: [",
        "jobs: []",
        "jobs:\n  - {name: a}\n",
        "jobs:\n  - {name: a, kind: photos}\n  - {name: a, kind: rgbd}\n",
        "jobs:\n  - {name: a, kind: nope}\n",
        "jobs:\n  - {name: a, kind: rgbd, colour: red}\n",
        # steps are checked against the kind: unknown, or one the kind cannot run
        "jobs:\n  - {name: a, kind: photos, steps: [reconstruct, trakc]}\n",
        "jobs:\n  - {name: a, kind: photos, steps: [reconstruct, track]}\n",
        "jobs:\n  - {name: a, kind: rgbd, steps: [composite]}\n",
        # gates: unknown name, non-numeric limit, wrong type
        "jobs:\n  - {name: a, kind: rgbd, gates: {min_iuo: 0.9}}\n",
        "jobs:\n  - {name: a, kind: rgbd, gates: {max_ate_cm: low}}\n",
        "jobs:\n  - {name: a, kind: rgbd, gates: [max_ate_cm]}\n",
    ],
)
def test_read_jobs_rejects_bad_files(tmp_path, text):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(InputError):
        read_jobs(bad)


def test_read_jobs_rejects_a_missing_file(tmp_path):
    with pytest.raises(InputError):
        read_jobs(tmp_path / "missing.yaml")


def test_missing_command_is_recorded_not_raised(tmp_path):
    out = run_cli(["no-such-command"], tmp_path / "x.log")
    assert out.status == "missing" and "does not exist" in out.error


def _jobs_file(tmp_path):
    (tmp_path / "empty").mkdir()
    f = tmp_path / "jobs.yaml"
    f.write_text(
        "out: results\njobs:\n"
        "  - {name: broken, kind: photos, dataset: empty, steps: [reconstruct]}\n"
        "  - {name: nothing_to_do, kind: photos, dataset: empty, steps: [bare]}\n"
    )
    return f


def test_batch_continues_past_failure_and_resumes(tmp_path):
    jobs, doc = read_jobs(_jobs_file(tmp_path))
    out = tmp_path / "results"
    state = run_batch(jobs, out)
    assert state["broken"]["status"] == "failed" and "reconstruct" in state["broken"]["error"]
    assert state["nothing_to_do"]["status"] == "done"  # bare skips: no workspace images
    res = json.loads((out / "broken.json").read_text())
    assert res["steps"]["reconstruct"]["status"] == "failed" and res["steps"]["reconstruct"]["rc"] != 0
    saved = json.loads((out / "batch_state.json").read_text())
    assert saved["broken"]["status"] == "failed"
    # resume: the done job is skipped, the failed one runs again
    state = run_batch(jobs, out)
    assert state["nothing_to_do"].get("skipped_this_run") and not state["broken"].get("skipped_this_run")


def test_batch_cli_exit_code_and_report(tmp_path, cli):
    f = _jobs_file(tmp_path)
    p = cli.process("batch", f)
    assert p.returncode != 0
    assert "1 of 2 jobs failed: broken" in p.stderr and "Traceback" not in p.stderr
    assert (tmp_path / "results" / "report.html").exists()
    assert "| broken |" in p.stdout


def test_table_and_report_show_the_json_numbers(tmp_path):
    r = {
        "name": "synthetic",
        "status": "done",
        "steps": {"track": {"status": "ok", "wall_s": 3.0, "peak_rss_mb": 512.0}},
        "sfm": {"registered": 23, "mean_reprojection_error_px": 0.4567},
        "scene": {"photos": 24},
        "cameras": {
            "median_rotation_error_deg": 0.0321,
            "median_center_error_rel": 0.0045,
            "per_item": {"a": {"rotation_error_deg": 0.1, "center_error_m": 0.01}},
        },
        "tracking": {
            "frames": 4,
            "lost": 1,
            "median_rotation_error_deg": 0.2,
            "median_center_error_m": 0.012,
            "rotation_error_deg_per_frame": [0.1, None, 0.2, 0.3],
            "center_error_m_per_frame": [0.01, None, 0.012, 0.02],
        },
        "occlusion": {"composite": {"pooled_iou": 0.9312, "boundary_iou": 0.71, "iou_per_frame": [0.9, 0.95]}},
        "speed": {"sfm_over_bare": 1.234},
        "stage_times_s": {"features": 1.0, "mapping": 2.0},
    }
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


def test_scene_job_without_rgbd_cannot_fuse(tmp_path):
    (tmp_path / "scene" / "photos").mkdir(parents=True)
    with pytest.raises(InputError, match="no rgbd"):
        Job("s", "scene", str(tmp_path / "scene"), steps=["reconstruct", "fuse"])
    assert "fuse" not in Job("s", "scene", str(tmp_path / "scene")).steps
    (tmp_path / "scene" / "rgbd").mkdir()
    assert "fuse" in Job("s", "scene", str(tmp_path / "scene")).steps


def test_gates_pass_fail_and_unmeasured():
    from occlusar.bench.jobs import apply_gates

    job = Job("g", "synthetic", gates={"min_registered": 20, "min_iou": 0.95, "max_ate_cm": 1.0, "max_track_lost": 2})
    r = {
        "run_status": "done",
        "sfm": {"registered": 20},
        "occlusion": {"composite": {"pooled_iou": 0.93}},
        "rgbd": {"ate_rmse_m": 0.004},
        "tracking": {"lost": None},
    }
    apply_gates(job, r)
    assert r["gates"]["min_registered"]["ok"] and r["gates"]["max_ate_cm"]["ok"]
    assert abs(r["gates"]["max_ate_cm"]["value"] - 0.4) < 1e-9  # in the gate's unit (cm)
    assert not r["gates"]["min_iou"]["ok"] and not r["gates"]["max_track_lost"]["ok"]
    assert r["failed_gates"] == ["min_iou: 0.93 < 0.95", "max_track_lost: not measured"]
    assert r["status"] == "failed"
    assert "min_iou: 0.93 < 0.95" in markdown_table([{"name": "g", **r}])
    job.gates = {"min_registered": 20.0}
    assert apply_gates(job, r)["status"] == "done"


def test_raised_gate_fails_a_done_job_on_resume_without_rerunning(tmp_path):
    """A done job is not rerun when only a limit changes; its gates are checked again on the stored result."""
    (tmp_path / "empty").mkdir()
    f = tmp_path / "jobs.yaml"
    f.write_text("jobs:\n  - {name: j, kind: photos, dataset: empty, steps: [bare], gates: {}}\n")
    out = tmp_path / "results"
    jobs, _ = read_jobs(f)
    assert run_batch(jobs, out)["j"]["status"] == "done"
    res = json.loads((out / "j.json").read_text())
    res["sfm"] = {"registered": 3}
    (out / "j.json").write_text(json.dumps(res))
    f.write_text("jobs:\n  - {name: j, kind: photos, dataset: empty, steps: [bare], gates: {min_registered: 4}}\n")
    jobs, _ = read_jobs(f)
    state = run_batch(jobs, out)
    assert state["j"]["skipped_this_run"] and state["j"]["status"] == "failed"
    assert "min_registered: 3 < 4" in state["j"]["error"]
    assert json.loads((out / "j.json").read_text())["sfm"] == {"registered": 3}  # not rerun


def test_micmac_centres_and_agreement(tmp_path):
    import numpy as np

    from occlusar.bench.micmac import centre_agreement, read_micmac_centres

    ref = {"a.JPG": [0.0, 0, 0], "b.JPG": [1.0, 0, 0], "c.JPG": [0.0, 2, 0], "d.JPG": [0.0, 0, 3]}
    for n, c in ref.items():
        (tmp_path / f"Orientation-{n}.xml").write_text(
            "<?xml version='1.0' ?><ExportAPERO><OrientationConique><Externe>"
            f"<Centre>{c[0]} {c[1]} {c[2]}</Centre></Externe></OrientationConique></ExportAPERO>"
        )
    got = read_micmac_centres(tmp_path)
    assert sorted(got) == sorted(ref) and np.allclose(got["d.JPG"], [0, 0, 3])
    # an estimate in another similarity frame agrees exactly; moving one centre shows up in the residuals
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    est = {n: 0.5 * R @ np.array(c) + [3, 4, 5] for n, c in ref.items()}
    a = centre_agreement(est, got)
    assert a["n_matched"] == 4 and a["rms_m"] < 1e-9 and abs(a["scale"] - 2.0) < 1e-9
    est["d.JPG"] = est["d.JPG"] + [0.05, 0, 0]
    assert centre_agreement(est, got)["max_m"] > 0.01
    assert "error" in centre_agreement({"a.JPG": np.zeros(3)}, got)
    (tmp_path / "Orientation-e.JPG.xml").write_text("<ExportAPERO>")
    with pytest.raises(InputError):
        read_micmac_centres(tmp_path)


def test_failure_reason_skips_native_library_reports(tmp_path):
    from occlusar.bench.runner import _last_error_line

    log = tmp_path / "fuse.log"
    log.write_text(
        "fuse\n  frames  40 tracked of 40\n  scene mesh  ws/mesh/scene.ply\n"
        "[Open3D INFO] Memory Statistics: (Device) (#Malloc) (#Free)\n[Open3D INFO] -------\n"
        "\x1b[1;33m[Open3D WARNING] CPU:0: 568 560 --> 8 with 410624000 total bytes\x1b[0;m\n"
    )
    assert _last_error_line(log, 1) == "exit code 1 after: scene mesh  ws/mesh/scene.ply"
    log.write_text("progress\nerror: no readable images in x\n[Open3D INFO] bye\n")
    assert _last_error_line(log, 2) == "error: no readable images in x"


def test_scene_job_on_a_folder_without_truth_fails_with_the_reason(tmp_path):
    from occlusar.bench.jobs import run_job

    (tmp_path / "not_a_scene").mkdir()
    r = run_job(
        Job("s", "scene", str(tmp_path / "not_a_scene"), steps=["reconstruct"], gates={"min_registered": 1}),
        tmp_path / "out",
    )
    assert r["status"] == "failed" and r["failed_steps"] == ["read_truth"]
    assert "not a synthetic scene folder" in r["steps"]["read_truth"]["error"]
    assert r["failed_gates"] == ["min_registered: not measured"]
