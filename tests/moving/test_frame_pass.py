"""The moving pass's per-frame pieces that need a renderer: the objects' depth taken from the composite's render."""

import numpy as np
import pytest
import trimesh

from occlusar.geometry import cam_from_world_looking_at
from occlusar.moving.frame_pass import MovingOccluders
from occlusar.render.composite import OcclusionRenderer
from occlusar.render.virtual import VirtualObject
from occlusar.view.offscreen import Renderer

W, H = 160, 120


@pytest.fixture
def scene():
    floor = trimesh.creation.box(extents=(4.0, 4.0, 0.02))
    floor.apply_translation((0, 0, -0.01))
    rng = np.random.default_rng(0)
    floor.visual = trimesh.visual.ColorVisuals(floor, vertex_colors=rng.integers(0, 255, (len(floor.vertices), 4)))
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.6))
    box.apply_translation((0, 0, 0.3))
    obj = VirtualObject("box", None, trimesh.Scene(box), np.eye(4))
    K = np.array([[150.0, 0, W / 2], [0, 150.0, H / 2], [0, 0, 1]])
    cfw = cam_from_world_looking_at(np.array([0.0, -3.0, 1.2]), np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 1.0]))
    r = Renderer(W, H)
    occ = OcclusionRenderer(K, W, H, [obj], floor, r)
    mov = MovingOccluders(r, floor, occ, (W, H))
    yield occ, mov, cfw
    mov.close()
    occ.close()
    r.close()


def test_the_objects_depth_comes_from_the_composites_render_of_the_same_pose(scene):
    occ, mov, cfw = scene
    rect = (0, 0, W, H)
    exact = occ.renderer.render_depth(occ.K, cfw, W, H, only=occ.names, znear=occ.znear, zfar=occ.zfar)
    occ.latest = None
    plates = mov.render_plates(cfw)
    assert plates.latest is None  # no render of this pose yet: the objects' depth is drawn with the plates
    assert plates.virtual is not None and len(plates.virtual) == len(plates.regions)
    patches = occ.render_occluded(cfw)
    latest = mov.render_plates(cfw).latest
    assert latest is not None and mov._drawn_depth(rect, latest) is not None
    reused = mov._virtual_depth(rect, rect, cfw, latest)
    seen = np.zeros((H, W), bool)
    for p in patches:
        x0, y0, x1, y1 = p.roi
        seen[y0:y1, x0:x1] |= p.alpha > 0
    assert seen.sum() > 500
    # wherever the composite drew the box, the reused depth is the box's, grown by a pixel (never nearer)
    assert np.all(reused[seen] > 0)
    both = seen & (exact > 0)
    assert both.sum() > 0.95 * seen.sum()
    rel = (reused[both] - exact[both]) / exact[both]
    assert rel.min() > -2e-3 and np.median(np.abs(rel)) < 5e-3
    # another pose: the composite's render is not this frame's, the pass draws its own
    other = cfw.copy()
    other[0, 3] += 0.05
    assert mov.render_plates(other).latest is None


def test_colour_guided_filter_equals_the_per_window_least_squares():
    # He et al.'s guided filter written with numpy's reductions (a batched solve per pixel): the same values
    import cv2

    from occlusar.moving.frame_pass import colour_guided_filter

    rng = np.random.default_rng(4)
    guide = cv2.GaussianBlur(rng.uniform(0, 1, (41, 57, 3)).astype(np.float32), (0, 0), 1.5)
    src = (rng.uniform(size=(41, 57)) > 0.5).astype(np.float32)
    r, eps = 3, 1e-3

    def box(x):
        return cv2.boxFilter(x, -1, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT)

    mg, mp = box(guide), box(src)
    cov = box(guide * src[..., None]) - mg * mp[..., None]
    S = np.empty(guide.shape[:2] + (3, 3), np.float64)
    for i in range(3):
        for j in range(3):
            S[..., i, j] = box(guide[..., i] * guide[..., j]) - mg[..., i] * mg[..., j] + (eps if i == j else 0.0)
    a = np.linalg.solve(S, cov[..., None].astype(np.float64))[..., 0]
    b = mp - (a * mg).sum(-1)
    want = (box(a.astype(np.float32)) * guide).sum(-1) + box(b.astype(np.float32))
    got = colour_guided_filter(guide, src, r, eps)
    assert got.shape == src.shape and got.dtype == np.float32
    assert np.allclose(got, want, atol=1e-4)
    assert got.min() < 0.2 and got.max() > 0.8  # it follows the source, not its mean


