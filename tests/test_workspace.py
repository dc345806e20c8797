import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from occlusar.atomic import atomic_path, tmp_sibling
from occlusar.errors import InputError, StageFailed
from occlusar.workspace import Workspace


def _run(ws, name, cfg, inputs, out, force=False, fail=None):
    """A stage body in the shape every stage has; returns (skipped, record)."""
    with ws.run_stage(name, cfg, inputs, force=force) as st:
        if st.skipped:
            return True, st.record
        if fail:
            raise fail
        with atomic_path(out) as tmp:
            tmp.write_text("x")
        st.outputs = {"file": out}
        st.stats = {"n": 3}
    return False, st.record


def test_stage_skip_and_rerun(tmp_path):
    ws = Workspace(tmp_path / "ws")
    cfg, inputs, out = {"a": 1}, {"photos": "abc"}, tmp_path / "ws" / "feat.txt"
    skipped, rec = _run(ws, "features", cfg, inputs, out)
    assert not skipped and rec.status == "done" and rec.stats == {"n": 3} and rec.outputs == {"file": "feat.txt"}
    ws2 = Workspace(tmp_path / "ws")
    skipped, rec = _run(ws2, "features", cfg, inputs, out)
    assert skipped and rec.stats == {"n": 3}
    assert ws2.output("features", "file") == out
    assert not _run(ws2, "features", {"a": 2}, inputs, out)[0]
    assert not _run(ws2, "features", {"a": 2}, {"photos": "other"}, out)[0]
    assert not _run(ws2, "features", {"a": 2}, {"photos": "other"}, out, force=True)[0]
    out.unlink()
    assert not _run(ws2, "features", {"a": 2}, {"photos": "other"}, out)[0]


def test_failing_stage_is_recorded_and_rerun(tmp_path):
    ws = Workspace(tmp_path)
    out = tmp_path / "f.txt"
    with pytest.raises(StageFailed):
        _run(ws, "matching", {}, {}, out, fail=StageFailed("no pairs\nsecond line"))
    rec = Workspace(tmp_path).stage("matching")
    assert rec.status == "failed" and rec.error == "StageFailed: no pairs"
    with pytest.raises(ZeroDivisionError):
        _run(ws, "matching", {}, {}, out, fail=ZeroDivisionError("division by zero"))
    assert Workspace(tmp_path).stage("matching").error == "ZeroDivisionError: division by zero"
    skipped, rec = _run(Workspace(tmp_path), "matching", {}, {}, out)
    assert not skipped and rec.status == "done" and out.exists()


def test_killed_stage_is_not_done(tmp_path):
    ws = Workspace(tmp_path)
    held = ws.run_stage("mapping", {}, {})
    held.__enter__()  # the body runs; the process dies here (held: no clean-up runs)
    assert json.loads(ws.manifest_path.read_text())["stages"]["mapping"]["status"] == "running"
    with Workspace(tmp_path).run_stage("mapping", {}, {}) as st:
        assert not st.skipped


def test_records_of_other_processes_are_kept(tmp_path):
    """A reader recording its own stage merges into the manifest instead of overwriting a writer's records."""
    writer, reader = Workspace(tmp_path), Workspace(tmp_path)  # both loaded the empty manifest
    _run(writer, "mesh", {}, {}, tmp_path / "mesh.txt")
    _run(reader, "composite", {}, {}, tmp_path / "c.txt")
    stages = json.loads((tmp_path / "manifest.json").read_text())["stages"]
    assert stages["mesh"]["status"] == "done" and stages["composite"]["status"] == "done"


def test_other_source_is_refused(tmp_path):
    ws = Workspace(tmp_path)
    ws.bind_source("photos", tmp_path / "a", "f1")
    ws.bind_source("photos", tmp_path / "a", "f1")
    with pytest.raises(InputError, match="belongs to another"):
        ws.bind_source("photos", tmp_path / "b", "f2")
    ws.bind_source("photos", tmp_path / "b", "f2", force=True)


