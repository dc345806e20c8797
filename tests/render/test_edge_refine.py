"""Occlusion edges snapped to the frame's edges: the guided filter, the band, and a patch with a misplaced edge."""

import numpy as np

from occlusar.render.composite import Occluded
from occlusar.render.edge_refine import EdgeRefine, guided_filter, occlusion_band, refine_patch


def _frame(h=80, w=120, edge_x=60):
    """Two flat colours split at column edge_x (the real occluder on the left), light noise."""
    rng = np.random.default_rng(0)
    f = np.empty((h, w, 3), np.float32)
    f[:, :edge_x] = (0.2, 0.3, 0.7)
    f[:, edge_x:] = (0.8, 0.6, 0.2)
    f += rng.normal(0, 0.01, f.shape).astype(np.float32)
    return (np.clip(f, 0, 1) * 255).astype(np.uint8)


def test_guided_filter_moves_a_shifted_step_onto_the_guide_edge():
    guide = _frame().astype(np.float32) / 255
    src = np.zeros(guide.shape[:2], np.float32)
    src[:, 63:] = 1.0  # the step 3 px right of the guide's edge at 60
    q = guided_filter(guide, src, radius=8, eps=1e-4)
    row = q[40]
    assert row[61] > 0.5 and row[58] < 0.5  # the step now sits at the guide's edge
    assert abs(row[100] - 1) < 0.05 and abs(row[10]) < 0.05  # flat regions keep their values


def test_occlusion_band_is_along_hidden_visible_transitions_inside_the_coverage():
    covered = np.zeros((40, 60), bool)
    covered[10:30, 10:50] = True
    visible = covered.copy()
    visible[:, :30] = False  # the left half hidden by the scene
    band = occlusion_band(visible, covered, 3)
    assert band[20, 27:33].all() and not band[20, 20] and not band[20, 40]
    assert not band[~covered].any()
    assert not occlusion_band(covered, covered, 3).any()  # nothing hidden: no occlusion edge


def _patch(h, w, alpha, colour=(200, 50, 50)):
    rgb = (alpha[..., None].astype(np.float32) / 255 * np.array(colour, np.float32)).astype(np.uint8)
    return Occluded((0, 0, w, h), rgb, alpha, ["obj"])


def test_refine_patch_snaps_the_occlusion_edge_and_keeps_the_objects_own_outline():
    h, w = 80, 120
    frame = _frame(h, w, edge_x=60)  # the real occluder's outline is at x = 60
    cover = np.zeros((h, w), np.uint8)
    cover[20:60, 30:100] = 255  # the virtual object
    vis = cover.copy()
    vis[:, :62] = 0  # the mesh's silhouette 2 px too far right (fattened)
    occ, plain = _patch(h, w, vis), _patch(h, w, cover)
    params = EdgeRefine(radius_720=72, band_720=45)  # at 80 lines: radius 8, band 5 px
    assert params.sizes(h) == (8, 5)
    out = refine_patch(frame, occ, plain, params, mask_threshold=128)
    before, after = vis >= 128, out.alpha >= 128
    truth = (cover >= 128) & (np.arange(w) >= 60)[None, :]
    err = lambda m: np.count_nonzero(m ^ truth)
    assert err(after) < err(before) / 2
    # away from the object's top and bottom (where the window sees the object's own outline) it is exact
    assert not (after ^ truth)[30:50].any()
    # the object's outline (top, bottom, right) and the pixels far from the occlusion edge are untouched
    assert np.array_equal(after[:, 70:], before[:, 70:]) and not after[:, :55].any()
    assert not after[~(cover >= 128)].any()
    # the colour of newly visible pixels is the object's, scaled by their coverage
    newly = after & ~before
    assert newly.any() and np.all(out.rgb[newly][:, 0] > 100)
    # the inputs are not changed
    assert np.array_equal(occ.alpha, vis)


def test_refine_patch_without_an_occlusion_edge_returns_the_patch():
    h, w = 40, 40
    cover = np.zeros((h, w), np.uint8)
    cover[10:30, 10:30] = 255
    occ = _patch(h, w, cover)
    assert refine_patch(_frame(h, w, 20), occ, _patch(h, w, cover), EdgeRefine()) is occ


