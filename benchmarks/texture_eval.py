"""Texturing quality by leave-one-out: texture the mesh without photo i, render it at photo i's pose, compare.

    python benchmarks/texture_eval.py WS [--views N] [--json OUT.json] [--figure docs/F.jpg --figure-view NAME]

For each held-out photo (N spread over the registered ones; all by default) the textured mesh (texture stage
defaults, photo i left out) and two vertex-coloured meshes are rendered unlit at the photo's pose and scored by
PSNR (dB, RGB, over the pixels the mesh covers) against the undistorted photo:
  - textured (leave-one-out): what a new viewpoint sees;
  - vertex colours (leave-one-out): each vertex the mean colour of the other photos that see it (same
    visibility test), the fair comparison;
  - vertex colours of the mesh stage, which used photo i too (an upper hand for the vertex colours);
  - textured with every photo (the stage's own output, photo i included): how faithfully it reproduces a photo.
Also: texture time per leave-one-out run, and the texture stage's wall time over the SfM stages' wall time of the
same reconstruct run (from the manifest). `--figure` writes photo | textured | vertex-coloured (mesh stage) at one
held-out pose, with a zoomed crop below, as a small JPEG.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402

from occlusar.camera import colmap_from_opencv  # noqa: E402
from occlusar.mesh.raster import bilinear_rgb  # noqa: E402
from occlusar.mesh.texture import TextureConfig, load_views, texture_mesh, write_textured  # noqa: E402
from occlusar.mesh.view_selection import face_view_areas, project_vertices  # noqa: E402
from occlusar.sfm.pipeline import STAGES as SFM_STAGES  # noqa: E402
from occlusar.view.offscreen import Renderer  # noqa: E402
from occlusar.workspace import Workspace  # noqa: E402


def psnr(pred: np.ndarray, true: np.ndarray, mask: np.ndarray) -> float:
    """PSNR in dB of uint8 RGB images (H, W, 3) over the pixels of mask (H, W) bool."""
    d = pred.astype(np.float64)[mask] - true.astype(np.float64)[mask]
    return float(10 * np.log10(255.0**2 / max(np.mean(d**2), 1e-12)))


def loo_vertex_colours(vertices, faces, views, images, cfg: TextureConfig) -> np.ndarray:
    """(N, 3) uint8: each vertex's mean colour over the photos where one of its faces passes the depth test."""
    visible, _ = face_view_areas(vertices, faces, views, cfg.depth_tolerance, cfg.min_cos, cfg.visibility_size)
    acc = np.zeros((len(vertices), 3))
    count = np.zeros(len(vertices))
    for li, (view, img) in enumerate(zip(views, images)):
        seen = np.zeros(len(vertices), bool)
        seen[faces[visible[:, li] > 0].ravel()] = True
        idx = np.flatnonzero(seen)
        acc[idx] += bilinear_rgb(img, project_vertices(vertices[idx], view)[0])
        count[idx] += 1
    out = np.full((len(vertices), 3), 128.0)
    out[count > 0] = acc[count > 0] / count[count > 0, None]
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def render(r: Renderer, mesh, view) -> tuple[np.ndarray, np.ndarray]:
    r.add_mesh("m", mesh)
    try:
        return r.render(colmap_from_opencv(view.K_opencv), view.cam_from_world, view.width, view.height, flat=True)
    finally:
        r.remove_mesh("m")


def coloured(vertices, faces, colours) -> trimesh.Trimesh:
    m = trimesh.Trimesh(vertices, faces, process=False)
    m.visual.vertex_colors = np.c_[colours, np.full(len(colours), 255)].astype(np.uint8)
    return m


