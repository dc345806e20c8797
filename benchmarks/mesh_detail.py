"""Benchmark: mesh detail and coverage of one workspace's depth maps under variants of the dense/mesh options.

Each variant copies the workspace (SfM, undistorted photos, depth maps), reruns the stages its options touch
(depth when a depth option changes, else depth_filter and mesh) and reports: faces before decimation, the
Poisson octree depth and cell size actually used (Open3D's cube is the whole cloud's bounding box x 1.1),
the fused points, the coverage of each photo by the mesh (fraction of the photo's pixels where the mesh
renders; median over photos) and the mesh stage time. `--png-view N` renders photo | shaded mesh from photo
N for each variant, side by side in OUT/VARIANT.png, and a crop of the centre at full size.
`--score-only --truth SCENE --stages` adds where a generator scene's surface is lost: the recall at 1 cm of
the raw depth maps' points, the filtered ones' and the mesh's, per surface family and best viewing angle.

    nice .venv/bin/python benchmarks/mesh_detail.py WS --out /tmp/mesh_detail \\
        --variant now: --variant no_snap:mesh.snap_iterations=0 --variant no_vis:dense.free_space_margin=0
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from occlusar.dense.config import dense_config_for_quality  # noqa: E402
from occlusar.dense.depth import run_depth  # noqa: E402
from occlusar.dense.filtering import run_depth_filter  # noqa: E402
from occlusar.mesh.stage import MeshConfig, run_mesh  # noqa: E402
from occlusar.metrics import surface_distance  # noqa: E402
from occlusar.sfm.colmap_adapter import read_model  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def parse_variant(text: str) -> tuple[str, dict, dict]:
    """'NAME:dense.FIELD=V,mesh.FIELD=V' -> (name, dense overrides, mesh overrides); values as JSON."""
    name, _, rest = text.partition(":")
    dense, mesh = {}, {}
    for item in filter(None, rest.split(",")):
        key, _, val = item.partition("=")
        part, _, field = key.partition(".")
        try:
            v = json.loads(val)
        except ValueError:
            v = val
        {"dense": dense, "mesh": mesh}[part][field] = v
    return name, dense, mesh


def copy_workspace(src: Path, dst: Path) -> None:
    """The workspace's files the dense stages read (and the depth maps, reused when the key matches)."""
    shutil.rmtree(dst, ignore_errors=True)
    dst.mkdir(parents=True)
    for p in src.iterdir():
        if p.is_dir():
            shutil.copytree(p, dst / p.name, symlinks=True)
        else:
            shutil.copy2(p, dst / p.name)


def coverage(ws: Workspace, mesh_path: Path) -> tuple[list[float], object]:
    """Per photo (sorted by name): the fraction of its pixels the mesh covers; and the views."""
    import trimesh

    from occlusar.view.offscreen import Renderer

    model = read_model(ws.dense_sparse_dir, points=False)
    mesh = trimesh.load(mesh_path, process=False)
    out = []
    ims = sorted(model.images.values(), key=lambda i: i.name)
    with Renderer(64, 64) as r:
        r.add_mesh("m", mesh)
        for im in ims:
            cam = model.cameras[im.camera_id]
            s = 400 / max(cam.width, cam.height)
            w, h = int(round(cam.width * s)), int(round(cam.height * s))
            K = cam.K.copy()
            K[:2] *= s
            _, depth = r.render(K, im.cam_from_world, w, h, only=["m"], flat=True)
            out.append(float(np.mean(np.isfinite(depth) & (depth > 0))))
    return out, ims


