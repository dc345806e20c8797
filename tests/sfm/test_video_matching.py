"""Pairs matched for a video's keyframes: along the video, plus retrieval neighbours (loop closures)."""

from occlusar.sfm.matching import choose_matcher, video_pairs


def test_auto_picks_video_for_a_video_workspace():
    assert choose_matcher("auto", 40, video=True) == "video"
    assert choose_matcher("auto", 40) == "exhaustive"
    assert choose_matcher("exhaustive", 40, video=True) == "exhaustive"


def test_video_pairs_window_plus_loop_closures():
    names = [f"frame_{i:06d}.jpg" for i in range(0, 300, 10)]
    pairs = video_pairs(names, 3, None)
    assert len(pairs) == sum(min(3, len(names) - 1 - i) for i in range(len(names)))
    assert (names[0], names[3]) in pairs and (names[0], names[4]) not in pairs
    assert (names[0], names[-1]) not in pairs  # not cyclic: a video's ends are not neighbours
    closed = video_pairs(names, 3, {names[-1]: [names[0], names[1]]})
    assert set(closed) - set(pairs) == {(names[0], names[-1]), (names[1], names[-1])}
    assert len(set(closed)) == len(closed) and closed == sorted(closed)