def figure(path: Path, photo, textured, vertex, crop_frac=0.38) -> None:
    """photo | textured | vertex-coloured, full and a zoomed crop of the centre, each panel 400 px wide."""
    h, w = photo.shape[:2]
    cw, ch = int(w * crop_frac), int(h * crop_frac)
    x0, y0 = (w - cw) // 2, (h - ch) // 2
    pw = 400
    rows = []
    for crop in (False, True):
        panels = []
        for img in (photo, textured, vertex):
            im = img[y0 : y0 + ch, x0 : x0 + cw] if crop else img
            panels.append(
                cv2.resize(im, (pw, int(round(im.shape[0] * pw / im.shape[1]))), interpolation=cv2.INTER_AREA)
            )
        rows.append(np.concatenate([np.pad(p, ((2, 2), (2, 2), (0, 0)), constant_values=255) for p in panels], 1))
    out = np.concatenate(rows, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("workspace", type=Path)
    ap.add_argument("--views", type=int, default=0, help="held-out photos, spread over the registered ones (0: all)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--figure-view", default=None, help="photo name for the figure (default: the first held out)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="TextureConfig field for the leave-one-out runs (e.g. level_seams=0), repeatable",
    )
    args = ap.parse_args()

    ws = Workspace(args.workspace)
    cfg = TextureConfig()
    for item in args.set:
        key, value = item.split("=", 1)
        cfg = replace(cfg, **{key: type(getattr(cfg, key))(float(value) if value[:1].isdigit() else value)})
    src = trimesh.load(ws.output("mesh", "ply"), process=False)
    V, F = np.asarray(src.vertices, np.float64), np.asarray(src.faces, np.int64)
    stage_colours = np.asarray(src.visual.vertex_colors)[:, :3]
    views, images = load_views(ws, cfg.max_image_size, cfg.page_size)
    names = [v.name for v in views]
    held = names if args.views <= 0 else [names[int(k)] for k in np.linspace(0, len(names) - 1, args.views).round()]
    full = trimesh.load(ws.output("texture", "textured_mesh"), process=False) if ws.stage("texture") else None
    rows = []
    r = Renderer(views[0].width, views[0].height)
    fig_view = args.figure_view or held[0]
    for name in held:
        i = names.index(name)
        others = [k for k in range(len(views)) if k != i]
        ov, oi = [views[k] for k in others], [images[k] for k in others]
        t0 = time.perf_counter()
        tex = texture_mesh(V, F, ov, oi, cfg, stage_colours)
        t_tex = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as d:
            obj = Path(d) / "loo.obj"
            write_textured(obj, tex, cfg.image_format)
            loo_mesh = trimesh.load(obj, process=False)
        img_tex, depth = render(r, loo_mesh, views[i])
        mask = depth > 0
        img_vloo, _ = render(r, coloured(V, F, loo_vertex_colours(V, F, ov, oi, cfg)), views[i])
        img_vst, _ = render(r, coloured(V, F, stage_colours), views[i])
        row = {
            "photo": name,
            "covered": round(float(mask.mean()), 3),
            "texture_s": round(t_tex, 2),
            "psnr_textured_loo": psnr(img_tex, images[i], mask),
            "psnr_vertex_loo": psnr(img_vloo, images[i], mask),
            "psnr_vertex_stage": psnr(img_vst, images[i], mask),
        }
        if full is not None:
            row["psnr_textured_all"] = psnr(render(r, full, views[i])[0], images[i], mask)
        rows.append(row)
        print(json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
        if args.figure and name == fig_view:
            figure(args.figure, images[i], img_tex, img_vst)
    r.close()
    keys = [k for k in rows[0] if k.startswith("psnr")]
    summary = {k: round(float(np.mean([x[k] for x in rows])), 2) for k in keys}
    summary["texture_s_mean"] = round(float(np.mean([x["texture_s"] for x in rows])), 2)
    stages = json.loads(ws.manifest_path.read_text())["stages"]
    sfm_s = sum(stages[s]["wall_s"] for s in SFM_STAGES if s in stages)
    if "texture" in stages:
        summary.update(
            texture_stage_s=stages["texture"]["wall_s"],
            sfm_s=round(sfm_s, 2),
            texture_over_sfm=round(stages["texture"]["wall_s"] / sfm_s, 3),
        )
    summary["held_out"] = len(rows)
    print(json.dumps(summary))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "views": rows}, indent=1))


if __name__ == "__main__":
    main()
