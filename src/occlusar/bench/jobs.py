"""Benchmark jobs: one dataset through the pipeline's CLI commands, scored against its ground truth.

A job is `Job(name, kind, dataset, steps, options, gates)`:

- kind "synthetic": `dataset` is ignored; `occlusar.synth.generate_scene` makes the scene (options: seed,
  photos, frames, width, height, texture, specular, rgbd_noise), then it runs as a "scene" job.
- kind "scene": a folder in `occlusar synth`'s layout (e.g. data/sample_scene): reconstruct, bare
  (pycolmap baseline), track, composite (reconstructed mesh as the occluder), composite_baselines (true
  mesh, no occlusion), fuse (only when the folder has rgbd/), each scored against the folder's truth.
- kind "photos": a folder of photos; reconstruct + bare; camera errors when the folder has Middlebury
  `*_par.txt` truth; camera-centre agreement with MicMac's solution when it has `micmac_orientation/`.
- kind "rgbd": a TUM RGB-D folder; fuse; ATE against its groundtruth.txt.

Steps are checked against the kind when the job is made: an unknown step, or one the kind (or the
dataset) cannot run, is an InputError. Every step is a subprocess `occlusar <command> ...`; a missing or
failing command is recorded (status, exit code, last log line) and the job goes on with the steps that
do not need it. `gates` (occlusar.bench.gates) are limits on the scores that fail the job.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..composite.config import CompositeConfig
from ..errors import InputError
from ..poses_io import read_tum
from ..sfm.evaluate import read_middlebury_par
from ..video_io import IMAGE_SUFFIXES
from ..workspace import Workspace
from . import evaluate as ev
from .gates import check_gates, describe_failures, validate_gates
from .harness import bare_pycolmap, decode_encode
from .micmac import centre_agreement, ground_centre_distances, read_micmac_centres
from .runner import StepOutcome, run_cli, timed_call

log = logging.getLogger(__name__)

SCENE_STEPS = ("reconstruct", "bare", "track", "composite", "composite_baselines", "fuse")
# the steps each kind can run, in the order they run; by default a job runs all of them
KIND_STEPS = {"synthetic": SCENE_STEPS, "scene": SCENE_STEPS, "photos": ("reconstruct", "bare"), "rgbd": ("fuse",)}
DEFAULT_STEPS = {k: list(v) for k, v in KIND_STEPS.items()}


@dataclass
class Job:
    """One dataset run: name (unique, used for file names), kind, dataset path, steps, options, gates."""

    name: str
    kind: str
    dataset: str = ""
    steps: list[str] = field(default_factory=list)
    options: dict = field(default_factory=dict)
    gates: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in KIND_STEPS:
            raise InputError(f"job {self.name}: unknown kind {self.kind!r} ({', '.join(KIND_STEPS)})")
        can = list(KIND_STEPS[self.kind])
        ds = Path(self.dataset)
        rgbd_missing = self.kind == "scene" and ds.is_dir() and not (ds / "rgbd").is_dir()
        if rgbd_missing:
            can.remove("fuse")
        for s in self.steps:
            if s not in SCENE_STEPS:
                raise InputError(f"job {self.name}: unknown step {s!r} (known: {', '.join(SCENE_STEPS)})")
            if s not in can:
                why = (
                    f"{self.dataset} has no rgbd/ folder"
                    if s == "fuse" and rgbd_missing
                    else f"a {self.kind} job can run {', '.join(can)}"
                )
                raise InputError(f"job {self.name}: step {s} cannot run here ({why})")
        self.steps = list(self.steps or can)
        self.gates = validate_gates(self.name, self.gates)


class JobRun:
    """State of one job while it runs: its folders, the step outcomes and the scores so far."""

    def __init__(self, job: Job, out_dir: Path):
        self.job = job
        self.root = Path(out_dir) / job.name
        self.root.mkdir(parents=True, exist_ok=True)
        self.logs = self.root / "logs"
        self.result: dict = {
            "name": job.name,
            "kind": job.kind,
            "dataset": job.dataset,
            "steps": {},
            "job": asdict(job),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        self.est: dict = {}  # {photo name: world_from_cam} of the reconstruction, once scored

    def step(self, name: str, args: list, timeout_s: float = 3600.0) -> StepOutcome:
        out = run_cli(args, self.logs / f"{name}.log", timeout_s)
        self.result["steps"][name] = out.to_dict()
        log.info("%s / %s: %s (%.1f s)", self.job.name, name, out.status, out.wall_s)
        return out

    def record(self, name: str, outcome: StepOutcome) -> None:
        self.result["steps"][name] = outcome.to_dict()

    def skip(self, name: str, why: str) -> None:
        self.result["steps"][name] = StepOutcome("skipped", error=why).to_dict()

    def wants(self, name: str) -> bool:
        return name in self.job.steps

    def score(self, key: str, fn, *a, **kw):
        """Run a scoring function; an exception is stored as the score's error instead of aborting the job."""
        try:
            val = fn(*a, **kw)
        except Exception as e:  # noqa: BLE001 - scoring a broken output must not stop the benchmark
            log.warning("%s: scoring %s failed: %s", self.job.name, key, e)
            self.result[key] = {"error": f"{e.__class__.__name__}: {e}"[:300]}
            return None
        return val


