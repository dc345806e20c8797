"""The synthetic scene: layout, determinism, EXIF, and ground truth that reprojects within 0.5 px."""

import json

import cv2
import numpy as np
import pytest
import trimesh

from occlusar.geometry import invert, project
from occlusar.poses_io import read_tum
from occlusar.synth import SynthConfig, generate_scene, read_truth, read_truth_depth

CFG = SynthConfig(
    seed=3,
    n_photos=6,
    photo_width=320,
    photo_height=240,
    n_frames=8,
    video_width=320,
    video_height=240,
    texture_px=256,
    rgbd_noise=True,
)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    return generate_scene(out, CFG)


def test_layout_and_counts(scene):
    root = scene.root
    assert sorted(p.name for p in (root / "photos").iterdir()) == [f"photo_{i:03d}.jpg" for i in range(6)]
    assert len(list((root / "video_frames").glob("*.png"))) == 8
    assert len(list((root / "truth" / "masks").glob("*.png"))) == 8
    assert len(list((root / "truth" / "depth").glob("*.npy"))) == 8
    assert (root / "video.mp4").stat().st_size > 0
    for name in ("object_behind", "object_front"):
        assert (root / "virtual" / f"{name}.obj").exists() and (root / "virtual" / f"{name}.mtl").exists(), name
        obj = trimesh.load(root / "virtual" / f"{name}.obj", force="mesh")
        assert len(obj.faces) > 10, name
    intr = json.loads((root / "truth" / "intrinsics.json").read_text())
    assert intr["photos"]["width"] == 320 and np.array(intr["video"]["K"]).shape == (3, 3)
    times, poses = read_tum(root / "truth" / "video_world_from_cam.txt")
    assert len(times) == 8 and np.all(np.isfinite(poses))
    # RGB-D TUM layout: associations name existing files; 16-bit depth in metres * 5000
    lines = [l.split() for l in (root / "rgbd" / "associations.txt").read_text().splitlines() if l[0] != "#"]
    assert len(lines) == 8 and all((root / "rgbd" / l[1]).exists() and (root / "rgbd" / l[3]).exists() for l in lines)
    gt_t, gt = read_tum(root / "rgbd" / "groundtruth.txt")
    assert np.allclose(gt, poses)