def render_pair(ws: Workspace, mesh_path: Path, view_index: int, png: Path, size: int = 1000) -> None:
    """photo | grey shaded mesh from one undistorted photo, and a centre crop at 2x below."""
    import cv2
    import trimesh

    from occlusar.view.offscreen import Renderer

    model = read_model(ws.dense_sparse_dir, points=False)
    im = sorted(model.images.values(), key=lambda i: i.name)[view_index]
    cam = model.cameras[im.camera_id]
    s = size / max(cam.width, cam.height)
    w, h = int(round(cam.width * s)), int(round(cam.height * s))
    K = cam.K.copy()
    K[:2] *= s
    mesh = trimesh.load(mesh_path, process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.full((len(mesh.vertices), 4), 210, np.uint8))
    with Renderer(w, h) as r:
        r.add_mesh("grey", mesh, smooth=True)
        shaded, _ = r.render(K, im.cam_from_world, w, h, only=["grey"])
    photo = cv2.cvtColor(cv2.resize(cv2.imread(str(ws.dense_images_dir / im.name)), (w, h)), cv2.COLOR_BGR2RGB)
    top = np.concatenate([photo, shaded], 1)
    y0, x0 = h // 2 - h // 8, w // 2 - w // 8
    crop = [
        cv2.resize(a[y0 : y0 + h // 4, x0 : x0 + w // 4], (w, h), interpolation=cv2.INTER_CUBIC)
        for a in (photo, shaded)
    ]
    out = np.concatenate([top, np.concatenate(crop, 1)], 0)
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), cv2.cvtColor(out, cv2.COLOR_RGB2BGR))


class Truth:
    """A generator scene's true surface, the samples of it >= 2 photos see, and its relief objects."""

    def __init__(self, scene: Path, cache: Path):
        import trimesh

        from occlusar.synth.generate import read_truth
        from occlusar.synth.relief import relief_parts
        from occlusar.synth.scene import WALL_Y
        from occlusar.synth.truth_workspace import observed_truth_samples

        truth = read_truth(scene)
        self.truth = truth
        self.mesh = trimesh.load(truth.scene_ply, process=False)
        cache.parent.mkdir(parents=True, exist_ok=True)
        if cache.exists():
            self.observed = np.load(cache)
        else:
            self.observed = observed_truth_samples(
                self.mesh, truth.K_photos, truth.photo_size, truth.photos_world_from_cam
            )
            np.save(cache, self.observed)
        self.relief = trimesh.util.concatenate([m for _, m in relief_parts(WALL_Y)])
        lo, hi = self.relief.bounds
        near = np.all((self.observed > lo - 1e-3) & (self.observed < hi + 1e-3), 1)
        d = np.full(len(self.observed), np.inf)
        d[near] = surface_distance(self.observed[near], self.relief)
        self.relief_observed = self.observed[d < 1e-3]

    def similarity(self, ws: Workspace) -> tuple[tuple[float, np.ndarray, np.ndarray], float]:
        """((s, R (3, 3), t (3,)): truth frame = s R x + t of the workspace's scene frame, fitted on the photos'
        centres), and its median centre residual (m)."""
        from occlusar.metrics import align_similarity

        model = read_model(ws.dense_sparse_dir, points=False)  # the mesh's frame
        names = [im.name for im in model.images.values() if im.name in self.truth.photos_world_from_cam]
        est = np.array([model.image_by_name(n).center for n in names])
        tru = np.array([np.asarray(self.truth.photos_world_from_cam[n])[:3, 3] for n in names])
        s, R, t = align_similarity(est, tru)
        return (s, R, t), float(np.median(np.linalg.norm(s * est @ R.T + t - tru, axis=1)))

    def aligned(self, ws: Workspace, mesh_path: Path):
        """The mesh in the truth frame (similarity fitted on the photos' centres: identity for true cameras),
        the fit's median centre residual (m) and the model's focal over the true one."""
        import trimesh

        (s, R, t), resid = self.similarity(ws)
        mesh = trimesh.load(mesh_path, process=False)
        mesh.vertices = s * np.asarray(mesh.vertices) @ R.T + t
        # the SfM model's camera: the undistorted one is cropped, not scaled (its width is no measure of scale)
        cam = next(iter(read_model(ws.scene_model_dir, points=False).cameras.values()))
        f_true = self.truth.K_photos[0, 0] * cam.width / self.truth.photo_size[0]
        return mesh, {"centre_residual_m": round(resid, 4), "focal_ratio": round(float(cam.K[0, 0] / f_true), 5)}

    def signed_offset(self, pred) -> float:
        """Median signed distance (m, + in front of the true surface along its normal) of mesh samples within
        2 cm of it: a bias of the surface as a whole (SfM scale or focal error, depth bias)."""
        import open3d as o3d
        import trimesh

        from occlusar.view.raycast import MeshCaster

        sp = np.asarray(trimesh.sample.sample_surface(pred, 50_000, seed=np.random.default_rng(2))[0])
        ans = MeshCaster.from_trimesh(self.mesh).scene.compute_closest_points(o3d.core.Tensor(sp.astype(np.float32)))
        closest, normal = ans["points"].numpy().astype(float), ans["primitive_normals"].numpy().astype(float)
        dist = np.linalg.norm(sp - closest, axis=1)
        side = np.einsum("ij,ij->i", sp - closest, normal)
        near = dist < 0.02
        return round(float(np.median(np.sign(side[near]) * dist[near])), 5)

    def score(self, ws: Workspace, mesh_path: Path) -> dict:
        """Accuracy, completeness, P/R/F at 1/2/5 cm against the observed truth; the signed offset; on the
        relief objects: the median distance of mesh samples within their box (5 cm margin) to the truth, and
        recall."""
        import trimesh

        from occlusar.metrics import mesh_metrics

        pred, fit = self.aligned(ws, mesh_path)
        out = fit | {"signed_offset_m": self.signed_offset(pred)}
        out |= {
            k: round(v, 4) if isinstance(v, float) else v
            for k, v in mesh_metrics(pred, self.mesh, true_points=self.observed).items()
        }
        if len(self.relief_observed):
            lo, hi = self.relief.bounds
            sp, _ = trimesh.sample.sample_surface(pred, 200_000, seed=np.random.default_rng(1))
            sp = np.asarray(sp)[np.all((np.asarray(sp) > lo - 0.05) & (np.asarray(sp) < hi + 0.05), 1)]
            d_pt = surface_distance(sp, self.mesh)
            d_tp = surface_distance(self.relief_observed, pred)
            out["relief"] = {
                "accuracy_m": round(float(np.median(d_pt)), 4),
                "accuracy_p90_m": round(float(np.percentile(d_pt, 90)), 4),
                "completeness_m": round(float(np.median(d_tp)), 4),
                "recall@5mm": round(float(np.mean(d_tp < 0.005)), 4),
                "recall@1cm": round(float(np.mean(d_tp < 0.01)), 4),
                "precision@5mm": round(float(np.mean(d_pt < 0.005)), 4),
            }
        return out


