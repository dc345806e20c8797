"""The one module that talks to pycolmap (pinned 4.2.1). A pycolmap release bump changes only this file.

Model I/O lives here; the SfM stages (features, matching, mapping) add their pycolmap calls here too.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import scratch_dir
from ..errors import InputError
from .model import CameraModel, ImageModel, SparseModel

log = logging.getLogger(__name__)


def _pycolmap():
    import pycolmap

    return pycolmap


def read_model(path: str | Path, points: bool = True) -> SparseModel:
    """Read a COLMAP model folder (binary or text) into a SparseModel (registered images only); points=False
    leaves out the keypoints and 3D points (cameras and poses only: a tenth of the time)."""
    pycolmap = _pycolmap()
    path = Path(path)
    if not (path / "cameras.bin").exists() and not (path / "cameras.txt").exists():
        raise InputError(f"no COLMAP model in {path}")
    rec = pycolmap.Reconstruction(str(path))
    return model_from_reconstruction(rec, points)


def model_from_reconstruction(rec, points: bool = True) -> SparseModel:
    """Convert a pycolmap.Reconstruction into a SparseModel (points=False: no keypoints, no 3D points)."""
    cameras = {
        cid: CameraModel(cid, c.model.name, int(c.width), int(c.height), np.array(c.params, float))
        for cid, c in rec.cameras.items()
    }
    images = {}
    for iid, im in rec.images.items():
        if not im.has_pose:
            continue
        pts = im.points2D if points else []
        kp = np.array([p.xy for p in pts], float).reshape(-1, 2)
        ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in pts], np.int64)
        images[iid] = ImageModel(iid, im.name, im.camera_id, _matrix44(im.cam_from_world()), kp, ids)
    if not points:
        return SparseModel(
            cameras, images, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0)
        )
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
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(model=c.model, width=c.width, height=c.height, params=list(c.params), camera_id=c.camera_id)
        )
    for im in model.images.values():
        pimg = pycolmap.Image(
            name=im.name,
            keypoints=np.asarray(im.keypoints, float).reshape(-1, 2),
            camera_id=im.camera_id,
            image_id=im.image_id,
        )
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


def read_features(
    database_path: str | Path, names: list[str] | None = None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """SIFT features of a COLMAP database: {image name: (keypoints (N, 2) float64, descriptors (N, 128) uint8)}.

    Row i of both arrays is the image's points2D[i] in a reconstruction made from this database
    (COLMAP pixel convention: centre of the top-left pixel = 0.5). `names` restricts the images read.
    Added for model tracking (occlusar.track.map).
    """
    pycolmap = _pycolmap()
    path = Path(database_path)
    if not path.is_file():
        raise InputError(f"no COLMAP database at {path}")
    db = pycolmap.Database.open(str(path))
    try:
        out = {}
        for im in db.read_all_images():
            if names is not None and im.name not in names:
                continue
            if not db.exists_keypoints(im.image_id) or not db.exists_descriptors(im.image_id):
                continue
            kp = np.asarray(db.read_keypoints(im.image_id), float)
            desc = db.read_descriptors(im.image_id)
            desc = np.asarray(getattr(desc, "data", desc))
            out[im.name] = (kp[:, :2].copy(), np.ascontiguousarray(desc, np.uint8))
        return out
    finally:
        db.close()


# ---- SfM stages ---------------------------------------------------------------------------------

# Initial parameters of the camera models offered by --camera-model, from focal lengths fx, fy and a
# principal point cx, cy (COLMAP pixel convention); one-focal models take the mean; distortion starts at 0.
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": lambda fx, fy, cx, cy: [(fx + fy) / 2, cx, cy],
    "PINHOLE": lambda fx, fy, cx, cy: [fx, fy, cx, cy],
    "SIMPLE_RADIAL": lambda fx, fy, cx, cy: [(fx + fy) / 2, cx, cy, 0.0],
    "RADIAL": lambda fx, fy, cx, cy: [(fx + fy) / 2, cx, cy, 0.0, 0.0],
    "OPENCV": lambda fx, fy, cx, cy: [fx, fy, cx, cy, 0.0, 0.0, 0.0, 0.0],
}


_LOG_REDIRECT = threading.RLock()
"""Held for a `colmap_log` context's whole span: file descriptors 1 and 2 and `sys.stderr` are the process's,
so two contexts in different threads must not interleave (one leaving would restore, and close, what the
other had set up)."""


@contextlib.contextmanager
def colmap_log(log_path: str | Path, threads: int | None = None) -> Iterator[None]:
    """Send COLMAP's console output (glog and Ceres write to file descriptors 1 and 2) to `log_path`.

    Python's `sys.stderr` is pointed at a copy of the terminal's stderr meanwhile, so progress bars
    drawn from callbacks still reach the user. Seeds pycolmap's PRNG when entering. One context at a time
    in the process (`_LOG_REDIRECT`; nested in one thread is fine); `sys.stderr` is never left on a closed
    file when it ends.
    """
    with _LOG_REDIRECT:
        with _colmap_log(log_path):
            yield


@contextlib.contextmanager
def _colmap_log(log_path: str | Path) -> Iterator[None]:
    pycolmap = _pycolmap()
    pycolmap.logging.logtostderr = True  # no glog files in /tmp: everything through fd 2, i.e. the log
    pycolmap.logging.minloglevel = 0
    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    for s in (sys.stdout, sys.stderr):
        s.flush()
    saved = os.dup(1), os.dup(2)
    py_stderr = sys.stderr
    term = os.fdopen(os.dup(saved[1]), "w", buffering=1)
    try:
        with open(log_path, "ab") as f:
            os.dup2(f.fileno(), 1)
            os.dup2(f.fileno(), 2)
        sys.stderr = term
        yield
    finally:
        if sys.stderr is term:
            sys.stderr = py_stderr if not getattr(py_stderr, "closed", False) else sys.__stderr__
        term.close()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


def infer_focal_from_exif(image_path: str | Path) -> float | None:
    """Focal length in pixels of the image's own size from EXIF and COLMAP's sensor database, or None."""
    pycolmap = _pycolmap()
    try:
        cam = pycolmap.infer_camera_from_image(str(image_path))
    except Exception:  # noqa: BLE001 - unreadable metadata just means no prior
        return None
    return float(cam.mean_focal_length()) if cam.has_prior_focal_length else None


def extract_sift(
    database_path: str | Path,
    image_dir: str | Path,
    image_names: list[str],
    camera_model: str,
    camera_params: list[float] | None,
    max_num_features: int,
    num_threads: int = -1,
) -> None:
    """SIFT features of `image_names` (one shared camera for all of them) into the database.

    camera_params: initial parameters in `camera_model`'s order (marked as a focal prior), or None to let
    COLMAP guess (1.2 x the larger image side).
    """
    pycolmap = _pycolmap()
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = num_threads
    opts.sift.max_num_features = max_num_features
    pycolmap.extract_features(
        str(database_path),
        str(image_dir),
        image_names=list(image_names),
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=_reader_options(camera_model, camera_params),
        extraction_options=opts,
        device=pycolmap.Device.cpu,
    )


def _reader_options(camera_model: str, camera_params: list[float] | None):
    reader = _pycolmap().ImageReaderOptions()
    reader.camera_model = camera_model
    if camera_params is not None:
        reader.camera_params = ",".join(f"{v:.6f}" for v in camera_params)
    return reader


def import_images(
    database_path: str | Path,
    image_dir: str | Path,
    image_names: list[str],
    camera_model: str,
    camera_params: list[float] | None,
) -> None:
    """Add `image_names` to the database as `extract_sift` would (one shared camera, its rig, one frame per
    image, EXIF pose priors), without features; the database is created when missing."""
    pycolmap = _pycolmap()
    pycolmap.Database.open(str(database_path)).close()
    pycolmap.import_images(
        str(database_path),
        str(image_dir),
        camera_mode=pycolmap.CameraMode.SINGLE,
        image_names=list(image_names),
        options=_reader_options(camera_model, camera_params),
    )


def write_features(database_path: str | Path, features: dict[str, tuple[np.ndarray, np.ndarray]]) -> int:
    """Store {image name: (keypoints (N, 2 | 4 | 6) float32, descriptors (N, 128) uint8)} for the database's
    images of those names (added by `import_images`, without features yet; names it lacks are left out);
    returns the number written."""
    pycolmap = _pycolmap()
    db = pycolmap.Database.open(str(database_path))
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        written = 0
        with pycolmap.DatabaseTransaction(db):
            for name, (kp, desc) in features.items():
                iid = ids.get(name)
                if iid is None:  # a photo the image reader could not add
                    continue
                written += 1
                db.write_keypoints(iid, np.ascontiguousarray(kp, np.float32))
                db.write_descriptors(
                    iid, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, np.ascontiguousarray(desc))
                )
        return written
    finally:
        db.close()


def copy_features(database_path: str | Path, sources: list[str | Path]) -> int:
    """Copy the keypoints and descriptors of other databases' images into the database's images of the same
    name, byte for byte; returns the number of images copied. Each image must be in exactly one source."""
    import sqlite3

    con = sqlite3.connect(str(database_path))
    try:
        for src in sources:
            con.execute("ATTACH DATABASE ? AS src", (str(src),))
            for table, cols in (
                ("keypoints", "k.rows, k.cols, k.data"),
                ("descriptors", "k.type, k.rows, k.cols, k.data"),
            ):
                con.execute(
                    f"INSERT INTO main.{table} SELECT m.image_id, {cols} FROM src.{table} k "
                    "JOIN src.images s ON s.image_id = k.image_id JOIN main.images m ON m.name = s.name"
                )
            con.commit()  # ATTACH and DETACH cannot run inside a transaction
            con.execute("DETACH DATABASE src")
        return con.execute("SELECT COUNT(*) FROM keypoints JOIN descriptors USING (image_id)").fetchone()[0]
    finally:
        con.close()


_CAMERA_SENSOR = 0  # COLMAP's SensorType::CAMERA in frame_data / pose_priors


def number_images_by_name(database_path: str | Path) -> None:
    """Renumber a feature database's images (and their one-image frames) 1..N in name order.

    Multi-threaded extraction stores images in the order their features finish, and image ids steer the
    mapper (initial pair, registration order): without this, the same photos gave different models from
    run to run. Call before matching (pair ids derive from image ids).
    """
    import sqlite3

    off = 1 << 30
    con = sqlite3.connect(str(database_path))
    try:
        with con:
            if (
                con.execute("SELECT COUNT(*) FROM matches").fetchone()[0]
                or con.execute("SELECT COUNT(*) FROM two_view_geometries").fetchone()[0]
            ):
                raise ValueError("number_images_by_name: the database already holds matches")
            rows = con.execute("SELECT image_id FROM images ORDER BY name").fetchall()
            mapping = [(old, new) for new, (old,) in enumerate(rows, 1)]
            if all(old == new for old, new in mapping):
                return
            con.execute("CREATE TEMP TABLE idmap (old INTEGER PRIMARY KEY, new INTEGER NOT NULL)")
            con.executemany("INSERT INTO idmap VALUES (?, ?)", mapping)
            remap = f"(SELECT new FROM idmap WHERE old = {{col}} - {off})"
            for table, col, where in (
                ("images", "image_id", ""),
                ("keypoints", "image_id", ""),
                ("descriptors", "image_id", ""),
                ("frame_data", "data_id", f" WHERE sensor_type = {_CAMERA_SENSOR}"),
                ("pose_priors", "corr_data_id", f" WHERE corr_sensor_type = {_CAMERA_SENSOR}"),
            ):
                con.execute(f"UPDATE {table} SET {col} = {col} + {off}{where}")
                shifted = f" WHERE {col} >= {off}" + (where.replace(" WHERE", " AND") if where else "")
                con.execute(f"UPDATE {table} SET {col} = {remap.format(col=col)}{shifted}")
            # frames of one image each follow their image's new id, so frame order matches image order
            one_each = con.execute(
                "SELECT COUNT(*) = COUNT(DISTINCT frame_id) AND COUNT(*) = "
                "(SELECT COUNT(*) FROM frames) FROM frame_data"
            ).fetchone()[0]
            if one_each:
                con.execute("DELETE FROM idmap")
                con.execute("INSERT INTO idmap SELECT frame_id, data_id FROM frame_data")
                for table in ("frames", "frame_data"):
                    con.execute(f"UPDATE {table} SET frame_id = frame_id + {off}")
                    con.execute(f"UPDATE {table} SET frame_id = {remap.format(col='frame_id')}")
    finally:
        con.close()


def database_images(database_path: str | Path) -> dict[str, dict]:
    """{image name: {"image_id", "camera_id", "keypoints"}} of a COLMAP database."""
    pycolmap = _pycolmap()
    db = pycolmap.Database.open(str(database_path))
    try:
        return {
            im.name: {
                "image_id": int(im.image_id),
                "camera_id": int(im.camera_id),
                "keypoints": int(db.num_keypoints_for_image(im.image_id)),
            }
            for im in db.read_all_images()
        }
    finally:
        db.close()


MIN_PAIRS_PER_PROCESS = 16
"""Fewer pairs than this per process are matched in this one: a process costs about 0.5 s to start."""


def _consecutive(items: list, parts: int) -> list[list]:
    """`items` cut into `parts` consecutive runs of (nearly) equal length."""
    step = -(-len(items) // parts)
    return [items[k * step : (k + 1) * step] for k in range(parts)]


def _parts_in_processes(parts: int, command, here, collect, what: str, redo: str) -> None:
    """Part 0 done here (`here(0)`) while parts 1.. run at the same time as `python -m *command(k)` processes
    (`command(k)` also prepares the part's inputs; the processes write COLMAP's log to the same fds as this
    one). A part whose process exits 0 is `collect(k)`ed (False: its result is missing); a part whose process
    failed is done here too, with a warning ("WHAT: the process of part K of N failed; REDO")."""
    children = []
    try:
        for k in range(1, parts):
            children.append((k, subprocess.Popen([sys.executable, "-m", *command(k)])))
        here(0)
        failed = [k for k, proc in children if proc.wait() != 0 or not collect(k)]
        for k in failed:
            log.warning("%s: the process of part %d of %d failed; %s", what, k + 1, parts, redo)
            here(k)
    finally:
        for _, proc in children:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def match_features(database_path: str | Path, pairs_path: str | Path | None, num_threads: int = -1) -> None:
    """Match SIFT descriptors (mutual nearest neighbours, ratio test) without geometric verification.

    pairs_path: a text file with one "name1 name2" pair a line, or None for all pairs (exhaustive, in image id
    order). Each pair is matched on one thread: COLMAP's matcher on threads lost some pairs' matches from run
    to run (on the 100-photo scaling room, 2 of 4 runs gave 2 pairs of 855 with 36-70 matches instead of
    135-173), and on one thread it gives the same matches every run. The pairs are split into `num_threads`
    consecutive parts (-1: one per core, fewer below MIN_PAIRS_PER_PROCESS pairs each), each matched by its
    own process into a copy of the database and merged back: the same matches as one thread, and alone about
    as fast as COLMAP's threads (Sceaux's 55 pairs: 5.9 s against 6.2 s; 10.3 s on one thread). A part whose
    process fails is matched here instead.
    """
    database_path = Path(database_path)
    if pairs_path is None:
        images = database_images(database_path)
        names = sorted(images, key=lambda n: images[n]["image_id"])
        lines = [f"{a} {b}\n" for i, a in enumerate(names) for b in names[i + 1 :]]
    else:
        lines = [f"{ln.strip()}\n" for ln in Path(pairs_path).read_text().splitlines() if ln.strip()]
    cores = os.cpu_count() or 1
    parts = max(1, min(cores if num_threads <= 0 else num_threads, len(lines) // MIN_PAIRS_PER_PROCESS))
    with scratch_dir(database_path.parent, "match") as tmp:
        files = []
        for k, chunk in enumerate(_consecutive(lines, parts)):
            files.append(tmp / f"pairs{k}.txt")
            files[-1].write_text("".join(chunk))
        copies = [tmp / f"part{k}.db" for k in range(parts)]

        def command(k: int) -> list[str]:
            with contextlib.closing(sqlite3.connect(database_path)) as src:
                with contextlib.closing(sqlite3.connect(copies[k])) as dst:
                    src.backup(dst)  # before this process matches into the database
            return ["occlusar.sfm.match_part", str(copies[k]), str(files[k])]

        def collect(k: int) -> bool:
            with contextlib.closing(sqlite3.connect(database_path)) as con:
                con.execute("ATTACH DATABASE ? AS part", (str(copies[k]),))
                for table in ("matches", "two_view_geometries"):
                    con.execute(f"INSERT OR REPLACE INTO {table} SELECT * FROM part.{table}")
                con.commit()
            return True

        _parts_in_processes(
            parts,
            command,
            lambda k: match_listed_pairs(database_path, files[k]),
            collect,
            "matching",
            "matching its pairs here",
        )


def match_listed_pairs(database_path: str | Path, pairs_path: str | Path) -> None:
    """COLMAP's CPU matcher on the pairs listed in `pairs_path`, on one thread."""
    pycolmap = _pycolmap()
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = 1
    opts.skip_geometric_verification = True
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_path)
    pycolmap.match_image_pairs(
        str(database_path), matching_options=opts, pairing_options=pairing, device=pycolmap.Device.cpu
    )