def run_job(job: Job, out_dir: Path) -> dict:
    """Run a job's steps, scoring and gates; writes OUT/<name>.json and returns the result dict.

    `run_status` says whether every step ran (done / failed); `status` is failed when a step or a gate
    failed (`failed_steps`, `failed_gates`).
    """
    run = JobRun(job, out_dir)
    t0 = time.perf_counter()
    {"synthetic": _synthetic, "scene": _scene_job, "photos": _photos, "rgbd": _rgbd}[job.kind](run)
    run.result["wall_s"] = round(time.perf_counter() - t0, 1)
    failed = [k for k, v in run.result["steps"].items() if v["status"] in ("failed", "missing")]
    run.result["run_status"] = "failed" if failed else "done"
    run.result["failed_steps"] = failed
    apply_gates(job, run.result)
    write_json(Path(out_dir) / f"{job.name}.json", run.result)
    return run.result


def apply_gates(job: Job, result: dict) -> dict:
    """Check the job's gates on a result (in place): `gates`, `failed_gates` and the overall `status`."""
    result["gates"] = check_gates(job.gates, result)
    result["failed_gates"] = describe_failures(result["gates"])
    ran = result.get("run_status", "failed") == "done"
    result["status"] = "done" if ran and not result["failed_gates"] else "failed"
    return result


# ---- shared pieces ------------------------------------------------------------------------------

RECONSTRUCT_OPTIONS = ("max_image_size", "quality", "max_faces", "frame", "marker_size")
RECONSTRUCT_FILES = ("gcp", "gcp_pixels")  # file options, relative to the dataset folder


def _flag(option: str) -> str:
    return f"--{option.replace('_', '-')}"


