"""The tracking map: 2D-3D observations of the registered photos with their SIFT descriptors.

Built once per reconstruction from the scene-frame model (ws.scene_model_dir) and COLMAP's database (ws.database_path,
whose keypoints are aligned with each image's points2D), saved as ws.tracking_map_path (npz), and read by the
tracker. Pixel coordinates use COLMAP's convention (centre of the top-left pixel = 0.5) like the model's cameras.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, remove_stale_temporaries
from ..camera import Camera, camera_from_colmap
from ..errors import InputError, StageFailed
from ..sfm.colmap_adapter import read_features, read_model
from ..thread_names import name_native
from ..workspace import Workspace, config_dict, fingerprint_files
from .features import detect_sift

log = logging.getLogger(__name__)

MAP_VERSION = 1
STAGE = "tracking_map"


@dataclass
class TrackingMap:
    """Observations of 3D points in the map photos, with descriptors for relocalisation.

    points_xyz : (P, 3) float64, world frame
    obs_point : (O,) int32, row of points_xyz each observation sees
    obs_image : (O,) int32, index into the image arrays
    obs_xy : (O, 2) float32, pixel position in that photo (COLMAP convention)
    obs_desc : (O, 128) uint8, RootSIFT descriptor (COLMAP's L1-root, x512, clipped to 255)
    image_names : (I,) str; image_cam_from_world : (I, 4, 4); image_K : (I, 3, 3); image_size : (I, 2) (w, h)
    camera_K : (3, 3), camera_size (w, h), camera_dist (4,) OpenCV k1 k2 p1 p2: the reconstruction's camera,
        the default intrinsics of a video from the same device
    """

    points_xyz: np.ndarray
    obs_point: np.ndarray
    obs_image: np.ndarray
    obs_xy: np.ndarray
    obs_desc: np.ndarray
    image_names: np.ndarray
    image_cam_from_world: np.ndarray
    image_K: np.ndarray
    image_size: np.ndarray
    camera_K: np.ndarray
    camera_size: np.ndarray
    camera_dist: np.ndarray = field(default_factory=lambda: np.zeros(4))

    @property
    def n_points(self) -> int:
        return len(self.points_xyz)

    @property
    def n_obs(self) -> int:
        return len(self.obs_point)

    @property
    def camera(self) -> Camera:
        """The reconstruction's camera (first map photo's), the default for a video from the same device."""
        w, h = (int(v) for v in self.camera_size)
        return Camera.from_K(self.camera_K, w, h, self.camera_dist)

    def save(self, path: str | Path) -> None:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, version=MAP_VERSION, **{k: getattr(self, k) for k in self.__dataclass_fields__})

    @classmethod
    def load(cls, path: str | Path) -> TrackingMap:
        """The map saved at `path`; the one `prefetch_tracking_map` read of that file, if it did."""
        fut = _PREFETCHED.pop(_file_key(path), None)
        if fut is not None:
            try:
                return fut.result()
            except Exception:  # read again here, where the error is reported as usual
                pass
        return cls._read(path)

    @classmethod
    def _read(cls, path: str | Path) -> TrackingMap:
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"cannot read tracking map {path}: {e}") from e
        if int(z["version"]) != MAP_VERSION:
            raise InputError(f"tracking map {path} has version {int(z['version'])}, expected {MAP_VERSION}; rebuild it")
        return cls(**{k: z[k] for k in cls.__dataclass_fields__})


_PREFETCHED: dict = {}
"""Maps being read ahead by `prefetch_tracking_map`: Future of the TrackingMap by `_file_key`."""


def _file_key(path: str | Path) -> tuple | None:
    try:
        st = Path(path).stat()
    except OSError:
        return None
    return str(Path(path).resolve()), st.st_mtime_ns, st.st_size


def prefetch_tracking_map(path: str | Path) -> None:
    """Start reading the map saved at `path` and building its descriptor index in a background thread; the
    next `TrackingMap.load` of the unchanged file returns that map (its index ready or being built).

    A composite's first frame is relocalised against that index, and building it is a large share of the
    first frame's time; started before the run's other set-up (loading the objects, the renderer's), it
    overlaps them (OpenCV releases the GIL). A missing file: nothing is done.
    """
    key = _file_key(path)
    if key is None or key in _PREFETCHED:
        return
    from concurrent.futures import ThreadPoolExecutor

    from .features import map_matcher

    def read() -> TrackingMap:
        tmap = TrackingMap._read(key[0])
        map_matcher(tmap)
        return tmap

    pool = ThreadPoolExecutor(1, thread_name_prefix="map-prefetch", initializer=name_native)
    _PREFETCHED[key] = pool.submit(read)
    pool.shutdown(wait=False)


def point_errors(tmap: TrackingMap) -> np.ndarray:
    """(P,) mean reprojection error (photo pixels) of each map point over the photos that observe it: how far
    its photos disagree on it, a measure of its triangulation error (0 for a point without observations)."""
    import cv2

    err = np.zeros(tmap.n_points)
    dist = np.asarray(tmap.camera_dist, np.float64)
    order = np.argsort(tmap.obs_image, kind="stable")  # observations grouped by photo, one pass
    images, starts = np.unique(tmap.obs_image[order], return_index=True)
    for k, o in zip(images, np.split(order, starts[1:])):
        cfw = tmap.image_cam_from_world[k]
        uv = cv2.projectPoints(
            np.ascontiguousarray(tmap.points_xyz[tmap.obs_point[o]], np.float64),
            cv2.Rodrigues(cfw[:3, :3])[0],
            cfw[:3, 3].astype(np.float64),
            np.asarray(tmap.image_K[k], np.float64),
            dist,
        )[0].reshape(-1, 2)
        np.add.at(err, tmap.obs_point[o], np.linalg.norm(uv - tmap.obs_xy[o], axis=1))  # COLMAP px both
    return err / np.maximum(np.bincount(tmap.obs_point, minlength=tmap.n_points), 1)


def map_from_model(
    model, features: dict[str, tuple[np.ndarray, np.ndarray]], max_point_error: float = 4.0
) -> TrackingMap:
    """Tracking map of a SparseModel and its database features ({name: (keypoints (N, 2), desc (N, 128))})."""
    pidx = model.point_index()
    good_pt = np.asarray(model.points_error, float) <= max_point_error
    obs_point, obs_image, obs_xy, obs_desc = [], [], [], []
    names, cfw, Ks, sizes = [], [], [], []
    for im in sorted(model.images.values(), key=lambda m: m.name):
        feats = features.get(im.name)
        if feats is None or len(feats[0]) != len(im.point3D_ids):
            log.warning("tracking map: no matching features for %s in the database; skipped", im.name)
            continue
        sel = np.flatnonzero(im.point3D_ids >= 0)
        rows = np.array([pidx.get(int(p), -1) for p in im.point3D_ids[sel]], np.int64)
        keep = rows >= 0
        sel, rows = sel[keep], rows[keep]
        keep = good_pt[rows]
        sel, rows = sel[keep], rows[keep]
        cam = model.cameras[im.camera_id]
        k = len(names)
        names.append(im.name)
        cfw.append(im.cam_from_world)
        Ks.append(cam.K)
        sizes.append((cam.width, cam.height))
        obs_point.append(rows)
        obs_image.append(np.full(len(rows), k))
        obs_xy.append(im.keypoints[sel])
        obs_desc.append(feats[1][sel])
    if not names:
        raise StageFailed("tracking map: no registered image has features in the database")
    cam0 = model.cameras[model.image_by_name(names[0]).camera_id]
    return TrackingMap(
        points_xyz=np.asarray(model.points_xyz, float),
        obs_point=np.concatenate(obs_point).astype(np.int32),
        obs_image=np.concatenate(obs_image).astype(np.int32),
        obs_xy=np.concatenate(obs_xy).astype(np.float32),
        obs_desc=np.concatenate(obs_desc).astype(np.uint8),
        image_names=np.array(names),
        image_cam_from_world=np.array(cfw, float),
        image_K=np.array(Ks, float),
        image_size=np.array(sizes, np.int64),
        camera_K=cam0.K,
        camera_size=np.array([cam0.width, cam0.height], np.int64),
        camera_dist=camera_from_colmap(cam0.model, cam0.params, cam0.width, cam0.height).dist_array,
    )


def map_from_views(views: list[dict], n_features: int = 2000) -> TrackingMap:
    """Tracking map of photos with known geometry: each view a dict of
    `name`, `rgb` (H, W, 3) uint8, `depth` (H, W) float metres along z (0 = none), `K` (3, 3) (COLMAP convention),
    `cam_from_world` (4, 4). SIFT keypoints get their 3D point from the depth (one point per observation).
    Used for synthetic scenes and for photos whose depth comes from the scene mesh.
    """
    pts, obs_image, obs_xy, obs_desc = [], [], [], []
    for k, v in enumerate(views):
        xy, desc = detect_sift(v["rgb"], n_features)
        depth = np.asarray(v["depth"], float)
        h, w = depth.shape
        ij = np.floor(xy).astype(int)  # COLMAP convention: pixel i spans [i, i+1)
        ok = (ij[:, 0] >= 1) & (ij[:, 1] >= 1) & (ij[:, 0] < w - 1) & (ij[:, 1] < h - 1)
        xy, desc, ij = xy[ok], desc[ok], ij[ok]
        z = depth[ij[:, 1], ij[:, 0]]
        win = np.stack([depth[ij[:, 1] + dy, ij[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], 1)
        smooth = (win.min(1) > 0) & (win.max(1) - win.min(1) < 0.02 * np.maximum(z, 1e-6))  # no depth edges
        xy, desc, z = xy[smooth], desc[smooth], z[smooth]
        Kinv = np.linalg.inv(v["K"])
        rays = np.c_[xy, np.ones(len(xy))] @ Kinv.T
        Xc = rays * z[:, None]
        wfc = np.linalg.inv(v["cam_from_world"])
        pts.append(Xc @ wfc[:3, :3].T + wfc[:3, 3])
        obs_image.append(np.full(len(xy), k))
        obs_xy.append(xy)
        obs_desc.append(desc)
    pts_all = np.concatenate(pts)
    w0, h0 = views[0]["rgb"].shape[1], views[0]["rgb"].shape[0]
    return TrackingMap(
        points_xyz=pts_all,
        obs_point=np.arange(len(pts_all), dtype=np.int32),
        obs_image=np.concatenate(obs_image).astype(np.int32),
        obs_xy=np.concatenate(obs_xy).astype(np.float32),
        obs_desc=np.concatenate(obs_desc).astype(np.uint8),
        image_names=np.array([v["name"] for v in views]),
        image_cam_from_world=np.array([v["cam_from_world"] for v in views], float),
        image_K=np.array([v["K"] for v in views], float),
        image_size=np.array([(v["rgb"].shape[1], v["rgb"].shape[0]) for v in views], np.int64),
        camera_K=np.asarray(views[0]["K"], float),
        camera_size=np.array([w0, h0], np.int64),
    )


def _map_inputs(ws: Workspace, model_dir: Path) -> dict:
    if not (model_dir / "cameras.bin").exists() and not (model_dir / "cameras.txt").exists():
        raise InputError(
            f"workspace {ws.root} has no reconstruction (no model in {model_dir}); run `occlusar reconstruct` first"
        )
    if not ws.database_path.is_file():
        raise InputError(f"workspace {ws.root} has no COLMAP database ({ws.database_path}); rerun reconstruct")
    # The model files only: opening the database can touch its mtime, and reconstruct rewrites both together.
    return {
        "model": fingerprint_files(
            model_dir / n for n in ("cameras.bin", "images.bin", "points3D.bin") if (model_dir / n).is_file()
        )
    }


@dataclass(frozen=True)
class TrackingMapConfig:
    """Options of the tracking map built from a reconstruction."""

    max_point_error: float = 4.0
    """Model points whose mean reprojection error is above this (px) are left out of the map."""


def build_tracking_map(ws: Workspace, cfg: TrackingMapConfig = TrackingMapConfig(), force: bool = False) -> TrackingMap:
    """Build (or reuse) the workspace's tracking map from its scene-frame model and database; returns it.

    A stage `tracking_map` in the manifest; skipped when the model and database are unchanged.
    """
    config = {"version": MAP_VERSION, **config_dict(cfg)}
    model_dir = ws.scene_model_dir
    # track and composite build the map without the workspace's write lock (which would clean them): remove
    # here what a killed build left (only dead writers' temporaries, so a concurrent reader's build survives)
    if ws.tracking_dir.is_dir():
        remove_stale_temporaries(ws.tracking_dir)
    with ws.run_stage(STAGE, config, _map_inputs(ws, model_dir), force=force) as st:
        if st.skipped:
            return TrackingMap.load(ws.path(st.record.outputs["map"]))
        model = read_model(model_dir)
        features = read_features(ws.database_path, [im.name for im in model.images.values()])
        tmap = map_from_model(model, features, cfg.max_point_error)
        ws.tracking_dir.mkdir(parents=True, exist_ok=True)
        tmap.save(ws.tracking_map_path)
        st.outputs = {"map": ws.tracking_map_path}
        st.stats = {"images": len(tmap.image_names), "points": tmap.n_points, "observations": tmap.n_obs}
    log.info("tracking map: %d photos, %d points, %d observations", len(tmap.image_names), tmap.n_points, tmap.n_obs)
    return tmap


def load_tracking_map(ws: Workspace) -> TrackingMap:
    """The workspace's tracking map, built on first use (or when the reconstruction changed)."""
    return build_tracking_map(ws)
