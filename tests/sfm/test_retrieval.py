"""Retrieval matching: pairs from neighbours and a capture order, order detection, and the vocabulary
tree trained on a shuffled room's own features finding the photos taken next to each other."""

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.matching import choose_matcher
from occlusar.sfm.retrieval import (
    capture_order,
    num_words,
    order_agreement,
    retrieval_neighbours,
    retrieval_pairs,
    sample_descriptors,
)


def test_pairs_are_neighbours_plus_the_window_along_the_order_each_once():
    nb = {"a": ["b", "c"], "b": ["a"], "c": ["a"], "d": []}
    assert retrieval_pairs(nb) == [("a", "b"), ("a", "c")]
    assert retrieval_pairs(nb, order=["d", "c", "b", "a"], window=1) == [("a", "b"), ("a", "c"), ("b", "c"), ("c", "d")]


def ring_neighbours(names, k):
    n = len(names)
    return {names[i]: [names[(i + d) % n] for s in range(1, k) for d in (s, -s)][:k] for i in range(n)}


def test_file_names_count_as_an_order_only_when_retrieval_confirms_it():
    names = [f"p{i:03d}.jpg" for i in range(40)]
    assert capture_order(names, ring_neighbours(names, 6), None) == (names, "names")
    shuffled = list(np.random.default_rng(0).permutation(names))
    order, source = capture_order(names, ring_neighbours(shuffled, 6), None)
    assert order is None and source == "none"
    assert order_agreement(names, ring_neighbours(names, 2)) == 1.0


def test_exif_capture_times_give_the_order(tmp_path):
    names = ["z.jpg", "a.jpg", "m.jpg"]
    for i, n in enumerate(names):  # z first, then a, then m
        exif = Image.Exif()
        exif.get_ifd(0x8769)[0x9003] = f"2024:05:01 10:00:0{i}"
        Image.new("RGB", (8, 8)).save(tmp_path / n, exif=exif)
    assert capture_order(sorted(names), {n: [] for n in names}, tmp_path) == (names, "exif")


def test_descriptor_sample_and_vocabulary_size():
    rng = np.random.default_rng(0)
    d = {f"i{k}": rng.integers(0, 255, (1000 + 100 * k, 128), dtype=np.uint8) for k in range(5)}
    s = sample_descriptors(d, max_total=1000)
    assert 990 <= len(s) <= 1010 and s.dtype == np.uint8
    assert num_words(1000) == 256 and num_words(10**7) == 1024
    assert choose_matcher("auto", 121) == "retrieval" and choose_matcher("auto", 120) == "exhaustive"


@pytest.mark.slow
def test_vocabulary_tree_of_a_shuffled_room_finds_the_photos_taken_next_to_each_other(tmp_path, monkeypatch, caplog):
    from occlusar.synth.rooms import RoomConfig, generate_room

    scene = tmp_path / "room"
    generate_room(scene, RoomConfig(n_photos=16, width=320, height=240, texture_px=512))
    walk = json.loads((scene / "truth" / "walk_order.json").read_text())
    db = tmp_path / "db.db"
    colmap.extract_sift(db, scene / "photos", sorted(walk), "SIMPLE_RADIAL", None, 2000, num_threads=1)
    nb = retrieval_neighbours(db, tmp_path, 3)
    assert retrieval_neighbours(db, tmp_path, 3) == nb  # the same photos, the same neighbours in the same order
    monkeypatch.setattr(colmap, "MIN_QUERIES_PER_PROCESS", 4)
    monkeypatch.setattr(colmap.os, "cpu_count", lambda: 2)  # 16 photos: two parts, on any machine
    assert retrieval_neighbours(db, tmp_path, 3) == nb  # the queries split over processes: the same lists
    monkeypatch.setattr(colmap.sys, "executable", shutil.which("false"))  # a part's process fails
    assert retrieval_neighbours(db, tmp_path, 3) == nb  # its photos are queried here
    assert "failed; querying it here" in caplog.text
    step = {n: i for i, n in enumerate(walk)}
    near = [abs(step[m] - step[n]) <= 3 for n in walk for m in nb[n]]
    assert all(len(nb[n]) == 3 for n in walk)
    assert np.mean(near) >= 0.6  # of the neighbours found, taken within 3 steps along the walk (random: 0.35)
    assert np.mean([abs(step[nb[n][0]] - step[n]) <= 2 for n in walk]) >= 0.75  # the best one (random: 0.3)
    assert capture_order(sorted(walk), nb, scene / "photos")[1] == "none"  # shuffled names: no order
    assert not list(tmp_path.glob(".tmp-*"))  # the vocabulary is gone
