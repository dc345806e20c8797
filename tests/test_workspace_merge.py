"""run_stage(merge_stats=...): lists that concurrent runs of one stage add to survive whichever finishes last."""

from occlusar.workspace import Workspace


def test_runs_at_once_keep_each_others_lists(tmp_path):
    a, b = Workspace(tmp_path / "ws"), Workspace(tmp_path / "ws")  # two processes' views of one workspace
    with a.run_stage("composite", {"v": "a"}, {}, merge_stats=("written",)) as ra:
        with b.run_stage("composite", {"v": "b"}, {}, merge_stats=("written",)) as rb:
            rb.stats = {"written": ["/out/b.mp4"]}
        # b finished first; a's done record, written over b's, keeps b's outputs after its own
        ra.stats = {"written": ["/out/a.mp4", "/out/old.mp4"]}
    rec = Workspace(tmp_path / "ws").stage("composite")
    assert rec.status == "done" and rec.config == {"v": "a"}
    assert rec.stats["written"] == ["/out/a.mp4", "/out/old.mp4", "/out/b.mp4"]


def test_without_merge_stats_the_last_record_wins(tmp_path):
    a, b = Workspace(tmp_path / "ws"), Workspace(tmp_path / "ws")
    with a.run_stage("s", {}, {}) as ra:
        with b.run_stage("s", {}, {}) as rb:
            rb.stats = {"written": ["b"]}
        ra.stats = {"written": ["a"]}
    assert Workspace(tmp_path / "ws").stage("s").stats["written"] == ["a"]


def test_a_failed_or_listless_record_on_disk_merges_nothing(tmp_path):
    ws = Workspace(tmp_path / "ws")
    ws._set_stage("s", {"status": "failed", "config": {}, "inputs": {}, "error": "x"})
    with ws.run_stage("s", {}, {}, merge_stats=("written",)) as r:
        r.stats = {"written": ["a"]}
    assert Workspace(tmp_path / "ws").stage("s").stats["written"] == ["a"]
