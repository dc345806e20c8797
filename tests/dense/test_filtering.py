"""Geometric-consistency filter: depths that other views contradict are dropped, the rest kept."""

import numpy as np

from occlusar.dense.filtering import filter_depth
from occlusar.dense.normals import depth_normals
from occlusar.dense.views import DenseView
from occlusar.geometry import se3

W, H = 80, 60
K = np.array([[70.0, 0, 39.5], [0, 70.0, 29.5], [0, 0, 1]])


def _view(name, x):
    """A camera at (x, 0, 0) looking along +z (world = OpenCV axes)."""
    return DenseView(name, K, se3(np.eye(3), np.array([-x, 0.0, 0.0])), W, H, 1.0)


def _plane_depth(view, Z=3.0):
    return np.full((H, W), Z, np.float32)  # fronto-parallel plane z = Z is at depth Z from every camera


def test_filter_drops_contradicted_depths_and_keeps_consistent_ones():
    views = [_view("a", 0.0), _view("b", 0.3), _view("c", -0.3)]
    depths = [_plane_depth(v) for v in views]
    ref = depths[0].copy()
    rng = np.random.default_rng(0)
    outliers = rng.random((H, W)) < 0.1
    ref[outliers] *= rng.choice([0.8, 1.25], size=outliers.sum())
    others = list(zip(views[1:], depths[1:]))
    kept, conf = filter_depth(ref, views[0], others, tol=0.01, min_views=2)
    assert np.isnan(kept[outliers]).all()
    inside = ~outliers.copy()
    inside[:, :12] = inside[:, -12:] = False  # columns the shifted views cannot see
    assert np.isfinite(kept[inside]).mean() > 0.99
    assert np.allclose(kept[inside & np.isfinite(kept)], 3.0, rtol=1e-5)
    assert np.allclose(conf[inside & np.isfinite(kept)], 1.0)


def test_min_views_counts_agreeing_views():
    views = [_view("a", 0.0), _view("b", 0.3), _view("c", -0.3)]
    ref = _plane_depth(views[0])
    wrong = _plane_depth(views[2], 3.5)  # view c disagrees everywhere
    others = [(views[1], _plane_depth(views[1])), (views[2], wrong)]
    one, _ = filter_depth(ref, views[0], others, tol=0.01, min_views=1)
    two, _ = filter_depth(ref, views[0], others, tol=0.01, min_views=2)
    assert np.isfinite(one[:, 20:60]).all()
    assert np.isnan(two).all()


def test_normals_of_a_plane_face_the_camera():
    n = depth_normals(_plane_depth(None), K)
    assert np.allclose(n[5:-5, 5:-5], [0, 0, -1], atol=1e-5)


def _strip_depth(view, x0, x1, near=2.0, far=3.0):
    """Depth (H, W) of a wall z = far behind a strip x0 <= x <= x1 (all y) at z = near, seen from `view`."""
    cx = -view.cam_from_world[0, 3]
    x_at_near = cx + (np.arange(W) - K[0, 2]) / K[0, 0] * near
    row = np.where((x_at_near >= x0) & (x_at_near <= x1), near, far).astype(np.float32)
    return np.tile(row, (H, 1))


def test_points_another_view_sees_through_are_dropped_and_the_real_edge_stays():
    """Views a and b spread a strip's depth 0.2 m past its right edge (into the air, consistently); view c,
    from the other side, looks past the edge at the wall behind. The visibility check drops the spread
    depths and keeps the strip up to its true edge; without it both stay."""
    a, b, c = _view("a", 0.0), _view("b", 0.3), _view("c", -0.3)
    fat = [_strip_depth(v, -0.3, 0.3) for v in (a, b)]
    others = [(b, fat[1]), (c, _strip_depth(c, -0.3, 0.1))]
    x_at_2 = (np.arange(W) - K[0, 2]) / K[0, 0] * 2.0  # view a's pixel columns on the strip's plane
    air = (x_at_2 > 0.18) & (x_at_2 < 0.27)  # spread depths c sees > 2 px clear of the strip
    real = (x_at_2 > -0.2) & (x_at_2 < 0.08)  # the strip itself, up to a pixel from its edge
    plain, _ = filter_depth(fat[0], a, others, tol=0.01, min_views=1)
    checked, _ = filter_depth(fat[0], a, others, tol=0.01, min_views=1, free_space_margin=0.05)
    assert np.isfinite(plain[:, air]).all()
    assert np.isnan(checked[2:-2, air]).all()  # (the 2 rows at c's image border are no evidence)
    assert np.isfinite(checked[:, real]).all() and np.allclose(checked[:, real], 2.0)
    assert np.isfinite(checked[:, x_at_2 * 1.5 > 0.5]).mean() > 0.9  # the wall behind stays (pixels right of it)
    # two views must see through when free_space_views = 2: only c does here
    two, _ = filter_depth(fat[0], a, others, tol=0.01, min_views=1, free_space_margin=0.05, free_space_views=2)
    assert np.isfinite(two[:, air]).all()
