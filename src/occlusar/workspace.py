"""The workspace folder: every path of every artifact, and `manifest.json` with one record per stage.

Layout (all paths come from here; nothing else builds workspace paths by hand)::

    WORKSPACE/
      manifest.json          per stage: status, config, input fingerprints, outputs, stats, timings, versions
      .lock                  write lock (flock) of the command writing the workspace: pid, command, start time
      .manifest.lock         held for the moment of one manifest update (reload, merge one record, write)
      logs/                  COLMAP's and other libraries' console logs
      keyframes/, keyframes.json  a video's chosen frames (the photos of a video workspace) and their frame
                             indices and times (sfm/video_frames.py)
      images/                working copies of the photos (downscaled to --max-image-size)
      images.json            the imported photos: source file, working size, scale, EXIF camera and focal
      cameras.json           camera groups and their initial intrinsics (camera init stage)
      database.db            COLMAP features and matches
      pairs.txt              the image pairs matched, one "name1 name2" a line (matching stage)
      sparse/                the SfM model (COLMAP binary: cameras.bin, images.bin, points3D.bin)
      sparse_others/N/       further disconnected models, if any
      sparse_scene/          the SfM model in the scene frame (alignment stage): what later stages read
      scene_frame.json       4x4 similarity scene_from_sfm, scale and source of the scene frame
      dense/                 undistorted images + sparse model in PINHOLE form (pycolmap.undistort_images)
      depth/NAME.npz         per-view depth, confidence and normals
      depth_filtered/NAME.npz  per-view depth after the geometric-consistency filter (depth filter stage)
      depth_previews/        PNG previews of the filtered depth maps
      mesh/scene.ply, .obj   the final scene mesh, same frame as sparse_scene/
      mesh/scene_textured.*  the textured scene mesh: OBJ + MTL + texture pages (texture stage)
      tracking/map.npz       2D-3D tracking map for model tracking (mesh_map_KEY.npz: maps rendered from a mesh)
      composite/             the composite's cached decimated occluders of the scene mesh
      trajectory.txt         RGB-D workspaces: world_from_cam per frame (TUM format)
      reports/               per-stage JSON and HTML reports

Every stage runs inside `Workspace.run_stage`: skipped when its record is `done` with the same config and
input fingerprints and its recorded outputs exist; otherwise recorded running, then done or failed. Outputs
are written under temporary names and renamed into place; the manifest is updated last. Downstream stages
read the paths that upstream stages recorded (`Workspace.output`), never a folder listing.

A stage declares the stages it reads, and `run_stage` looks them up: each must be done (else the one-line
InputError of `require`, "run the X stage before the Y stage"), and its fingerprint is recorded among the
inputs, so rerunning an upstream stage reruns this one. A new stage is one module shaped like this::

    STAGE = "mesh"
    UPSTREAM = ("depth_filter",)          # or {"input key": "stage"} to record a fingerprint under another key

    def run_mesh(ws: Workspace, cfg: MeshConfig, force: bool = False) -> MeshResult:
        with ws.run_stage(STAGE, cfg, upstream=UPSTREAM, force=force) as st:
            if st.skipped:
                return MeshResult(..., st.record.stats, skipped=True)
            files = ws.output("depth_filter", "depth")           # what the upstream stage recorded
            ...                                                  # write outputs atomically (atomic.py)
            st.outputs, st.stats = {"ply": ws.scene_ply}, {...}
        return MeshResult(..., st.record.stats, skipped=False)

Inputs that are not stages (a video's file fingerprint, a model without SfM records) go in `inputs`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

from .atomic import remove_stale_temporaries, write_json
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
    """The installed versions of TRACKED_LIBRARIES, for a stage's record. importlib.metadata is imported
    here, when a stage ends, not when the workspace module loads: it is tens of CPU milliseconds that
    would otherwise come before a composite's first frame."""
    from importlib import metadata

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
    def keyframes_dir(self) -> Path:
        """A video workspace's keyframes as images (the keyframes stage): the photos it imports."""
        return self.root / "keyframes"

    @property
    def keyframes_path(self) -> Path:
        """JSON of a video's keyframes: frame index, time and sharpness of each (sfm/video_frames.py)."""
        return self.root / "keyframes.json"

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
    def sparse_scene_dir(self) -> Path:
        """The SfM model moved into the scene frame (alignment stage); sparse/ stays in SfM's own frame."""
        return self.root / "sparse_scene"

    @property
    def scene_frame_path(self) -> Path:
        """JSON of the scene frame: 4x4 similarity scene_from_sfm, its scale and source (alignment stage)."""
        return self.root / "scene_frame.json"

    @property
    def scene_model_dir(self) -> Path:
        """The model in the scene frame that undistortion, tracking and composite read: the one the alignment
        stage recorded. A workspace without that stage (built from true cameras) has its model in sparse/."""
        rec = self.stage("alignment")
        if rec is None:
            return self.sparse_dir
        return self.output("alignment", "sparse", "using the reconstruction")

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

    @property
    def scene_textured_obj(self) -> Path:
        """The textured scene mesh (texture stage); its .mtl and page images lie beside it."""
        return self.mesh_dir / "scene_textured.obj"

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
    @property
    def lock_path(self) -> Path:
        """The write lock (flock) of the workspace; holds the holder's pid, command and start time."""
        return self.root / ".lock"

    @property
    def _manifest_lock_path(self) -> Path:
        return self.root / ".manifest.lock"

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

    def _update_manifest(self, change: Callable[[dict], None]) -> None:
        """Apply `change` to the manifest as it is on disk now and write it back, under a short lock.

        Each update reloads the file, so a command recording its own stage (a reader without the write
        lock) never clobbers the records another process wrote since this one loaded the manifest.
        """
        with _flock(self._manifest_lock_path, blocking=True):
            m = self._load_manifest()
            change(m)
            write_json(self.manifest_path, m)
        self._manifest = m

    def _set_stage(self, name: str, rec: dict, merge: tuple[str, ...] = ()) -> StageRecord:
        rec = json.loads(json.dumps(rec, default=_default))

        def put(m: dict) -> None:
            on_disk = (m["stages"].get(name) or {}).get("stats") or {}
            for key in merge:
                mine = list(rec["stats"].get(key) or [])
                rec["stats"][key] = mine + [v for v in on_disk.get(key) or [] if v not in mine]
            m["stages"][name] = rec

        self._update_manifest(put)
        return StageRecord(**rec)

    def reload(self) -> None:
        """Re-read the manifest from disk (records other processes wrote since)."""
        self._manifest = self._load_manifest()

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
            self._update_manifest(lambda m: m.__setitem__("source", new))

    def stage(self, name: str) -> StageRecord | None:
        """The manifest record of stage `name`, if any."""
        rec = self._manifest["stages"].get(name)
        return StageRecord(**rec) if rec else None

    def require(self, name: str, what: str | None = None) -> StageRecord:
        """The record of stage `name`, which must be done; else InputError naming the stage to run first."""
        rec = self.stage(name)
        if rec is None or rec.status != "done":
            raise InputError(
                f"run the {name.replace('_', ' ')} stage before {what or 'this one'} (workspace {self.root})"
            )
        return rec

    def output(self, stage: str, key: str, what: str | None = None):
        """Output `key` that stage `stage` recorded (absolute path(s) for path entries); the stage must be done."""
        rec = self.require(stage, what)
        if key not in rec.outputs:
            raise InputError(
                f"the {stage.replace('_', ' ')} stage of workspace {self.root} recorded no {key}; rerun it with --force"
            )
        return _absolute(rec.outputs[key], self.root)

    def _skippable(self, name: str, config: dict, inputs: dict) -> StageRecord | None:
        rec = self.stage(name)
        if rec is None or rec.status != "done" or rec.config != config or rec.inputs != inputs:
            return None
        if not all((self.root / p).exists() for p in _flat_paths(rec.outputs)):
            return None
        return rec

    @contextlib.contextmanager
    def run_stage(
        self,
        name: str,
        cfg: Any,
        inputs: Mapping | None = None,
        force: bool = False,
        upstream: Iterable[str] | Mapping[str, str] = (),
        merge_stats: Iterable[str] = (),
    ) -> Iterator[StageRun]:
        """The one stage protocol: skip, or record running -> done (outputs, stats, time) | failed.

        `upstream`: the stages this one reads, as names or {input key: stage name}; each must be done (else
        InputError from `require`), its fingerprint is recorded in the inputs under its key (beside `inputs`,
        fingerprints of what is not a stage) and its record is in `run.upstream[key]`.

        Yields a StageRun. When the stage is done with the same config and inputs and its recorded outputs
        exist (and not `force`), `run.skipped` is True and `run.record` is the earlier record: the body
        returns its result from it. Otherwise the stage is recorded "running" (a killed run never looks
        done), the body does the work and sets `run.outputs` (paths, absolute or relative to the root) and
        `run.stats`; on a normal exit the stage is recorded "done", on any exception "failed" with a
        one-line reason, and the exception propagates.

        `merge_stats`: keys of `run.stats` holding lists that runs of the stage add to (several may run at
        once: composites of one workspace): when recorded done, each is joined with the list of the record
        on disk at that moment, under the manifest lock, so that a run finishing later keeps the others'.
        """
        config = config_dict(cfg)
        links = dict(upstream) if isinstance(upstream, Mapping) else {s: s for s in upstream}
        records = {key: self.require(stage, f"the {name.replace('_', ' ')} stage") for key, stage in links.items()}
        inputs = {**{key: rec.fingerprint for key, rec in records.items()}, **dict(inputs or {})}
        inputs = json.loads(json.dumps(inputs, default=_default))
        done = None if force else self._skippable(name, config, inputs)
        if done is not None:
            yield StageRun(name, skipped=True, record=done, upstream=records)
            return
        started = time.strftime("%Y-%m-%dT%H:%M:%S")
        self._set_stage(name, asdict(StageRecord(status="running", config=config, inputs=inputs, started=started)))
        run = StageRun(name, skipped=False, record=None, upstream=records)
        t0 = time.perf_counter()
        try:
            yield run
            run.record = self._set_stage(
                name,
                asdict(
                    StageRecord(
                        status="done",
                        config=config,
                        inputs=inputs,
                        outputs=_relative(dict(run.outputs), self.root),
                        stats=dict(run.stats),
                        wall_s=round(time.perf_counter() - t0, 3),
                        started=started,
                        versions=library_versions(),
                    )
                ),
                merge=tuple(merge_stats),
            )
        except BaseException as e:
            self._set_stage(
                name,
                asdict(
                    StageRecord(
                        status="failed",
                        config=config,
                        inputs=inputs,
                        started=started,
                        error=one_line_reason(e),
                        wall_s=round(time.perf_counter() - t0, 3),
                        versions=library_versions(),
                    )
                ),
            )
            raise

    @contextlib.contextmanager
    def write_lock(self, command: str) -> Iterator[None]:
        """Hold the workspace's exclusive write lock while writing it; a second writer gets InputError.

        fcntl.flock on WS/.lock, which the kernel drops when the holder exits or is killed, so a crashed
        run leaves no stale lock. On taking it, temporaries that dead processes left anywhere in the
        workspace are removed (a killed run resumes from its last complete output). Re-entrant within a
        process.
        """
        key = str(self.root)
        if key in _HELD:
            _HELD[key][1] += 1
            try:
                yield
            finally:
                _HELD[key][1] -= 1
            return
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise InputError(
                f"workspace {self.root} is being written by {holder}; wait for it to finish or use another workspace"
            ) from None
        try:
            info = {"pid": os.getpid(), "command": command, "since": time.strftime("%Y-%m-%d %H:%M:%S")}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
            _HELD[key] = [fd, 1]
            for p in remove_stale_temporaries(self.root):
                log.debug("removed leftover %s", p)
            self.reload()
            yield
        finally:
            _HELD.pop(key, None)
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def invalidate(self, names: Iterable[str]) -> None:
        """Forget the records of stages (e.g. downstream of a forced rerun)."""
        names = list(names)

        def drop(m: dict) -> None:
            for n in names:
                m["stages"].pop(n, None)

        self._update_manifest(drop)

    def path(self, rel: str) -> Path:
        """Absolute path of an output recorded relative to the root."""
        return self.root / rel


@dataclass
class StageRun:
    """What `Workspace.run_stage` yields: the skip decision, then the outputs and stats the body sets."""

    name: str
    skipped: bool
    record: StageRecord | None
    """The earlier record when skipped; the new "done" record once the stage finished."""
    outputs: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    upstream: dict = field(default_factory=dict)
    """The records of the declared upstream stages, by input key."""


def one_line_reason(e: BaseException) -> str:
    """`Type: first line of the message` (the manifest's failure reason)."""
    msg = str(e).strip().splitlines()
    return f"{type(e).__name__}: {msg[0]}" if msg else type(e).__name__


_HELD: dict[str, list] = {}  # workspace root -> [lock fd, depth] of the write locks this process holds


def _read_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        return f"occlusar {info['command']} (pid {info['pid']}, since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another occlusar process"


@contextlib.contextmanager
def _flock(path: Path, blocking: bool) -> Iterator[None]:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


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


def _absolute(v, root: Path):
    if isinstance(v, str):
        return root / v
    if isinstance(v, dict):
        return {k: _absolute(x, root) for k, x in v.items()}
    if isinstance(v, list):
        return [_absolute(x, root) for x in v]
    return v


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