def test_sizes_scale_with_the_frame_height():
    p = EdgeRefine()
    assert p.sizes(720) == (12, 4) and p.sizes(480) == (8, 3) and p.sizes(60) == (2, 1)
    assert (p.passes(720), p.passes(480), p.passes(240), p.passes(60)) == (4, 3, 1, 1)
    assert (p.fine(720), p.fine(480), p.fine(240), p.fine(60)) == ((4, 6), (3, 4), (1, 2), (0, 2))


def test_repeated_passes_take_a_far_off_edge_all_the_way_to_the_colour_edge():
    """A silhouette 5 px off with an 8 px window: one pass stops short in the middle rows, four reach the edge."""
    h, w = 80, 120
    frame = _frame(h, w, edge_x=60)
    cover = np.zeros((h, w), np.uint8)
    cover[10:70, 30:100] = 255
    vis = cover.copy()
    vis[:, :65] = 0
    truth = (cover >= 128) & (np.arange(w) >= 60)[None, :]

    def errors(passes):
        params = EdgeRefine(radius_720=72, band_720=54, passes_720=9 * passes)  # at 80 lines: radius 8, band 6
        assert params.passes(h) == passes
        wrong = (refine_patch(frame, _patch(h, w, vis), _patch(h, w, cover), params).alpha >= 128) ^ truth
        return np.count_nonzero(wrong[25:55]), np.count_nonzero(wrong)

    one, four = errors(1), errors(4)
    assert one[0] > 30 and four[0] == 0 and four[1] < one[1] / 2


def test_passes_at_half_the_radius_fit_the_edge_closer_near_the_objects_own_outline():
    """A silhouette 5 px off: after four wide passes the rows near the object's top and bottom (where the 8 px
    window also sees the object's own outline) are still wrong; passes with a 4 px window right more of them."""
    h, w = 80, 120
    frame = _frame(h, w, edge_x=60)
    cover = np.zeros((h, w), np.uint8)
    cover[20:60, 30:100] = 255
    vis = cover.copy()
    vis[:, :65] = 0
    truth = (cover >= 128) & (np.arange(w) >= 60)[None, :]

    def errors(fine_passes):
        params = EdgeRefine(radius_720=72, band_720=45, passes_720=36, fine_passes_720=9 * fine_passes)
        assert params.passes(h) == 4 and params.fine(h) == (fine_passes, 4)  # at 80 lines: radius 8, then 4
        wrong = (refine_patch(frame, _patch(h, w, vis), _patch(h, w, cover), params).alpha >= 128) ^ truth
        return np.count_nonzero(wrong), np.count_nonzero(wrong[30:50])

    wide, fine = errors(0), errors(4)
    assert wide[1] == 0 and fine[1] == 0  # the middle rows are exact either way
    assert fine[0] < 0.8 * wide[0]  # measured 73 against 107 wrong pixels


def test_the_median_takes_out_a_one_pixel_notch_where_the_filter_follows_the_scene_s_texture():
    """A streak of the occluder's colour one pixel wide beside its outline: the colour model follows it and
    hides the object along it; the median of the result restores it, and leaves the straight edge exact."""
    h, w = 80, 120
    frame = _frame(h, w, edge_x=60)
    frame[30:50, 63] = frame[40, 10]  # the streak, 3 px right of the outline, on the visible side
    cover = np.zeros((h, w), np.uint8)
    cover[20:60, 30:100] = 255
    vis = cover.copy()
    vis[:, :62] = 0
    truth = (cover >= 128) & (np.arange(w) >= 60)[None, :]

    def wrong(median_720):
        params = EdgeRefine(radius_720=72, band_720=45, median_720=median_720)  # at 80 lines: radius 8, band 5
        out = refine_patch(frame, _patch(h, w, vis), _patch(h, w, cover), params).alpha >= 128
        return out ^ truth

    without, with_median = wrong(0.0), wrong(27.0)  # 27 at 720 lines: 3 px at 80
    assert without[30:50, 63].all()  # the notch: hidden along the streak
    assert not with_median[30:50].any()
    assert np.count_nonzero(with_median) < np.count_nonzero(without)