def stage_breakdown(truth: Truth, scene: Path, ws: Workspace, mesh_path: Path) -> dict:
    """Where the true surface >= 2 photos see is lost, stage by stage: recall at 1 and 5 cm of the raw depth
    maps' points (every known pixel back-projected), of the filtered ones and of the mesh, and precision at
    1 cm of the points (100k of them against the true mesh; the mesh's is by area, in `score`); the same
    recalls per surface family and per best viewing angle (dense_synthetic.observed_groups). Separates the
    depth maps' share of a low recall from the filter's and the fusion's."""
    from types import SimpleNamespace

    import trimesh
    from dense_synthetic import observed_groups
    from scipy.spatial import cKDTree

    from occlusar.dense.filtering import backproject

    (s, R, t), _ = truth.similarity(ws)
    cfg = json.loads((scene / "truth" / "config.json").read_text())
    keys = ("seed", "room", "furniture", "relief", "marker_size")
    pts, masks = observed_groups(scene, SimpleNamespace(**{k: cfg.get(k, 0) for k in keys}), truth.mesh, truth.truth)
    if len(pts) != len(truth.observed) or not np.allclose(pts, truth.observed):
        raise SystemExit("the observed truth samples and the groups' samples differ")
    dist = {}
    out: dict = {}
    for label, folder in (("raw_depth", ws.root / "depth"), ("filtered_depth", ws.root / "depth_filtered")):
        P = []
        for f in sorted(folder.glob("*.npz")):
            with np.load(f) as z:
                P.append(backproject(np.nan_to_num(z["depth"]), z["K"], z["cam_from_world"])[0])
        P = s * np.concatenate(P) @ R.T + t
        d = cKDTree(P).query(truth.observed, workers=-1)[0]
        sub = P[np.random.default_rng(0).choice(len(P), min(len(P), 100_000), replace=False)]
        prec = float(np.mean(surface_distance(sub, truth.mesh) <= 0.01))
        dist[label] = d
        out[label] = {
            "points": len(P),
            "recall@1cm": round(float(np.mean(d <= 0.01)), 4),
            "recall@5cm": round(float(np.mean(d <= 0.05)), 4),
            "precision@1cm": round(prec, 4),
        }
    mesh = trimesh.load(mesh_path, process=False)
    mesh.vertices = s * np.asarray(mesh.vertices) @ R.T + t
    dist["mesh"] = surface_distance(truth.observed, mesh)
    out["mesh"] = {
        k: round(float(np.mean(dist["mesh"] <= v)), 4) for k, v in (("recall@1cm", 0.01), ("recall@5cm", 0.05))
    }
    out["recall@1cm_by_group"] = {
        g: {"samples": int(m.sum()), **{k: round(float(np.mean(d[m] <= 0.01)), 3) for k, d in dist.items()}}
        for g, m in masks.items()
        if m.any()
    }
    return out


