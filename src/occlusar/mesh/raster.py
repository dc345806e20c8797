"""Triangle rasterisers on the CPU (numba): a camera's z-buffer of a mesh, and per-vertex values filled over
triangles in texture space.

Pixel convention: OpenCV's (array index), the centre of pixel (i, j) at x = i, y = j, as `DenseView.K_opencv`.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _triangle_box(xa, ya, xb, yb, xc, yc, width, height):
    """Twice the signed area of a projected triangle (the barycentric denominator) and the pixel-centre
    bounds x0, x1, y0, y1 of its box, clipped to a width x height image (empty when x0 > x1 or y0 > y1)."""
    den = (yb - yc) * (xa - xc) + (xc - xb) * (ya - yc)
    x0 = max(int(np.ceil(min(xa, xb, xc))), 0)
    x1 = min(int(np.floor(max(xa, xb, xc))), width - 1)
    y0 = max(int(np.ceil(min(ya, yb, yc))), 0)
    y1 = min(int(np.floor(max(ya, yb, yc))), height - 1)
    return den, x0, x1, y0, y1


@numba.njit(cache=True, nogil=True)
def _zbuffer(xy, z, faces, width, height, out):
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        za, zb, zc = z[a], z[b], z[c]
        if za <= 0.0 or zb <= 0.0 or zc <= 0.0:
            continue
        xa, ya, xb, yb, xc, yc = xy[a, 0], xy[a, 1], xy[b, 0], xy[b, 1], xy[c, 0], xy[c, 1]
        den, x0, x1, y0, y1 = _triangle_box(xa, ya, xb, yb, xc, yc, width, height)
        if abs(den) < 1e-12:
            continue
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                wa = ((yb - yc) * (x - xc) + (xc - xb) * (y - yc)) / den
                wb = ((yc - ya) * (x - xc) + (xa - xc) * (y - yc)) / den
                wc = 1.0 - wa - wb
                if wa < -1e-9 or wb < -1e-9 or wc < -1e-9:
                    continue
                # 1/z is affine in the image plane: perspective-correct depth
                d = 1.0 / (wa / za + wb / zb + wc / zc)
                if d < out[y, x]:
                    out[y, x] = d


def zbuffer(xy: np.ndarray, z: np.ndarray, faces: np.ndarray, width: int, height: int) -> np.ndarray:
    """Nearest depth per pixel of a mesh seen by one camera.

    xy : (N, 2) float64 vertex projections (OpenCV pixel convention); z : (N,) float64 camera-frame depth
    (along the optical axis; <= 0 behind the camera: faces touching it are skipped); faces : (F, 3) int.
    Returns (height, width) float32 depth, +inf where no face covers the pixel centre.
    """
    out = np.full((height, width), np.inf, np.float64)
    _zbuffer(
        np.ascontiguousarray(xy, np.float64),
        np.ascontiguousarray(z, np.float64),
        np.ascontiguousarray(faces, np.int64),
        int(width),
        int(height),
        out,
    )
    return out.astype(np.float32)


@numba.njit(cache=True, nogil=True)
def _fill(xy, faces, values, out, mask):
    h, w = mask.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        xa, ya, xb, yb, xc, yc = xy[a, 0], xy[a, 1], xy[b, 0], xy[b, 1], xy[c, 0], xy[c, 1]
        den, x0, x1, y0, y1 = _triangle_box(xa, ya, xb, yb, xc, yc, w, h)
        if abs(den) < 1e-12:
            continue
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                wa = ((yb - yc) * (x - xc) + (xc - xb) * (y - yc)) / den
                wb = ((yc - ya) * (x - xc) + (xa - xc) * (y - yc)) / den
                wc = 1.0 - wa - wb
                if wa < -1e-9 or wb < -1e-9 or wc < -1e-9:
                    continue
                for k in range(values.shape[1]):
                    out[y, x, k] = wa * values[a, k] + wb * values[b, k] + wc * values[c, k]
                mask[y, x] = 1


def fill_triangles(xy: np.ndarray, faces: np.ndarray, values: np.ndarray, out: np.ndarray, mask: np.ndarray) -> None:
    """Write per-vertex `values`, interpolated linearly, into the texels each triangle covers.

    xy : (N, 2) float64 texel coordinates (texel centres at integers); faces : (F, 3) int; values : (N, C)
    float32; out : (H, W, C) float32 and mask : (H, W) uint8, written in place (mask = 1 where covered).
    """
    _fill(
        np.ascontiguousarray(xy, np.float64),
        np.ascontiguousarray(faces, np.int64),
        np.ascontiguousarray(values, np.float32),
        out,
        mask,
    )


@numba.njit(cache=True, nogil=True)
def _grow(values, mask, steps):
    h, w = mask.shape
    for _ in range(steps):
        new = mask.copy()
        for y in range(h):
            for x in range(w):
                if mask[y, x]:
                    continue
                n = 0
                for yy in range(max(0, y - 1), min(h, y + 2)):
                    for xx in range(max(0, x - 1), min(w, x + 2)):
                        if mask[yy, xx]:
                            if n == 0:
                                for k in range(values.shape[2]):
                                    values[y, x, k] = 0.0
                            for k in range(values.shape[2]):
                                values[y, x, k] += values[yy, xx, k]
                            n += 1
                if n:
                    for k in range(values.shape[2]):
                        values[y, x, k] /= n
                    new[y, x] = 1
        mask[:] = new


def grow(values: np.ndarray, mask: np.ndarray, steps: int) -> None:
    """Spread values (H, W, C) float32 from covered texels (mask (H, W) uint8 = 1) into uncovered neighbours,
    one texel ring per step (the mean of the covered 3x3 neighbours), in place; mask grows with them."""
    _grow(values, mask, int(steps))


def bilinear_rgb(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (M, C) float32 of image (H, W, C) at pixels xy (M, 2) (OpenCV convention), clamped."""
    h, w = img.shape[:2]
    x = np.clip(xy[:, 0], 0, w - 1.001)
    y = np.clip(xy[:, 1], 0, h - 1.001)
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    fx, fy = (x - x0)[:, None].astype(np.float32), (y - y0)[:, None].astype(np.float32)
    a, b = img[y0, x0].astype(np.float32), img[y0, x0 + 1].astype(np.float32)
    c, d = img[y0 + 1, x0].astype(np.float32), img[y0 + 1, x0 + 1].astype(np.float32)
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


