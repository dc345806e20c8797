"""Score `composite --masks` against true visibility masks.

    python benchmarks/score_masks.py MASKS TRUE_MASKS [--frames A-B] [--edge-band PX] [--overlay DIR --video MP4]

Prints pooled IoU (sum of intersections / sum of unions over frames), pooled boundary IoU (3 px bands) and
the flicker rate (share of pixels whose visibility flips between consecutive frames where the truth's does not).
`--frames A-B` adds per-frame IoU and wrong pixels of frames A..B; with `--edge-band PX` the wrong pixels are
split into those within PX of the true mask's edge (an edge drawn off by a pixel or two) and those farther
(a region shown or hidden whole, e.g. the strip of a hidden object over a surface the mesh lacks).
`--overlay DIR` writes those frames as PNGs: the frame (from `--video`, else grey), the true edge in green,
shown-where-hidden pixels yellow near the edge and red farther, hidden-where-shown cyan near and blue farther.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from occlusar.bench.evaluate import occlusion_scores


def _read(d: Path, i: int):
    import cv2

    m = cv2.imread(str(d / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
    return None if m is None else m > 127


def _video_frames(video: Path | None, wanted: set[int]) -> dict[int, np.ndarray]:
    import cv2

    if video is None:
        return {}
    cap, out, i = cv2.VideoCapture(str(video)), {}, 0
    while wanted - set(out):
        ok, frame = cap.read()
        if not ok:
            break
        if i in wanted:
            out[i] = frame
        i += 1
    cap.release()
    return out


def overlay(frame: np.ndarray | None, pred: np.ndarray, true: np.ndarray, band_px: float) -> np.ndarray:
    """BGR picture (H, W, 3) uint8 of one frame's errors by distance to the true edge (colours: module doc)."""
    from occlusar.metrics import edge_distance_of_errors, mask_boundary

    img = (np.zeros(true.shape + (3,), np.uint8) + 90) if frame is None else (frame // 2).astype(np.uint8)
    img[mask_boundary(true, 1)] = (0, 200, 0)
    shown, hidden = edge_distance_of_errors(pred, true)
    for d, near, far in ((shown, (0, 255, 255), (0, 0, 255)), (hidden, (255, 255, 0), (255, 0, 0))):
        img[(d > 0) & (d <= band_px)] = near
        img[d > band_px] = far
    return img


def per_frame(
    pred_dir: Path,
    true_dir: Path,
    first: int,
    last: int,
    band_px: float | None,
    overlay_dir: Path | None,
    video: Path | None,
) -> None:
    """Per-frame IoU and wrong pixels (shown where hidden / hidden where shown) of frames first..last."""
    import cv2

    from occlusar.atomic import atomic_path
    from occlusar.metrics import edge_error_split, mask_iou

    frames = _video_frames(video, set(range(first, last + 1))) if overlay_dir else {}
    if overlay_dir:
        overlay_dir.mkdir(parents=True, exist_ok=True)
    totals = np.zeros(4, np.int64)
    for i in range(first, last + 1):
        p, t = _read(pred_dir, i), _read(true_dir, i)
        if p is None or t is None:
            print(f"frame {i}: no mask")
            continue
        line = (
            f"frame {i}: IoU {mask_iou(p, t):.4f}, {int((p & ~t).sum())} px shown where hidden, "
            f"{int((t & ~p).sum())} px hidden where shown"
        )
        if band_px is not None:
            s = edge_error_split(p, t, band_px)
            totals += [s["shown_near"], s["shown_far"], s["hidden_near"], s["hidden_far"]]
            line += (
                f"; within {band_px:g} px of the true edge / farther: shown {s['shown_near']} / "
                f"{s['shown_far']}, hidden {s['hidden_near']} / {s['hidden_far']}"
            )
        print(line)
        if overlay_dir:
            with atomic_path(overlay_dir / f"{i:06d}.png") as tmp:
                cv2.imwrite(str(tmp), overlay(frames.get(i), p, t, band_px or 2.0))
    if band_px is not None:
        print(
            f"frames {first}-{last}: within {band_px:g} px / farther: shown {totals[0]} / {totals[1]}, "
            f"hidden {totals[2]} / {totals[3]}"
        )


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.strip().splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    ap.add_argument("masks", type=Path)
    ap.add_argument("true_masks", type=Path)
    ap.add_argument("--frames", help="A-B: per-frame figures of frames A..B")
    ap.add_argument("--edge-band", type=float, help="split the wrong pixels at this distance (px) from the true edge")
    ap.add_argument("--overlay", type=Path, help="folder for PNG overlays of the --frames")
    ap.add_argument("--video", type=Path, help="the composited video, as the overlays' background")
    a = ap.parse_args(argv)
    if a.frames:
        first, last = (int(x) for x in (a.frames.split("-") * 2)[:2])
        per_frame(a.masks, a.true_masks, first, last, a.edge_band, a.overlay, a.video)
    s = occlusion_scores(a.masks, a.true_masks)
    if "error" in s:
        print(f"error: {s['error']}", file=sys.stderr)
        return 2
    print(
        f"{s['frames']} frames: pooled IoU {s['pooled_iou']:.4f}, boundary IoU {s['boundary_iou']:.4f}, "
        f"flicker {100 * s['flicker_rate']:.3f} % "
        f"(masks {a.masks} vs truth {a.true_masks})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