def test_the_median_s_window_scales_with_the_frame_height():
    p = EdgeRefine()
    assert (p.median(720), p.median(1080), p.median(1440), p.median(480), p.median(240)) == (3, 5, 5, 0, 0)
    assert EdgeRefine(median_720=0.0).median(1440) == 0


def test_the_guided_filter_of_one_guide_serves_several_inputs_as_separate_calls():
    from occlusar.render.edge_refine import GuidedFilter

    guide = _frame().astype(np.float32) / 255
    rng = np.random.default_rng(1)
    gf = GuidedFilter(guide, 6, 1e-3)
    for _ in range(2):
        src = rng.random(guide.shape[:2]).astype(np.float32)
        assert np.array_equal(gf(src), guided_filter(guide, src, 6, 1e-3))


def test_the_closed_form_solve_matches_lapack_on_ill_conditioned_covariances():
    from occlusar.render.edge_refine import _solve_sym3

    rng = np.random.default_rng(3)
    A = rng.normal(size=(40, 50, 3, 3)) * np.array([1.0, 0.1, 0.01])  # colour covariances of very unequal spread
    M = A @ np.swapaxes(A, -1, -2) + 3e-4 * np.eye(3)
    rhs = rng.normal(size=(40, 50, 3))
    want = np.linalg.solve(M, rhs[..., None])[..., 0]
    got = _solve_sym3({(i, j): M[..., i, j] for i in range(3) for j in range(i, 3)}, rhs)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_dot3_equals_numpy_s_sum_bit_for_bit():
    from occlusar.render.edge_refine import _dot3

    rng = np.random.default_rng(3)
    x, y = (rng.normal(size=(37, 53, 3)).astype(np.float32) * 10.0 ** rng.integers(-3, 3) for _ in range(2))
    assert np.array_equal(_dot3(x, y), (x * y).sum(-1))


def test_the_filter_equals_its_formulas_written_as_expressions_bit_for_bit():
    """The in-place, plane-by-plane arithmetic of the filter is the same operations in the same order as its
    formulas written as plain numpy expressions (float32 boxes, the solve in float64), so the same bits."""
    import cv2

    from occlusar.render.edge_refine import GuidedFilter

    def box(x, r):
        return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)

    def reference(g, p, r, eps):
        mg, mp = box(g, r), box(p, r)
        v = {
            (i, j): (box(g[..., i] * g[..., j], r) - mg[..., i] * mg[..., j]).astype(np.float64) + (eps * (i == j))
            for i in range(3)
            for j in range(i, 3)
        }
        a, b, c, d, e, f = v[0, 0], v[0, 1], v[0, 2], v[1, 1], v[1, 2], v[2, 2]
        c00, c01, c02, c11, c12, c22 = (
            d * f - e * e,
            c * e - b * f,
            b * e - c * d,
            a * f - c * c,
            b * c - a * e,
            a * d - b * b,
        )
        inv_det = 1.0 / (a * c00 + b * c01 + c * c02)
        rhs = (box(g * p[..., None], r) - mg * mp[..., None]).astype(np.float64)
        x, y, z = rhs[..., 0], rhs[..., 1], rhs[..., 2]
        A = np.stack(
            [
                (c00 * x + c01 * y + c02 * z) * inv_det,
                (c01 * x + c11 * y + c12 * z) * inv_det,
                (c02 * x + c12 * y + c22 * z) * inv_det,
            ],
            axis=-1,
        ).astype(np.float32)
        bb = mp - (A * mg).sum(-1)
        return (box(A, r) * g).sum(-1) + box(bb, r)

    rng = np.random.default_rng(4)
    guide = _frame().astype(np.float32) / 255
    guide[:20] = 0.5  # a flat part: nearly singular covariances, where rounding shows first
    for radius in (3, 8):
        src = (rng.random(guide.shape[:2]) > 0.5).astype(np.float32)
        assert np.array_equal(GuidedFilter(guide, radius, 3e-4)(src), reference(guide, src, radius, 3e-4))
