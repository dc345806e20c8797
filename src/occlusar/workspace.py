"""The workspace folder: every path of every artifact, and `manifest.json` with one record per stage.

Layout (all paths come from here; nothing else builds workspace paths by hand)::

    WORKSPACE/
      manifest.json          per stage: status, config, input fingerprints, outputs, stats, timings, versions
      logs/                  COLMAP's and other libraries' console logs
      images/                working copies of the photos (downscaled to --max-image-size)
      database.db            COLMAP features and matches
      sparse/                the SfM model (COLMAP binary: cameras.bin, images.bin, points3D.bin)
      sparse_others/N/       further disconnected models, if any
      dense/                 undistorted images + sparse model in PINHOLE form (pycolmap.undistort_images)
      depth/NAME.npz         per-view depth, confidence and normals
      depth_previews/        PNG previews of depth maps
      mesh/scene.ply, .obj   the final scene mesh, same frame as sparse/
      tracking/map.npz       2D-3D tracking map for model tracking
      trajectory.txt         RGB-D workspaces: world_from_cam per frame (TUM format)
      reports/               per-stage JSON and HTML reports

A stage is skipped when its record is `done` with the same config and input fingerprints. Outputs are
written under temporary names and renamed into place; the manifest is updated last.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field, is_dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping

from .atomic import write_json
from .errors import InputError

log = logging.getLogger(__name__)

MANIFEST_VERSION = 1
TRACKED_LIBRARIES = ("occlusar", "pycolmap", "numpy", "opencv-python-headless", "open3d", "trimesh", "pyrender")


def config_dict(cfg: Any) -> dict:
    """A JSON-able dict of a config dataclass (or mapping), with paths as strings."""
    d = asdict(cfg) if is_dataclass(cfg) else dict(cfg)
    return json.loads(json.dumps(d, sort_keys=True, default=str))


def digest(obj: Any) -> str:
    """A short stable hash of any JSON-able object."""
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def fingerprint_files(paths: Iterable[Path]) -> str:
    """Hash of (name, size, mtime) of files; cheap and changes whenever a file is replaced or edited."""
    items = []
    for p in sorted(Path(p) for p in paths):
        st = p.stat()
        items.append((p.name, st.st_size, st.st_mtime_ns))
    return digest(items)


def library_versions() -> dict[str, str]:
    out = {}
    for name in TRACKED_LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


@dataclass
class StageRecord:
    """One stage's entry in the manifest."""

    status: str  # "running" | "done" | "failed"
    config: dict
    inputs: dict
    outputs: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    wall_s: float = 0.0
    started: str = ""
    versions: dict = field(default_factory=dict)
    error: str = ""

    @property
    def fingerprint(self) -> str:
        """Identity of this stage's result: downstream stages list it among their inputs."""
        return digest({"config": self.config, "inputs": self.inputs})


