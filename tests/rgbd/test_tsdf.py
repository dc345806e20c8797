"""TSDF volume: raycast depth and mesh agree with the integrated surface (no half-pixel / half-voxel offsets)."""

import numpy as np
from scipy.spatial.transform import Rotation

from occlusar.geometry import invert, rotation_error_deg, se3
from occlusar.rgbd.icp import ICPConfig, icp, normal_map, pyramid, vertex_map
from occlusar.rgbd.tsdf import TSDFVolume


def _corner(scene):
    K, planes_depth, look_at = scene
    world_from_a = look_at((0.1, -0.5, 1.0), (0.7, 2.0, 0.3))
    world_from_b = world_from_a @ se3(
        Rotation.from_euler("xy", [1.0, -2.0], degrees=True).as_matrix(), [0.04, 0.01, -0.02]
    )
    return K, planes_depth, world_from_a, world_from_b


def test_raycast_matches_the_surface_from_another_pose_and_icp_on_it_is_exact(scene):
    K, planes_depth, wa, wb = _corner(scene)
    da = planes_depth(K, invert(wa), 320, 240)
    db = planes_depth(K, invert(wb), 320, 240)
    vol = TSDFVolume(voxel_size=0.01, trunc_voxels=4.0, max_depth=4.0, block_count=4000)
    vol.integrate(da, np.full(da.shape + (3,), 200, np.uint8), K, invert(wa))
    model = vol.raycast_depth(K, invert(wb), 320, 240)
    both = (model > 0) & (db > 0)
    assert both.mean() > 0.8
    diff = model[both] - db[both]
    # with Open3D's own ray_cast and integrate uncorrected (half a voxel, half a pixel off): median ~ +9 mm
    assert abs(np.median(diff)) < 1.5e-3 and np.median(np.abs(diff)) < 4e-3  # nearest-voxel sampling noise
    # one tracking step against the raycast model lands within 2.5 mm / 0.06 deg of the truth (~7 mm uncorrected)
    Vt = vertex_map(model, K)
    res = icp(pyramid(db, K, 3), Vt, normal_map(Vt), K, np.eye(4), ICPConfig(iterations=(5, 5, 10)))
    a_from_b = invert(wa) @ wb
    # icp estimated ref_from_cam with ref = camera b's own raycast pose; it should be the identity
    assert res.ok
    assert np.linalg.norm(res.ref_from_cam[:3, 3]) < 2.5e-3
    assert rotation_error_deg(res.ref_from_cam[:3, :3], np.eye(3)) < 0.06
    assert np.linalg.norm(a_from_b[:3, 3]) > 0.04  # the model was seen from elsewhere


def test_mesh_lies_on_the_planes_and_weight_threshold_hides_single_views(scene):
    K, planes_depth, wa, wb = _corner(scene)
    vol = TSDFVolume(voxel_size=0.01, block_count=4000)
    for w in (wa, wb):
        vol.integrate(planes_depth(K, invert(w), 320, 240), np.full((240, 320, 3), 200, np.uint8), K, invert(w))
    mesh = vol.extract_mesh(weight_threshold=1.5)
    assert len(mesh.faces) > 1000
    v = np.asarray(mesh.vertices)
    planes = np.array([(0, 0, 1, 0.0), (0, -1, 0, 2.0), (-1, 0, 0, 0.9)])
    dist = np.min(np.abs(v @ planes[:, :3].T + planes[:, 3]), axis=1)
    assert np.median(dist) < 1e-3 and np.percentile(dist, 95) < 5e-3
    assert np.allclose(mesh.rgba[:, :3].mean(0), 200, atol=2)
    assert len(vol.extract_mesh(weight_threshold=3.0).faces) == 0  # seen by 2 frames only


def test_the_volume_runs_without_importing_open3d():
    import subprocess
    import sys

    # Open3D's import was about 0.6 CPU s of every fuse's start; the volume's kernels are occlusar's own
    code = (
        "import sys\n"
        "import numpy as np\n"
        "import occlusar.rgbd.fuse\n"
        "from occlusar.rgbd.tsdf import TSDFVolume\n"
        "K = np.array([[300.0, 0, 159.5], [0, 300, 119.5], [0, 0, 1]])\n"
        "vol = TSDFVolume(0.01, 4.0, 4.0, 64)\n"
        "vol.integrate(np.full((240, 320), 2.0, np.float32), np.zeros((240, 320, 3), np.uint8), K, np.eye(4))\n"
        "vol.raycast_depth(K, np.eye(4), 320, 240)\n"
        "assert len(vol.extract_mesh(0.5).faces) > 0\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'open3d'))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "[]"