def test_require_names_the_missing_stage(tmp_path):
    ws = Workspace(tmp_path)
    with pytest.raises(InputError, match="run the depth filter stage before meshing"):
        ws.require("depth_filter", "meshing")
    with pytest.raises(InputError):
        with ws.run_stage("depth_filter", {}, {}):
            ws.require("depth_filter")  # running, not done
    with ws.run_stage("depth_filter", {}, {}):
        pass
    assert ws.require("depth_filter").status == "done"


def test_declared_upstream_is_required_and_its_fingerprint_recorded(tmp_path):
    ws = Workspace(tmp_path)
    with pytest.raises(InputError, match=r"^run the depth filter stage before the mesh stage \(workspace "):
        with ws.run_stage("mesh", {}, upstream=("depth_filter",)):
            pass
    assert ws.stage("mesh") is None  # refused before anything was recorded
    _run(ws, "depth_filter", {"q": 1}, {}, tmp_path / "d.txt")
    with ws.run_stage("mesh", {}, {"extra": "e"}, upstream={"filtered": "depth_filter"}) as st:
        assert st.upstream["filtered"].status == "done"
    assert ws.stage("mesh").inputs == {"filtered": ws.stage("depth_filter").fingerprint, "extra": "e"}
    with ws.run_stage("mesh", {}, {"extra": "e"}, upstream={"filtered": "depth_filter"}) as st:
        assert st.skipped
    _run(ws, "depth_filter", {"q": 2}, {}, tmp_path / "d.txt")  # upstream rerun with other options
    with ws.run_stage("mesh", {}, {"extra": "e"}, upstream={"filtered": "depth_filter"}) as st:
        assert not st.skipped


def test_a_missing_sfm_stage_is_one_line_not_an_attribute_error(tmp_path):
    from occlusar.sfm.cameras import CameraInitConfig, run_camera_init

    with pytest.raises(InputError, match="run the image import stage before the camera init stage"):
        run_camera_init(Workspace(tmp_path), CameraInitConfig(), imported=None)


_HOLDER = textwrap.dedent("""
    import sys, time
    from occlusar.workspace import Workspace
    with Workspace(sys.argv[1]).write_lock("reconstruct"):
        print("locked", flush=True)
        time.sleep(60)
""")


def _hold_lock(root):
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(root)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "locked"
    return p


def test_second_writer_is_refused_with_one_line(tmp_path):
    holder = _hold_lock(tmp_path)
    try:
        with pytest.raises(InputError) as e:
            with Workspace(tmp_path).write_lock("fuse"):
                pass
        msg = str(e.value)
        assert "\n" not in msg
        assert f"is being written by occlusar reconstruct (pid {holder.pid}, since " in msg
    finally:
        holder.kill()
        holder.wait()


def test_lock_of_a_killed_holder_is_taken_over_and_temporaries_cleaned(tmp_path):
    ws = Workspace(tmp_path)
    holder = _hold_lock(tmp_path)
    # what a run killed mid-write leaves: a temporary file and a temporary folder named by its pid
    left_file = (tmp_path / "depth_filtered").joinpath(f".tmp-{holder.pid}-0123abcd-a.npz")
    left_file.parent.mkdir()
    left_file.write_bytes(b"")
    left_dir = tmp_path / f".tmp-{holder.pid}-89abcdef-images"
    (left_dir / "sub").mkdir(parents=True)
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    mine = tmp_sibling(tmp_path / "cache.ply")  # a live process's temporary (e.g. a reader's cache) is kept
    mine.write_text("in progress")
    with ws.write_lock("reconstruct"):
        assert not left_file.exists() and not left_dir.exists()
        assert mine.exists()
        with ws.write_lock("reconstruct"):  # re-entrant in one process
            pass
        assert json.loads(ws.lock_path.read_text())["pid"] == os.getpid()
    with ws.write_lock("reconstruct"):  # released on exit
        pass