def verify_matches(database_path: str | Path, min_num_inliers: int = 15, num_threads: int = -1, seed: int = 0) -> None:
    """Two-view geometric verification (E/F/H with RANSAC) of every matched pair in the database."""
    pycolmap = _pycolmap()
    verifier = pycolmap.GeometricVerifierOptions()
    verifier.num_threads = num_threads
    geom = pycolmap.TwoViewGeometryOptions()
    geom.min_num_inliers = min_num_inliers
    geom.ransac.random_seed = seed
    pycolmap.geometric_verification(str(database_path), verifier_options=verifier, two_view_geometry_options=geom)


def verified_pairs(database_path: str | Path) -> list[tuple[str, str, int]]:
    """[(name1, name2, inlier matches)] of every geometrically verified pair in the database."""
    pycolmap = _pycolmap()
    db = pycolmap.Database.open(str(database_path))
    try:
        names = {int(im.image_id): im.name for im in db.read_all_images()}
        pair_ids, counts = db.read_two_view_geometry_num_inliers()
        out = []
        for pid, n in zip(pair_ids, counts):
            if n <= 0:
                continue
            a, b = pycolmap.pair_id_to_image_pair(pid)
            out.append((names[int(a)], names[int(b)], int(n)))
        return out
    finally:
        db.close()


