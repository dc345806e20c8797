"""Light estimate, shading and shadows against generated lit scenes, and the flat bundled sample.

    nice .venv/bin/python benchmarks/light_shadows.py --out DIR [--seeds 0 1 2 3 4] [--lights sun lamp]
        [--frames 30] [--speed-rounds 2] [--sample data/sample_scene] [--scenes DIR] [--reuse-estimates]
        [--truth-light] [--no-before]

Per seed and light: `synth --light` writes photos, video frames and the truth (light.json, truth/lit/ frames
with the virtual objects physically there); the light is estimated from the photos with the TRUE mesh and
poses (`light.stage.light_from_photos`, what the light stage runs on a reconstruction); the objects are
composited into the lossless frames with the true poses and mesh (`--light EST`), and, as the before,
with the fixed headlight and no shadows. Scores per scene:

- key light direction error (deg) against truth/light.json (a lamp: its direction from the scene centre);
- shadow IoU: pixels darkened by more than 20 % (linear luminance against the plate) outside the objects
  (truth mask or drawn mask), composite against truth frame; median over frames;
- median relative luminance error over the objects' visible pixels (in both masks), median over frames; and
  the same after one gain per scene (`luminance_error_one_gain`; the gain, truth over composite, the median
  over the scene's object pixels, is `luminance_gain`): the absolute level of the light is fixed by an assumed
  albedo of the brightest surfaces (`light.estimate`), which a scene's own can miss.

Where the luminance error comes from (`decompose`, per scene): the estimate's ambient level over the truth's
(mean luminance), its key over ambient over the truth's (luminance, and per channel: the key's colour is
measured relative to an ambient taken as neutral; for a lamp also both keys at the truth's scene centre,
`key_at_truth_centre_vs_truth`, as each lamp's intensity holds at its own reference distance), and with
`--truth-light` the error of a composite lit by truth/light.json itself (what is left when the light is exact:
the shading model against the generator's).

The sample (flat light): whether a key light is claimed, and per frame the pixels the shadow pass darkens by
more than 5 % (the composite with shadows against the same without, so the objects' own edges do not count)
outside the contact shadow's reach (the objects' footprints on the floor, grown by the contact shadow's
size). Speed: the composite of one scene with shadows and without (--no-shadows), alternated, fps of each
from the stage stats, and the CPU seconds of each run (all threads: on a loaded machine wall time mostly
measures the wait for a core); the ratios of medians. `--scenes DIR` reuses an earlier run's scenes,
`--reuse-estimates` an earlier run's OUT/<light>_<seed>/light.json (the estimate is seeded: the same
photos give the same light). Prints one JSON report and writes it to OUT/report.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from occlusar.camera import COLMAP, parse_intrinsics
from occlusar.composite.config import CompositeConfig
from occlusar.composite.run import run_composite
from occlusar.light.model import luminance, read_light, to_linear, write_light
from occlusar.light.observe import exposure_factor
from occlusar.light.stage import light_from_photos
from occlusar.synth import SynthConfig, generate_scene, read_truth
from occlusar.synth.scene import SCENE_CENTER


def estimate(scene: Path, out: Path) -> dict:
    """Estimate the light of a generated scene from its photos, true mesh and true poses -> out."""
    import trimesh

    tr = read_truth(scene)
    mesh = trimesh.load(tr.scene_ply, process=False)
    photos = []
    for name, wfc in sorted(tr.photos_world_from_cam.items()):
        rgb = cv2.cvtColor(cv2.imread(str(scene / "photos" / name)), cv2.COLOR_BGR2RGB)
        photos.append((tr.K_photos, np.linalg.inv(wfc), rgb, exposure_factor(scene / "photos" / name)))
    t0 = time.perf_counter()
    light = light_from_photos(mesh.vertices, mesh.faces, photos)
    write_light(out, light)
    return {"estimate_s": round(time.perf_counter() - t0, 1), **light.stats}


def composite(scene: Path, out: Path, light: str, shadows: bool, png: bool = True) -> dict:
    tr = read_truth(scene)
    K = tr.K_video
    cam = parse_intrinsics(f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", COLMAP)
    objs = sorted((scene / "virtual").glob("*.obj"))
    cfg = CompositeConfig(
        video=scene / "video_frames",
        virtual=objs,
        output=out / ("frames" if png else "out.mp4"),
        masks_dir=(out / "masks") if png else None,
        poses_in=scene / "truth" / "video_world_from_cam.txt",
        intrinsics=cam,
        mesh=tr.scene_ply,
        light=light,
        shadows=shadows,
        overwrite=True,
        force=True,
        workspace=out / "ws",
    )
    return run_composite(cfg).stats


def score(scene: Path, comp: Path) -> dict:
    """Shadow IoU and luminance error per frame (module doc), medians."""
    ious, errs, errs_gain = [], [], []
    ratios, pairs = [], []
    for fp in sorted((scene / "video_frames").glob("*.png")):
        plate = cv2.imread(str(fp))[..., ::-1]
        truth = cv2.imread(str(scene / "truth" / "lit" / fp.name))[..., ::-1]
        out = cv2.imread(str(comp / "frames" / fp.name))[..., ::-1]
        tm = cv2.imread(str(scene / "truth" / "masks" / fp.name), 0) > 0
        cm = cv2.imread(str(comp / "masks" / fp.name), 0) > 0
        L0, Lt, Lo = (luminance(to_linear(x)) for x in (plate, truth, out))
        outside = ~tm & ~cm
        dt, do = (Lt < 0.8 * L0) & outside, (Lo < 0.8 * L0) & outside
        union = (dt | do).sum()
        if union:
            ious.append((dt & do).sum() / union)
        vis = tm & cm
        if vis.sum() >= 20:
            errs.append(float(np.median(np.abs(Lo[vis] - Lt[vis]) / np.maximum(Lt[vis], 1e-4))))
            ratios.append(Lt[vis] / np.maximum(Lo[vis], 1e-4))
            pairs.append((Lo[vis], Lt[vis]))
    gain = None
    if pairs:  # the same error after one gain for the whole scene: the shading's shape, apart from its level
        gain = float(np.median(np.concatenate(ratios)))
        errs_gain = [float(np.median(np.abs(gain * lo - lt) / np.maximum(lt, 1e-4))) for lo, lt in pairs]
    return {
        "shadow_iou": round(float(np.median(ious)), 4) if ious else None,
        "luminance_error_one_gain": round(float(np.median(errs_gain)), 4) if errs_gain else None,
        "luminance_gain": round(gain, 4) if gain is not None else None,
        "shadow_iou_min": round(float(np.min(ious)), 4) if ious else None,
        "luminance_error": round(float(np.median(errs)), 4) if errs else None,
        "frames": len(errs),
    }


def decompose(est: Path, truth: Path) -> dict:
    """The estimate against the truth light: ambient level (mean luminance), key over ambient (luminance and
    per channel: key radiance / ambient mean, RGB), each as estimate / truth; the key's only when both have one."""
    e, t = read_light(est), read_light(truth)
    out = {"level_ratio": round(float(luminance(e.ambient_mean) / luminance(t.ambient_mean)), 4)}
    if e.keys and t.keys:
        out["key_ratio_vs_truth"] = round(e.keys[0].relative_to_ambient / t.keys[0].relative_to_ambient, 4)
        ke, kt = e.keys[0], t.keys[0]
        # each lamp's intensity holds at its own reference distance from its own centre: compare at the truth's
        if kt.kind == "point":
            c = np.asarray(kt.position, np.float64) - kt.reference_distance * np.asarray(kt.direction, np.float64)

            def at(k, light):
                return float(luminance(k.radiance()) * k.falloff(c[None])[0] / luminance(light.ambient_mean))

            out["key_at_truth_centre_vs_truth"] = round(at(ke, e) / at(kt, t), 4)
        rgb = (e.keys[0].radiance() / e.ambient_mean) / (t.keys[0].radiance() / t.ambient_mean)
        out["key_rgb_vs_truth"] = np.round(rgb, 4).tolist()
    return out