def test_the_mask_is_shrunk_by_shrink_px_before_its_edges_are_snapped(scene):
    import dataclasses

    occ, mov, cfw = scene
    plates = mov.render_plates(cfw)
    x0, y0, x1, y1 = plates.regions[0]
    # the frame: the region's plate at full size (the scene as reconstructed), with a flat magenta thing
    # standing in front of the box
    import cv2

    colour = plates.raw[0][0]
    frame = np.zeros((H, W, 3), np.uint8)
    big = cv2.resize(colour, (2 * colour.shape[1], 2 * colour.shape[0]), interpolation=cv2.INTER_LINEAR)
    frame[y0:y1, x0:x1] = big[: y1 - y0, : x1 - x0]
    cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
    frame[cy - 30 : y1, cx - 12 : cx + 12] = (255, 0, 255)
    areas = []
    for px in (0, 1):
        mov.cfg = dataclasses.replace(mov.cfg, shrink_px=px)
        mov.previous = np.zeros((H, W), bool)
        found = mov.find(frame, plates)
        areas.append(int((found.matte > 127).sum()))
        assert found.foreground_px > 0
    # a 24 px wide thing: the matte one pixel in on each side (the frame's edges are sharp, the snap keeps
    # the shrunk mask's edge), and the detector's state is the mask as found in both
    assert areas[0] > areas[1] > 0
    ring = 24 + 2 * (y1 - cy + 30)  # the thing's outline in the region, one pixel wide
    assert 0.5 * ring < areas[0] - areas[1] < 2 * ring


