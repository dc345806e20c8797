"""Texturing on a small analytic scene: a painted floor plane with a red square floating above it, seen by three
posed photos rendered by ray casting (no SfM). Checks the atlas limits, the depth test, the seam levelling and
that the written OBJ, rendered again, shows the photos' colours."""

import cv2
import numpy as np
import pytest

from occlusar.camera import colmap_from_opencv
from occlusar.dense.views import DenseView
from occlusar.geometry import cam_from_world_looking_at, camera_center
from occlusar.mesh.atlas import shelf_pack
from occlusar.mesh.raster import bilinear_rgb
from occlusar.mesh.seam_levelling import seam_pairs
from occlusar.mesh.texture import TextureConfig, texture_mesh, write_textured

W, H, F = 320, 240, 260.0
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])  # OpenCV convention
CENTRES = [(-1.2, -2.2, 2.6), (0.0, -2.4, 2.8), (1.2, -2.2, 2.6)]
LIFT = 0.5  # height of the red square over the floor
SQUARE = 0.25  # its half side


def floor_colour(x, y):
    """(M, 3) float colour of the floor at world (x, y): smooth enough for bilinear sampling."""
    return np.stack([128 + 90 * np.sin(3 * x), 128 + 90 * np.cos(2.5 * y), 128 + 60 * np.sin(2 * (x + y))], -1)