MIN_MODEL_SIZE = 3
"""Smallest separate model kept (COLMAP's default, 10, would drop small groups of photos unreported)."""
BA_THREADS_FROM_RESIDUALS = 200_000
"""The mapper's bundle adjustments use threads from this many residuals (COLMAP's default, 50,000). Ceres'
threaded sums depend on which thread finishes first: Sceaux's last adjustments (about 54,000 residuals) on
threads gave 5,982 points at 0.3642 px or 5,979 at 0.3648 px from the same database (2 of 12 runs with a busy
thread beside the mapper, 3 of 9 reconstructs under load), and different meshes; on one thread 10 of 10 gave
the first, in the same time (mapping 5.5 / 5.2 s against 5.6 / 5.2)."""


GLOBAL_BA_GROWTH = 1.4
"""The mapper adjusts the whole model again once its registered frames or its points have grown by this factor
since the last global adjustment. COLMAP's default, 1.1, adjusts the whole model after every photo of a small
set; local adjustments still follow every registration, and the models measured ended with the same photos,
points and reprojection error within noise, in less time (figures: docs/benchmarks.md, "Whole reconstruct")."""


GLOBAL_BA_FUNCTION_TOLERANCE = 1e-6
"""The mapper's global adjustments stop once an iteration changes the cost by less than this share (Ceres'
default; COLMAP's 0 runs them to the gradient tolerance or the iteration cap). On the 300-photo scaling room,
the same database mapped three times each way, alternated: its global adjustments took 24.0 / 36.8 / 23.1 s
against 31.1 / 40.5 / 34.3 s, the mapper 52.0 / 76.7 / 47.6 s against 61.5 / 78.8 / 70.0 s, for 17,510 points
against 17,509, median rotation error 0.04896 against 0.04895 deg and centre error 1.595 mm both (after the
stage's adjustments). The 100-photo room: 9,891 points and 0.05235 deg both, mapper 11.4 / 8.6 s against 12.4 /
11.7; Sceaux: 5,980 points and 0.3440 px both (docs/scaling.md, "The adjustments after the mapper")."""


