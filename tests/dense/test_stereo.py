"""Pairwise depth on an exactly known plane, and the consensus of pairs."""

import cv2
import numpy as np

from occlusar.dense.stereo import combine_pairs, pair_depth, rectify, resize_depth
from occlusar.geometry import se3


def _texture(rng, w, h):
    t = rng.random((h // 4 + 1, w // 4 + 1)).astype(np.float32)
    t = cv2.resize(t, (w, h), interpolation=cv2.INTER_CUBIC) + 0.3 * rng.random((h, w)).astype(np.float32)
    return cv2.normalize(t, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _plane_pair(rng, Z=2.0, baseline=0.25, yaw=-4.0, w=320, h=240):
    """Reference image of a fronto-parallel textured plane at depth Z, and a second view by the plane homography."""
    K = np.array([[300.0, 0, w / 2 - 0.5], [0, 300.0, h / 2 - 0.5], [0, 0, 1]])
    ref = se3(np.eye(3), np.zeros(3))
    R = _rot_y(yaw)
    c = np.array([baseline, 0.02, 0.0])
    src = se3(R, -R @ c)
    # plane n.X = Z in the reference frame; X_src = R X + t; H = K (R + t n^T / Z) K^-1 maps ref -> src pixels
    n = np.array([0, 0, 1.0])
    H = K @ (R + np.outer(src[:3, 3], n) / Z) @ np.linalg.inv(K)
    big = _texture(rng, 2 * w, 2 * h)
    img_ref = big[h // 2 : h // 2 + h, w // 2 : w // 2 + w].copy()
    # render the source view from the reference texture (plane covers far more than the reference view)
    off = np.array([[1, 0, w // 2], [0, 1, h // 2], [0, 0, 1.0]])
    img_src = cv2.warpPerspective(big, H @ np.linalg.inv(off), (w, h), flags=cv2.INTER_LINEAR)
    return K, ref, src, img_ref, img_src


def test_plane_pair_depth_within_half_percent():
    rng = np.random.default_rng(0)
    Z = 2.0
    K, ref, src, img_ref, img_src = _plane_pair(rng, Z)
    d = pair_depth(img_ref, img_src, K, ref, K, src, near=1.0, far=4.0, max_disparities=128)
    assert d is not None
    ok = np.isfinite(d)
    assert ok.mean() > 0.7  # the part of the plane both views see
    err = np.abs(d[ok] - Z) / Z
    assert np.median(err) < 0.003  # SGBM alone: 0.7 % (sub-pixel locking), refined: 0.15 %
    assert np.mean(err < 0.01) > 0.95


def test_rectify_puts_reference_left_whichever_side_the_partner_is():
    rng = np.random.default_rng(1)
    for baseline in (0.25, -0.25):
        K, ref, src, img_ref, img_src = _plane_pair(rng, 2.0, baseline=baseline, yaw=0.0)
        pair = rectify(K, ref, (320, 240), K, src, (320, 240))
        X = np.array([0.1, -0.05, 2.0, 1.0])  # a point in front of both
        x_ref = pair.H_ref @ np.append(K @ X[:3] / X[2], 1)[:3]
        Xs = src @ X
        x_src = pair.H_src @ (K @ Xs[:3] / Xs[2])
        x_ref, x_src = x_ref[:2] / x_ref[2], x_src[:2] / x_src[2]
        assert abs(x_ref[1] - x_src[1]) < 1e-6  # same row
        assert x_ref[0] - x_src[0] > 0  # positive disparity: reference is the left camera
        assert np.isclose(x_ref[0] - x_src[0], pair.K_rect[0, 0] * pair.baseline / 2.0, rtol=1e-6)


def test_combine_pairs_keeps_the_agreeing_majority():
    good = np.full((4, 4), 2.0, np.float32)
    near_good = good * 1.004
    outlier = np.full((4, 4), 3.0, np.float32)
    depth, conf = combine_pairs([good, near_good, outlier], tol=0.01)
    assert np.allclose(depth, 2.004, rtol=1e-3)
    assert np.allclose(conf, 2 / 3)
    lone = np.full((4, 4), np.nan, np.float32)
    depth, conf = combine_pairs([good, lone, outlier], tol=0.01)  # two pairs that disagree: unknown
    assert np.isnan(depth).all() and (conf == 0).all()


def test_combine_pairs_lone_pair_only_where_no_other_pair_speaks():
    good = np.full((4, 4), 2.0, np.float32)
    unknown = np.full((4, 4), np.nan, np.float32)
    other = unknown.copy()
    other[0] = 3.0  # row 0: a second pair contradicts the first
    depth, conf = combine_pairs([good, unknown, other], tol=0.01, lone_pair=True)
    assert np.isnan(depth[0]).all()  # contradicted: unknown
    assert np.allclose(depth[1:], 2.0) and np.allclose(conf[1:], 1 / 3)
    depth, _ = combine_pairs([good, unknown, other], tol=0.01)  # default: two agreeing pairs needed
    assert np.isnan(depth).all()


def test_resize_depth_bilinear_where_known_nearest_next_to_unknown():
    h, w = 30, 40
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    depth = 2.0 + 0.01 * u + 0.02 * v  # a plane in depth: bilinear resizing is exact on it
    depth[10:20, 10:20] = np.nan
    up = resize_depth(depth, (80, 60))
    assert up.shape == (60, 80)
    ref = cv2.resize(2.0 + 0.01 * u + 0.02 * v, (80, 60), interpolation=cv2.INTER_LINEAR)
    far_from_hole = np.ones((60, 80), bool)
    far_from_hole[18:42, 18:42] = False
    assert np.allclose(up[far_from_hole], ref[far_from_hole], atol=1e-5)
    assert np.isnan(up[25:35, 25:35]).all()  # inside the hole nothing is made up
    finite = np.isfinite(up)
    assert (up[finite] > 1.9).all()  # no blend with the unknown pixels' 0 at the hole's rim
    assert resize_depth(depth, (40, 30)) is depth


def test_plane_pair_depth_matched_at_a_smaller_scale_keeps_the_full_size_precision():
    rng = np.random.default_rng(0)
    Z = 2.0
    K, ref, src, img_ref, img_src = _plane_pair(rng, Z)
    d = pair_depth(img_ref, img_src, K, ref, K, src, near=1.0, far=4.0, max_disparities=128, match_scale=0.75)
    assert d is not None and d.shape == img_ref.shape
    ok = np.isfinite(d)
    assert ok.mean() > 0.7
    err = np.abs(d[ok] - Z) / Z
    assert np.median(err) < 0.003  # as at full size: the refinement runs at full size
    assert np.mean(err < 0.01) > 0.95


def _refine_by_the_formulas(left, right, disp, window=5, iterations=2):
    """The sub-pixel step as its docstring states it, array by array (refine_disparity works in place)."""
    h, w = disp.shape
    L, R = left.astype(np.float32), right.astype(np.float32)
    gx = cv2.Sobel(R, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8.0)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    ok = np.isfinite(disp)
    d = np.where(ok, disp, 0).astype(np.float32)
    for _ in range(iterations):
        Rw = cv2.remap(R, xs - d, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Gw = cv2.remap(gx, xs - d, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        e = Rw - L
        num = cv2.boxFilter(Gw * e, -1, (window, window), normalize=False)
        den = cv2.boxFilter(Gw * Gw, -1, (window, window), normalize=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(den > 1e-3, num / den, 0).astype(np.float32)
        step[np.abs(step) > 1.0] = 0
        d = d + step
    out = np.where(ok, d, np.nan).astype(np.float32)
    bad = ok & (np.abs(out - disp) > 1.0)
    out[bad] = disp[bad]
    return out


def test_refine_disparity_is_its_formulas_bit_for_bit():
    rng = np.random.default_rng(3)
    K, ref, src, img_ref, img_src = _plane_pair(rng, 2.0)
    pair = rectify(K, ref, (320, 240), K, src, (320, 240), 1.0)
    W, H = pair.size
    left = cv2.warpPerspective(img_ref, pair.H_ref, (W, H), flags=cv2.INTER_LINEAR)
    right = cv2.warpPerspective(img_src, pair.H_src, (W, H), flags=cv2.INTER_LINEAR)
    disp = (300.0 * 0.25 / 2.0 + rng.normal(0, 0.6, (H, W))).astype(np.float32)
    disp[rng.random((H, W)) < 0.2] = np.nan  # unknown pixels, and steps rejected over 1 px
    flat = np.zeros_like(left)  # den <= 1e-3 everywhere: no step
    from occlusar.dense.stereo import refine_disparity

    for a, b in ((left, right), (flat, flat)):
        new, old = refine_disparity(a, b, disp.copy()), _refine_by_the_formulas(a, b, disp.copy())
        assert new.dtype == np.float32 and np.array_equal(new, old, equal_nan=True)
    assert not np.array_equal(refine_disparity(left, right, disp), disp, equal_nan=True)  # it did move
