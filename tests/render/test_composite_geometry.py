"""Occlusion masks on exact geometry with known poses, against ray-cast analytic answers (no SfM)."""

import numpy as np
import pytest
import trimesh

from occlusar.geometry import cam_from_world_looking_at, se3
from occlusar.render.composite import DepthBias, OcclusionRenderer, blend_patches, composite_frame
from occlusar.render.virtual import VirtualObject
from occlusar.view.offscreen import Renderer

W, H = 120, 90
K = np.array([[90.0, 0, 60.0], [0, 90.0, 45.0], [0, 0, 1]])  # COLMAP pixel convention


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(W, H)
    yield r
    r.close()


def rays(cam_from_world):
    """Camera centre (3,) and per-pixel world directions (H, W, 3) scaled so that t = camera depth."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)  # pixel centres, COLMAP's convention
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    R = cam_from_world[:3, :3]
    return -R.T @ cam_from_world[:3, 3], d_cam @ R


def ray_box(o, d, lo, hi):
    """Depth (H, W) of the first hit of each ray with the box [lo, hi], inf where it misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (np.asarray(lo) - o) / d, (np.asarray(hi) - o) / d
    tn = np.nanmax(np.minimum(t1, t2), axis=-1)
    tf = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((tn <= tf) & (tn > 0), tn, np.inf)