def direction_error(est: Path, truth: Path) -> float | None:
    e, t = read_light(est), read_light(truth)
    if not e.keys:
        return None
    tk = t.keys[0]
    td = np.asarray(tk.direction) if tk.kind != "point" else (np.asarray(tk.position) - SCENE_CENTER)
    ed = (
        np.asarray(e.keys[0].direction)
        if e.keys[0].kind != "point"
        else (np.asarray(e.keys[0].position) - SCENE_CENTER)
    )
    c = np.dot(td, ed) / np.linalg.norm(td) / np.linalg.norm(ed)
    return round(float(np.degrees(np.arccos(np.clip(c, -1, 1)))), 2)


def sample_check(sample: Path, out: Path) -> dict:
    """The flat sample: key claimed?, and darkening > 5 % beyond the contact shadow's reach."""
    est = out / "light.json"
    st = estimate(sample, est)
    if not (sample / "video_frames").is_dir():  # the sample ships an mp4: decode it to frames once
        frames = out / "plate"
        frames.mkdir(parents=True, exist_ok=True)
        cap = cv2.VideoCapture(str(sample / "video.mp4"))
        i = 0
        while True:
            ok, f = cap.read()
            if not ok:
                break
            cv2.imwrite(str(frames / f"{i:06d}.png"), f)
            i += 1
        plate_dir = frames
    else:
        plate_dir = sample / "video_frames"
    tr = read_truth(sample)
    K = tr.K_video
    cam = parse_intrinsics(f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", COLMAP)
    objs = sorted((sample / "virtual").glob("*.obj"))
    for name, shadows in (("shadows", True), ("no_shadows", False)):  # the pass's own darkening: with / without
        cfg = CompositeConfig(
            video=plate_dir,
            virtual=objs,
            output=out / name / "frames",
            masks_dir=out / name / "masks",
            poses_in=sample / "truth" / "video_world_from_cam.txt",
            intrinsics=cam,
            mesh=tr.scene_ply,
            light=str(est),
            shadows=shadows,
            overwrite=True,
            force=True,
            workspace=out / name / "ws",
        )
        run_composite(cfg)
    reach = _contact_reach(objs, tr)
    worst, frames_over = 0.0, 0
    for i, fp in enumerate(sorted(plate_dir.glob("*.png"))):
        o, p = (cv2.imread(str(out / k / "frames" / fp.name))[..., ::-1] for k in ("shadows", "no_shadows"))
        m = np.logical_or(*(cv2.imread(str(out / k / "masks" / fp.name), 0) > 0 for k in ("shadows", "no_shadows")))
        Lp, Lo = luminance(to_linear(p)), luminance(to_linear(o))
        dark = (Lo < 0.95 * Lp) & ~m & ~reach(i, m.shape)
        worst = max(worst, float(dark.mean()))
        frames_over += bool(dark.sum() > 0)
    return {
        "key_claimed": st["key_claimed"],
        "reason": st["reason"],
        "frames_darkened_beyond_contact": frames_over,
        "worst_fraction_beyond_contact": round(worst, 6),
        "frames": i + 1,
    }


def _contact_reach(objs, tr):
    """A function (frame, shape) -> bool image of the floor discs under the objects (footprint radius x 1.9,
    the contact shadow's blur and fade: `composite.shadows.CONTACT_SIZE`), projected into the frame."""
    import trimesh

    from occlusar.composite.shadows import CONTACT_SIZE

    discs = []
    for p in objs:
        m = trimesh.load(p, force="mesh", process=False)
        lo, hi = m.bounds
        size = float(np.linalg.norm(hi - lo))
        c = (lo + hi) / 2
        r = 0.5 * max(hi[0] - lo[0], hi[1] - lo[1]) + 6 * CONTACT_SIZE * size
        a = np.linspace(0, 2 * np.pi, 64)
        discs.append(np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full(64, lo[2])])

    def reach(i, shape):
        cfw = np.linalg.inv(tr.video_world_from_cam[i])
        img = np.zeros(shape, np.uint8)
        for d in discs:
            Xc = d @ cfw[:3, :3].T + cfw[:3, 3]
            uv = Xc[:, :2] / Xc[:, 2:] * [tr.K_video[0, 0], tr.K_video[1, 1]] + tr.K_video[:2, 2] - 0.5
            cv2.fillPoly(img, [np.round(uv).astype(np.int32)], 1)
        return img > 0

    return reach


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--lights", nargs="+", default=["sun", "lamp"])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--speed-rounds", type=int, default=2)
    ap.add_argument("--sample", type=Path, default=Path("data/sample_scene"))
    ap.add_argument(
        "--scenes", type=Path, help="Reuse the scenes an earlier run generated there (DIR/<light>_<seed>/scene)."
    )
    ap.add_argument(
        "--reuse-estimates", action="store_true", help="Reuse OUT/<light>_<seed>/light.json where it exists."
    )
    ap.add_argument(
        "--truth-light", action="store_true", help="Also composite with truth/light.json and score it (a control)."
    )
    ap.add_argument(
        "--no-before", action="store_true", help="Skip the headlight composite without shadows (the before)."
    )
    args = ap.parse_args()
    rows = []
    for kind in args.lights:
        for seed in args.seeds:
            scene = args.out / f"{kind}_{seed}" / "scene"
            old = None if args.scenes is None else args.scenes / f"{kind}_{seed}" / "scene"
            if old is not None and len(list((old / "truth" / "lit").glob("*.png"))) == args.frames:
                scene = old
            else:
                generate_scene(
                    scene,
                    SynthConfig(
                        seed=seed, light=kind, n_frames=args.frames, rgbd=False, texture_px=512, truth_depth=False
                    ),
                )
            work = args.out / f"{kind}_{seed}"
            if args.reuse_estimates and (work / "light.json").is_file():
                est = read_light(work / "light.json").stats
            else:
                est = estimate(scene, work / "light.json")
            composite(scene, work / "after", str(work / "light.json"), True)
            if not args.no_before:
                composite(scene, work / "before", "headlight", False)
            row = {
                "light": kind,
                "seed": seed,
                "direction_error_deg": direction_error(work / "light.json", scene / "truth" / "light.json"),
                "key_claimed": est["key_claimed"],
                "key_ratio": est["key_ratio"],
                "estimate_s": est.get("estimate_s"),
                "after": score(scene, work / "after"),
                "before": None if args.no_before else score(scene, work / "before"),
                **decompose(work / "light.json", scene / "truth" / "light.json"),
            }
            if args.truth_light:
                composite(scene, work / "truth_light", str(scene / "truth" / "light.json"), True)
                row["truth_light"] = score(scene, work / "truth_light")
            print(json.dumps(row), flush=True)
            rows.append(dict(row, scene=scene))
    report = {"scenes": [{k: v for k, v in r.items() if k != "scene"} for r in rows]}
    if rows:
        for k in ("direction_error_deg",):
            v = [r[k] for r in rows if r[k] is not None]
            report[f"{k}_max"] = max(v) if v else None
        report["shadow_iou_min_of_medians"] = min(r["after"]["shadow_iou"] or 0 for r in rows)
        report["luminance_error_max_of_medians"] = max(r["after"]["luminance_error"] or 1 for r in rows)
        scene = rows[0]["scene"]
    if rows and args.speed_rounds > 0:
        fps = {"shadows": [], "no_shadows": []}
        cpu = {"shadows": [], "no_shadows": []}
        for _ in range(args.speed_rounds):
            for key, sh in (("shadows", True), ("no_shadows", False)):
                c0 = time.process_time()  # CPU seconds (all threads): far less load-dependent than wall time
                fps[key].append(
                    composite(
                        scene,
                        args.out / f"speed_{key}",
                        str(args.out / f"{rows[0]['light']}_{rows[0]['seed']}" / "light.json"),
                        sh,
                        png=False,
                    )["fps"]
                )
                cpu[key].append(round(time.process_time() - c0, 3))
        report["speed"] = {
            **fps,
            "ratio_of_medians": round(float(np.median(fps["shadows"]) / np.median(fps["no_shadows"])), 3),
            "cpu_s": cpu,
            "cpu_ratio_of_medians": round(float(np.median(cpu["no_shadows"]) / np.median(cpu["shadows"])), 3),
        }
    if args.sample and args.sample.is_dir():
        report["sample"] = sample_check(args.sample, args.out / "sample")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "scenes"}, indent=1))


if __name__ == "__main__":
    main()