def incremental_mapping(
    database_path: str | Path, image_dir: str | Path, out_dir: str | Path, options, on_image=None
) -> list:
    """Incremental SfM with bundle adjustment; returns the pycolmap reconstructions, largest first.

    options: the mapping stage's `sfm.mapping.MappingConfig` (init_min_num_inliers, init_min_tri_angle,
    abs_pose_min_num_inliers, refine_focal_length, refine_extra_params, seed, num_threads); global
    adjustments at GLOBAL_BA_GROWTH, each to GLOBAL_BA_FUNCTION_TOLERANCE, threaded ones from
    BA_THREADS_FROM_RESIDUALS; COLMAP's other mapper options keep their defaults. on_image: called with no
    argument each time an image is registered (for a progress bar).
    """
    pycolmap = _pycolmap()
    pycolmap.set_random_seed(options.seed)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = options.num_threads
    opts.random_seed = options.seed
    opts.min_model_size = MIN_MODEL_SIZE
    opts.ba_min_num_residuals_for_cpu_multi_threading = BA_THREADS_FROM_RESIDUALS
    opts.ba_global_frames_ratio = GLOBAL_BA_GROWTH
    opts.ba_global_points_ratio = GLOBAL_BA_GROWTH
    opts.ba_global_function_tolerance = GLOBAL_BA_FUNCTION_TOLERANCE
    opts.ba_refine_focal_length = options.refine_focal_length
    opts.ba_refine_extra_params = options.refine_extra_params
    opts.mapper.init_min_num_inliers = options.init_min_num_inliers
    opts.mapper.init_min_tri_angle = options.init_min_tri_angle
    opts.mapper.abs_pose_min_num_inliers = options.abs_pose_min_num_inliers
    opts.mapper.abs_pose_refine_focal_length = options.refine_focal_length
    opts.mapper.abs_pose_refine_extra_params = options.refine_extra_params
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    recs = pycolmap.incremental_mapping(
        str(database_path), str(image_dir), str(out_dir), opts, next_image_callback=on_image
    )
    return sorted(recs.values(), key=lambda r: (-r.num_reg_images(), -r.num_points3D()))