def _reconstruct(run: JobRun, photos: Path) -> Path | None:
    ws = run.root / "ws"
    if not run.wants("reconstruct"):
        return ws if (ws / "sparse").exists() else None
    opts = run.job.options
    extra = [a for k in RECONSTRUCT_OPTIONS if opts.get(k) is not None for a in (_flag(k), str(opts[k]))]
    extra += [a for k in RECONSTRUCT_FILES if opts.get(k) for a in (_flag(k), Path(run.job.dataset) / opts[k])]
    out = run.step(
        "reconstruct", ["reconstruct", photos, "-w", ws, *extra], timeout_s=run.job.options.get("timeout_s", 1800)
    )
    if (ws / "manifest.json").exists():
        stages = json.loads((ws / "manifest.json").read_text())["stages"]
        run.result["stage_times_s"] = {k: v.get("wall_s", 0.0) for k, v in stages.items()}
        frame = (stages.get("alignment") or {}).get("stats") or {}
        if "gcp_rms" in frame:  # ground control fixed the scene frame: its residuals, in ground units
            run.result["gcp"] = {
                "rms": frame["gcp_rms"],
                "loo_rms": frame.get("gcp_loo_rms"),  # each point left out of its own adjustment
                "used": frame.get("gcp_used"),
                "residuals": frame.get("gcp_residuals"),
                "reprojection_px": frame.get("gcp_reprojection_px"),
            }
    if not (ws / "sparse").exists():
        return None
    if _mesh_path(ws):
        run.result["mesh_faces"] = run.score("mesh_faces", ply_face_count, _mesh_path(ws))
    # the model in the scene frame: the one the mesh and the tracked poses are in
    summ = run.score("sfm", lambda: ev.sfm_model_summary(Workspace(ws).scene_model_dir))
    if summ:
        run.result["sfm"], run.est = summ
        run.result["sfm"]["photos"] = sum(1 for f in Path(photos).iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    return ws if out.status == "ok" or (ws / "sparse").exists() else None


def _bare(run: JobRun, ws: Path | None) -> None:
    if not run.wants("bare"):
        return
    if ws is None or not (ws / "images").is_dir():
        run.skip("bare", "no workspace images (reconstruct did not run)")
        return
    outcome, res = timed_call(bare_pycolmap, ws / "images", run.root / "bare_pycolmap", run.logs / "bare_pycolmap.log")
    run.record("bare", outcome)
    if res:
        run.result["bare_pycolmap"] = res
        derive_speed(run.result)


SFM_STAGES = ("image_import", "camera_init", "features", "matching", "verification", "mapping")


def derive_speed(result: dict) -> dict:
    """Speed figures derived from the raw stage times and the bare pycolmap run (kept in one place so the
    JSON, the table and the report agree): SfM and dense+mesh seconds and their ratios to bare pycolmap."""
    times, bare = result.get("stage_times_s") or {}, (result.get("bare_pycolmap") or {}).get("total_s")
    rec = result.get("steps", {}).get("reconstruct", {})
    if not times or not bare or rec.get("status") != "ok":
        return result
    sfm = sum(v for k, v in times.items() if k in SFM_STAGES)
    dense = sum(v for k, v in times.items() if k not in SFM_STAGES)
    result.setdefault("speed", {}).update(
        sfm_s=round(sfm, 2),
        dense_mesh_s=round(dense, 2),
        bare_pycolmap_s=round(bare, 2),
        sfm_over_bare=round(sfm / bare, 3),
        dense_mesh_over_bare=round(dense / bare, 3) if dense else None,
        reconstruct_over_bare=round((sfm + dense) / bare, 3),
    )
    return result


def _stage_wall(ws: Path, stage: str) -> float | None:
    """wall_s of a stage in a workspace manifest (the run that made it, even when this call skipped it)."""
    try:
        rec = json.loads((Path(ws) / "manifest.json").read_text())["stages"][stage]
    except (OSError, ValueError, KeyError):
        return None
    return rec.get("wall_s") if rec.get("status") == "done" else None


def ply_face_count(path: Path) -> int:
    """Number of faces a PLY file declares in its header (without loading the mesh)."""
    with open(path, "rb") as f:
        for raw in f:
            line = raw.decode("ascii", "replace").strip()
            if line.startswith("element face "):
                return int(line.split()[2])
            if line == "end_header":
                break
    return 0


def _mesh_path(ws: Path | None) -> Path | None:
    if ws is None:
        return None
    p = ws / "mesh" / "scene.ply"
    return p if p.exists() else None


# ---- synthetic ----------------------------------------------------------------------------------


def _synth_config(opts: dict):
    from ..synth import SynthConfig

    w, h = opts.get("width", 640), opts.get("height", 480)
    return SynthConfig(
        seed=opts.get("seed", 0),
        n_photos=opts.get("photos", 24),
        photo_width=w,
        photo_height=h,
        n_frames=opts.get("frames", 90),
        video_width=w,
        video_height=h,
        texture=opts.get("texture", "rich"),
        specular=opts.get("specular", False),
        rgbd_noise=opts.get("rgbd_noise", True),
        video_frames=False,
    )


def _synthetic(run: JobRun) -> None:
    from ..synth import generate_scene

    scene_dir = run.root / "scene"
    outcome, scene = timed_call(generate_scene, scene_dir, _synth_config(run.job.options))
    run.record("synth", outcome)
    if scene is None:
        return
    run.result["scene"] = {"path": str(scene_dir), "photos": len(scene.photos), "frames": scene.n_frames, **scene.stats}
    _scene(run, scene_dir)


def _scene_job(run: JobRun) -> None:
    from ..synth import read_truth

    scene_dir = Path(run.job.dataset)
    outcome, truth = timed_call(read_truth, scene_dir)
    if truth is None:  # not a scene folder: the job fails with the reason, the batch goes on
        run.record("read_truth", outcome)
        return
    run.result["scene"] = {
        "path": str(scene_dir),
        "photos": len(truth.photos_world_from_cam),
        "frames": int(truth.video_world_from_cam.shape[0]),
    }
    _scene(run, scene_dir)


def _scene(run: JobRun, scene_dir: Path) -> None:
    """The steps of a scene folder in `occlusar synth`'s layout, scored against its truth/."""
    from ..synth import read_truth

    truth = read_truth(scene_dir)
    ws = _reconstruct(run, scene_dir / "photos")
    _bare(run, ws)
    sim = None
    if run.est:
        cams, sim = run.score("cameras", ev.camera_errors, run.est, truth.photos_world_from_cam) or ({}, None)
        run.result["cameras"] = cams
    mesh = _mesh_path(ws)
    photo_cams = [(truth.K_photos, np.linalg.inv(T), *truth.photo_size) for T in truth.photos_world_from_cam.values()]
    if mesh and sim:
        run.result["mesh"] = run.score("mesh", ev.mesh_vs_truth, mesh, truth.scene_ply, sim, cameras=photo_cams)
    elif run.wants("reconstruct"):
        run.result["mesh"] = {"error": "no mesh/scene.ply in the workspace" if sim else "no camera alignment"}
    poses = _track(run, ws, scene_dir, truth, sim)
    _composite(run, ws, scene_dir, truth, sim, poses)
    _fuse_synthetic(run, scene_dir, truth)


def _intrinsics_arg(K: np.ndarray) -> str:
    return f"{K[0, 0]:.6f},{K[1, 1]:.6f},{K[0, 2]:.6f},{K[1, 2]:.6f}"


def _track(run: JobRun, ws, scene_dir: Path, truth, sim) -> Path | None:
    if not run.wants("track"):
        return None
    if ws is None:
        run.skip("track", "no reconstruction")
        return None
    poses = run.root / "track_poses.txt"
    out = run.step(
        "track",
        ["track", scene_dir / "video.mp4", "-w", ws, "--poses", poses, "--intrinsics", _intrinsics_arg(truth.K_video)],
    )
    if out.status != "ok" or not poses.exists():
        return None
    _, est = read_tum(poses)
    run.result["tracking"] = run.score("tracking", ev.tracking_errors, est, truth.video_world_from_cam, sim)
    if out.wall_s > 0:
        run.result.setdefault("speed", {})["track_fps"] = round(len(est) / out.wall_s, 2)
    return poses


def _virtual_in_reconstruction(scene_dir: Path, sim, out_dir: Path) -> list[Path]:
    """The scene's virtual OBJs mapped from the truth frame into the reconstruction frame (inverse of sim)."""
    import trimesh

    from ..synth.scene import VIRTUAL, write_obj_with_mtl

    s, R, t = sim
    out = []
    for name, color in VIRTUAL.items():
        m = trimesh.load(scene_dir / "virtual" / f"{name}.obj", force="mesh")
        m.vertices = (np.asarray(m.vertices) - t) @ R / s  # X_rec = R^T (X_true - t) / s
        p = out_dir / f"{name}.obj"
        write_obj_with_mtl(m, p, color)
        out.append(p)
    return out


def _stage_stats(ws, stage: str) -> dict:
    """The stats a workspace's manifest records for `stage` ({} when there are none)."""
    try:
        return json.loads((Path(ws) / "manifest.json").read_text())["stages"][stage].get("stats", {}) or {}
    except (OSError, KeyError, ValueError, AttributeError):
        return {}


def _composite(run: JobRun, ws, scene_dir: Path, truth, sim, poses: Path | None) -> None:
    """composite: the reconstructed mesh as the occluder; composite_baselines: the true mesh and none."""
    wanted = [s for s in ("composite", "composite_baselines") if run.wants(s)]
    if not wanted:
        return
    if ws is None or sim is None or poses is None:
        for s in wanted:
            run.skip(s, "needs a reconstruction aligned to the truth and tracked poses")
        return
    virt = _virtual_in_reconstruction(scene_dir, sim, run.root / "virtual_rec")
    vargs = [a for p in virt for a in ("--virtual", p)]
    common = [
        "composite",
        scene_dir / "video.mp4",
        *vargs,
        "-w",
        ws,
        "--poses-in",
        poses,
        "--intrinsics",
        _intrinsics_arg(truth.K_video),
    ]
    # the true mesh in the reconstruction frame: occlusion quality with a perfect mesh and the tracked poses
    import trimesh

    s, R, t = sim
    tm = trimesh.load(truth.scene_ply, force="mesh")
    tm.vertices = (np.asarray(tm.vertices) - t) @ R / s
    tm_path = run.root / "truth_mesh_rec.ply"
    tm.export(tm_path)
    has_mesh = _mesh_path(ws) is not None
    variants = {
        "composite": [],
        "composite_true_mesh": ["--mesh", tm_path],
        # the no-occlusion baseline ignores the mesh; the true one lets it run without a reconstructed one
        "composite_no_occlusion": ["--no-occlusion"] + ([] if has_mesh else ["--mesh", tm_path]),
    }
    if not run.wants("composite"):
        del variants["composite"]
    if not run.wants("composite_baselines"):
        del variants["composite_true_mesh"], variants["composite_no_occlusion"]
    occ = {}
    for name, extra in variants.items():
        masks = run.root / f"masks_{name}"
        # --overwrite: a rerun replaces the bench's own outputs of an earlier run
        out = run.step(
            name, [*common, *extra, "-o", run.root / f"{name}.mp4", "--masks", masks, "--force", "--overwrite"]
        )
        if out.status != "ok":
            continue
        occ[name] = run.score(name, ev.occlusion_scores, masks, truth.masks_dir)
        if name == "composite":  # the moving-occluder pass's figures (report.html's columns)
            moving = _stage_stats(ws, "composite").get("passes", {}).get("moving")
            if moving:
                run.result["moving"] = {k: moving[k] for k in ("frames_in_front", "hidden_virtual_px") if k in moving}
        if "composite_fps" not in run.result.get("speed", {}) and name != "composite_no_occlusion" and out.wall_s > 0:
            n = truth.video_world_from_cam.shape[0]
            dec = decode_encode(
                scene_dir / "video.mp4", run.root / "decode_encode.mp4", CompositeConfig.encoder_preset
            )["wall_s"]
            (run.root / "decode_encode.mp4").unlink(missing_ok=True)
            run.result.setdefault("speed", {}).update(
                composite_fps=round(n / out.wall_s, 2),
                composite_timed=name,
                decode_encode_s=round(dec, 2),
                composite_over_decode_encode=round(out.wall_s / dec, 2) if dec > 0 else None,
            )
    run.result["occlusion"] = occ


def _fuse_synthetic(run: JobRun, scene_dir: Path, truth) -> None:
    if not run.wants("fuse"):
        return
    ws = run.root / "ws_rgbd"
    out = run.step("fuse", ["fuse", scene_dir / "rgbd", "-w", ws], timeout_s=run.job.options.get("fuse_timeout_s", 600))
    traj = ws / "trajectory.txt"
    if out.status != "ok" or not traj.exists():
        return
    res = run.score("rgbd", ev.rgbd_trajectory_errors, traj, scene_dir / "rgbd" / "groundtruth.txt")
    if not res:
        return
    run.result["rgbd"], sim = res
    if sim and (ws / "mesh" / "scene.ply").exists():
        s, R, t = sim
        video_cams = [(truth.K_video, np.linalg.inv(T), *truth.video_size) for T in truth.video_world_from_cam]
        run.result["rgbd"]["mesh"] = run.score(
            "rgbd_mesh",
            ev.mesh_vs_truth,
            ws / "mesh" / "scene.ply",
            truth.scene_ply,
            (1.0, R, t),
            cameras=video_cams[::3],
        )
    wall = _stage_wall(ws, "fuse") or out.wall_s
    if wall:
        run.result.setdefault("speed", {})["fuse_fps"] = round(truth.video_world_from_cam.shape[0] / wall, 2)


# ---- real photo sets and RGB-D sequences --------------------------------------------------------


def _photos(run: JobRun) -> None:
    photos = Path(run.job.dataset)
    ws = _reconstruct(run, photos)
    _bare(run, ws)
    ref = photos / "micmac_orientation"
    if run.est and ref.is_dir():
        centres = {n: T[:3, 3] for n, T in run.est.items()}
        agree = run.score("reference", lambda: centre_agreement(centres, read_micmac_centres(ref)))
        if agree:
            run.result["reference"] = {"source": "MicMac micmac_orientation/Orientation-*.xml", **agree}
            if "gcp" in run.result:  # the scene frame is the control points' ground frame, as MicMac's
                ground = ground_centre_distances(centres, read_micmac_centres(ref))
                run.result["reference"]["ground_max_m"] = max(ground.values()) if ground else None
    par = sorted(photos.glob("*_par.txt"))
    if run.est and par:
        truth, _ = read_middlebury_par(par[0])
        cams, _ = run.score("cameras", ev.camera_errors, run.est, truth) or ({}, None)
        run.result["cameras"] = cams


def _rgbd(run: JobRun) -> None:
    seq = Path(run.job.dataset)
    ws = run.root / "ws_rgbd"
    if not run.wants("fuse"):
        return
    args = ["fuse", seq, "-w", ws]
    for k in ("max_frames", "stride"):
        if run.job.options.get(k):
            args += [f"--{k.replace('_', '-')}", str(run.job.options[k])]
    out = run.step("fuse", args, timeout_s=run.job.options.get("timeout_s", 1800))
    if (ws / "manifest.json").exists():
        run.result["stage_times_s"] = {
            k: v.get("wall_s", 0.0) for k, v in json.loads((ws / "manifest.json").read_text())["stages"].items()
        }
    traj, gt = ws / "trajectory.txt", seq / "groundtruth.txt"
    if out.status == "ok" and traj.exists() and gt.exists():
        res = run.score("rgbd", ev.rgbd_trajectory_errors, traj, gt)
        if res:
            run.result["rgbd"] = res[0]
            wall = _stage_wall(ws, "fuse") or out.wall_s
            run.result.setdefault("speed", {})["fuse_fps"] = round(res[0]["frames"] / wall, 2) if wall else None
