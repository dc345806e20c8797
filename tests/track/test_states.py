"""Tracking states: classification, the CSV, the summary, and coasting over a short dropout."""

import numpy as np

from occlusar.track import Tracker, TrackerConfig
from occlusar.track.states import (
    LIMITED,
    LOST,
    TRACKED,
    StateConfig,
    frame_state,
    read_states,
    spread_fraction,
    summarise,
    summary_line,
    write_states,
)
from occlusar.track.tracker import FramePose


def test_frame_state_thresholds():
    cfg = StateConfig(min_inliers=40, min_spread=0.1)
    assert frame_state(False, True, 500, 0.5, cfg) == LOST
    assert frame_state(True, True, 40, 0.1, cfg) == TRACKED
    assert frame_state(True, True, 39, 0.5, cfg) == LIMITED
    assert frame_state(True, True, 300, 0.05, cfg) == LIMITED  # inliers bunched in one corner
    assert frame_state(True, False, 300, 0.5, cfg) == LIMITED  # predicted, not measured


def test_spread_fraction():
    rng = np.random.default_rng(0)
    everywhere = rng.uniform([0, 0], [640, 480], (500, 2))
    corner = rng.uniform([0, 0], [64, 48], (500, 2))
    assert 0.5 < spread_fraction(everywhere, 640, 480) < 0.7  # the 10-90 % box: 0.8 x 0.8
    assert spread_fraction(corner, 640, 480) < 0.01
    assert spread_fraction(everywhere[:3], 640, 480) == 0.0


def test_states_csv_roundtrip_and_summary(tmp_path):
    rows = [
        FramePose(np.eye(4), "tracked", 0.9, 120, 0.4, TRACKED),
        FramePose(np.eye(4), "tracked", 0.2, 20, 1.1, LIMITED),
        FramePose(None, "lost"),
        FramePose(None, "lost"),
        FramePose(np.eye(4), "relocalised", 0.5, 60, 0.8, TRACKED),
    ]
    write_states(tmp_path / "s.csv", rows)
    text = (tmp_path / "s.csv").read_text().splitlines()
    assert text[0] == "frame,state,inliers,rms_px" and text[3] == "2,LOST,0,"
    back = read_states(tmp_path / "s.csv")
    assert [r[1] for r in back] == [TRACKED, LIMITED, LOST, LOST, TRACKED]
    assert back[1][2] == 20 and abs(back[1][3] - 1.1) < 1e-9 and np.isnan(back[2][3])
    c = summarise([r[1] for r in back])
    assert c == {TRACKED: 2, LIMITED: 1, LOST: 2, "longest_lost_run": 2}
    assert summary_line([r[1] for r in back]).startswith("TRACKED 2 (40.0 %), LIMITED 1, LOST 2 (longest run 2)")


def test_coasting_reports_the_prediction_as_limited(synth, synth_map):
    tr = Tracker(synth_map, synth.camera, TrackerConfig(coast_frames=2))
    blank = np.zeros_like(synth.frames[0])
    seq = [synth.frames[i] for i in range(6)] + [blank] * 3 + [synth.frames[9], synth.frames[10]]
    poses = [tr.process(f) for f in seq]
    assert [p.state for p in poses[:6]] == [TRACKED] * 6
    assert [p.status for p in poses[6:9]] == ["predicted", "predicted", "lost"]
    assert [p.state for p in poses[6:9]] == [LIMITED, LIMITED, LOST]
    from occlusar.geometry import rotation_error_deg

    # constant-velocity prediction of a smooth video: close to the truth
    assert rotation_error_deg(poses[6].cam_from_world[:3, :3], synth.video_cfw[6][:3, :3]) < 1.0
    assert poses[9].cam_from_world is not None and poses[10].state == TRACKED


def test_spread_percentiles_equal_numpys_to_the_bit():
    from occlusar.track.states import percentiles_10_90

    rng = np.random.default_rng(5)
    for k in range(600):
        n = int(rng.integers(2, 400))
        xy = (rng.random((n, 2)) * [1280, 720]).astype(np.float32 if k % 2 else np.float64)
        if k % 3 == 0:
            xy = np.round(xy)  # ties
        if k % 5 == 0:
            xy[:, 1] = xy[0, 1]  # a line of points: no height
        lo, hi = percentiles_10_90(xy)
        assert np.array_equal(lo, np.percentile(xy, 10, axis=0)) and lo.dtype == np.percentile(xy, 10, axis=0).dtype
        assert np.array_equal(hi, np.percentile(xy, 90, axis=0))
    ints = rng.integers(0, 700, (50, 2))
    assert np.array_equal(percentiles_10_90(ints)[1], np.percentile(ints, 90, axis=0))
