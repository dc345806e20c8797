"""The undistort stage's frame: almost no distortion is a whole-pixel crop, not a half-pixel resampling."""

import cv2
import numpy as np
import pycolmap

from occlusar.sfm.colmap_adapter import read_model, undistort_images, whole_pixel_crop, write_model
from occlusar.sfm.model import CameraModel, ImageModel, SparseModel


def _one_photo_model(tmp_path, k1: float):
    """A model of one 800 x 600 SIMPLE_RADIAL photo of random texture (PNG, lossless), its folders."""
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (300, 400, 3), dtype=np.uint8)
    photo = cv2.resize(texture, (800, 600), interpolation=cv2.INTER_LINEAR)  # about as sharp as generator photos
    images, sparse = tmp_path / "images", tmp_path / "sparse"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), photo)
    cam = CameraModel(1, "SIMPLE_RADIAL", 800, 600, np.array([650.0, 400.0, 300.0, k1]))
    im = ImageModel(1, "a.png", 1, np.eye(4))
    write_model(
        SparseModel(
            {1: cam}, {1: im}, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)
        ),
        sparse,
    )
    return photo, images, sparse


def _gradient_energy(img):
    g = img.astype(float)
    return np.mean(np.diff(g, axis=1) ** 2) + np.mean(np.diff(g, axis=0) ** 2)


def test_almost_no_distortion_is_cropped_by_whole_pixels_not_resampled(tmp_path):
    photo, images, sparse = _one_photo_model(tmp_path, k1=-3.5e-4)  # what SfM finds on generator photos
    undistort_images(sparse, images, tmp_path / "old")
    undistort_images(sparse, images, tmp_path / "new", crop_px=1)
    old = read_model(tmp_path / "old" / "sparse", points=False).cameras[1]
    new = read_model(tmp_path / "new" / "sparse", points=False).cameras[1]
    assert (old.width, old.height) == (799, 599) and np.allclose(old.params[2:], [399.5, 299.5])
    assert (new.width, new.height) == (798, 598) and np.allclose(new.params, [650.0, 650.0, 399.0, 299.0])
    out_old = cv2.imread(str(tmp_path / "old" / "images" / "a.png"))
    out_new = cv2.imread(str(tmp_path / "new" / "images" / "a.png"))
    inner = np.s_[50:-50, 50:-50]
    # the crop is the photo itself, one pixel in (the distortion moves the centre by well under 0.01 px)
    assert np.abs(out_new[inner].astype(int) - photo[1:-1, 1:-1][inner]).mean() < 1.0
    assert _gradient_energy(out_new[inner]) > 0.97 * _gradient_energy(photo[1:-1, 1:-1][inner])
    assert _gradient_energy(out_old[inner]) < 0.75 * _gradient_energy(photo[1:-1, 1:-1][inner])  # half-pixel blur
    borders = (out_new[0], out_new[-1], out_new[:, 0], out_new[:, -1])
    assert min(b.mean() for b in borders) > 60  # no blank sliver (the texture's mean is about 128)


def test_real_distortion_keeps_pycolmaps_rule(tmp_path):
    _, _, sparse = _one_photo_model(tmp_path, k1=-0.05)
    rec = pycolmap.Reconstruction(str(sparse))
    opts = pycolmap.UndistortCameraOptions()
    default = pycolmap.undistort_camera(opts, rec.cameras[1])
    assert not whole_pixel_crop(rec, opts, 1)
    assert (opts.min_scale, opts.max_scale, opts.roi_min_x) == (0.2, 2.0, 0.0)  # left as they were
    assert abs(default.width - 800) > 10  # far more than a crop of a pixel a side
