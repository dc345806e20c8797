import json

import pytest

from occlusar.atomic import atomic_path
from occlusar.errors import InputError
from occlusar.workspace import Workspace


def test_stage_skip_and_rerun(tmp_path):
    ws = Workspace(tmp_path / "ws")
    cfg, inputs = {"a": 1}, {"photos": "abc"}
    assert not ws.is_done("features", cfg, inputs)
    t0 = ws.begin("features", cfg, inputs)
    out = ws.root / "feat.txt"
    out.write_text("x")
    ws.finish("features", t0, {"file": out}, {"n": 3})
    ws2 = Workspace(tmp_path / "ws")
    assert ws2.is_done("features", cfg, inputs)
    assert ws2.stage("features").outputs == {"file": "feat.txt"}
    assert not ws2.is_done("features", {"a": 2}, inputs)
    assert not ws2.is_done("features", cfg, {"photos": "other"})
    out.unlink()
    assert not ws2.is_done("features", cfg, inputs)


def test_killed_stage_is_not_done(tmp_path):
    ws = Workspace(tmp_path)
    ws.begin("mapping", {}, {})
    assert json.loads(ws.manifest_path.read_text())["stages"]["mapping"]["status"] == "running"
    assert not Workspace(tmp_path).is_done("mapping", {}, {})


def test_other_source_is_refused(tmp_path):
    ws = Workspace(tmp_path)
    ws.bind_source("photos", tmp_path / "a", "f1")
    ws.bind_source("photos", tmp_path / "a", "f1")
    with pytest.raises(InputError, match="belongs to another"):
        ws.bind_source("photos", tmp_path / "b", "f2")
    ws.bind_source("photos", tmp_path / "b", "f2", force=True)


def test_atomic_path_keeps_old_on_failure(tmp_path):
    p = tmp_path / "out.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError
    assert p.read_text() == "old"
    assert list(tmp_path.iterdir()) == [p]
    with atomic_path(p) as tmp:
        tmp.write_text("new")
    assert p.read_text() == "new"


def test_require_names_the_missing_stage(tmp_path):
    ws = Workspace(tmp_path)
    with pytest.raises(InputError, match="run the depth filter stage before meshing"):
        ws.require("depth_filter", "meshing")
    t0 = ws.begin("depth_filter", {}, {})
    with pytest.raises(InputError):
        ws.require("depth_filter")  # running, not done
    ws.finish("depth_filter", t0, {})
    assert ws.require("depth_filter").status == "done"
