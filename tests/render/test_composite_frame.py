"""composite_frame: the per-pixel depth test, the bias, ROI placement and halo-free blending."""

import numpy as np
import pytest

from occlusar.render.composite import DepthBias, composite_frame, visibility_mask


def test_depth_test_hides_virtual_behind_real_and_keeps_it_where_no_real_surface():
    frame = np.full((4, 5, 3), 10, np.uint8)
    vdepth = np.array([[2.0, 2.0, 2.0, 0.0, 2.0]] * 4, np.float32)
    real = np.array([[1.0, 3.0, 0.0, 1.0, 2.0]] * 4, np.float32)  # nearer, farther, none, n/a, equal
    vrgb = np.full((4, 5, 3), 200, np.uint8)
    out, mask = composite_frame(frame, vrgb, vdepth, real, DepthBias(0.0, 0.0))
    assert mask[0].tolist() == [0, 255, 255, 0, 0]
    assert out[0, :, 0].tolist() == [10, 200, 200, 10, 10]
    assert out.dtype == np.uint8 and mask.dtype == np.uint8 and mask.shape == (4, 5)
    # a virtual surface equal to the real one (resting on it) wins with the default bias
    _, mask = composite_frame(frame, vrgb, vdepth, real)
    assert mask[0].tolist() == [0, 255, 255, 0, 255]
    # no occlusion handling: every virtual pixel is drawn
    _, mask = composite_frame(frame, vrgb, vdepth, None)
    assert mask[0].tolist() == [255, 255, 255, 0, 255]


def test_bias_is_relative_plus_absolute():
    b = DepthBias(abs_m=0.01, rel=0.01)
    real = np.array([1.0, 10.0])
    assert np.allclose(b.threshold(real), [1.02, 10.11])
    v = np.array([1.015, 10.2])
    assert visibility_mask(v, real, b).tolist() == [True, False]


def test_roi_layers_land_at_their_offset_and_full_frame_real_depth_is_cropped():
    frame = np.zeros((6, 8, 3), np.uint8)
    vdepth = np.ones((2, 3), np.float32)
    vrgb = np.full((2, 3, 3), 255, np.uint8)
    real_full = np.full((6, 8), 5.0, np.float32)
    real_full[3, 5] = 0.5  # a real thing in front of one virtual pixel
    out, mask = composite_frame(frame, vrgb, vdepth, real_full, roi=(3, 2, 6, 4))
    expect = np.zeros((6, 8), np.uint8)
    expect[2:4, 3:6] = 255
    expect[3, 5] = 0
    assert np.array_equal(mask, expect)
    assert np.array_equal(out[..., 0], expect)
    with pytest.raises(ValueError):
        composite_frame(frame, vrgb, vdepth, None, roi=(0, 0, 4, 4))


def test_premultiplied_edges_blend_without_halo():
    # a white object on a white frame: a partly covered silhouette pixel must stay white (no dark rim)
    frame = np.full((1, 3, 3), 255, np.uint8)
    alpha = np.array([[255, 128, 64]], np.uint8)
    vrgb = np.repeat(alpha[..., None], 3, axis=2)  # white x coverage, as the multisample resolve gives
    out, mask = composite_frame(frame, vrgb, np.ones((1, 3), np.float32), None, virtual_alpha=alpha)
    assert np.all(out == 255) and np.all(mask == 255)
    # a black object over a grey frame: coverage 64/255 darkens by exactly that fraction
    frame = np.full((1, 3, 3), 200, np.uint8)
    out, _ = composite_frame(
        frame, np.zeros((1, 3, 3), np.uint8), np.ones((1, 3), np.float32), None, virtual_alpha=alpha
    )
    assert out[0, :, 0].tolist() == [0, round(200 * 127 / 255), round(200 * 191 / 255)]


def test_blend_premultiplied_places_layer_and_thresholds_coverage_at_half():
    from occlusar.render.composite import blend_premultiplied

    frame = np.full((3, 6, 3), 100, np.uint8)
    alpha = np.array([[0, 64, 127, 129, 255]], np.uint8)
    rgb = np.repeat(alpha[..., None], 3, axis=2)  # white, premultiplied
    out, mask = blend_premultiplied(frame, rgb, alpha, roi=(1, 1, 6, 2))
    assert mask[1].tolist() == [0, 0, 0, 0, 255, 255] and mask[0].max() == 0 and mask[2].max() == 0
    expect = [100] + [round(a + 100 * (255 - a) / 255) for a in alpha[0].astype(int)]
    assert np.abs(out[1, :, 0].astype(int) - expect).max() <= 1
    assert np.all(out[0] == 100) and np.all(out[2] == 100)


def test_a_pixel_at_exactly_half_is_decided_by_its_neighbourhood():
    """2 of 4 samples covered: inside the object's side of the edge where the 3x3 mean coverage is at least
    half, outside where it is less."""
    from occlusar.render.composite import blend_premultiplied

    frame = np.zeros((3, 3, 3), np.uint8)
    for alpha, centre in [
        ([[255, 255, 255], [255, 128, 0], [255, 0, 0]], 255),  # mean 156: the covered side
        ([[0, 0, 0], [255, 128, 0], [0, 0, 0]], 0),  # mean 43: a spur into the empty side
    ]:
        a = np.array(alpha, np.uint8)
        _, mask = blend_premultiplied(frame, np.repeat(a[..., None], 3, axis=2), a, roi=(0, 0, 3, 3))
        assert mask[1, 1] == centre
        assert np.array_equal(mask[a != 128] > 0, a[a != 128] >= 128)  # the others by the threshold alone


def test_blend_patches_lists_the_half_covered_pixels_the_mask_left_out():
    """The pixels at exactly half coverage that the tie rule put outside the mask come back in `half_lost`
    (frame coordinates), and no others: a pass that keeps the objects' colours needs them."""
    from occlusar.render.composite import Occluded, blend_patches

    frame = np.zeros((7, 8, 3), np.uint8)
    a = np.zeros((5, 5), np.uint8)
    a[0:3, 0:3] = 255
    a[1, 1] = 128  # inside a covered neighbourhood: in the mask
    a[4, 1] = 128  # a lone spur: left out
    patch = Occluded((2, 1, 7, 6), np.repeat(a[..., None], 3, axis=2), a, [])
    lost: list = []
    _, mask = blend_patches(frame, [patch], half_lost=lost)
    assert len(lost) == 1
    ys, xs = lost[0]
    assert list(zip(ys.tolist(), xs.tolist())) == [(5, 3)]
    assert mask[5, 3] == 0 and mask[2, 3] == 255
    assert np.array_equal(mask[1:6, 2:7] > 0, (a >= 128) & ~((a == 128) & (np.arange(5)[:, None] == 4)))
