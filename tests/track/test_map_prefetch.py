"""Reading a tracking map ahead (`track.map.prefetch_tracking_map`) and its shared descriptor index."""

import os

import numpy as np

from occlusar.track.features import map_matcher
from occlusar.track.map import TrackingMap, prefetch_tracking_map


def _map(rng, n_points=40, n_obs=120) -> TrackingMap:
    return TrackingMap(
        points_xyz=rng.normal(size=(n_points, 3)),
        obs_point=rng.integers(0, n_points, n_obs).astype(np.int32),
        obs_image=rng.integers(0, 3, n_obs).astype(np.int32),
        obs_xy=rng.uniform(0, 100, (n_obs, 2)).astype(np.float32),
        obs_desc=rng.integers(0, 255, (n_obs, 128)).astype(np.uint8),
        image_names=np.array(["a.png", "b.png", "c.png"]),
        image_cam_from_world=np.stack([np.eye(4)] * 3),
        image_K=np.stack([np.diag([100.0, 100.0, 1.0])] * 3),
        image_size=np.array([[100, 100]] * 3),
        camera_K=np.diag([100.0, 100.0, 1.0]),
        camera_size=np.array([100, 100]),
    )


def test_prefetched_map_is_the_file_s_with_its_index_and_used_once(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "map.npz"
    _map(rng).save(path)
    prefetch_tracking_map(path)
    got = TrackingMap.load(path)
    plain = TrackingMap.load(path)  # the read-ahead is used once: this one is read here
    assert got is not plain and "_matcher" in got.__dict__ and "_matcher" not in plain.__dict__
    for k in TrackingMap.__dataclass_fields__:
        assert np.array_equal(getattr(got, k), getattr(plain, k))
    assert map_matcher(got) is map_matcher(got)  # one index per map object, shared
    qi, pid = map_matcher(got).match(got.obs_desc[:10])
    assert np.array_equal(pid, got.obs_point[qi])  # each descriptor finds its own point
    prefetch_tracking_map(tmp_path / "missing.npz")  # nothing to read: no error


def test_a_map_rewritten_after_the_prefetch_is_read_again(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "map.npz"
    _map(rng).save(path)
    prefetch_tracking_map(path)
    new = _map(rng, n_points=30)
    new.save(path)
    os.utime(path, ns=(1, 1))  # another modification time: another file
    assert TrackingMap.load(path).n_points == 30
