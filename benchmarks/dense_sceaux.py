"""Benchmark: the whole `occlusar reconstruct` (SfM through the filtered mesh) on the Sceaux photos.

Reports, measured in one run: the bare pycolmap sparse SfM time on the same working images (the baseline),
the time of `reconstruct --until sfm`, the time of the dense + mesh stages, their ratio to the baseline,
the peak memory (VmHWM) of each `reconstruct` process, per-stage times from the manifest, and renders the
mesh from one of the cameras to a PNG (colours | shaded) for the README.

    nice .venv/bin/python benchmarks/dense_sceaux.py --out /tmp/dense_sceaux [--quality normal] [--png docs/sceaux_mesh.png]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from occlusar.bench.runner import run_cli  # noqa: E402
from occlusar.sfm.colmap_adapter import bare_sfm, read_model  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402

PHOTOS = ROOT.parent / "shared" / "datasets" / "sceaux_castle"


def render_mesh(ws: Workspace, png: Path, view_index: int = 5) -> None:
    """Render ws.scene_ply from one undistorted camera: vertex colours (left) | grey shaded (right)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import cv2
    import trimesh

    from occlusar.render.offscreen import Renderer

    model = read_model(ws.dense_sparse_dir)
    im = sorted(model.images.values(), key=lambda i: i.name)[view_index]
    cam = model.cameras[im.camera_id]
    s = 1000 / max(cam.width, cam.height)
    w, h = int(round(cam.width * s)), int(round(cam.height * s))
    K = cam.K.copy()
    K[:2] *= s
    mesh = trimesh.load(ws.scene_ply, process=False)
    grey = mesh.copy()
    grey.visual = trimesh.visual.ColorVisuals(grey, vertex_colors=np.full((len(grey.vertices), 4), 210, np.uint8))
    with Renderer(w, h) as r:
        r.add_mesh("colour", mesh)
        rgb, _ = r.render(K, im.cam_from_world, w, h, only=["colour"], flat=True)
        r.add_mesh("grey", grey, smooth=True)
        shaded, _ = r.render(K, im.cam_from_world, w, h, only=["grey"])
    photo = cv2.cvtColor(cv2.resize(cv2.imread(str(ws.dense_images_dir / im.name)), (w, h)), cv2.COLOR_BGR2RGB)
    top = np.concatenate([photo, rgb, shaded], 1)
    png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png), cv2.cvtColor(top, cv2.COLOR_RGB2BGR))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=Path, default=PHOTOS)
    ap.add_argument("--out", type=Path, default=Path("/tmp/dense_sceaux"))
    ap.add_argument("--max-image-size", type=int, default=1416)
    ap.add_argument("--quality", default="normal")
    ap.add_argument("--png", type=Path, default=None)
    a = ap.parse_args()
    if not a.photos.is_dir():
        sys.exit(f"no photos at {a.photos}")
    shutil.rmtree(a.out, ignore_errors=True)
    wsdir = a.out / "ws"
    common = ["reconstruct", a.photos, "-w", wsdir, "--max-image-size", a.max_image_size]
    sfm = run_cli(common + ["--until", "sfm"], a.out / "sfm.log")
    if sfm.status != "ok":
        sys.exit(f"reconstruct --until sfm failed: {sfm.error}")
    ws = Workspace(wsdir)
    bare = bare_sfm(ws.images_dir, a.out / "bare", a.out / "bare.log")  # same working images, same run
    dense = run_cli(common + ["--quality", a.quality], a.out / "dense.log")
    if dense.status != "ok":
        sys.exit(f"reconstruct (dense) failed: {dense.error}")
    ws = Workspace(wsdir)
    stages = {k: v["wall_s"] for k, v in json.loads(ws.manifest_path.read_text())["stages"].items()}
    total = sfm.wall_s + dense.wall_s
    report = {
        "photos": str(a.photos), "max_image_size": a.max_image_size, "quality": a.quality,
        "bare_pycolmap_sfm_s": round(bare["total_s"], 1), "bare_registered": bare["registered"],
        "reconstruct_until_sfm_s": sfm.wall_s, "reconstruct_dense_mesh_s": dense.wall_s,
        "reconstruct_total_s": round(total, 1), "ratio_total_to_bare": round(total / bare["total_s"], 2),
        "peak_rss_mb": {"sfm": sfm.peak_rss_mb, "dense_mesh": dense.peak_rss_mb},
        "stage_wall_s": stages, "mesh": ws.stage("mesh").stats,
        "depth": ws.stage("depth").stats, "depth_filter": ws.stage("depth_filter").stats,
        "load_average_1min": os.getloadavg()[0],
    }
    print(json.dumps(report, indent=2))
    (a.out / "report.json").write_text(json.dumps(report, indent=2))
    if a.png:
        render_mesh(ws, a.png)
        print(f"rendered {a.png}")


if __name__ == "__main__":
    main()
