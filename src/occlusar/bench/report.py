"""The benchmark's summary table (markdown) and static report.html with plots and preview images.

Everything shown is read from the per-dataset result JSONs, so the table, the report and the JSON
files always carry the same numbers.
"""

from __future__ import annotations

import html
import logging
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..sfm.colmap_adapter import read_model
from ..video_io import open_frames
from ..view.offscreen import Renderer
from ..workspace import Workspace

log = logging.getLogger(__name__)


def _g(d: dict, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d or d[k] is None:
            return default
        d = d[k]
    return d


def _f(v, fmt: str, scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v * scale, fmt)


COLUMNS = [
    # (header, function of a result -> text)
    ("dataset", lambda r: r["name"]),
    (
        "status",
        lambda r: r.get("status", "?") + (f" ({', '.join(r['failed_steps'])})" if r.get("failed_steps") else ""),
    ),
    ("gates", lambda r: _gates_text(r)),
    (
        "registered",
        lambda r: (
            f"{_g(r, 'sfm', 'registered')}/{_g(r, 'sfm', 'photos') or _g(r, 'scene', 'photos') or '?'}"
            if _g(r, "sfm", "registered") is not None
            else "-"
        ),
    ),
    ("reproj px", lambda r: _f(_g(r, "sfm", "mean_reprojection_error_px"), ".3f")),
    ("rot err deg", lambda r: _f(_g(r, "cameras", "median_rotation_error_deg"), ".3f")),
    ("centre err %", lambda r: _f(_g(r, "cameras", "median_center_error_rel"), ".2f", 100)),
    ("vs reference cm", lambda r: _f(_g(r, "reference", "rms_m"), ".2f", 100)),
    ("GCP RMS cm", lambda r: _f(_g(r, "gcp", "rms"), ".2f", 100)),
    ("mesh faces", lambda r: str(_g(r, "mesh_faces", default="-"))),
    ("mesh acc cm", lambda r: _f(_g(r, "mesh", "accuracy_m"), ".2f", 100)),
    ("mesh compl cm", lambda r: _f(_g(r, "mesh", "completeness_m"), ".2f", 100)),
    ("F@2cm", lambda r: _f(_g(r, "mesh", "fscore@2cm"), ".3f")),
    (
        "track lost",
        lambda r: f"{_g(r, 'tracking', 'lost')}/{_g(r, 'tracking', 'frames')}" if _g(r, "tracking", "frames") else "-",
    ),
    ("track rot deg", lambda r: _f(_g(r, "tracking", "median_rotation_error_deg"), ".3f")),
    ("track centre cm", lambda r: _f(_g(r, "tracking", "median_center_error_m"), ".2f", 100)),
    ("IoU", lambda r: _f(_g(r, "occlusion", "composite", "pooled_iou"), ".3f")),
    ("bIoU", lambda r: _f(_g(r, "occlusion", "composite", "boundary_iou"), ".3f")),
    ("flicker %", lambda r: _f(_g(r, "occlusion", "composite", "flicker_rate"), ".2f", 100)),
    ("IoU true mesh", lambda r: _f(_g(r, "occlusion", "composite_true_mesh", "pooled_iou"), ".3f")),
    ("IoU no occl.", lambda r: _f(_g(r, "occlusion", "composite_no_occlusion", "pooled_iou"), ".3f")),
    ("frames mover in front", lambda r: str(_g(r, "moving", "frames_in_front", default="-"))),
    ("virtual px hidden by movers", lambda r: str(_g(r, "moving", "hidden_virtual_px", default="-"))),
    ("RGB-D ATE cm", lambda r: _f(_g(r, "rgbd", "ate_rmse_m"), ".2f", 100)),
    ("SfM s", lambda r: _f(_g(r, "speed", "sfm_s"), ".1f")),
    ("x bare pycolmap", lambda r: _f(_g(r, "speed", "sfm_over_bare"), ".2f")),
    ("bare registered", lambda r: str(_g(r, "bare_pycolmap", "registered", default="-"))),
    ("dense+mesh s", lambda r: _f(_g(r, "speed", "dense_mesh_s"), ".1f")),
    ("dense+mesh x bare", lambda r: _f(_g(r, "speed", "dense_mesh_over_bare"), ".2f")),
    ("track fps", lambda r: _f(_g(r, "speed", "track_fps"), ".1f")),
    ("composite fps", lambda r: _f(_g(r, "speed", "composite_fps"), ".1f")),
    ("x decode+encode", lambda r: _f(_g(r, "speed", "composite_over_decode_encode"), ".1f")),
    ("fuse fps", lambda r: _f(_g(r, "speed", "fuse_fps"), ".1f")),
    (
        "peak MB",
        lambda r: _f(max([s.get("peak_rss_mb") or 0 for s in r.get("steps", {}).values()] or [0]) or None, ".0f"),
    ),
]


def _gates_text(r: dict) -> str:
    """'3/3 ok' or the failed gates ('min_iou: 0.91 < 0.95'); '-' for a job without gates."""
    gates = r.get("gates") or {}
    if not gates:
        return "-"
    failed = r.get("failed_gates") or []
    return "; ".join(failed) if failed else f"{len(gates)}/{len(gates)} ok"


def summary_rows(results: list[dict]) -> tuple[list[str], list[list[str]]]:
    """Header and one row of texts per result; columns where every row is '-' are left out."""
    head = [h for h, _ in COLUMNS]
    rows = [[fn(r) for _, fn in COLUMNS] for r in results]
    keep = [i for i in range(len(head)) if i < 2 or any(row[i] != "-" for row in rows)]
    return [head[i] for i in keep], [[row[i] for i in keep] for row in rows]


def markdown_table(results: list[dict]) -> str:
    head, rows = summary_rows(results)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def write_summary(results: list[dict], out_dir: Path, command: str) -> Path:
    """OUT/summary.md: the table, how it was made, and per-stage times."""
    md = [f"# occlusar benchmark\n\nCommand: `{command}`\n", markdown_table(results), ""]
    for r in results:
        times = r.get("stage_times_s") or {}
        steps = r.get("steps", {})
        md.append(
            f"**{r['name']}** steps: "
            + ", ".join(
                f"{k} {v['status']} {v.get('wall_s', 0):.1f} s" + (f" ({v['error']})" if v.get("error") else "")
                for k, v in steps.items()
            )
        )
        if times:
            md.append("  stages: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
        md.append("")
    p = Path(out_dir) / "summary.md"
    with atomic_path(p) as tmp:
        tmp.write_text("\n".join(md) + "\n")
    return p


# ---- figures ------------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, bbox_inches="tight", format="png")
    _plt().close(fig)
    return path


def figures(result: dict, out_dir: Path) -> list[tuple[str, Path]]:
    """Plots of one result into out_dir/figures/: per-frame errors, trajectories, IoU, time per stage."""
    plt = _plt()
    fdir = Path(out_dir) / "figures"
    fdir.mkdir(parents=True, exist_ok=True)
    name, figs = result["name"], []
    tr = result.get("tracking") or {}
    if tr.get("center_error_m_per_frame"):
        fig, ax = plt.subplots(1, 2, figsize=(10, 3))
        c = np.array([np.nan if v is None else v for v in tr["center_error_m_per_frame"]]) * 100
        r = np.array([np.nan if v is None else v for v in tr["rotation_error_deg_per_frame"]])
        ax[0].plot(c)
        ax[0].set(title="tracking: centre error per frame", xlabel="frame", ylabel="cm")
        ax[1].plot(r, color="C1")
        ax[1].set(title="tracking: rotation error per frame", xlabel="frame", ylabel="deg")
        figs.append(("tracking errors", _save(fig, fdir / f"{name}_tracking.png")))
    if tr.get("est_xyz"):
        e = np.array([[np.nan if v is None else v for v in p] for p in tr["est_xyz"]], float)
        t = np.array(tr["true_xyz"], float)
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(t[:, 0], t[:, 1], "k-", label="truth")
        ax.plot(e[:, 0], e[:, 1], "C0.", ms=3, label="tracked (photo alignment)")
        ax.set(title="video camera path, top view (m)", aspect="equal", xlabel="x", ylabel="y")
        ax.legend(fontsize=8)
        figs.append(("video trajectory: truth vs tracked", _save(fig, fdir / f"{name}_trajectory.png")))
    occ = result.get("occlusion") or {}
    if any("iou_per_frame" in (v or {}) for v in occ.values()):
        fig, ax = plt.subplots(figsize=(6, 3))
        for k, v in occ.items():
            if v and "iou_per_frame" in v:
                ax.plot(
                    v["iou_per_frame"], label=k.replace("composite_", "").replace("composite", "reconstructed mesh")
                )
        ax.set(title="occlusion mask IoU per frame", xlabel="frame", ylabel="IoU", ylim=(0, 1.02))
        ax.legend(fontsize=8)
        figs.append(("mask IoU per frame", _save(fig, fdir / f"{name}_iou.png")))
    rg = result.get("rgbd") or {}
    if rg.get("est_xyz"):
        e, t = np.array(rg["est_xyz"]), np.array(rg["true_xyz"])
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
        ax[0].plot(t[:, 0], t[:, 1], "k-", label="truth")
        ax[0].plot(e[:, 0], e[:, 1], "C0--", label="estimate (raw frame)")
        ax[0].set(title="RGB-D trajectory x-y", aspect="equal")
        ax[0].legend(fontsize=8)
        pf = np.array([np.nan if v is None else v for v in rg["ate_per_frame_m"]]) * 100
        ax[1].plot(pf)
        ax[1].set(title="RGB-D ATE per frame (after rigid alignment)", xlabel="frame", ylabel="cm")
        figs.append(("RGB-D trajectory", _save(fig, fdir / f"{name}_rgbd.png")))
    cams = (result.get("cameras") or {}).get("per_item")
    if cams:
        fig, ax = plt.subplots(figsize=(6, 3))
        names = sorted(cams)
        ax.bar(range(len(names)), [cams[n]["rotation_error_deg"] for n in names])
        ax.set(title="SfM camera rotation error (after similarity alignment)", xlabel="photo", ylabel="deg")
        figs.append(("SfM camera errors", _save(fig, fdir / f"{name}_cameras.png")))
    times = {**(result.get("stage_times_s") or {})}
    for k, v in result.get("steps", {}).items():
        if v.get("status") == "ok" and k not in ("reconstruct",):
            times[f"[{k}]"] = v["wall_s"]
    if times:
        fig, ax = plt.subplots(figsize=(6, 0.35 * len(times) + 1))
        ax.barh(list(times), list(times.values()))
        ax.set(title="time per stage (s); [step] = whole command", xlabel="s")
        figs.append(("time per stage", _save(fig, fdir / f"{name}_times.png")))
    return figs


def _frame_at(video: Path, index: int) -> np.ndarray | None:
    try:
        for i, _, rgb in open_frames(video).frames():
            if i == index:
                return rgb
    except Exception:  # noqa: BLE001 - a preview is optional
        return None
    return None


def previews(result: dict, out_dir: Path) -> list[tuple[str, Path]]:
    """Before/after occlusion frame, a depth preview and a mesh rendering, when the outputs exist."""
    import cv2

    root, fdir, name = Path(out_dir) / result["name"], Path(out_dir) / "figures", result["name"]
    fdir.mkdir(parents=True, exist_ok=True)
    out = []
    base = root / "composite_no_occlusion.mp4"
    variant = next((v for v in ("composite", "composite_true_mesh") if (root / f"{v}.mp4").exists()), "composite")
    comp = root / f"{variant}.mp4"
    ious = _g(result, "occlusion", variant, "iou_per_frame")
    if comp.exists() and base.exists() and ious:
        # the frame where ignoring occlusion is most wrong: there the difference shows
        base_ious = _g(result, "occlusion", "composite_no_occlusion", "iou_per_frame") or ious
        k = int(np.argmin(base_ious)) if base_ious else len(ious) // 2
        a, b = _frame_at(base, k), _frame_at(comp, k)
        if a is not None and b is not None:
            p = fdir / f"{name}_before_after.jpg"
            with atomic_path(p) as tmp:
                cv2.imwrite(str(tmp), cv2.cvtColor(np.hstack([a, b]), cv2.COLOR_RGB2BGR))
            out.append((f"frame {k}: without occlusion | with occlusion ({variant.replace('_', ' ')})", p))
    prev = sorted((root / "ws" / "depth_previews").glob("*.png"))
    if prev:
        p = fdir / f"{name}_depth.png"
        with atomic_path(p) as tmp:
            tmp.write_bytes(prev[0].read_bytes())
        out.append((f"depth map {prev[0].name}", p))
    mesh = root / "ws" / "mesh" / "scene.ply"
    if mesh.exists():
        img = _mesh_preview(mesh, root / "ws")
        if img is not None:
            p = fdir / f"{name}_mesh.png"
            with atomic_path(p) as tmp:
                cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            out.append(("reconstructed mesh (shaded)", p))
    return out


def _mesh_preview(mesh_path: Path, ws_dir: Path, width: int = 640) -> np.ndarray | None:
    """Shaded rendering of a mesh seen from the first registered photo of the SfM model (same frame)."""
    try:
        import trimesh

        model = read_model(Workspace(ws_dir).scene_model_dir)  # the mesh's frame
        im = model.images[min(model.images)]
        cam = model.cameras[im.camera_id]
        f = width / cam.width
        K = np.diag([f, f, 1.0]) @ cam.K
        size = (width, int(round(cam.height * f)))
        m = trimesh.load(mesh_path, force="mesh")
        m.visual = trimesh.visual.ColorVisuals(m, face_colors=[200, 200, 200, 255])
        with Renderer(*size) as r:
            r.add_mesh("mesh", m)
            rgb, _ = r.render(K, im.cam_from_world, *size)
        return rgb
    except Exception as e:  # noqa: BLE001 - a preview is optional
        log.warning("mesh preview failed: %s", e)
        return None


def write_html(results: list[dict], out_dir: Path, command: str) -> Path:
    """OUT/report.html: the summary table, then per dataset its steps, plots and previews (files beside it)."""
    out_dir = Path(out_dir)
    head, rows = summary_rows(results)
    parts = [
        "<!doctype html><meta charset='utf-8'><title>occlusar benchmark</title>",
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}th{background:#eee}"
        "img{max-width:100%;margin:6px 0}.fail{color:#b00}</style>",
        "<h1>occlusar benchmark</h1>",
        f"<p>Command: <code>{html.escape(command)}</code></p>",
        "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>",
    ]
    parts += ["<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows]
    parts.append("</table>")
    for r in results:
        parts.append(f"<h2>{html.escape(r['name'])}</h2><ul>")
        for k, v in r.get("steps", {}).items():
            cls = " class='fail'" if v["status"] in ("failed", "missing") else ""
            err = f" — {html.escape(v['error'])}" if v.get("error") else ""
            parts.append(
                f"<li{cls}><b>{html.escape(k)}</b>: {v['status']}, {v.get('wall_s', 0):.1f} s, "
                f"peak {v.get('peak_rss_mb', 0):.0f} MB{err}</li>"
            )
        for k, g in (r.get("gates") or {}).items():
            cls = "" if g["ok"] else " class='fail'"
            val = "not measured" if g["value"] is None else f"{g['value']:.4g}"
            parts.append(
                f"<li{cls}>gate <b>{html.escape(k)}</b> ({html.escape(g.get('what', ''))}): {val}, "
                f"limit {g['limit']:.4g}: {'ok' if g['ok'] else 'FAILED'}</li>"
            )
        parts.append(
            f"</ul><p>Full numbers: <a href='{html.escape(r['name'])}.json'>{html.escape(r['name'])}.json</a></p>"
        )
        for title, p in figures(r, out_dir) + previews(r, out_dir):
            rel = p.relative_to(out_dir)
            parts.append(f"<h3>{html.escape(title)}</h3><img src='{html.escape(str(rel))}'>")
    p = out_dir / "report.html"
    with atomic_path(p) as tmp:
        tmp.write_text("\n".join(parts) + "\n")
    return p