def grid(n, z, half):
    u = np.linspace(-half, half, n + 1)
    X, Y = np.meshgrid(u, u)
    v = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    i = np.arange(n * n).reshape(n, n)
    i = (i // n) * (n + 1) + i % n
    f = np.concatenate(
        [np.stack([i, i + 1, i + n + 2], -1).reshape(-1, 3), np.stack([i, i + n + 2, i + n + 1], -1).reshape(-1, 3)]
    )
    return v, f


def scene_mesh():
    v0, f0 = grid(24, 0.0, 1.0)
    v1, f1 = grid(4, LIFT, SQUARE)
    return np.concatenate([v0, v1]), np.concatenate([f0, f1 + len(v0)]), len(f0)


def photo(cam_from_world, gain=0.0):
    """Ray-cast image (H, W, 3) uint8 of the scene; `gain` brightens it (another exposure)."""
    j, i = np.mgrid[0:H, 0:W]
    d_cam = np.stack([(i - K[0, 2]) / F, (j - K[1, 2]) / F, np.ones_like(i, float)], -1).reshape(-1, 3)
    R = cam_from_world[:3, :3]
    d = d_cam @ R  # world directions (R^T d per row)
    c = camera_center(cam_from_world)
    out = np.zeros((len(d), 3))
    t_sq = (LIFT - c[2]) / d[:, 2]
    p_sq = c + t_sq[:, None] * d
    on_sq = (np.abs(p_sq[:, 0]) <= SQUARE) & (np.abs(p_sq[:, 1]) <= SQUARE)
    t = -c[2] / d[:, 2]
    p = c + t[:, None] * d
    out[:] = floor_colour(p[:, 0], p[:, 1])
    out[on_sq] = (220, 30, 30)
    return np.clip(out + gain, 0, 255).astype(np.uint8).reshape(H, W, 3)


def views_and_photos(gains=(0, 0, 0)):
    views = [
        DenseView(f"p{k}.jpg", K, cam_from_world_looking_at(c, (0, 0, 0)), W, H, 1.0) for k, c in enumerate(CENTRES)
    ]
    return views, [photo(v.cam_from_world, g) for v, g in zip(views, gains)]


@pytest.fixture(scope="module")
def textured():
    vertices, faces, _ = scene_mesh()
    views, photos = views_and_photos()
    return texture_mesh(vertices, faces, views, photos, TextureConfig(page_size=512))


def test_uvs_inside_pages_and_pages_within_the_limit(textured):
    uv = textured.atlas.page_uv()
    assert uv.min() >= 0 and uv.max() <= 1
    assert all(w <= 512 and h <= 512 for w, h in textured.atlas.page_sizes)
    assert [p.shape[:2] for p in textured.pages] == [(h, w) for w, h in textured.atlas.page_sizes]
    assert textured.stats["faces_untextured"] == 0 and textured.stats["views_used"] >= 2


def test_shelf_packing_stays_in_pages_without_overlap():
    rng = np.random.default_rng(3)
    sizes = rng.integers(1, 90, (300, 2))
    page, offset, pages = shelf_pack(sizes, 128)
    assert len(pages) > 1 and all(w <= 128 and h <= 128 for w, h in pages)
    occupied = [np.zeros((h, w), int) for w, h in pages]
    for (w, h), p, (x, y) in zip(sizes, page, offset):
        assert x + w <= pages[p][0] and y + h <= pages[p][1]
        occupied[p][y : y + h, x : x + w] += 1
    assert max(o.max() for o in occupied) == 1


def test_floor_hidden_by_the_square_in_a_photo_takes_another(textured):
    vertices, faces, n_floor = scene_mesh()
    labels = textured.labels
    # floor faces whose centroid the square hides from each camera (a ray from the centre through the square)
    cen = vertices[faces[:n_floor]].mean(1)
    for k, c in enumerate(CENTRES):
        c = np.asarray(c)
        t = (LIFT - c[2]) / (cen[:, 2] - c[2])
        p = c + t[:, None] * (cen - c)
        hidden = (np.abs(p[:, 0]) < SQUARE - 0.05) & (np.abs(p[:, 1]) < SQUARE - 0.05)
        assert hidden.sum() > 5
        assert not (labels[:n_floor][hidden] == k).any()


def test_seam_levelling_removes_an_exposure_step():
    vertices, faces, _ = scene_mesh()
    views, photos = views_and_photos(gains=(0, 35, 0))
    steps = {}
    for level in (False, True):
        tex = texture_mesh(vertices, faces, views, photos, TextureConfig(page_size=512, level_seams=level))
        a = tex.atlas
        pairs = seam_pairs(a)
        assert len(pairs) > 10, f"level_seams={level}"
        page_of = a.patch_page[a.vt_patch]
        col = np.zeros((len(a.vt_vertex), 3), np.float32)
        for k, page in enumerate(tex.pages):
            sel = page_of == k
            col[sel] = bilinear_rgb(page, a.vt_page_xy[sel])
        steps[level] = float(np.abs(col[pairs[:, 0]] - col[pairs[:, 1]]).mean())
    assert steps[True] < 0.4 * steps[False]


def test_consensus_levelling_evens_out_each_photos_vignetting():
    """Every photo darkened towards its corners (vignetting: 70 grey levels at the corners), which seams
    alone cannot see inside a patch: pulling the levelled colour towards the mean of the photos that see a
    vertex brings the texture closer to the true floor colour."""
    vertices, faces, _ = scene_mesh()
    j, i = np.mgrid[0:H, 0:W]
    r2 = (((i - W / 2) / (W / 2)) ** 2 + ((j - H / 2) / (H / 2)) ** 2) / 2
    views, photos = views_and_photos()
    photos = [np.clip(p - 70.0 * r2[..., None], 0, 255).astype(np.uint8) for p in photos]
    err = {}
    for w in (0.0, 0.6):
        tex = texture_mesh(vertices, faces, views, photos, TextureConfig(page_size=512, consensus_weight=w))
        a = tex.atlas
        page_of = a.patch_page[a.vt_patch]
        floor = (a.patch_label[a.vt_patch] >= 0) & (a.vt_vertex < 25 * 25)
        col = np.zeros((len(a.vt_vertex), 3), np.float32)
        for k, page in enumerate(tex.pages):
            sel = page_of == k
            col[sel] = bilinear_rgb(page, a.vt_page_xy[sel])
        v = vertices[a.vt_vertex[floor]]
        err[w] = float(np.abs(col[floor] - floor_colour(v[:, 0], v[:, 1])).mean())
    assert err[0.6] < 0.99 * err[0.0]  # measured 8.84 against 9.13 grey levels


def test_vertex_consensus_is_the_mean_of_the_photos_that_see_the_vertex():
    from occlusar.mesh.texture import vertex_consensus

    vertices, faces, n_floor = scene_mesh()
    views, _ = views_and_photos()
    images = [np.full((H, W, 3), v, np.uint8) for v in (60, 120, 240)]
    visible = np.zeros((len(faces), 3), np.float32)
    visible[:n_floor, :2] = 1  # the floor seen by photos 0 and 1
    visible[n_floor:, 2] = 1  # the square by photo 2 alone
    c = vertex_consensus(vertices, faces, visible, views, images)
    n_floor_v = 25 * 25
    assert np.allclose(c[:n_floor_v], 90.0)
    assert np.allclose(c[n_floor_v:], 240.0)
    visible[:] = 0
    assert np.isnan(vertex_consensus(vertices, faces, visible, views, images)).all()


def test_rendered_textured_obj_shows_the_photo_colours(textured, tmp_path):
    import trimesh

    from occlusar.view.offscreen import Renderer

    obj = tmp_path / "scene_textured.obj"
    mtl, pages = write_textured(obj, textured, "jpg")
    assert mtl.exists() and all(p.exists() for p in pages)
    loaded = trimesh.load(obj, process=False)
    # a pose between the photos
    cam_from_world = cam_from_world_looking_at((0.6, -2.0, 2.4), (0.1, 0.1, 0))
    truth = photo(cam_from_world).astype(float)
    with Renderer(W, H) as r:
        r.add_mesh("scene", loaded)
        colour, depth = r.render(colmap_from_opencv(K), cam_from_world, W, H, flat=True)
    covered = depth > 0
    # away from the square's outline, where one pixel mixes two surfaces
    red = (truth[..., 0] > 200) & (truth[..., 1] < 50)
    edge = cv2.dilate(red.astype(np.uint8), np.ones((5, 5))) != cv2.erode(red.astype(np.uint8), np.ones((5, 5)))
    sel = covered & ~edge
    assert sel.mean() > 0.2
    err = np.abs(colour.astype(float) - truth)[sel]
    assert err.mean() < 4 and np.percentile(err, 99) < 25


def test_stage_records_the_textured_mesh_and_skips_a_rerun(tmp_path):
    import trimesh

    from occlusar.mesh.texture import run_texture
    from occlusar.sfm.colmap_adapter import write_model
    from occlusar.sfm.model import CameraModel, ImageModel, SparseModel
    from occlusar.workspace import Workspace

    ws = Workspace(tmp_path / "ws")
    views, photos = views_and_photos()
    Kc = colmap_from_opencv(K)
    cams = {1: CameraModel(1, "PINHOLE", W, H, np.array([Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2]]))}
    ims = {k + 1: ImageModel(k + 1, v.name, 1, v.cam_from_world) for k, v in enumerate(views)}
    ws.dense_images_dir.mkdir(parents=True)
    for v, img in zip(views, photos):
        cv2.imwrite(
            str(ws.dense_images_dir / v.name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
        )
    write_model(
        SparseModel(cams, ims, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)),
        ws.dense_sparse_dir,
    )
    vertices, faces, _ = scene_mesh()
    ws.mesh_dir.mkdir()
    trimesh.Trimesh(vertices, faces, process=False).export(ws.scene_ply)
    with ws.run_stage("undistort", {}, {}) as st:
        st.outputs = {"dense": ws.dense_dir}
    with ws.run_stage("mesh", {}, {}) as st:
        st.outputs = {"ply": ws.scene_ply}

    res = run_texture(ws, TextureConfig(page_size=1024))
    assert not res.skipped
    assert ws.output("texture", "textured_mesh") == ws.scene_textured_obj == res.obj
    assert res.mtl.exists() and [p.name for p in res.textures] == ["scene_textured_0.jpg"]
    assert res.stats["faces"] == len(faces) and res.stats["views"] == 3
    again = run_texture(ws, TextureConfig(page_size=1024))
    assert again.skipped and again.obj == res.obj
    assert not list(ws.mesh_dir.glob(".tmp-*"))
