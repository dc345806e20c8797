"""Moving occluders on generator scenes: things the photos never saw must hide the virtual objects.

    nice .venv/bin/python benchmarks/moving_occluders.py --work /tmp/movers/bench [--seeds 0,1,2,3,4]
        [--poses tracked|true] [--photos 16] [--frames 48] [--video-size 480x360] [--sample]

Per seed: the generator's scene with two movers (`synth --movers 2`), the same scene without them and with
a +-30 % exposure / white-balance drift; ONE reconstruction of its photos (draft dense, aligned to the
true photo poses with --align-to so the generator's virtual OBJs are in scene coordinates), reused by
every composite of the seed. Each video is composited with `--moving auto` and `--moving off` (tracked
poses, or the true ones with --poses true) and scored against the truth masks:

* mover scenes: pooled occlusion IoU over the frames where a mover is in front of a virtual object
  (truth/mover_masks has a 255 pixel), pooled IoU over all frames, and the virtual pixels drawn over a
  nearer mover (predicted visible where truth/mover_masks is 255) as a share of those pixels;
* videos without movers (static, exposure drift; with --sample also data/sample_scene): pooled IoU auto
  minus off, and false foreground: matte pixels (--moving-masks > 127) inside the objects' image
  rectangles (their vertices projected with the true pose) over the rectangles' area;
* speed: the composite's frames per second with auto over off on the mover video (same run, same machine).

Prints one line per seed and video and a JSON summary; medians over seeds at the end.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
BIN = Path(sys.executable).parent / "occlusar"
OBJS = ("object_behind", "object_front")


def _run(cmd: list) -> None:
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(map(str, cmd))}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")


def _masks(folder: Path) -> list[np.ndarray]:
    import cv2

    return [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in sorted(glob.glob(str(folder / "*.png")))]


def scene(root: Path, seed: int, args, **kw) -> Path:
    from occlusar.synth import SynthConfig, generate_scene

    vw, vh = (int(v) for v in args.video_size.split("x"))
    generate_scene(
        root,
        SynthConfig(
            seed=seed,
            n_photos=args.photos,
            n_frames=args.frames,
            video_width=vw,
            video_height=vh,
            texture_px=512,
            rgbd=False,
            video_frames=False,
            **kw,
        ),
    )
    return root


def reconstruct(photos_root: Path, ws: Path) -> Path:
    if not (ws / "mesh" / "scene_textured.obj").is_file():
        _run(
            [
                BIN,
                "reconstruct",
                photos_root / "photos",
                "-w",
                ws,
                "--quality",
                "draft",
                "--align-to",
                photos_root / "truth" / "photos_world_from_cam.json",
                "--frame",
                "none",
            ]
        )
    return ws


def composite(root: Path, ws: Path, out: Path, mode: str, poses: str, objs_root: Path | None = None) -> dict:
    """One composite (CLI) of `root`'s video; returns its stage stats."""
    objs_root = objs_root or root
    cmd = [
        BIN,
        "composite",
        root / "video.mp4",
        "-w",
        ws,
        "-o",
        out / f"{mode}.mp4",
        "--masks",
        out / f"{mode}_masks",
        "--intrinsics",
        root / "truth" / "intrinsics.json",
        "--moving",
        mode,
        "--force",
        "--overwrite",
    ]
    for o in OBJS:
        cmd += ["--virtual", objs_root / "virtual" / f"{o}.obj"]
    if poses == "true":
        cmd += ["--poses-in", root / "truth" / "video_world_from_cam.txt"]
    if mode != "off":
        cmd += ["--moving-masks", out / f"{mode}_moving"]
    out.mkdir(parents=True, exist_ok=True)
    _run(cmd)
    return json.loads((ws / "manifest.json").read_text())["stages"]["composite"]["stats"]


def object_rects(root: Path) -> list[list[tuple]]:
    """Per frame the virtual objects' image rectangles (x0, y0, x1, y1) from the true poses (clipped)."""
    import trimesh

    from occlusar.geometry import invert, project
    from occlusar.synth import read_truth

    tr = read_truth(root)
    w, h = tr.video_size
    verts = [np.asarray(trimesh.load(root / "virtual" / f"{o}.obj", force="mesh").vertices) for o in OBJS]
    K = tr.K_video
    out = []
    for T in tr.video_world_from_cam:
        rects = []
        for v in verts:
            uv, z = project(K, invert(T), v)
            if np.any(z <= 0):
                continue
            x0, y0 = np.floor(uv.min(0)).astype(int)
            x1, y1 = np.ceil(uv.max(0)).astype(int)
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
            if x1 > x0 and y1 > y0:
                rects.append((x0, y0, x1, y1))
        out.append(rects)
    return out


def false_foreground(mattes: list[np.ndarray], rects: list[list[tuple]]) -> float:
    """Matte pixels (> 127) inside the objects' rectangles over the rectangles' area (union per frame)."""
    fg = area = 0
    for m, rs in zip(mattes, rects, strict=True):
        inside = np.zeros(m.shape, bool)
        for x0, y0, x1, y1 in rs:
            inside[y0:y1, x0:x1] = True
        fg += int((inside & (m > 127)).sum())
        area += int(inside.sum())
    return fg / max(area, 1)


