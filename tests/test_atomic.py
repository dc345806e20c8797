"""Write-then-rename: an output exists complete under its final name or not at all; temporaries of dead
processes are told from live ones by the process id in their name."""

import pytest

from occlusar.atomic import atomic_path, is_temporary, remove_stale_temporaries, scratch_dir, tmp_sibling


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


def test_atomic_path_replaces_a_whole_folder(tmp_path):
    d = tmp_path / "masks"
    d.mkdir()
    (d / "old.png").write_text("old")
    with atomic_path(d) as tmp:
        tmp.mkdir()
        (tmp / "new.png").write_text("new")
    assert sorted(p.name for p in d.iterdir()) == ["new.png"]
    assert list(tmp_path.iterdir()) == [d]  # the old folder went with the temporary


def test_temporary_names_keep_the_suffix_and_are_recognised(tmp_path):
    t = tmp_sibling(tmp_path / "video.mp4")
    assert t.parent == tmp_path and t.suffix == ".mp4" and is_temporary(t.name)
    assert not is_temporary("video.mp4")


def test_scratch_and_stale_temporaries(tmp_path):
    with scratch_dir(tmp_path, "mapping") as d:
        (d / "x").write_text("1")
        assert remove_stale_temporaries(tmp_path) == []  # ours, alive
    assert list(tmp_path.iterdir()) == []
    old = tmp_path / ".tmp-0a1b2c3d-scene.ply"  # no process id in the name
    old.write_text("")
    assert remove_stale_temporaries(tmp_path) == [old]