@numba.njit(cache=True, nogil=True)
def _face_tests(
    xy, z, xy_c, z_c, faces, normal, centroid, center, zb, s, width, height, min_cos, limit, inside, visible, li
):
    hs, ws = zb.shape
    for f in range(faces.shape[0]):
        ok = True
        for k in range(3):
            v = faces[f, k]
            if not (z[v] > 0 and xy[v, 0] >= 0 and xy[v, 0] <= width - 1 and xy[v, 1] >= 0 and xy[v, 1] <= height - 1):
                ok = False
        if not ok:
            continue
        rx, ry, rz = centroid[f, 0] - center[0], centroid[f, 1] - center[1], centroid[f, 2] - center[2]
        cos = abs(rx * normal[f, 0] + ry * normal[f, 1] + rz * normal[f, 2]) / (
            np.sqrt(rx * rx + ry * ry + rz * rz) + 1e-30
        )
        if cos <= min_cos:
            continue
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        area = 0.5 * abs((xy[b, 0] - xy[a, 0]) * (xy[c, 1] - xy[a, 1]) - (xy[b, 1] - xy[a, 1]) * (xy[c, 0] - xy[a, 0]))
        inside[f, li] = area
        seen = True
        for k in range(4):
            if k < 3:
                px, py, d = xy[faces[f, k], 0], xy[faces[f, k], 1], z[faces[f, k]]
            else:
                px, py, d = xy_c[f, 0], xy_c[f, 1], z_c[f]
            # pixel centres of the smaller z-buffer: (x + 0.5) s - 0.5
            i = min(max(int(np.rint((px + 0.5) * s - 0.5)), 0), ws - 1)
            j = min(max(int(np.rint((py + 0.5) * s - 0.5)), 0), hs - 1)
            if d > zb[j, i] * limit:
                seen = False
                break
        if seen:
            visible[f, li] = area


def face_tests(
    xy, z, xy_c, z_c, faces, normal, centroid, center, zb, s, width, height, min_cos, limit, inside, visible, li
) -> None:
    """Per face of one view (column li of inside/visible (F, L) float32, written in place): its projected area
    where it lies in the image, in front and not grazing (inside), and where its corners and centroid also pass
    the depth test against z-buffer zb (rendered at scale s of the view) (visible). See
    `view_selection.face_view_areas`."""
    _face_tests(
        xy,
        z,
        xy_c,
        z_c,
        faces,
        normal,
        centroid,
        np.asarray(center, np.float64),
        zb,
        float(s),
        int(width),
        int(height),
        float(min_cos),
        float(limit),
        inside,
        visible,
        int(li),
    )


@numba.njit(cache=True, nogil=True)
def _drop_outliers(visible, colours, threshold):
    F, L = visible.shape
    buf = np.empty(L, np.float32)
    med = np.empty(3, np.float32)
    for f in range(F):
        n = 0
        for l in range(L):
            if visible[f, l] > 0:
                n += 1
        if n < 3:
            continue
        for k in range(3):
            m = 0
            for l in range(L):
                if visible[f, l] > 0:
                    buf[m] = colours[f, l, k]
                    m += 1
            srt = np.sort(buf[:m])
            med[k] = 0.5 * (srt[(m - 1) // 2] + srt[m // 2])
        for l in range(L):
            if visible[f, l] > 0:
                d = 0.0
                for k in range(3):
                    e = colours[f, l, k] - med[k]
                    d += e * e
                if d > threshold * threshold:
                    visible[f, l] = 0.0


def drop_outliers(visible: np.ndarray, colours: np.ndarray, threshold: float) -> None:
    """Zero visible (F, L) float32 in place where a view's colour colours (F, L, 3) float32 of a face lies
    farther than threshold (RGB distance) from the per-channel median of the views that see it (>= 3)."""
    _drop_outliers(visible, colours, float(threshold))


@numba.njit(cache=True, nogil=True)
def _potts_step(cost, labels, nb_start, nb, smoothness, move, out):
    F, L = cost.shape
    row = np.empty(L, np.float32)
    for f in range(F):
        out[f] = labels[f]
        if not move[f] or labels[f] < 0:
            continue
        for l in range(L):
            row[l] = cost[f, l]
        for e in range(nb_start[f], nb_start[f + 1]):
            ln = labels[nb[e]]
            if ln >= 0:
                row[ln] -= smoothness
        best, arg = np.inf, labels[f]
        for l in range(L):
            if row[l] < best:
                best, arg = row[l], l
        out[f] = arg


def potts_step(cost, labels, nb_start, nb, smoothness, move) -> np.ndarray:
    """One synchronous move of iterated conditional modes for a Potts model: faces with move[f] take the
    label minimising cost[f, l] - smoothness x (neighbours with label l) (i.e. data + smoothness x
    neighbours with another label, up to a constant). cost : (F, L) float32 (inf = not allowed); labels :
    (F,) int64 (-1 kept); neighbours of f: nb[nb_start[f]:nb_start[f + 1]]. Returns the new labels."""
    out = np.empty_like(labels)
    _potts_step(cost, labels, nb_start, nb, np.float32(smoothness), move, out)
    return out
