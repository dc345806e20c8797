import numpy as np

from occlusar.geometry import se3
from occlusar.sfm.colmap_adapter import read_model, write_model
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel


def test_model_roundtrip(tmp_path):
    cams = {1: CameraModel(1, "PINHOLE", 640, 480, np.array([500.0, 501, 320, 240]))}
    T = se3(np.eye(3), [0.1, 0, 3])
    ims = {1: ImageModel(1, "a.jpg", 1, T, np.array([[10.0, 20], [30, 40]]), np.array([7, -1]))}
    model = SparseModel(
        cams, ims, np.array([7]), np.array([[0.0, 0, 1]]), np.array([[1, 2, 3]], np.uint8), np.array([0.0])
    )
    write_model(model, tmp_path / "m")
    m2 = read_model(tmp_path / "m")
    assert np.allclose(m2.cameras[1].K, cams[1].K)
    im = m2.images[1]
    assert im.name == "a.jpg" and np.allclose(im.cam_from_world, T)
    assert im.point3D_ids[1] == -1
    row = m2.point_index()[int(im.point3D_ids[0])]
    assert np.allclose(m2.points_xyz[row], [0, 0, 1])