def reconstruction_stats(rec) -> dict:
    """Registered image names, points, mean reprojection error (px) and track length of a reconstruction."""
    names = sorted(rec.images[i].name for i in rec.reg_image_ids())
    return {
        "registered": names,
        "num_registered": len(names),
        "num_points": int(rec.num_points3D()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0,
    }


def write_reconstruction(rec, out_dir: str | Path) -> None:
    """Write a pycolmap reconstruction as a COLMAP binary model folder."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(out_dir))


@dataclass(frozen=True)
class IntrinsicsFit:
    """One global bundle adjustment's camera figures (see `global_bundle_adjustment`)."""

    reconstruction: object
    """The adjusted pycolmap.Reconstruction (a copy; the input is untouched)."""
    cameras: dict
    """{camera_id: {"params": (k,) float, "principal_point": (2,) COLMAP pixels, "pp_cov": (2, 2) px^2 or
    None (unscaled: unit pixel noise per residual coordinate), "width", "height", "num_images",
    "view_dirs": (n, 3) unit optical axes in the world frame}}."""
    mean_reprojection_error_px: float
    usable: bool
    """Ceres' verdict on the solution (converged, or stopped at the iteration limit with a usable one)."""


def global_bundle_adjustment(
    rec,
    refine_principal_point: bool,
    loss_scale_px: float = 1.0,
    with_covariance: bool = False,
    max_iterations: int = 100,
    function_tolerance: float = 1e-6,
    zero_extra_params: bool = False,
) -> IntrinsicsFit:
    """Global BA of a copy of `rec`: poses, points, focal length and extra (distortion) parameters, and the
    principal point when asked; soft-L1 loss of scale `loss_scale_px` (outliers within the mapper's
    filtering threshold otherwise pull the principal point).

    zero_extra_params: every camera's extra parameters (the distortion terms) set to 0 in the copy and held
    there (the same cameras without distortion).

    with_covariance: also the principal point's covariance from the BA Hessian (Schur complement, gauge
    fixed by three points); needs `refine_principal_point`.
    """
    pycolmap = _pycolmap()
    out = pycolmap.Reconstruction(rec)
    if zero_extra_params:
        for cam in out.cameras.values():
            params = np.array(cam.params, float)
            params[list(cam.extra_params_idxs())] = 0.0
            cam.params = params
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_extra_params = not zero_extra_params
    opts.refine_principal_point = bool(refine_principal_point)
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.SOFT_L1
    opts.ceres.loss_function_scale = float(loss_scale_px)
    opts.ceres.solver_options.max_num_iterations = int(max_iterations)
    # stop at a relative cost change of 1e-6 (Ceres' default; COLMAP's 0 runs every iteration on large sets)
    opts.ceres.solver_options.function_tolerance = float(function_tolerance)
    opts.print_summary = False
    # threads from the mapper's threshold: Ceres' threaded sums differ from run to run (BA_THREADS_FROM_RESIDUALS)
    opts.ceres.min_num_residuals_for_cpu_multi_threading = BA_THREADS_FROM_RESIDUALS
    config = pycolmap.BundleAdjustmentConfig()
    for iid in out.reg_image_ids():
        config.add_image(iid)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)  # the covariance needs a fixed gauge
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(opts, config, out)
    summary = adjuster.solve()
    cov = None
    if with_covariance and refine_principal_point:
        # COLMAP reads the pose of every frame, registered or not: unregistered ones get a placeholder
        # (not part of the problem) for the call and lose it again after
        posed = [f for f in out.frames.values() if not f.has_pose()]
        for f in posed:
            f.rig_from_world = pycolmap.Rigid3d()
        try:
            cov = pycolmap.estimate_ba_covariance(pycolmap.BACovarianceOptions(), out, adjuster)
        finally:
            for f in posed:
                f.reset_pose()
    out.update_point_3d_errors()
    cams = {}
    views = camera_views(out)
    for cid, cam in out.cameras.items():
        idx = list(cam.principal_point_idxs())
        pp_cov = None
        if cov is not None:
            # the params array is a view of the camera's memory, i.e. the parameter block Ceres saw
            full = cov.get_other_params_cov(cam.params)
            if full is not None and full.shape[0] == len(cam.params):
                pp_cov = np.asarray(full, float)[np.ix_(idx, idx)]
        cams[int(cid)] = {"params": np.array(cam.params, float), "pp_cov": pp_cov, **views[int(cid)]}
    return IntrinsicsFit(out, cams, float(out.compute_mean_reprojection_error()), bool(summary.is_solution_usable()))


