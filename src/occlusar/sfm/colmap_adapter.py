"""The one module that talks to pycolmap (pinned 4.2.1). A pycolmap release bump changes only this file.

Model I/O lives here; the SfM stages (features, matching, mapping) add their pycolmap calls here too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .model import CameraModel, ImageModel, SparseModel


def _pycolmap():
    import pycolmap

    return pycolmap


def read_model(path: str | Path) -> SparseModel:
    """Read a COLMAP model folder (binary or text) into a SparseModel (registered images only)."""
    pycolmap = _pycolmap()
    path = Path(path)
    if not (path / "cameras.bin").exists() and not (path / "cameras.txt").exists():
        raise InputError(f"no COLMAP model in {path}")
    rec = pycolmap.Reconstruction(str(path))
    return model_from_reconstruction(rec)


def model_from_reconstruction(rec) -> SparseModel:
    """Convert a pycolmap.Reconstruction into a SparseModel."""
    cameras = {cid: CameraModel(cid, c.model.name, int(c.width), int(c.height), np.array(c.params, float))
               for cid, c in rec.cameras.items()}
    images = {}
    for iid, im in rec.images.items():
        if not im.has_pose:
            continue
        pts = im.points2D
        kp = np.array([p.xy for p in pts], float).reshape(-1, 2)
        ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in pts], np.int64)
        images[iid] = ImageModel(iid, im.name, im.camera_id, _matrix44(im.cam_from_world()), kp, ids)
    pids = np.array(sorted(rec.points3D.keys()), np.int64)
    xyz = np.array([rec.points3D[i].xyz for i in pids], float).reshape(-1, 3)
    rgb = np.array([rec.points3D[i].color for i in pids], np.uint8).reshape(-1, 3)
    err = np.array([rec.points3D[i].error for i in pids], float)
    return SparseModel(cameras, images, pids, xyz, rgb, err)


def write_model(model: SparseModel, path: str | Path) -> None:
    """Write a SparseModel as a COLMAP binary model (used for ground-truth models in tests)."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction()
    for c in model.cameras.values():
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=c.model, width=c.width, height=c.height,
                                                        params=list(c.params), camera_id=c.camera_id))
    for im in model.images.values():
        pimg = pycolmap.Image(name=im.name, keypoints=np.asarray(im.keypoints, float).reshape(-1, 2),
                              camera_id=im.camera_id, image_id=im.image_id)
        rec.add_image_with_trivial_frame(pimg, pycolmap.Rigid3d(np.asarray(im.cam_from_world)[:3, :4]))
    id_map = {}
    for pid, xyz, rgb in zip(model.point_ids, model.points_xyz, model.points_rgb):
        id_map[int(pid)] = rec.add_point3D(np.asarray(xyz, float), pycolmap.Track(), np.asarray(rgb, np.uint8))
    for im in model.images.values():
        for idx, pid in enumerate(im.point3D_ids):
            if pid >= 0 and int(pid) in id_map:
                rec.add_observation(id_map[int(pid)], pycolmap.TrackElement(im.image_id, idx))
    Path(path).mkdir(parents=True, exist_ok=True)
    rec.write(str(path))


def _matrix44(rigid) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = rigid.matrix()
    return T