def ray_rect_z(o, d, z0, lo_xy, hi_xy):
    """Depth of the hit with the rectangle z = z0, lo_xy <= (x, y) <= hi_xy; inf where it misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z0 - o[2]) / d[..., 2]
    p = o + t[..., None] * d
    inside = (t > 0) & np.all((p[..., :2] >= lo_xy) & (p[..., :2] <= hi_xy), axis=-1)
    return np.where(inside, t, np.inf)


def box_mesh(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(hi - lo, transform=se3(np.eye(3), (lo + hi) / 2))


def virtual(name, mesh):
    return VirtualObject(name, None, trimesh.Scene(mesh), np.eye(4))


def assert_matches_within_a_pixel(mask, analytic):
    """Every disagreement lies within one pixel of an analytic edge, and there are few of them."""
    import cv2

    a = analytic.astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(a, k).astype(bool) & ~cv2.erode(a, k, borderType=cv2.BORDER_REPLICATE).astype(bool)
    got = mask > 0
    wrong = got != analytic
    assert not np.any(wrong & ~edge), f"{np.count_nonzero(wrong & ~edge)} pixels wrong away from edges"
    assert np.count_nonzero(wrong) <= 0.5 * np.count_nonzero(edge)
    iou = np.count_nonzero(got & analytic) / np.count_nonzero(got | analytic)
    assert iou > 0.93, iou


def run(renderer, cam_from_world, objects, scene_mesh, bias=DepthBias()):  # noqa: B008 - frozen
    """Both occlusion paths: two passes + per-pixel depth test, and one pass with the scene as depth mask."""
    occ = OcclusionRenderer(K, W, H, objects, scene_mesh, renderer)
    try:
        layers = occ.render(cam_from_world)
        patches = occ.render_occluded(cam_from_world, bias.rel)
    finally:
        occ.close()
    frame = np.full((H, W, 3), 50, np.uint8)
    out, mask = composite_frame(frame, layers.rgb, layers.depth, layers.real_depth, bias, layers.alpha, layers.roi)
    out1, mask1 = blend_patches(frame, patches)
    return (out, out1), (mask, mask1), layers


def test_box_behind_box(renderer):
    cfw = cam_from_world_looking_at([0.3, -3.0, 1.0], [0.0, 0.0, 0.5])
    real_lo, real_hi = [-0.6, -1.0, 0.0], [0.05, -0.6, 1.2]  # a real box nearer to the camera
    virt_lo, virt_hi = [-0.4, -0.2, 0.0], [0.5, 0.4, 0.9]  # a virtual box partly behind it
    o, d = rays(cfw)
    tv, tr = ray_box(o, d, virt_lo, virt_hi), ray_box(o, d, real_lo, real_hi)
    analytic = np.isfinite(tv) & (tv < tr)
    assert 0.2 < np.count_nonzero(analytic) / np.count_nonzero(np.isfinite(tv)) < 0.9  # really partly hidden
    outs, masks, _ = run(renderer, cfw, [virtual("v", box_mesh(virt_lo, virt_hi))], box_mesh(real_lo, real_hi))
    for _out, mask in zip(outs, masks):
        assert_matches_within_a_pixel(mask, analytic)
    # the real mesh never reaches colour: the frame is untouched wherever no virtual sample is visible
    assert np.all(outs[0][masks[0] == 0] == 50)
    import cv2

    far = cv2.dilate(masks[1], np.ones((3, 3), np.uint8)) == 0
    assert np.all(outs[1][far] == 50)


def test_object_resting_on_plane_has_no_z_fighting(renderer):
    cfw = cam_from_world_looking_at([0.2, -1.6, 1.1], [0.2, 0.0, 0.0])
    floor_lo, floor_hi = [-3.0, -3.0, -0.05], [3.0, 3.0, 0.0]
    box_lo, box_hi = [-0.3, -0.2, 0.0], [0.05, 0.2, 0.3]  # stands on the floor
    rug_lo, rug_hi = np.array([0.25, -0.3]), np.array([0.7, 0.3])  # lies exactly on the floor (z = 0)
    rug = trimesh.Trimesh(
        [[*rug_lo, 0], [rug_hi[0], rug_lo[1], 0], [*rug_hi, 0], [rug_lo[0], rug_hi[1], 0]], [[0, 1, 2], [0, 2, 3]]
    )
    o, d = rays(cfw)
    t_box, t_rug = ray_box(o, d, box_lo, box_hi), ray_rect_z(o, d, 0.0, rug_lo, rug_hi)
    analytic = np.isfinite(t_box) | np.isfinite(t_rug)  # nothing real is in front of either
    _, masks, _ = run(
        renderer, cfw, [virtual("box", box_mesh(box_lo, box_hi)), virtual("rug", rug)], box_mesh(floor_lo, floor_hi)
    )
    rug_px = np.isfinite(t_rug) & ~np.isfinite(t_box)
    import cv2

    inner = cv2.erode(rug_px.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    for mask in masks:
        assert_matches_within_a_pixel(mask, analytic)
        assert inner.sum() > 200 and np.all(mask[inner] == 255)  # coplanar rug: every inner pixel wins


def test_object_half_out_of_frame_and_roi_equals_full_frame(renderer):
    cfw = cam_from_world_looking_at([0.0, -3.0, 0.5], [0.0, 0.0, 0.5])
    wall_lo, wall_hi = [-5.0, 1.0, -2.0], [5.0, 1.2, 3.0]
    # right image edge at x = (W - cx) / fx * depth = 2.0 at depth 3; the box spans x 1.4..2.6
    virt_lo, virt_hi = [1.4, -0.3, 0.2], [2.6, 0.3, 0.8]
    o, d = rays(cfw)
    tv, tr = ray_box(o, d, virt_lo, virt_hi), ray_box(o, d, wall_lo, wall_hi)
    analytic = np.isfinite(tv) & (tv < tr)
    assert analytic[:, -1].any() and not analytic[:, : W // 2].any()
    obj = virtual("v", box_mesh(virt_lo, virt_hi))
    _, masks, layers = run(renderer, cfw, [obj], box_mesh(wall_lo, wall_hi))
    for mask in masks:
        assert_matches_within_a_pixel(mask, analytic)
    x0, y0, x1, y1 = layers.roi
    assert x1 == W and (x1 - x0) * (y1 - y0) < 0.6 * W * H  # rendered only around the object
    # the cropped render is the full-frame render, pixel for pixel
    renderer.add_mesh("full", obj.scene)
    rgba, depth = renderer.render_rgba(K, cfw, W, H, only=["full"], znear=1e-3, zfar=100.0)
    renderer.remove_mesh("full")
    full = depth > 0
    assert np.count_nonzero(full[y0:y1, x0:x1] != (layers.depth > 0)) <= 2
    assert not full[:, :x0].any() and not full[:y0].any() and not full[y1:].any()
    assert np.abs(rgba[y0:y1, x0:x1, :3].astype(int) - layers.rgb).max() <= 2


def test_object_out_of_view_gives_no_layers(renderer):
    cfw = cam_from_world_looking_at([0.0, -3.0, 0.5], [0.0, 0.0, 0.5])
    behind = virtual("behind", box_mesh([-0.2, -4.5, 0.3], [0.2, -4.0, 0.7]))  # behind the camera
    aside = virtual("aside", box_mesh([8.0, -0.2, 0.3], [9.0, 0.2, 0.7]))  # far outside the field of view
    occ = OcclusionRenderer(K, W, H, [behind, aside], None, renderer)
    try:
        assert occ.object_rects(cfw) == [None, None]
        assert occ.render(cfw) is None
    finally:
        occ.close()


def test_far_apart_objects_render_as_separate_patches_with_the_same_result(renderer):
    cfw = cam_from_world_looking_at([0.0, -3.0, 0.5], [0.0, 0.0, 0.5])
    wall = box_mesh([-5.0, 1.0, -2.0], [5.0, 1.2, 3.0])
    objs = [
        virtual("left", box_mesh([-1.6, -0.2, 0.9], [-1.3, 0.2, 1.2])),
        virtual("right", box_mesh([1.3, -0.2, -0.1], [1.6, 0.2, 0.2])),
    ]
    occ = OcclusionRenderer(K, W, H, objs, wall, renderer, quantum=8)
    try:
        rects = occ.object_rects(cfw)
        patches = occ.render_occluded(cfw)
        occ.cluster_waste = 1e9  # one patch over the union
        (whole,) = occ.render_occluded(cfw)
    finally:
        occ.close()
    assert len(patches) == 2
    a, b = (p.roi for p in patches)
    assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])  # disjoint
    union = occ.roi(rects)
    assert sum((p.roi[2] - p.roi[0]) * (p.roi[3] - p.roi[1]) for p in patches) < 0.5 * (
        (union[2] - union[0]) * (union[3] - union[1])
    )
    frame = np.zeros((H, W, 3), np.uint8)
    _, mask = blend_patches(frame, patches)
    out_union, mask_union = blend_patches(frame, [whole])
    assert np.count_nonzero(mask) > 300 and np.count_nonzero(mask != mask_union) <= 2


def test_split_mesh_partitions_faces_and_culled_chunks_give_the_same_mask(renderer):
    from occlusar.render.composite import split_mesh

    floor = trimesh.creation.box((6.0, 6.0, 0.1), transform=se3(np.eye(3), [0, 0, -0.05]))
    floor = floor.subdivide().subdivide().subdivide()  # 768 faces
    chunks = split_mesh(floor, max_faces=100)
    assert len(chunks) > 4 and sum(len(c.faces) for c, _ in chunks) == len(floor.faces)
    assert np.isclose(sum(c.area for c, _ in chunks), floor.area)
    cfw = cam_from_world_looking_at([1.2, -0.9, 1.1], [1.2, 0.7, 0.0])
    obj = virtual("box", box_mesh([1.0, 0.5, -0.1], [1.35, 0.9, 0.3]))  # sunk 10 cm into the floor
    masks = []
    for chunk_faces in (100, 10**6):
        occ = OcclusionRenderer(K, W, H, [obj], floor, renderer, chunk_faces=chunk_faces)
        try:
            patches = occ.render_occluded(cfw)
            if chunk_faces == 100:
                assert 0 < len(occ._chunks_in(patches[0].roi, cfw)) < len(occ.scene_chunks)
        finally:
            occ.close()
        masks.append(blend_patches(np.zeros((H, W, 3), np.uint8), patches)[1])
    assert np.count_nonzero(masks[0]) > 300 and np.count_nonzero(masks[0] != masks[1]) <= 2
