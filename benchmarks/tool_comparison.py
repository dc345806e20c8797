"""The study's tool comparison where it can be reproduced: occlusar and bare pycolmap on 4-photo sets.

    .venv/bin/python benchmarks/tool_comparison.py [--work DIR] [--wall DIR] [--gravillon DIR]

Sets: MicMac's 4-photo wall (data/micmac_mur_saint_martin, bundled) and Gravillon (data/gravillon/photos,
when `occlusar fetch gravillon` has put it there). Per tool: wall time, registered photos, mean
reprojection error (mean over 3D points, the same function for both), points, mesh faces, and the camera
centres against MicMac's own solution (micmac_orientation/Orientation-*.xml `Centre`) after a similarity
fit: RMS residual in MicMac's units (metres) and relative to the camera spread. CPU s (user + system, all
threads) is given beside the wall time because it depends less on what else the machine runs.

- occlusar: `occlusar reconstruct PHOTOS -w WS --force` as a subprocess (photos -> SfM -> dense -> mesh);
  its SfM time is the sum of the SfM stages in the workspace manifest.
- bare pycolmap: extract + exhaustive match + incremental mapping with pycolmap's defaults
  (`sfm.colmap_adapter.bare_sfm`, what `make bench` compares against), on occlusar's working copies of
  the photos (EXIF rotation applied, at most 1600 px), so both see the same pixels. It makes no mesh.

Prints one markdown table (with the study's Gravillon timings of Meshroom and Regard3D, measured on
the study's machine) and writes WORK/tool_comparison.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

from occlusar.bench import evaluate as ev
from occlusar.bench.harness import bare_pycolmap, children_cpu_s
from occlusar.bench.jobs import SFM_STAGES, ply_face_count
from occlusar.bench.micmac import centre_agreement, read_micmac_centres
from occlusar.bench.runner import run_cli

ROOT = Path(__file__).resolve().parents[1]
# the study's figures for Gravillon (its machine, its versions): whole reconstruction time
STUDY_GRAVILLON_S = {"Meshroom": 106.0, "Regard3D": 293.0}


def run_occlusar(photos: Path, work: Path) -> dict:
    """Whole `occlusar reconstruct` as a subprocess; figures from its workspace."""
    ws = work / "occlusar_ws"
    c0 = children_cpu_s()
    out = run_cli(["reconstruct", photos, "-w", ws, "--force"], work / "occlusar.log", timeout_s=1800)
    res = {
        "tool": "occlusar",
        "status": out.status,
        "wall_s": out.wall_s,
        "error": out.error,
        "cpu_s": round(children_cpu_s() - c0, 2),
    }
    if not (ws / "sparse").exists():
        return res
    summ, est = ev.sfm_model_summary(ws / "sparse")
    stages = json.loads((ws / "manifest.json").read_text())["stages"]
    res.update(
        summ,
        sfm_s=round(sum(v.get("wall_s", 0.0) for k, v in stages.items() if k in SFM_STAGES), 2),
        images_dir=str(ws / "images"),
        centres={n: T[:3, 3].tolist() for n, T in est.items()},
    )
    mesh = ws / "mesh" / "scene.ply"
    res["mesh_faces"] = ply_face_count(mesh) if mesh.exists() else None
    return res


def run_bare(images: Path, work: Path) -> dict:
    """bare pycolmap on the same working copies; the largest model's figures."""
    try:
        raw = bare_pycolmap(images, work / "bare_pycolmap", work / "bare_pycolmap.log")
    except Exception as e:  # noqa: BLE001 - a benchmark records the failure and goes on
        return {"tool": "bare pycolmap", "status": "failed", "error": f"{e.__class__.__name__}: {e}"[:300]}
    res = {
        "tool": "bare pycolmap",
        "status": "ok",
        "wall_s": raw["wall_s"],
        "cpu_s": raw["cpu_s"],
        "sfm_s": round(raw["total_s"], 2),
        "mesh_faces": None,
    }
    if raw["best_model"]:
        summ, est = ev.sfm_model_summary(Path(raw["best_model"]))
        res.update(summ, centres={n: T[:3, 3].tolist() for n, T in est.items()})
    return res


def compare(name: str, photos: Path, work: Path, reference: Path | None) -> list[dict]:
    work.mkdir(parents=True, exist_ok=True)
    n_photos = sum(1 for p in photos.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff"))
    rows = [run_occlusar(photos, work)]
    if rows[0].get("images_dir"):
        rows.append(run_bare(Path(rows[0]["images_dir"]), work))
    ref = read_micmac_centres(reference) if reference and reference.is_dir() else None
    for r in rows:
        r.update(dataset=name, photos=n_photos)
        if ref and r.get("centres"):
            import numpy as np

            r["vs_micmac"] = centre_agreement({n: np.array(c) for n, c in r["centres"].items()}, ref)
    return rows


def _f(v, fmt):
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict], with_study: bool) -> str:
    head = [
        "data set",
        "tool",
        "time s (SfM s)",
        "CPU s",
        "registered",
        "reproj px",
        "points",
        "mesh faces",
        "centres vs MicMac: RMS cm (% of spread)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        vm = r.get("vs_micmac") or {}
        agree = "-" if "rms_m" not in vm else f"{vm['rms_m'] * 100:.2f} ({vm['rms_rel'] * 100:.2f} %)"
        reg = f"{r['registered']}/{r['photos']}" if r.get("registered") is not None else f"- ({r.get('status')})"
        lines.append(
            f"| {r['dataset']} | {r['tool']} | {_f(r.get('wall_s'), '.1f')} ({_f(r.get('sfm_s'), '.1f')}) | "
            f"{_f(r.get('cpu_s'), '.1f')} | {reg} | {_f(r.get('mean_reprojection_error_px'), '.3f')} | {_f(r.get('points'), 'd')} | "
            f"{_f(r.get('mesh_faces'), 'd')} | {agree} |"
        )
    if with_study:
        for tool, s in STUDY_GRAVILLON_S.items():
            lines.append(
                f"| gravillon (the study's machine) | {tool} | {s:.0f} ({int(s) // 60} min {int(s) % 60} s) "
                "| - | - | - | - | - | - |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a new temporary one)")
    ap.add_argument("--wall", type=Path, default=ROOT / "data" / "micmac_mur_saint_martin")
    ap.add_argument("--gravillon", type=Path, default=ROOT / "data" / "gravillon" / "photos")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    work = args.work or Path(tempfile.mkdtemp(prefix="tool_comparison_"))
    rows = []
    if args.wall.is_dir():
        rows += compare("micmac wall (4 photos)", args.wall, work / "wall", args.wall / "micmac_orientation")
    have_gravillon = args.gravillon.is_dir() and any(args.gravillon.iterdir())
    if have_gravillon:
        rows += compare("gravillon (4 photos)", args.gravillon, work / "gravillon", None)
    else:
        print(f"(no Gravillon photos in {args.gravillon}: `occlusar fetch gravillon` puts them there)")
    for r in rows:
        r.pop("centres", None)
    (work / "tool_comparison.json").write_text(json.dumps(rows, indent=1, default=str))
    print(table(rows, with_study=True))
    print(f"\nper-run details: {work / 'tool_comparison.json'}")
    return 0 if rows and all(r.get("status") == "ok" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