def camera_views(rec) -> dict[int, dict]:
    """{camera_id: {"num_images", "view_dirs": (n, 3) unit optical axes, world frame, "principal_point": (2,)
    COLMAP pixels, "width", "height"}} of the cameras of a pycolmap reconstruction and their registered images."""
    dirs: dict[int, list] = {int(cid): [] for cid in rec.cameras}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        # the optical axis (camera +z) in the world is the third row of R_cam_from_world
        dirs[int(im.camera_id)].append(_matrix44(im.cam_from_world())[2, :3])
    return {
        cid: {
            "num_images": len(d),
            "view_dirs": np.array(d, float).reshape(-1, 3),
            "principal_point": np.array([rec.cameras[cid].principal_point_x, rec.cameras[cid].principal_point_y]),
            "width": int(rec.cameras[cid].width),
            "height": int(rec.cameras[cid].height),
        }
        for cid, d in dirs.items()
    }


# ---- dense: undistortion --------------------------------------------------------------------


def undistort_images(
    sparse_dir: str | Path,
    image_dir: str | Path,
    out_dir: str | Path,
    image_names: list[str] | None = None,
    max_image_size: int = -1,
    crop_px: int = 0,
) -> None:
    """Undistort the registered images of the model in `sparse_dir` into a COLMAP dense folder `out_dir`.

    Writes out_dir/images/NAME (PINHOLE, undistorted) and out_dir/sparse/ (the model with PINHOLE cameras,
    same world frame). `max_image_size` > 0 also downscales the undistorted images. `crop_px` > 0: where
    pycolmap's rule would change no camera's width or height by more than twice that (distortion under
    about `crop_px` at the border), the frames are instead cropped by `crop_px` on each side and not scaled
    (see whole_pixel_crop).
    """
    pycolmap = _pycolmap()
    opts = pycolmap.UndistortCameraOptions()
    if max_image_size and max_image_size > 0:
        opts.max_image_size = int(max_image_size)
    if crop_px > 0:
        whole_pixel_crop(pycolmap.Reconstruction(str(sparse_dir)), opts, crop_px)
    pycolmap.undistort_images(
        str(out_dir), str(sparse_dir), str(image_dir), image_names=list(image_names or []), undistort_options=opts
    )


def whole_pixel_crop(rec, opts, crop_px: int) -> bool:
    """Set `opts` (pycolmap.UndistortCameraOptions) to crop every frame of `rec` (a pycolmap.Reconstruction)
    by `crop_px` on each side at scale 1, where pycolmap's own rule (`opts` as given) changes no camera's
    width or height by more than 2 `crop_px`; True when it did.

    Its rule scales the frame so that no blank pixels appear, and scales the principal point with it: with
    almost no distortion (generator photos, photos undistorted in the camera) an 800 x 600 photo becomes 799
    x 599 with the principal point half a pixel off, so every image is resampled half-way between its
    pixels, a 2 x 2 box blur (37 % of the gradient energy stereo matching works on, lost). A crop of whole
    pixels moves the principal point by whole pixels, and the border's distortion (under `crop_px`) leaves
    no blank pixels.
    """
    pycolmap = _pycolmap()
    cams = list(rec.cameras.values())
    for cam in cams:
        und = pycolmap.undistort_camera(opts, cam)
        if abs(und.width - cam.width) > 2 * crop_px or abs(und.height - cam.height) > 2 * crop_px:
            return False
    w, h = min(c.width for c in cams), min(c.height for c in cams)
    opts.min_scale = opts.max_scale = 1.0
    opts.roi_min_x, opts.roi_max_x = crop_px / w, 1.0 - crop_px / w
    opts.roi_min_y, opts.roi_max_y = crop_px / h, 1.0 - crop_px / h
    return True


# ---- benchmark baseline ----------------------------------------------------------------------