def score_movers(root: Path, out: Path) -> dict:
    from occlusar.metrics import pooled_iou

    truth = _masks(root / "truth" / "masks")
    movers = _masks(root / "truth" / "mover_masks")
    front = [i for i, m in enumerate(movers) if (m == 255).any()]
    res = {"frames": len(truth), "frames_mover_in_front": len(front)}
    for mode in ("auto", "off"):
        pred = _masks(out / f"{mode}_masks")
        res[f"iou_front_{mode}"] = pooled_iou([pred[i] for i in front], [truth[i] for i in front])
        res[f"iou_all_{mode}"] = pooled_iou(pred, truth)
        over = sum(int(((p > 0) & (m == 255)).sum()) for p, m in zip(pred, movers))
        res[f"drawn_over_mover_{mode}"] = over / max(sum(int((m == 255).sum()) for m in movers), 1)
    return res


def score_static(root: Path, out: Path, rects_root: Path | None = None) -> dict:
    from occlusar.metrics import pooled_iou

    truth = _masks(root / "truth" / "masks")
    res = {m: pooled_iou(_masks(out / f"{m}_masks"), truth) for m in ("auto", "off")}
    res["iou_auto_minus_off"] = res["auto"] - res["off"]
    res["false_foreground"] = false_foreground(_masks(out / "auto_moving"), object_rects(rects_root or root))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("/tmp/moving_occluders"))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--poses", choices=["tracked", "true"], default="tracked")
    ap.add_argument("--photos", type=int, default=16)
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--video-size", default="480x360")
    ap.add_argument("--sample", action="store_true", help="also data/sample_scene (reconstructed the same way)")
    ap.add_argument("--skip", default="", help="comma-separated videos not to run: movers,static,drift")
    args = ap.parse_args()
    skip = set(args.skip.split(","))
    summary = {}
    for seed in (int(s) for s in args.seeds.split(",")):
        base = args.work / f"seed{seed}"
        movers = scene(base / "movers", seed, args, movers=2)
        ws = reconstruct(movers, base / "ws")
        row = {}
        if "movers" not in skip:
            st = {m: composite(movers, ws, base / "out_movers", m, args.poses) for m in ("off", "auto")}
            row["movers"] = score_movers(movers, base / "out_movers")
            mv = st["auto"]["passes"]["moving"]
            row["movers"].update(
                fps_auto=st["auto"]["fps"],
                fps_off=st["off"]["fps"],
                speed_ratio=st["auto"]["fps"] / st["off"]["fps"],
                frames_in_front_found=mv["frames_in_front"],
                hidden_px=mv["hidden_virtual_px"],
            )
            print(
                f"seed {seed} movers: IoU in front {row['movers']['iou_front_auto']:.4f} (off "
                f"{row['movers']['iou_front_off']:.4f}, {row['movers']['frames_mover_in_front']} frames), all "
                f"{row['movers']['iou_all_auto']:.4f} (off {row['movers']['iou_all_off']:.4f}), drawn over a "
                f"nearer mover {100 * row['movers']['drawn_over_mover_auto']:.2f} % (off "
                f"{100 * row['movers']['drawn_over_mover_off']:.2f} %), speed {row['movers']['speed_ratio']:.2f}x "
                f"({st['auto']['fps']} / {st['off']['fps']} fps)",
                flush=True,
            )
        for name, kw in (("static", {}), ("drift", {"exposure_drift": 0.3})):
            if name in skip:
                continue
            root = scene(base / name, seed, args, **kw)
            st = {m: composite(root, ws, base / f"out_{name}", m, args.poses) for m in ("off", "auto")}
            row[name] = score_static(root, base / f"out_{name}")
            row[name]["frames_with_movers"] = st["auto"]["passes"]["moving"]["frames_with_movers"]
            row[name]["speed_ratio"] = st["auto"]["fps"] / st["off"]["fps"]
            print(
                f"seed {seed} {name}: IoU auto {row[name]['auto']:.4f} off {row[name]['off']:.4f} "
                f"(diff {row[name]['iou_auto_minus_off']:+.4f}), false foreground "
                f"{100 * row[name]['false_foreground']:.3f} % of the objects' rectangles, frames with a mover "
                f"found {row[name]['frames_with_movers']}",
                flush=True,
            )
        summary[seed] = row
    if args.sample:
        repo = Path(__file__).resolve().parent.parent
        sample = repo / "data" / "sample_scene"
        ws = reconstruct(sample, args.work / "sample_ws")
        for m in ("off", "auto"):
            composite(sample, ws, args.work / "out_sample", m, "true")
        summary["sample"] = score_static(sample, args.work / "out_sample")
        print(
            f"sample: IoU auto {summary['sample']['auto']:.4f} off {summary['sample']['off']:.4f}, false "
            f"foreground {100 * summary['sample']['false_foreground']:.3f} %",
            flush=True,
        )
    seeds = [k for k in summary if k != "sample"]
    med = {}
    for video, key in (
        ("movers", "iou_front_auto"),
        ("movers", "iou_all_auto"),
        ("movers", "drawn_over_mover_auto"),
        ("movers", "speed_ratio"),
        ("static", "iou_auto_minus_off"),
        ("static", "false_foreground"),
        ("drift", "iou_auto_minus_off"),
        ("drift", "false_foreground"),
    ):
        vals = [summary[s][video][key] for s in seeds if video in summary[s]]
        if vals:
            med[f"{video}.{key}"] = {
                "median": float(np.median(vals)),
                "min": float(np.min(vals)),
                "max": float(np.max(vals)),
            }
    print(json.dumps({"poses": args.poses, "seeds": summary, "over_seeds": med}, indent=1, default=float))


if __name__ == "__main__":
    main()
