"""pycolmap's seeded synthetic scenes for the SfM tests (test scaffolding: not part of the product).

`synthetic_reconstruction` gives a pycolmap.Reconstruction with true poses and points and noisy keypoints;
`synthetic_scene` writes the features and matches of one to a new database and returns the truth as a
SparseModel; `set_principal_point` and `deregister_images` change a Reconstruction in place.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pycolmap

from occlusar.sfm.colmap_adapter import model_from_reconstruction
from occlusar.sfm.model import SparseModel


def _synthetic_options(num_images: int, num_points: int, seed: int):
    """pycolmap's synthetic-dataset options for one camera on one rig, `num_images` frames (random seed set)."""
    pycolmap.set_random_seed(seed)
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = 1
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = num_images
    opts.num_points3D = num_points
    return opts


def _add_keypoint_noise(rec, db, pixel_noise: float) -> None:
    """Perturb the keypoints of a synthesized `rec` and its database `db` by `pixel_noise` px (none when 0)."""
    if pixel_noise > 0:
        noise = pycolmap.SyntheticNoiseOptions()
        noise.point2D_stddev = pixel_noise
        pycolmap.synthesize_noise(noise, rec, db)


def synthetic_reconstruction(
    num_images: int,
    num_points: int,
    camera_params: list[float],
    seed: int,
    pixel_noise: float = 0.5,
    width: int = 1024,
    height: int = 768,
):
    """A seeded synthetic scene (one SIMPLE_RADIAL camera, true poses and points, noisy keypoints) for tests
    of model refinement; returns the pycolmap.Reconstruction (no database kept)."""
    opts = _synthetic_options(num_images, num_points, seed)
    opts.camera_width, opts.camera_height = int(width), int(height)
    opts.camera_params = [float(v) for v in camera_params]
    with tempfile.TemporaryDirectory(prefix="occlusar-synth-") as tmp:
        db = pycolmap.Database.open(str(Path(tmp) / "database.db"))
        try:
            rec = pycolmap.synthesize_dataset(opts, db)
            _add_keypoint_noise(rec, db, pixel_noise)
        finally:
            db.close()
    return rec


def synthetic_scene(
    database_path: str | Path, num_images: int, num_points: int, seed: int, pixel_noise: float = 0.5
) -> SparseModel:
    """A seeded synthetic scene with features and matches written to a new database.

    Returns the ground truth as a SparseModel (one SIMPLE_RADIAL camera, `num_images` frames).
    """
    opts = _synthetic_options(num_images, num_points, seed)
    db = pycolmap.Database.open(str(database_path))
    try:
        truth = pycolmap.synthesize_dataset(opts, db)
        model = model_from_reconstruction(truth)
        _add_keypoint_noise(truth, db, pixel_noise)  # the database's keypoints (and `truth`'s, already copied)
    finally:
        db.close()
    return model


def set_principal_point(rec, xy: tuple[float, float] | None = None) -> None:
    """Move every camera's principal point of `rec` (in place) to `xy`, or to its image centre when None."""
    for cam in rec.cameras.values():
        cam.principal_point_x = float(cam.width) / 2 if xy is None else float(xy[0])
        cam.principal_point_y = float(cam.height) / 2 if xy is None else float(xy[1])


def deregister_images(rec, image_ids) -> None:
    """Deregister images of `rec` in place (their observations deleted first, as the mapper leaves a photo
    it could not register: in the model without a pose)."""
    for iid in image_ids:
        im = rec.images[iid]
        for k, p in enumerate(im.points2D):
            if p.has_point3D():
                rec.delete_observation(iid, k)
        rec.deregister_frame(im.frame_id)