def bare_sfm(image_dir: str | Path, work_dir: str | Path, log_path: str | Path) -> dict:
    """Bare pycolmap with its defaults: extract_features + match_exhaustive + incremental_mapping.

    The speed/quality baseline `occlusar bench` compares against (same photos, same run). Returns the
    stage times (s), registered images and mean reprojection error (px) of the largest model.
    """
    import time

    pycolmap = _pycolmap()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    db.unlink(missing_ok=True)
    out: dict = {}
    with colmap_log(log_path):
        t0 = time.perf_counter()
        pycolmap.extract_features(str(db), str(image_dir), device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        pycolmap.match_exhaustive(str(db), device=pycolmap.Device.cpu)
        t2 = time.perf_counter()
        (work / "sparse").mkdir(exist_ok=True)
        recs = pycolmap.incremental_mapping(str(db), str(image_dir), str(work / "sparse"))
        t3 = time.perf_counter()
    best = max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None
    out.update(
        extract_s=t1 - t0,
        match_s=t2 - t1,
        map_s=t3 - t2,
        total_s=t3 - t0,
        registered=int(best.num_reg_images()) if best else 0,
        mean_reprojection_error_px=float(best.compute_mean_reprojection_error()) if best else float("nan"),
    )
    return out


# ---- alignment (georegistration) -------------------------------------------------------------------------------
def transform_model(src_dir: str | Path, dst_dir: str | Path, s: float, R: np.ndarray, t: np.ndarray) -> None:
    """Write the model of `src_dir` to `dst_dir` in the frame X' = s R X + t (cameras and points)."""
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(str(src_dir))
    rec.transform(pycolmap.Sim3d(float(s), pycolmap.Rotation3d(np.asarray(R, float)), np.asarray(t, float)))
    Path(dst_dir).mkdir(parents=True, exist_ok=True)
    rec.write(str(dst_dir))


_RADIAL_FROM = {"SIMPLE_RADIAL": lambda p: [p[0], p[1], p[2], p[3], 0.0]}
"""Camera models the control-point adjustment can widen to RADIAL, and how their parameters carry over."""


def adjust_with_fixed_points(
    src_dir: str | Path,
    dst_dir: str | Path,
    fixed: list[tuple[np.ndarray, list[tuple[str, np.ndarray]]]],
    radial: bool = True,
    refine_principal_point: bool = True,
    loss_scale_px: float = 0.0,
    max_iterations: int = 200,
) -> dict:
    """Global bundle adjustment of the model in `src_dir` with extra 3D points held fixed; the result, without
    those points, goes to `dst_dir`.

    fixed : [(xyz (3,) model frame, [(image name, uv (2,) COLMAP pixels), ...]), ...], e.g. ground control
    points with their pixel measures: they fix the gauge (position, orientation and scale), so no camera is
    held. Poses, points, focal length and distortion are refined, the principal point when asked. `radial`: a
    SIMPLE_RADIAL camera becomes RADIAL (a second radial term starting at 0) first. Returns
    {"cameras": {camera_id: {"model", "params" before, "params_after"}}, "usable", "final_cost_px"}.
    """
    pycolmap = _pycolmap()
    rec = pycolmap.Reconstruction(str(src_dir))
    work = pycolmap.Reconstruction(rec)
    before = {int(cid): (str(c.model.name), [float(v) for v in c.params]) for cid, c in work.cameras.items()}
    for cam in work.cameras.values():
        if radial and cam.model.name in _RADIAL_FROM:
            params = _RADIAL_FROM[cam.model.name](list(cam.params))
            cam.model = pycolmap.CameraModelId.RADIAL
            cam.params = params
    by_name = {im.name: im for im in work.images.values() if im.has_pose}
    config = pycolmap.BundleAdjustmentConfig()
    for iid in work.reg_image_ids():
        config.add_image(iid)
    for xyz, obs in fixed:
        track = pycolmap.Track()
        for name, uv in obs:
            im = by_name.get(name)
            if im is None:
                continue
            im.points2D.append(pycolmap.Point2D(np.asarray(uv, float).reshape(2)))
            track.add_element(im.image_id, len(im.points2D) - 1)
        if track.length() > 0:
            config.add_constant_point(work.add_point3D(np.asarray(xyz, float).reshape(3), track))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_principal_point = bool(refine_principal_point)
    opts.refine_extra_params = True
    if loss_scale_px > 0:
        opts.ceres.loss_function_type = pycolmap.LossFunctionType.SOFT_L1
        opts.ceres.loss_function_scale = float(loss_scale_px)
    opts.ceres.solver_options.max_num_iterations = int(max_iterations)
    opts.print_summary = False
    summary = pycolmap.create_default_bundle_adjuster(opts, config, work).solve()
    # copy the solution into the model as it was (its images keep exactly their keypoints: the measures
    # appended above must not shift anything that indexes an image's 2D points)
    for cid, cam in work.cameras.items():
        rec.cameras[cid].model = cam.model
        rec.cameras[cid].params = list(cam.params)
    for fid, frame in work.frames.items():
        if frame.has_pose():
            rec.frames[fid].rig_from_world = frame.rig_from_world
    for pid in rec.points3D:
        rec.points3D[pid].xyz = work.points3D[pid].xyz
    rec.update_point_3d_errors()
    Path(dst_dir).mkdir(parents=True, exist_ok=True)
    rec.write(str(dst_dir))
    cams = {
        cid: {"model": before[cid][0], "params": before[cid][1], "params_after": [float(v) for v in c.params]}
        for cid, c in rec.cameras.items()
    }
    for cid, c in rec.cameras.items():
        cams[cid]["model_after"] = str(c.model.name)
    return {
        "cameras": cams,
        "usable": bool(summary.is_solution_usable()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
    }


# ---- retrieval: a vocabulary tree trained on the set's own descriptors -----------------------------------------


def build_vocab_tree(
    descriptors: np.ndarray,
    tree_path: str | Path,
    num_words: int,
    num_threads: int = -1,
    iterations: int = 10,
    seed: int = 0,
) -> None:
    """Train COLMAP's visual index (k-means vocabulary + Hamming embedding) on SIFT descriptors; write it.

    descriptors : (N, 128) SIFT descriptors (uint8 or float), a sample of the set's own features. The Hamming
    embedding's random projection comes from COLMAP's generator of the calling thread, seeded with `seed` here
    (otherwise it would follow whatever drew from it before in this process).
    """
    pycolmap = _pycolmap()
    pycolmap.set_random_seed(seed)
    index = pycolmap.VisualIndex.create(128, 64)
    opts = pycolmap.VisualIndex.BuildOptions()
    opts.num_visual_words = int(num_words)
    opts.num_iterations = int(iterations)
    opts.num_rounds = 1
    opts.num_threads = num_threads
    index.build(
        opts,
        pycolmap.FeatureDescriptorsFloat(
            pycolmap.FeatureExtractorType.SIFT, np.ascontiguousarray(descriptors, np.float32)
        ),
    )
    index.write(str(tree_path))


MIN_QUERIES_PER_PROCESS = 50
"""Fewer photos than this a process are queried in this one: each process reads and indexes every photo again
(2.4 s of the 4.8 s that the 100-photo scaling room's queries take on one thread)."""


def vocab_tree_neighbours(
    database_path: str | Path, tree_path: str | Path, num_neighbours: int, processes: int = -1
) -> dict[str, list[str]]:
    """{image name: the `num_neighbours` most similar other images, best first} by the vocabulary tree.

    Each query runs on one thread: on threads the same index gave other neighbours from run to run. The photos
    are split into `processes` consecutive parts (-1: one per core, at least MIN_QUERIES_PER_PROCESS photos a
    part), each queried by its own process (`python -m occlusar.sfm.vocab_part`) against every photo: the same
    lists as one process. A part whose process fails is queried in this one.
    """
    pycolmap = _pycolmap()
    db = pycolmap.Database.open(str(database_path))
    try:
        names = {int(im.image_id): im.name for im in db.read_all_images()}
    finally:
        db.close()
    cores = os.cpu_count() or 1
    parts = max(1, min(cores if processes <= 0 else processes, len(names) // MIN_QUERIES_PER_PROCESS))
    if parts == 1:
        pairs = vocab_tree_pairs(database_path, tree_path, num_neighbours)
    else:
        pairs = _vocab_tree_pairs_in_parts(
            database_path, tree_path, num_neighbours, [names[i] for i in sorted(names)], parts
        )
    out: dict[str, list[str]] = {n: [] for n in names.values()}
    for q, m in pairs:
        if q != m and len(out[names[q]]) < num_neighbours:
            out[names[q]].append(names[m])
    return out


def vocab_tree_pairs(
    database_path: str | Path, tree_path: str | Path, num_neighbours: int, query_list: str | Path | None = None
) -> list[tuple[int, int]]:
    """(query image id, retrieved image id) pairs, each query's best first, on one thread: every photo in the
    database queried, or those named one a line in `query_list`."""
    pycolmap = _pycolmap()
    opts = pycolmap.VocabTreePairingOptions()
    opts.vocab_tree_path = str(tree_path)
    opts.num_images = int(num_neighbours) + 1  # the query image itself comes back first
    opts.num_threads = 1
    if query_list is not None:
        opts.match_list_path = str(query_list)
    db = pycolmap.Database.open(str(database_path))
    try:
        return [(int(q), int(m)) for q, m in pycolmap.VocabTreePairGenerator(opts, db).all_pairs()]
    finally:
        db.close()


def _vocab_tree_pairs_in_parts(database_path, tree_path, num_neighbours: int, names: list[str], parts: int) -> list:
    """`vocab_tree_pairs` of `names` (image id order) cut into `parts` consecutive parts, the first queried here
    and the others by processes of their own at the same time."""
    found: list[list] = [[] for _ in range(parts)]
    with scratch_dir(Path(tree_path).parent, "queries") as tmp:
        lists, outs = [], [tmp / f"pairs{k}.json" for k in range(parts)]
        for k, part in enumerate(_consecutive(names, parts)):
            lists.append(tmp / f"queries{k}.txt")
            lists[-1].write_text("".join(f"{n}\n" for n in part))

        def here(k: int) -> None:
            found[k] = vocab_tree_pairs(database_path, tree_path, num_neighbours, lists[k])

        def collect(k: int) -> bool:
            if not outs[k].is_file():
                return False
            found[k] = [tuple(p) for p in json.loads(outs[k].read_text())]
            return True

        def command(k: int) -> list[str]:
            args = (database_path, tree_path, num_neighbours, lists[k], outs[k])
            return ["occlusar.sfm.vocab_part", *map(str, args)]

        _parts_in_processes(parts, command, here, collect, "retrieval", "querying it here")
    return [p for part in found for p in part]