def run_variant(src: Path, out: Path, name: str, dense: dict, mesh: dict, quality: str, truth=None) -> dict:
    dst = out / name
    copy_workspace(src, dst)
    ws = Workspace(dst)
    dcfg = dense_config_for_quality(quality, **dense)
    mcfg = dataclasses.replace(MeshConfig(), **mesh)
    t0 = time.perf_counter()
    run_depth(ws, dcfg)
    t1 = time.perf_counter()
    run_depth_filter(ws, dcfg)
    t2 = time.perf_counter()
    res = run_mesh(ws, mcfg, force=True)
    t3 = time.perf_counter()
    cov, _ = coverage(ws, res.ply)
    scored = {} if truth is None else {"truth": truth.score(ws, res.ply)}
    return {
        "dense_set": dense,
        "mesh_set": mesh,
        "depth_s": round(t1 - t0, 1),
        "filter_s": round(t2 - t1, 1),
        "mesh_s": round(t3 - t2, 1),
        "kept_fraction": ws.stage("depth_filter").stats.get("kept_fraction"),
        "coverage_median": round(float(np.median(cov)), 4),
        "coverage": [round(c, 3) for c in cov],
        **{k: v for k, v in res.stats.items() if not isinstance(v, dict)},
        **scored,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workspace", type=Path, help="a workspace with the depth stage done")
    ap.add_argument("--out", type=Path, default=Path("/tmp/mesh_detail"))
    ap.add_argument("--quality", default="normal")
    ap.add_argument("--variant", action="append", default=[], help="NAME:dense.F=V,mesh.F=V (repeatable)")
    ap.add_argument("--truth", type=Path, default=None, help="the generator scene of WS: score against its truth")
    ap.add_argument("--score-only", action="store_true", help="score WS's own mesh (no variants run)")
    ap.add_argument("--png-view", type=int, default=None, help="render photo | shaded mesh from this photo")
    ap.add_argument(
        "--stages",
        action="store_true",
        help="with --score-only --truth: recall at 1 cm of the raw depth, the filtered depth and the mesh, per surface",
    )
    a = ap.parse_args()
    report = {}
    truth = None if a.truth is None else Truth(a.truth, a.out / "observed_truth.npy")
    if a.score_only:  # the workspace's own mesh as it is
        ws = Workspace(a.workspace)
        cov, _ = coverage(ws, ws.scene_ply)
        report = {"coverage_median": round(float(np.median(cov)), 4), **ws.stage("mesh").stats}
        if truth is not None:
            report["truth"] = truth.score(ws, ws.scene_ply)
            if a.stages:
                report["truth"]["stages"] = stage_breakdown(truth, a.truth, ws, ws.scene_ply)
        print(json.dumps(report))
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "report.json").write_text(json.dumps(report, indent=2))
        return
    for text in a.variant or ["now:"]:
        name, dense, mesh = parse_variant(text)
        report[name] = run_variant(a.workspace, a.out, name, dense, mesh, a.quality, truth)
        if a.png_view is not None:
            ws = Workspace(a.out / name)
            render_pair(ws, ws.scene_ply, a.png_view, a.out / f"{name}.png")
        print(name, json.dumps(report[name]), flush=True)
    (a.out / "report.json").write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