def test_occlusion_truth_has_partial_occlusion_that_changes(scene):
    st = scene.stats
    assert st["virtual_visible_px_mean"] > 500
    assert 0.0 < st["occluded_fraction_min"] < st["occluded_fraction_max"] < 0.9
    m = cv2.imread(str(scene.root / "truth" / "masks" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert m.dtype == np.uint8 and set(np.unique(m)) <= {0, 255}


def test_rgbd_noise_is_kinect_like(scene):
    truth = read_truth(scene.root)
    clean = read_truth_depth(truth, 3)
    noisy = cv2.imread(str(scene.root / "rgbd" / "depth" / "000003.png"), cv2.IMREAD_UNCHANGED) / 5000.0
    both = (clean > 0) & (noisy > 0)
    holes = (clean > 0) & (noisy == 0)
    assert 0.005 < holes.mean() < 0.2  # edge holes and dropouts
    err = np.abs(noisy[both] - clean[both])
    assert 0.0005 < np.median(err) < 0.02  # millimetre-to-centimetre noise at 1-4 m


def test_exif_focal_matches_truth(scene):
    from PIL import Image

    truth = read_truth(scene.root)
    ex = Image.open(scene.photos[0]).getexif().get_ifd(0x8769)
    fx = truth.K_photos[0, 0]
    assert float(ex[0x920A]) * float(ex[0xA20E]) / 10.0 == pytest.approx(fx, rel=1e-5)
    # 35 mm equivalent, as COLMAP reads it (diagonal-based); exact for the default 4:3 focal
    f35 = ex[0xA405] / np.hypot(36, 24) * np.hypot(320, 240)
    assert f35 == pytest.approx(fx, rel=1e-3)


def test_same_seed_same_photos_and_finished_scene_is_kept(scene, tmp_path):
    cfg = SynthConfig(**{**CFG.__dict__, "n_frames": 0, "rgbd": False})
    again = generate_scene(tmp_path, cfg)
    # every photo byte for byte (meshes meeting at equal depth were drawn in a run-dependent order)
    assert [p.read_bytes() for p in again.photos] == [p.read_bytes() for p in scene.photos]
    mtime = again.photos[2].stat().st_mtime_ns
    kept = generate_scene(tmp_path, cfg)
    assert kept.photos == again.photos and kept.photos[2].stat().st_mtime_ns == mtime
    other = generate_scene(tmp_path, SynthConfig(**{**cfg.__dict__, "seed": 4}))
    assert other.photos[2].read_bytes() != scene.photos[2].read_bytes()


def _disc(center, radius, normal_from_cam):
    n = 96
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.c_[np.cos(a), np.sin(a), np.zeros(n)] * radius
    v = np.vstack([np.zeros(3), ring]) @ normal_from_cam.T + center
    f = [[0, 1 + i, 1 + (i + 1) % n] for i in range(n)] + [[0, 1 + (i + 1) % n, 1 + i] for i in range(n)]
    return trimesh.Trimesh(v, f, process=False)


def _markers_centroid_error(K, cam_from_world, w, h, points, offset):
    """Render white fronto-parallel discs (8 px radius) centred on `points`; max distance (px) of their
    coverage-weighted centroids (pixel centre at col + offset, row + offset) from the points' projections."""
    from occlusar.view.offscreen import Renderer

    R_wc = invert(cam_from_world)[:3, :3]
    uv, z = project(K, cam_from_world, points)
    errs = []
    with Renderer(w, h) as r:
        for i, (X, zi) in enumerate(zip(points, z)):
            d = _disc(X, 8.0 * zi / K[0, 0], R_wc)
            d.visual = trimesh.visual.ColorVisuals(d, face_colors=[255, 255, 255, 255])
            r.add_mesh(f"m{i}", d)
            rgb, _ = r.render(K, cam_from_world, w, h, only=[f"m{i}"], flat=True)
            r.remove_mesh(f"m{i}")
            wgt = rgb[..., 0].astype(float) / 255.0  # antialiased coverage
            rows, cols = np.mgrid[:h, :w]
            assert 150 < wgt.sum() < 250  # ~pi * 8^2
            c = np.array([(wgt * cols).sum(), (wgt * rows).sum()]) / wgt.sum() + offset
            errs.append(np.linalg.norm(c - uv[i]))
    return max(errs)


def test_truth_K_convention_reprojects_markers_within_half_pixel(scene):
    """Points rendered into the truth's cameras land where the truth's K and pose project them."""
    truth = read_truth(scene.root)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.8, -0.4, 0.1], [0.8, 0.8, 0.8], (6, 3))
    for K, (w, h), world_from_cam in (
        (truth.K_photos, truth.photo_size, truth.photos_world_from_cam["photo_001.jpg"]),
        (truth.K_video, truth.video_size, truth.video_world_from_cam[4]),
    ):
        cam_from_world = invert(world_from_cam)
        assert _markers_centroid_error(K, cam_from_world, w, h, pts, 0.5) < 0.1
        # the OpenCV reading of the same K (pixel centres at integers) is off by ~0.7 px: the test can tell
        assert _markers_centroid_error(K, cam_from_world, w, h, pts, 0.0) > 0.5


def test_truth_reprojects_the_scene_surface_within_half_pixel(scene):
    """Unproject rendered true depth at pixel centres, snap to the true mesh, reproject: < 0.5 px."""
    import open3d as o3d

    truth = read_truth(scene.root)
    mesh = trimesh.load(truth.scene_ply, force="mesh")
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32))
    )
    K = truth.K_video
    for i in (0, 5):
        depth = read_truth_depth(truth, i)
        world_from_cam = truth.video_world_from_cam[i]
        rows, cols = np.nonzero(depth > 0)
        sel = np.random.default_rng(i).choice(len(rows), 3000, replace=False)
        rows, cols = rows[sel], cols[sel]
        pix = np.stack([cols + 0.5, rows + 0.5], 1)  # COLMAP pixel centres
        rays = np.c_[pix, np.ones(len(pix))] @ np.linalg.inv(K).T
        Xc = rays * depth[rows, cols][:, None]
        Xw = Xc @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        closest = rs.compute_closest_points(o3d.core.Tensor(Xw.astype(np.float32)))["points"].numpy()
        uv, _ = project(K, invert(world_from_cam), closest.astype(np.float64))
        err = np.linalg.norm(uv - pix, axis=1)
        assert np.median(err) < 0.05
        assert np.percentile(err, 99) < 0.5
