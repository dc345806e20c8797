"""The comparison of a frame with its background plate, on synthetic arrays."""

import cv2
import numpy as np

from occlusar.moving.detect import (
    DetectConfig,
    MoverDetector,
    census_difference,
    cleanup,
    edge_difference,
    fit_gain,
    hysteresis,
    range_difference,
)


def _texture(seed, h=120, w=160):
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.float32)
    for k in (4, 8, 16, 32):
        img += cv2.resize(rng.normal(0, 1, (k, k, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(120 + 25 * img, 10, 240).astype(np.float32)


def _frame(plate, gain=(1.0, 1.0, 1.0), shift=(0, 0), noise=2.0, seed=0):
    f = np.roll(plate, shift, axis=(0, 1)) * np.float32(gain)
    f += np.random.default_rng(seed).normal(0, noise, f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8)


def test_fit_gain_recovers_exposure_with_40_percent_covered():
    plate = _texture(0)
    frame = _frame(plate, (1.25, 0.8, 1.1)).astype(np.float32)
    frame[20:100, 10:90] = _texture(1)[20:100, 10:90]  # a mover over 40 % of the region
    gain, sigma, agree = fit_gain(frame, plate, np.ones(plate.shape[:2], bool))
    assert np.allclose(gain, [1.25, 0.8, 1.1], atol=0.02)
    assert sigma < 5 and agree[:, 100:].mean() > 0.9 and agree[30:90, 20:80].mean() < 0.2


def test_fit_gain_from_the_last_frame_holds_when_a_mover_covers_most():
    plate = _texture(0)
    frame = _frame(plate, (0.75, 0.75, 0.75)).astype(np.float32)
    frame[:, :110] = _texture(2)[:, :110]  # 70 % covered: a median ratio alone would follow the mover
    gain, _, _ = fit_gain(frame, plate, np.ones(plate.shape[:2], bool), start=np.array([0.76, 0.74, 0.75]))
    assert np.allclose(gain, 0.75, atol=0.02)


def test_a_mover_filling_the_view_fits_no_gain_and_the_detector_keeps_the_last_noise():
    plate = _texture(0)
    valid = np.ones(plate.shape[:2], bool)
    det = MoverDetector()
    gain1, sigma1, frac1 = det.fit([_frame(plate, (0.9, 0.9, 0.9))], [plate], [valid])
    assert frac1 > 0.9 and sigma1 < 5
    # a thing of another colour over every pixel: no pixel within 30 grey levels of the last exposure
    mover = _frame(plate, (0.9, 0.9, 0.9)).astype(np.float32)
    mover[..., 0] += np.where(plate[..., 0] > 120, -70.0, 70.0)
    gain, sigma, agree = fit_gain(mover, plate, valid, start=gain1)
    assert not agree.any() and sigma == 8.0 and np.array_equal(gain, gain1)
    gain2, sigma2, frac2 = det.fit([mover.astype(np.uint8)], [plate], [valid])
    # its residuals are not the noise: the next frames keep the last exposure's thresholds
    assert frac2 == 0.0 and sigma2 == sigma1 and det.sigma == sigma1 and np.array_equal(gain2, gain1)


def test_the_frame_fit_leaves_out_the_excluded_pixels_and_counts_them_as_not_agreeing():
    plate = _texture(0)
    valid = np.ones(plate.shape[:2], bool)
    frame = _frame(plate, (0.9, 0.9, 0.9))
    det = MoverDetector()
    gain1, _, _ = det.fit([frame], [plate], [valid])
    # a thing over the left 60 %, its colours the plate's under another gain: a fit on every pixel
    # (started from the last gain, capped band) takes many of its pixels for the scene and leans towards it
    thing = frame.astype(np.float32)
    thing[:, :96] = np.clip(plate[:, :96] * np.float32([0.8, 1.05, 0.8]), 0, 255)
    thing = thing.astype(np.uint8)
    found = np.zeros_like(valid)
    found[:, :90] = True  # last frame's foreground, carried: most of the thing
    det_all = MoverDetector()
    det_all.fit([frame], [plate], [valid])
    g_all, _, _ = det_all.fit([thing], [plate], [valid])
    g_ex, _, frac = det.fit([thing], [plate], [valid], [found])
    assert np.abs(g_ex - gain1).max() < 0.01 < np.abs(g_all - gain1).max()
    assert frac < 0.45  # the share of all valid pixels that agree: the excluded ones are not counted in
    # nothing excluded: the fit of before, the same numbers
    a, b = MoverDetector().fit([thing], [plate], [valid], [None]), MoverDetector().fit([thing], [plate], [valid])
    assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]


def test_range_and_census_differences_forgive_a_pixel_of_misregistration():
    plate = _texture(0)
    shifted = np.roll(plate, (1, -1), axis=(0, 1))
    inner = (slice(3, -3), slice(3, -3))  # np.roll wraps the border around
    assert np.percentile(range_difference(shifted, plate, 1)[inner], 99) < 1.0
    assert np.percentile(census_difference(shifted, plate, 6.0)[inner], 99) <= 0.25
    other = _texture(5)
    assert np.median(census_difference(other, plate, 6.0)) > 0.4


def test_census_difference_counts_the_differing_ternary_signs_at_the_plates_best_shift():
    # the definition written with numpy: per offset the sign of grey(x + d) - grey(x) (0 within the deadband,
    # edges replicated), the share of the 8 that differ, the least over the plate's shifts within a pixel
    def grey(rgb):
        return rgb @ np.array([0.299, 0.587, 0.114], np.float32)

    def signs(g, band):
        pad = np.pad(g, 2, mode="edge")
        h, w = g.shape
        d = [pad[2 + dy : 2 + dy + h, 2 + dx : 2 + dx + w] - g for dy in (-2, 0, 2) for dx in (-2, 0, 2) if dy or dx]
        return np.stack([(x > band).astype(int) - (x < -band) for x in d])

    plate = _texture(3, 41, 57)
    frame = _frame(plate, shift=(1, -1), noise=6.0).astype(np.float32)
    frame[10:30, 15:40] = _texture(4, 41, 57)[10:30, 15:40]
    sf, sp = signs(grey(frame), 6.0), signs(grey(plate), 6.0)
    pad = np.pad(sp, ((0, 0), (1, 1), (1, 1)), mode="edge")
    h, w = plate.shape[:2]
    want = np.min(
        [(pad[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] != sf).sum(0) for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
        axis=0,
    ) / np.float32(8)
    got = census_difference(frame, plate, 6.0)
    assert got.dtype == np.float32 and np.array_equal(got, want.astype(np.float32))
    assert got[12:28, 17:38].mean() > 0.3 and got[32:, :].mean() < 0.2  # the test separates something


def test_no_mover_under_exposure_change_noise_and_misregistration():
    plate = _texture(0)
    frame = _frame(plate, (1.3, 1.2, 0.75), shift=(1, 1), noise=3.0)
    mask, _ = MoverDetector().detect(frame, plate.astype(np.uint8), np.ones(plate.shape[:2], bool))
    assert mask.mean() < 0.005


def test_a_textured_mover_is_found_whole():
    plate = _texture(0)
    frame = _frame(plate, (0.9, 1.0, 1.1))
    truth = np.zeros(plate.shape[:2], bool)
    truth[30:110, 50:95] = True
    frame[truth] = _texture(3)[truth].astype(np.uint8)
    mask, _ = MoverDetector().detect(frame, plate.astype(np.uint8), np.ones(plate.shape[:2], bool))
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.9


def test_a_flat_mover_over_a_flat_wall_is_found_by_colour_alone():
    plate = np.full((80, 80, 3), 150, np.float32)
    frame = _frame(plate, noise=1.0)
    frame[20:70, 30:50] = (60, 90, 200)
    mask, _ = MoverDetector().detect(frame, plate.astype(np.uint8), np.ones((80, 80), bool))
    assert mask[25:65, 33:47].all() and not mask[:, :25].any()


def test_hysteresis_keeps_seeded_and_carried_regions_only():
    weak = np.zeros((40, 40), bool)
    weak[5:15, 5:15] = weak[25:35, 25:35] = weak[5:15, 25:35] = True
    strong = np.zeros_like(weak)
    strong[8, 8] = True
    carried = np.zeros_like(weak)
    carried[30, 30] = True
    out = hysteresis(strong, weak, carried)
    assert out[5:15, 5:15].all() and out[25:35, 25:35].all() and not out[5:15, 25:35].any()


def test_cleanup_drops_thin_lines_and_fills_holes():
    m = np.zeros((100, 100), bool)
    m[20:80, 20:60] = True
    m[40:50, 30:40] = False  # a hole
    m[90, :] = True  # a one-pixel line (a seam)
    out = cleanup(m, DetectConfig())
    assert out[40:50, 30:40].all() and not out[90].any() and out[25:75, 25:55].all()


def test_small_blobs_inside_the_region_go_and_those_entering_it_stay():
    import dataclasses

    m = np.zeros((100, 100), bool)
    m[40:52, 40:52] = True  # 144 px inside: a missed thin object
    m[70:100, 0:10] = True  # 300 px entering from the border
    cfg = dataclasses.replace(DetectConfig(), min_interior_px=400)
    out = cleanup(m, cfg)
    assert not out[40:52, 40:52].any() and out[75:100, 0:8].all()
    assert cleanup(m, DetectConfig())[42:50, 42:50].all()


def test_mover_shift_finds_the_things_own_motion_over_a_still_background():
    from occlusar.moving.detect import _shifted, mover_shift

    background = _texture(0)[..., 0]
    thing = _texture(5)[..., 0]
    before, now = background.copy(), background.copy()
    mask = np.zeros(background.shape, bool)
    mask[30:90, 40:70] = True
    before[mask] = thing[mask]
    moved = _shifted(mask, (5, -2))
    now[moved] = thing[mask]  # the thing walked 5 px right and 2 up; the background stayed
    assert mover_shift(before, now, mask, 8) == (5, -2)
    assert mover_shift(before, now, np.zeros_like(mask), 8) is None
    assert np.array_equal(_shifted(moved, (-5, 2)), mask)


def test_column_fill_closes_a_notch_from_the_side_and_keeps_the_gap_between_the_legs():
    from occlusar.moving.detect import column_fill

    m = np.zeros((40, 30), bool)
    m[5:30, 10:20] = True  # body
    m[12:18, 10:14] = False  # a notch from the left side, where the colours match the wall
    m[30:38, 10:13] = m[30:38, 17:20] = True  # legs
    other = np.zeros_like(m)
    other[0:3, 25:28] = other[35:38, 25:28] = True  # two blobs in one column: no run between them
    out = column_fill(m | other)
    assert out[12:18, 10:14].all()  # the notch is closed
    assert not out[30:38, 13:17].any()  # the gap between the legs stays open
    assert not out[3:35, 25:28].any() and out[0:3, 25:28].all()
    assert np.array_equal(column_fill(np.zeros_like(m)), np.zeros_like(m))


def test_gap_fill_closes_a_gap_across_a_thing_that_was_there_and_leaves_what_it_walked_out_of():
    from occlusar.moving.detect import gap_fill

    previous = np.zeros((40, 30), bool)
    previous[5:35, 10:20] = True  # last frame: the whole thing
    now = previous.copy()
    now[15:19, 10:20] = False  # today a band across it matches the wall behind
    now[:, 10:12] = False  # and it moved right: its left columns are the wall now
    out = gap_fill(now, previous)
    assert out[15:19, 12:20].all()  # the band closed where the thing is above and below
    assert not out[:, 10:12].any()  # the columns it left stay background
    legs = np.zeros((40, 30), bool)
    legs[20:35, 10:13] = legs[20:35, 17:20] = True
    crossed = np.zeros_like(legs)
    crossed[20:35, 10:20] = True  # last frame the legs crossed
    assert np.array_equal(gap_fill(legs, crossed), legs)  # the gap between the legs stays open


def test_gap_fill_top_closes_a_notch_open_to_the_regions_top_only_for_a_thing_that_goes_on_above_it():
    from occlusar.moving.detect import gap_fill

    previous = np.zeros((40, 30), bool)
    previous[0:35, 0:25] = True  # last frame: a thing that goes on above the region and beyond its left side
    now = previous.copy()
    now[:, 22:25] = False  # it moved left: its right columns are the wall now
    now[0:12, 0:14] = False  # and its top left matches the wall behind: a notch open to the top and the side
    assert np.array_equal(gap_fill(now, previous), now)  # no foreground above the notch: the plain fill adds nothing
    out = gap_fill(now, previous, top=True)
    assert out[0:12, 0:14].all()  # the notch closed down from the top row
    assert np.array_equal(out[:, 14:], now[:, 14:])  # the columns it left stay background
    ducked = np.zeros_like(previous)
    ducked[10:35, 0:25] = True  # today the whole top is below the region's top row: it ducked
    assert np.array_equal(gap_fill(ducked, previous, top=True), ducked)
    broken = previous.copy()
    broken[3, 8:10] = False  # last frame's foreground did not run from the top down to the thing there
    out = gap_fill(now, broken, top=True)
    assert np.array_equal(out, now)  # nor beside those columns: the rows' runs there end at the scene
    # a leaning thing walked left: the strip its upper part left beside its side is the scene, not a notch
    lean = np.zeros_like(previous)
    for r in range(35):
        lean[r, 8 + r // 4 : 18 + r // 4] = True
    walked = np.zeros_like(lean)
    for r in range(35):
        walked[r, 6 + r // 4 : 16 + r // 4] = True
    walked[0:10, 10:14] = False  # and camouflage took the top of its middle
    out = gap_fill(walked, lean, top=True)
    assert not (out & ~walked)[:, 16:].any()  # the columns on its right are not held
    assert out[0:10, 10:14].all()  # the notch, between the thing on both sides, closed


def test_side_fill_closes_a_notch_cut_into_a_things_side_below_the_top_unless_the_plate_explains_it():
    from occlusar.moving.detect import side_fill

    thing = np.zeros((40, 30), bool)
    thing[0:35, 6:20] = True  # an upright thing standing above the region
    now = thing.copy()
    now[0:15, 6:13] = False  # camouflage cut its top left: a notch open to the top, 7 px deep
    nothing = np.zeros_like(now)
    valid = np.ones_like(now)
    out = side_fill(now, nothing, valid, 4, 0.5)
    assert np.array_equal(out, thing)  # the notch closed out to the outline below it, nothing beyond
    mirrored = side_fill(now[:, ::-1], nothing, valid, 4, 0.5)
    assert np.array_equal(mirrored, thing[:, ::-1])  # the same on the right side
    wall = np.zeros_like(now)
    wall[0:15, 6:13] = True
    wall[0:15, 6:9] = False  # the plate explains 4 / 7 of the notch's pixels: the wall as reconstructed
    assert np.array_equal(side_fill(now, wall, valid, 4, 0.5), now)
    assert np.array_equal(side_fill(now, nothing, valid, 8, 0.5), now)  # a step below step_px: not a notch
    assert np.array_equal(side_fill(now[5:], nothing[5:], valid[5:], 4, 0.5), thing[5:])  # notch rows 0-9 there
    below = np.zeros((40, 30), bool)
    below[3:38] = now[0:35]  # the same blob not reaching the region's top: its top is its own
    assert np.array_equal(side_fill(below, nothing, valid, 4, 0.5), below)
    lean = np.zeros_like(now)
    for r in range(35):
        lean[r, 6 + r // 2 : 18 + r // 2] = True  # a leaning thing: its outline moves a pixel every other row
    assert np.array_equal(side_fill(lean, nothing, valid, 4, 0.5), lean)


def test_the_holes_that_the_gap_fills_enclose_are_filled():
    from occlusar.moving.detect import fill_holes, gap_fill

    now = np.zeros((30, 40), bool)
    now[:, 0:12] = True  # a box filling the region's left, standing above it
    now[0:4, 30:40] = now[20:30, 12:40] = True  # and its right and bottom; camouflage took its middle
    now[0:4, 12:30] = False  # open to the top there
    previous = np.zeros_like(now)
    previous[:, 0:34] = True  # last frame it was found whole (its right edge walked out of the strip 34-40)
    out = gap_fill(now, previous, top=True)
    hole = ~out[4:20, 12:30]
    assert hole.all() and out[0:4].all()  # the fills closed the notch's mouth and left its middle open
    assert fill_holes(out)[4:20, 12:30].all()  # which the refill closes
    assert np.array_equal(fill_holes(now), now)  # a notch open to the region's border is not a hole
    assert not fill_holes(out)[4:20, 34:40].any()  # nor is the strip the thing left


def test_range_difference_is_the_largest_channel_outside_the_plates_window_range():
    # the definition written with numpy (per-channel min/max over the window, the largest excess, 0 inside)
    plate = _texture(3, 37, 53)
    frame = _frame(plate, (1.2, 0.9, 1.0), shift=(2, -1), noise=4.0).astype(np.float32)
    t = 2
    pad = np.pad(plate, ((t, t), (t, t), (0, 0)), mode="constant", constant_values=np.nan)
    win = np.stack([pad[dy : dy + 37, dx : dx + 53] for dy in range(2 * t + 1) for dx in range(2 * t + 1)])
    lo, hi = np.nanmin(win, 0), np.nanmax(win, 0)
    want = np.maximum(np.maximum(lo - frame, frame - hi).max(-1), 0.0)
    got = range_difference(frame, plate, t)
    assert got.dtype == np.float32 and got.shape == (37, 53)
    assert np.array_equal(got, want.astype(np.float32))
    assert (got > 0).mean() > 0.1  # the shifted, re-exposed frame leaves the range in places


def _edge_plate(h=48, w=64, at=30):
    # a light surface meeting a dark one (a box's outline on the wall), softened as a render's edge is
    plate = np.zeros((h, w, 3), np.float32)
    plate[:, :at] = (200, 170, 120)
    plate[:, at:] = (110, 118, 64)
    return cv2.GaussianBlur(plate, (0, 0), 0.8)


def test_a_thing_of_a_colour_between_the_two_sides_of_a_plate_edge_is_found_up_to_its_outline():
    # the thing stands over the dark side, its outline a pixel from the edge; its colour lies inside each
    # channel's range of the two sides (the range over the window spans both beside the edge, so its outer
    # columns matched it) but off the segment between them, which a blend of the two would lie on
    plate = _edge_plate()
    frame = _frame(plate, noise=1.5)
    frame[:, 31:46] = (175, 160, 75)
    valid = np.ones(plate.shape[:2], bool)
    mask, _ = MoverDetector().detect(frame, plate.astype(np.uint8), valid, gains=(np.ones(3), 3.0))
    assert mask[4:-4, 31:45].all()  # out to its outline (the range alone: from column 32 or 33 on)
    assert not mask[:, :29].any() and not mask[:, 48:].any()


def test_a_plate_edge_off_by_two_pixels_is_not_a_thing():
    # misregistration: the frame shows the same edge two pixels over, its pixels blends of the two sides
    plate = _edge_plate()
    frame = _frame(_edge_plate(at=32), noise=1.5)
    valid = np.ones(plate.shape[:2], bool)
    mask, _ = MoverDetector().detect(frame, plate.astype(np.uint8), valid, gains=(np.ones(3), 3.0))
    assert not mask.any()
    f = cv2.GaussianBlur(frame.astype(np.float32), (0, 0), 0.8)
    q = cv2.GaussianBlur(plate, (0, 0), 0.8)
    d = range_difference(f, q, 2)
    assert (edge_difference(f, q, d, 2, 30.0, 8.0, 10.0) < 10.0).all()  # below the noise floor


def test_edge_difference_lies_between_the_range_and_the_nearest_window_colour():
    # never less than the range's difference, never more than the distance to the window's nearest colour
    # (the definition of the latter written with numpy), and the range's own where the window spans no edge
    plate = _edge_plate(37, 53, 20) + 0.15 * (_texture(3, 37, 53) - 120)  # an edge, faint texture either side
    plate[25:, 40:] = _texture(4, 37, 53)[25:, 40:]  # and a strong texture: no edge along one line
    frame = _frame(plate, (1.1, 0.9, 1.0), shift=(1, -2), noise=4.0).astype(np.float32)
    frame[8:20, 21:30] = (175, 160, 75)
    t = 2
    pad = np.pad(plate, ((t, t), (t, t), (0, 0)), mode="edge")
    win = np.stack([pad[dy : dy + 37, dx : dx + 53] for dy in range(2 * t + 1) for dx in range(2 * t + 1)])
    near = np.abs(win - frame[None]).max(-1).min(0)
    d = range_difference(frame, plate, t)
    got = edge_difference(frame, plate, d, t, 30.0, 8.0, 10.0)
    assert got.dtype == np.float32 and got.shape == d.shape
    assert (got >= d).all() and (got <= near + 1e-3).all()
    assert (got > d).any()  # raised somewhere beside the edge
    flat = (win.max(0) - win.min(0)).max(-1) <= 30.0
    assert np.array_equal(got[flat], d[flat])
    where = np.zeros(d.shape, bool)
    where[:, :22] = True  # only there
    part = edge_difference(frame, plate, d, t, 30.0, 8.0, 10.0, where=where)
    assert np.array_equal(part[where], got[where]) and np.array_equal(part[~where], d[~where])


def test_two_things_found_apart_stay_apart_and_a_things_own_crack_is_closed():
    m = np.zeros((60, 40), bool)
    m[0:50, 4:14] = True  # a near thing, on from above the region
    m[0:30, 18:30] = True  # a farther one beside it, its bottom higher up the picture
    m[44:50, 14:24] = True  # the near one's foot, reaching under the farther one
    out = cleanup(m, DetectConfig())
    assert not out[0:30, 14:18].any()  # the scene seen between them through a 4 px gap stays
    assert not out[30:44, 18:24].any()  # and below the farther one: no column filled down to the foot
    assert out[0:50, 6:12].all() and out[2:28, 20:28].all()
    from occlusar.moving.detect import close_apart

    one = np.zeros((60, 40), np.uint8)
    one[5:50, 5:30] = 1
    one[20:23, 5:20] = 0  # a crack into one thing
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    assert np.array_equal(close_apart(one, 3), cv2.morphologyEx(one, cv2.MORPH_CLOSE, k))
    assert close_apart(one, 3)[20:23, 8:20].all()
    two = one.copy()
    two[:, 34:38] = 1  # another thing, 4 px to the right: each closed on its own
    assert close_apart(two, 3)[20:23, 8:20].all() and not close_apart(two, 3)[:, 30:34].any()
    stacked = np.zeros((60, 40), np.uint8)
    stacked[5:25, 10:20] = stacked[29:50, 10:20] = 1  # a band across one thing matched the wall
    assert close_apart(stacked, 3)[25:29, 10:20].all()  # its pieces, one above the other, are joined


def test_gap_fill_top_does_not_close_the_gap_between_two_things_found_as_one_last_frame():
    from occlusar.moving.detect import gap_fill

    previous = np.zeros((60, 40), bool)
    previous[:, 0:31] = True  # last frame: two things found as one blob, the gap between them closed
    now = np.zeros_like(previous)
    now[:, 0:11] = True  # the near one, on above the region, leaning: its lower part reaches under the gap
    for r in range(20, 60):
        now[r, 11 : 11 + (r - 20) // 4] = True
    now[0:40, 18:31] = True  # the farther one beside it, its bottom higher up (it stands farther back)
    out = gap_fill(now, previous, top=True)
    assert not (out & ~now)[0:40].any()  # the scene between them stays
    notch = now.copy()
    notch[0:10, 4:8] = False  # a notch open to the top inside the near one: still closed
    assert gap_fill(notch, previous, top=True)[0:10, 4:8].all()