def test_the_mask_is_shrunk_only_near_strong_evidence():
    # the blur carries a thing's colour out only where it differs strongly: a mask whose edge is held by
    # weak evidence alone (the thing's colour close to the scene's) stands at its outline and is kept
    from occlusar.moving.frame_pass import shrink_found

    mask = np.zeros((40, 60), bool)
    mask[10:30, 10:50] = True  # full size
    strong = np.zeros((20, 30), bool)
    strong[5:15, 5:14] = True  # working scale (2x): the left part of the thing differs strongly
    got = shrink_found(mask, strong, 1)
    assert not (got & ~mask).any()
    # near the strong evidence the outline comes in by a pixel; away from it the mask is as found
    assert not got[10:30, 10].any() and got[11:29, 11].all()
    assert got[10:30, 49].all() and got[10, 32:50].all() and got[29, 32:50].all()
    assert not got[10, 11:28].any() and not got[29, 11:28].any()
    # strong evidence everywhere: the plain erosion
    import cv2

    everywhere = shrink_found(mask, np.ones((20, 30), bool), 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    assert np.array_equal(everywhere, cv2.erode(mask.astype(np.uint8), disc) > 0)


def test_the_shrink_keeps_the_pixels_whose_colour_is_the_things_own():
    # near strong evidence the mask stands proud of a thing where the blur carried its colour out over the
    # scene: those pixels show the scene at full size and go; where the mask already stands at the thing's
    # outline its edge pixels show the thing and stay
    from occlusar.moving.frame_pass import shrink_found

    mask = np.zeros((40, 60), bool)
    mask[10:30, 10:50] = True  # full size
    strong = np.ones((20, 30), bool)  # working scale: strong evidence all along the outline
    eroded = shrink_found(mask, strong, 1)
    assert eroded.sum() < mask.sum()
    rng = np.random.default_rng(0)
    scene = np.clip(rng.normal((90, 160, 135), 3, (40, 60, 3)), 0, 255).astype(np.uint8)
    thing = np.array((140, 60, 160), np.uint8)
    at_outline = scene.copy()
    at_outline[10:30, 10:50] = thing
    assert np.array_equal(shrink_found(mask, strong, 1, at_outline, 0.5), mask)
    proud = scene.copy()
    proud[11:29, 11:49] = thing  # the mask one pixel out over the scene all round
    assert np.array_equal(shrink_found(mask, strong, 1, proud, 0.5), eroded)
    # half of each: the left side at the outline, the right side proud
    half = scene.copy()
    half[10:30, 10:30] = thing
    half[11:29, 30:49] = thing
    got = shrink_found(mask, strong, 1, half, 0.5)
    assert got[10:30, 10].all() and got[10, 10:28].all()
    assert not got[:, 49].any() and not got[10, 32:50].any() and got[11:29, 48].all()
    # without the frame (or keep 0): the erosion near strong evidence, as before
    assert np.array_equal(shrink_found(mask, strong, 1, at_outline, 0.0), eroded)


def test_apply_hide_within_its_box_is_apply_hide_over_the_frame():
    from occlusar.moving.frame_pass import apply_hide

    rng = np.random.default_rng(5)
    out = rng.integers(0, 255, (H, W, 3), np.uint8)
    frame = rng.integers(0, 255, (H, W, 3), np.uint8)
    mask = np.where(rng.random((H, W)) < 0.5, 255, 0).astype(np.uint8)
    hide = np.zeros((H, W), np.float32)
    hide[30:70, 50:90] = rng.random((40, 40)) * (rng.random((40, 40)) < 0.7)
    box = (40, 20, 100, 80)  # holds every nonzero hide value, larger than their rectangle
    a, b = out.copy(), out.copy()
    na, ma = apply_hide(a, frame, mask, hide)
    nb, mb = apply_hide(b, frame, mask, hide, box)
    assert na == nb > 0 and np.array_equal(a, b) and np.array_equal(ma, mb) and not np.array_equal(a, out)
    assert np.array_equal(mask, np.where(mask > 0, 255, 0))  # the mask given is not changed
    assert apply_hide(out.copy(), frame, mask, hide, (0, 0, 20, 20)) == (0, mask)  # an empty box: nothing


def test_the_exposure_fit_leaves_out_last_frames_foreground_so_a_thing_covering_the_view_stays_found(scene):
    import cv2

    occ, mov, cfw = scene
    plates = mov.render_plates(cfw)
    x0, y0, x1, y1 = plates.regions[0]
    colour = plates.raw[0][0]
    big = cv2.resize(colour, (2 * colour.shape[1], 2 * colour.shape[0]), interpolation=cv2.INTER_LINEAR)
    still = np.zeros((H, W, 3), np.float32)
    still[y0:y1, x0:x1] = big[: y1 - y0, : x1 - x0]
    # a thing whose colours lie near the scene's (the scene's own colours, turned and greener) walks in
    # from the region's left and covers all of it: some of its pixels agree with the plate under a gain
    # that leans towards it, so a fit on every pixel follows it frame by frame
    thing = still[y0:y1, x0:x1][::-1, ::-1] * np.float32([0.8, 1.12, 0.8])
    rng = np.random.default_rng(0)
    found, gains = [], []
    for share in (0.0, 0.2, 0.4, 0.55, 0.7, 0.85, 1.0):
        frame = still.copy()
        c = int(share * (x1 - x0))
        frame[y0:y1, x0 : x0 + c] = thing[:, :c]
        frame = np.clip(frame + rng.normal(0, 2.5, frame.shape), 0, 255).astype(np.uint8)
        out = mov.find(frame, plates)
        truth = np.zeros((H, W), bool)
        truth[y0:y1, x0 : x0 + c] = True
        assert not (out.matte > 127)[~truth].any()
        found.append(int((out.matte > 127).sum()) / max(int(truth.sum()), 1))
        gains.append(mov.detector.gain.copy())
    # the exposure did not change: the gain stays the one fitted before the thing came (a fit on every pixel
    # reached 0.3-0.6, every threshold then wrong, and found a sixth of the thing at the end)
    assert np.abs(np.array(gains) - gains[0]).max() < 0.02
    assert found[1] > 0.1 and found[-1] > 0.3


def test_the_carried_mask_and_the_foreground_count_are_the_plain_computations(scene):
    import cv2

    occ, mov, cfw = scene
    rng = np.random.default_rng(3)
    mov.previous = rng.random((H, W)) < 0.2
    mov.previous_pose = cfw
    turned = cfw.copy()
    turned[:3, :3] = cv2.Rodrigues(np.array([0.01, -0.02, 0.015]))[0] @ cfw[:3, :3]
    mask, _ = mov._carried(turned)
    K = occ.K.copy()
    K[:2, 2] -= 0.5
    Hm = K @ turned[:3, :3] @ cfw[:3, :3].T @ np.linalg.inv(K)
    plain = cv2.warpPerspective(mov.previous.astype(np.uint8), Hm, (W, H), flags=cv2.INTER_NEAREST) > 0
    assert mask.dtype == bool and np.array_equal(mask, plain) and 0 < mask.sum() < mask.size
    # the count over the regions written is the count over the frame
    plates = mov.render_plates(cfw)
    x0, y0, x1, y1 = plates.regions[0]
    frame = np.zeros((H, W, 3), np.uint8)
    frame[y0:y1, x0:x1] = (255, 0, 255)
    mov.previous, mov.previous_pose = np.zeros((H, W), bool), None
    found = mov.find(frame, plates)
    assert found.foreground_px == int(mov.previous.sum()) > 0