class Workspace:
    """Owns a workspace folder's layout and its manifest."""

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()
        if self.root.exists() and not self.root.is_dir():
            raise InputError(f"workspace {self.root} exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)
        self._manifest = self._load_manifest()

    # ---- paths -------------------------------------------------------------------------------
    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    @property
    def logs_dir(self) -> Path:
        return self._dir("logs")

    @property
    def images_dir(self) -> Path:
        return self.root / "images"

    @property
    def image_list_path(self) -> Path:
        """JSON list of the imported photos: source file, working size, scale, EXIF camera and focal."""
        return self.root / "images.json"

    @property
    def cameras_path(self) -> Path:
        """JSON of the camera groups and their initial intrinsics (camera init stage)."""
        return self.root / "cameras.json"

    @property
    def pairs_path(self) -> Path:
        """Image pairs to match, one "name1 name2" a line (sub-quadratic matching of large sets)."""
        return self.root / "pairs.txt"

    @property
    def sfm_report_path(self) -> Path:
        """JSON report of the SfM run: registered/failed photos and why, other models, per-stage times."""
        return self.reports_dir / "sfm.json"

    @property
    def database_path(self) -> Path:
        return self.root / "database.db"

    @property
    def sparse_dir(self) -> Path:
        return self.root / "sparse"

    @property
    def sparse_others_dir(self) -> Path:
        return self.root / "sparse_others"

    @property
    def dense_dir(self) -> Path:
        return self.root / "dense"

    @property
    def dense_images_dir(self) -> Path:
        """Undistorted (PINHOLE) images written by the undistort stage."""
        return self.dense_dir / "images"

    @property
    def dense_sparse_dir(self) -> Path:
        """The sparse model of the undistorted images (PINHOLE cameras, same frame as sparse/)."""
        return self.dense_dir / "sparse"

    def filtered_depth_path(self, image_name: str) -> Path:
        """Per-view depth after the geometric-consistency filter (npz, like depth_path)."""
        return self.root / "depth_filtered" / (Path(image_name).stem + ".npz")

    @property
    def depth_dir(self) -> Path:
        return self.root / "depth"

    def depth_path(self, image_name: str) -> Path:
        """Per-view depth file (npz) for a registered image name."""
        return self.depth_dir / (Path(image_name).stem + ".npz")

    @property
    def depth_previews_dir(self) -> Path:
        return self.root / "depth_previews"

    @property
    def mesh_dir(self) -> Path:
        return self.root / "mesh"

    @property
    def scene_ply(self) -> Path:
        return self.mesh_dir / "scene.ply"

    @property
    def scene_obj(self) -> Path:
        return self.mesh_dir / "scene.obj"

    def occluder_path(self, mesh: Path, max_faces: int) -> Path:
        """The composite's cached decimated occluder of `mesh` (any scene mesh file) for `max_faces` triangles;
        the name carries the mesh file's fingerprint, so a new mesh never reuses an old cache."""
        return self.root / "composite" / f"occluder_{max_faces}_{fingerprint_files([mesh])[:16]}.ply"

    @property
    def tracking_dir(self) -> Path:
        return self.root / "tracking"

    @property
    def tracking_map_path(self) -> Path:
        return self.tracking_dir / "map.npz"

    @property
    def trajectory_path(self) -> Path:
        return self.root / "trajectory.txt"

    @property
    def reports_dir(self) -> Path:
        return self._dir("reports")

    def log_file(self, stage: str) -> Path:
        return self.logs_dir / f"{stage}.log"

    def _dir(self, name: str) -> Path:
        p = self.root / name
        p.mkdir(parents=True, exist_ok=True)
        return p

    # ---- manifest ----------------------------------------------------------------------------
    def _load_manifest(self) -> dict:
        if not self.manifest_path.exists():
            return {"version": MANIFEST_VERSION, "source": {}, "stages": {}}
        try:
            m = json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"workspace manifest {self.manifest_path} is unreadable ({e}); use a new workspace") from e
        m.setdefault("source", {})
        m.setdefault("stages", {})
        return m

    def _save_manifest(self) -> None:
        write_json(self.manifest_path, self._manifest)

    @property
    def source(self) -> dict:
        """What this workspace was made from, e.g. {"kind": "photos", "path": ..., "fingerprint": ...}."""
        return dict(self._manifest["source"])

    def bind_source(self, kind: str, path: Path, fingerprint: str, force: bool = False) -> None:
        """Record the input this workspace belongs to; refuse a different one unless `force`."""
        old = self._manifest["source"]
        new = {"kind": kind, "path": str(Path(path).resolve()), "fingerprint": fingerprint}
        if old and (old.get("kind") != kind or old.get("fingerprint") != fingerprint) and not force:
            raise InputError(
                f"workspace {self.root} belongs to another {old.get('kind', 'input')} set ({old.get('path')}); "
                "choose a new workspace with -w, or --force to rebuild this one"
            )
        if old != new:
            self._manifest["source"] = new
            self._save_manifest()

    def stage(self, name: str) -> StageRecord | None:
        """The manifest record of stage `name`, if any."""
        rec = self._manifest["stages"].get(name)
        return StageRecord(**rec) if rec else None

    def require(self, name: str, what: str | None = None) -> StageRecord:
        """The record of stage `name`, which must be done; else InputError naming the stage to run first."""
        rec = self.stage(name)
        if rec is None or rec.status != "done":
            raise InputError(f"run the {name.replace('_', ' ')} stage before {what or 'this one'} "
                             f"(workspace {self.root})")
        return rec

    def is_done(self, name: str, config: Mapping, inputs: Mapping) -> bool:
        """True when stage `name` finished with this config and these input fingerprints, outputs present."""
        rec = self.stage(name)
        if rec is None or rec.status != "done":
            return False
        if rec.config != config_dict(config) or rec.inputs != json.loads(json.dumps(dict(inputs), default=str)):
            return False
        return all((self.root / p).exists() for p in _flat_paths(rec.outputs))

    def begin(self, name: str, config: Mapping, inputs: Mapping) -> float:
        """Mark stage `name` running (so a kill leaves it visibly not done); returns the start time."""
        self._manifest["stages"][name] = asdict(
            StageRecord(status="running", config=config_dict(config), inputs=json.loads(json.dumps(dict(inputs), default=str)),
                        started=time.strftime("%Y-%m-%dT%H:%M:%S"))
        )
        self._save_manifest()
        return time.perf_counter()

    def finish(self, name: str, t0: float, outputs: Mapping, stats: Mapping | None = None) -> StageRecord:
        """Mark stage `name` done with its outputs (paths relative to the root) and stats; saves the manifest."""
        rec = self._manifest["stages"][name]
        rec.update(status="done", outputs=_relative(dict(outputs), self.root), stats=dict(stats or {}),
                   wall_s=round(time.perf_counter() - t0, 3), versions=library_versions())
        self._manifest["stages"][name] = json.loads(json.dumps(rec, default=_default))
        self._save_manifest()
        return StageRecord(**self._manifest["stages"][name])

    def fail(self, name: str, t0: float, error: str) -> None:
        """Mark stage `name` failed with a one-line reason."""
        rec = self._manifest["stages"].get(name)
        if rec is None:
            return
        rec.update(status="failed", error=error, wall_s=round(time.perf_counter() - t0, 3))
        self._save_manifest()

    def invalidate(self, names: Iterable[str]) -> None:
        """Forget the records of stages (e.g. downstream of a forced rerun)."""
        for n in names:
            self._manifest["stages"].pop(n, None)
        self._save_manifest()

    def path(self, rel: str) -> Path:
        """Absolute path of an output recorded relative to the root."""
        return self.root / rel


def _default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _relative(outputs: dict, root: Path) -> dict:
    def rel(v):
        if isinstance(v, Path) or (isinstance(v, str) and v.startswith(str(root))):
            p = Path(v)
            return str(p.relative_to(root)) if p.is_absolute() and p.is_relative_to(root) else str(p)
        if isinstance(v, dict):
            return {k: rel(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [rel(x) for x in v]
        return v

    return {k: rel(v) for k, v in outputs.items()}


def _flat_paths(outputs: dict) -> list[str]:
    out: list[str] = []
    for v in outputs.values():
        if isinstance(v, str):
            out.append(v)
        elif isinstance(v, dict):
            out.extend(_flat_paths(v))
        elif isinstance(v, list):
            out.extend(x for x in v if isinstance(x, str))
    return out
