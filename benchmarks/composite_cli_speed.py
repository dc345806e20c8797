"""`occlusar composite` with the tracker, from process start, against a plain decode + encode of the same video.

    nice .venv/bin/python benchmarks/composite_cli_speed.py [--work /tmp/cli_speed] [--frames 300]
        [--size 1280x720] [--rounds 3] [--modes bare,defaults] [--trees DIR ...]

The scene (once, under WORK): the generator's scene with a printed marker (`occlusar synth --marker-size
0.15`), its 24 photos reconstructed to a sparse model in the marker's frame (`reconstruct --until sfm`), the
true scene mesh as the workspace's mesh, the generator's two objects in scene coordinates. Each round runs,
interleaved: the plain decode + H.264 encode of the video (x264 superfast, as the compositor; in this
process), then the real command `python -m occlusar composite VIDEO -w WS --virtual ... --intrinsics ...`
once per mode: `bare` (`--moving off --no-shadows`: the composite as it was before those passes) and
`defaults`. fps from process start = frames / the command's wall time; the time to the first composited
frame is the stage's `first_frame_s` (seconds since the process started; `first_frame_cpu_s` the CPU time
of all its threads until then). Trees before the stage recorded `first_frame_clock` counted from psutil's
`create_time`, which on Linux can be up to a second early (the boot time it adds comes in whole seconds): the
offset is measured here and their first frame is also printed less it (`psutil_start_bias`). CPU seconds of each run (the command's, the baseline's own) are printed
beside (on a loaded machine their ratio is the steadier figure), with the command's CPU by thread (read
from /proc while it runs; the threads' names: `occlusar.thread_names`). With `--trees DIR ...` every
mode runs with the `occlusar` of each source tree instead of the installed one (DIR/src first on
PYTHONPATH: e.g. two commits from `git archive`), interleaved in the same rounds, named by the folder. The medians of the rounds are printed with the machine's load; compare
the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from occlusar.bench.harness import decode_encode
from occlusar.bench.runner import run_cli

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
MODES = {"bare": ["--moving", "off", "--no-shadows"], "defaults": []}


def scene_and_workspace(work: Path, frames: int, size: str) -> tuple[Path, Path]:
    """(the generated scene, its sparse workspace with the true mesh), made once under `work`."""
    scene, ws = work / "scene", work / "ws"
    if not (scene / "video.mp4").is_file():
        cmd = ["synth", scene, "--frames", frames, "--video-size", size, "--marker-size", "0.15"]
        out = run_cli(
            [str(a) for a in [*cmd, "--no-rgbd", "--no-video-frames", "--no-truth-depth"]], work / "synth.log"
        )
        if out.status != "ok":
            raise SystemExit(f"synth failed: {out.error}")
    if not (ws / "mesh" / "scene.ply").is_file():
        cmd = ["reconstruct", scene / "photos", "-w", ws, "--until", "sfm", "--marker-size", "0.15"]
        out = run_cli([str(a) for a in cmd], work / "reconstruct.log")
        if out.status != "ok":
            raise SystemExit(f"reconstruct failed: {out.error} (log {out.log})")
        (ws / "mesh").mkdir(exist_ok=True)
        shutil.copy(scene / "truth" / "scene.ply", ws / "mesh" / "scene.ply")
    return scene, ws


def composite(work: Path, scene: Path, ws: Path, name: str, extra: list[str], tree: tuple | None) -> dict:
    """One `occlusar composite` run: wall seconds from process start, first-frame seconds, CPU seconds,
    pose error. `tree`: (source folder, extra environment) or None for the installed occlusar."""
    out_dir = work / "runs" / name
    out_dir.mkdir(parents=True, exist_ok=True)
    args = ["composite", scene / "video.mp4", "-w", ws, "-o", out_dir / "out.mp4", "--poses", out_dir / "poses.txt"]
    for obj in sorted((scene / "virtual").glob("*.obj")):
        args += ["--virtual", obj]
    args += ["--intrinsics", scene / "truth" / "intrinsics.json", "--force", "--overwrite", *extra]
    env = {"PYTHONPATH": str(tree[0] / "src"), **tree[1]} if tree is not None else None
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    with ThreadCpu() as threads:
        out = run_cli([str(a) for a in args], out_dir / "composite.log", env=env)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.status != "ok":
        raise SystemExit(f"composite {name} failed: {out.error} (log {out.log})")
    stats = json.loads((ws / "manifest.json").read_text())["stages"]["composite"]["stats"]
    return {
        "wall_s": out.wall_s,
        "peak_rss_mb": out.peak_rss_mb,
        "loop_fps": stats["fps"],
        "first_frame_s": stats.get("first_frame_s"),
        "first_frame_clock": stats.get("first_frame_clock", "psutil"),  # trees before 'proc' counted with psutil
        "first_frame_cpu_s": stats.get("first_frame_cpu_s"),
        "cpu_s": round(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, 2),
        "frames": stats["frames"],
        "lost": stats["lost_frames"],
        "rot_err_deg": rotation_error(out_dir / "poses.txt", scene),
        "threads_cpu_s": threads.by_name(),
    }


class ThreadCpu:
    """CPU seconds of each thread of this process's child (the command), read from /proc every 0.1 s while
    it runs (a thread's last 0.1 s before it ends may be missed), summed by the thread's kernel name
    (`occlusar.thread_names`: a pool's "_0" dropped; the main thread "main"; unnamed native threads, x264's
    among them, "python"; FFmpeg's decoding threads "av:h264:*" as "av:h264"). Empty where /proc is not."""

    def __init__(self, every: float = 0.1):
        self.every, self.stop, self.last = every, threading.Event(), {}

    def _sample(self) -> None:
        import psutil

        for child in psutil.Process().children():
            task = Path(f"/proc/{child.pid}/task")
            for tid in task.glob("*") if task.is_dir() else ():
                try:
                    stat = (tid / "stat").read_text()
                except OSError:
                    continue
                comm = stat[stat.index("(") + 1 : stat.rindex(")")]
                fields = stat.rsplit(")", 1)[1].split()
                name = "main" if int(tid.name) == child.pid else comm
                self.last[(child.pid, int(tid.name))] = (name, (int(fields[11]) + int(fields[12])) / _TICK)

    def _run(self) -> None:
        while not self.stop.wait(self.every):
            self._sample()

    def __enter__(self):
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()

    def by_name(self) -> dict[str, float]:
        import re

        out: dict[str, float] = {}
        for name, cpu in self.last.values():
            name = "av:h264" if name.startswith("av:h264") else re.sub(r"_\d+$", "", name)
            out[name] = round(out.get(name, 0.0) + cpu, 2)
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def rotation_error(poses: Path, scene: Path) -> float:
    """Median rotation error (deg) of the tracked poses against the generator's truth (the marker frame is the
    generator's world up to the marker's pose error)."""
    from occlusar.geometry import rotation_error_deg
    from occlusar.poses_io import read_tum

    _, est = read_tum(poses)
    _, true = read_tum(scene / "truth" / "video_world_from_cam.txt")
    errs = [rotation_error_deg(a[:3, :3], b[:3, :3]) for a, b in zip(est, true) if np.all(np.isfinite(a))]
    return round(float(np.median(errs)), 4) if errs else float("nan")


def psutil_start_bias() -> float:
    """How many seconds before its true start psutil's `create_time` puts a process on this machine (it adds
    the boot time, which Linux gives in whole seconds, to the start after boot), from this process: the
    stage's own clock (`composite.run._process_start`, /proc) against psutil's. The stage's `first_frame_s`
    of older trees counted from `create_time`, so it includes this; 0 where the stage's clock is psutil's."""
    import psutil

    from occlusar.composite.run import _process_start

    start, clock = _process_start()
    return round(start - psutil.Process().create_time(), 3) if clock == "proc" else 0.0


def _or_na(med, rs: list[dict], key: str):
    return "n/a" if not any(x.get(key) is not None for x in rs) else med(rs, key)


def load() -> float:
    return os.getloadavg()[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/cli_speed"))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--modes", default="bare,defaults")
    ap.add_argument(
        "--trees",
        nargs="+",
        help="source trees to compare (DIR/src), interleaved; DIR:NAME=VALUE,... also sets that environment",
    )
    args = ap.parse_args()
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    scene, ws = scene_and_workspace(work, args.frames, args.size)
    trees = {"": None} if not args.trees else dict(_tree(t) for t in args.trees)
    rows: dict[str, list[dict]] = {}
    loads = []
    for r in range(args.rounds):
        loads.append(load())
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        p = decode_encode(scene / "video.mp4", work / "plain.mp4", "superfast")
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
        rows.setdefault("plain", []).append(
            {"wall_s": p["wall_s"], "fps": p["fps"], "frames": p["frames"], "cpu_s": cpu}
        )
        for mode in args.modes.split(","):
            for tag, tree in trees.items():
                s = composite(work, scene, ws, f"{tag}{mode}", MODES[mode], tree)
                s["fps"] = s["frames"] / s["wall_s"]
                rows.setdefault(f"{tag}{mode}", []).append(s)
                print(f"round {r + 1} {tag}{mode}: {json.dumps(s)}", flush=True)
        loads.append(load())
    med = lambda rs, k: statistics.median(x[k] for x in rs if x.get(k) is not None) if rs else float("nan")
    plain_fps = med(rows["plain"], "fps")
    bias = psutil_start_bias()
    print(
        f"\n{args.size}, {rows['plain'][0]['frames']} frames, median of {args.rounds} interleaved rounds; "
        f"load (1 min) {min(loads):.1f}-{max(loads):.1f} during the runs; git {_head()}; psutil's process start "
        f"{bias:.3f} s early here (first frame: as the stage records it, then less that)"
    )
    print(
        f"plain decode+encode: {plain_fps:.1f} fps (rounds: {[round(x['fps'], 1) for x in rows['plain']]}), "
        f"CPU {med(rows['plain'], 'cpu_s'):.1f} s"
    )
    for name, rs in rows.items():
        if name == "plain":
            continue
        ratios = [x["fps"] / p["fps"] for x, p in zip(rs, rows["plain"])]
        print(
            f"{name}: {med(rs, 'fps'):.1f} fps from process start = {statistics.median(ratios):.2f} x plain "
            f"(per round {[round(v, 2) for v in ratios]}); frame loop {med(rs, 'loop_fps'):.1f} fps; first frame "
            f"{_or_na(med, rs, 'first_frame_s')} s, {_first_less(med, rs, bias)} s from the true start "
            f"({_or_na(med, rs, 'first_frame_cpu_s')} CPU s); CPU "
            f"{med(rs, 'cpu_s'):.1f} s = {med(rows['plain'], 'cpu_s') / med(rs, 'cpu_s'):.2f} x plain's; peak RSS "
            f"{med(rs, 'peak_rss_mb'):.0f} MiB; lost {rs[0]['lost']}; rotation error median "
            f"{med(rs, 'rot_err_deg'):.4f} deg"
        )
        names = sorted(
            {k for x in rs for k in x.get("threads_cpu_s", {})}, key=lambda k: -rs[0]["threads_cpu_s"].get(k, 0)
        )
        if names:
            per = {k: statistics.median(x.get("threads_cpu_s", {}).get(k, 0.0) for x in rs) for k in names}
            print(
                f"  {name} threads' CPU s (medians): " + ", ".join(f"{k} {v:.2f}" for k, v in per.items() if v >= 0.01)
            )
    print(json.dumps(rows))


def _first_less(med, rs: list[dict], bias: float):
    """Median first frame from the true start: less the psutil bias only where the stage counted from psutil."""
    v = [
        x["first_frame_s"] - (bias if x.get("first_frame_clock") == "psutil" else 0.0)
        for x in rs
        if x.get("first_frame_s") is not None
    ]
    return "n/a" if not v else round(statistics.median(v), 3)


def _tree(spec: str) -> tuple[str, tuple[Path, dict]]:
    """("name_", (folder, environment)) of a --trees entry DIR[:NAME=VALUE,...]."""
    folder, _, env = spec.partition(":")
    extra = dict(kv.split("=", 1) for kv in env.split(",") if kv)
    name = Path(folder).name + "".join(f"_{k}={v}" for k, v in extra.items())
    return f"{name}_", (Path(folder), extra)


def _head() -> str:
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], text=True).strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


if __name__ == "__main__":
    sys.exit(main())
