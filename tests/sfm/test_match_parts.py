"""The matcher's pairs split over processes: the same matches as one process matching them all, also when a
part's process fails (its pairs are matched in the calling process)."""

import shutil
import sqlite3

import pytest

from occlusar.sfm import colmap_adapter as colmap


def _matches(db) -> list:
    con = sqlite3.connect(db)
    try:
        return sorted(con.execute("SELECT pair_id, rows, cols, data FROM matches"))
    finally:
        con.close()


@pytest.fixture(scope="module")
def room_features(tmp_path_factory):
    from occlusar.synth.rooms import RoomConfig, generate_room

    tmp = tmp_path_factory.mktemp("match_parts")
    scene = tmp / "room"
    generate_room(scene, RoomConfig(n_photos=10, width=320, height=240, texture_px=512))
    names = sorted(p.name for p in (scene / "photos").iterdir())
    db = tmp / "features.db"
    colmap.extract_sift(db, scene / "photos", names, "SIMPLE_RADIAL", None, 2000, num_threads=1)
    return db


@pytest.mark.slow
def test_two_processes_give_the_matches_of_one(room_features, tmp_path):
    one, two = tmp_path / "one.db", tmp_path / "two.db"
    shutil.copy(room_features, one)
    shutil.copy(room_features, two)
    colmap.match_features(one, None, num_threads=1)
    colmap.match_features(two, None, num_threads=2)  # 45 pairs: two parts
    assert len(_matches(one)) == 45
    assert _matches(two) == _matches(one)
    assert not list(tmp_path.glob(".tmp-*"))  # the parts' folder is gone


@pytest.mark.slow
def test_a_failed_part_is_matched_here(room_features, tmp_path, monkeypatch, caplog):
    one, two = tmp_path / "one.db", tmp_path / "two.db"
    shutil.copy(room_features, one)
    shutil.copy(room_features, two)
    colmap.match_features(one, None, num_threads=1)
    monkeypatch.setattr(colmap.sys, "executable", shutil.which("false"))  # the part's process exits 1
    colmap.match_features(two, None, num_threads=2)
    assert _matches(two) == _matches(one)
    assert "part 2 of 2 failed" in caplog.text
