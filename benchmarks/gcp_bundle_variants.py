"""Variants of the control-point bundle adjustment on MicMac's wall, in a bundle adjustment of its own.

    python benchmarks/gcp_micmac.py --work W          # builds W/ws (reconstruct --until sfm with the points)
    python benchmarks/gcp_bundle_variants.py W/ws '[{"nk": 2}, {"nk": 3}, {"gcp_w": 0.3}, {"pp_free": true}]'
    python benchmarks/gcp_bundle_variants.py W/ws --vce

The mapped model (W/ws/sparse) is put in the ground frame by the control points' similarity, then adjusted
by Levenberg-Marquardt with the points eliminated (Schur complement): poses, tie points, the focal length and
`nk` radial terms (k1 r^2 + k2 r^4 + ..., normalised coordinates) free, the principal point with `pp_free`,
the control points held at their positions with their measures weighted `gcp_w` (per pixel, against 1 for a
tie point), `loss` "huber" at `scale` px on the tie points, `gcp_loss` "huber" or "cauchy" at `gcp_scale` px
on the control measures. `shift_px`: [du, dv] added to every measure in the stored photo's pixels (a test of
the pixel convention: MicMac's origin at the top-left pixel's corner instead of its centre is [-0.5, -0.5]). `micmac_intr`: true holds MicMac's focal length,
principal point and 4-term polynomial; "pp" holds its principal point only. Each variant prints the focal
length (full-size px), the camera centres' distances from MicMac's (ground frame, no fit), the control
points' RMS residual in the fit and left out (each point adjusted without, then triangulated; `loo`:
false skips it). With {"nk": 2} it reproduces the alignment stage's pycolmap adjustment. `--vce`: the
weight from the two observation groups' variance components, re-estimated until it settles; {"vce": true}
runs a variant with that weight. `gcp_sigma` (ground units): the control points become parameters held by a
prior of that standard deviation per axis (MicMac's `Incertitude`), their measures tie observations weighted
`gcp_w`, against 1 px for a tie point; without it they are held fixed. {"vce3": true}: `gcp_w` and
`gcp_sigma` from three variance components (tie points, measures, the points' positions), 8 rounds.

`--json F` writes each variant's figures: the left-out residual of every point, the tie points' RMS and the
measures reprojected from the points' given positions (full-size pixels: median, per axis median / min /
max), the principal point's offset from the image centre, whether the radial profile rises to the corners,
and the centres' distances from MicMac's. `--blind` leaves the distances out of the printed line, so a
choice can be made on the other figures before they are seen.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from occlusar.bench.micmac import ground_centre_distances, read_micmac_cameras
from occlusar.sfm import colmap_adapter as colmap
from occlusar.sfm.align import split_similarity
from occlusar.sfm.frame_modes import gcp_inputs
from occlusar.sfm.gcp import fit_ground_control
from occlusar.workspace import Workspace

DATA = Path(__file__).resolve().parents[1] / "data" / "micmac_mur_saint_martin"


def load(ws: Path):
    """(points, working measures, MicMac cameras, the mapped model in the ground frame, used point names)."""
    cams = read_micmac_cameras(DATA / "micmac_orientation")
    points, working = gcp_inputs(Workspace(ws), str(DATA / "Ground-Pts3D.xml"), str(DATA / "GroundMeasure.xml"))
    working = {ph: {n: uv for n, uv in m.items() if n in points} for ph, m in working.items()}  # as the stage reads
    mapped = colmap.read_model(ws / "sparse", points=False)
    fit = fit_ground_control(points, working, mapped)
    tmp = tempfile.mkdtemp()
    s, R, t = split_similarity(fit.scene_from_sfm)
    colmap.transform_model(ws / "sparse", tmp, s, R, t)
    model = colmap.read_model(tmp)
    return points, working, cams, model, list(fit.used)


def project(intr, nk, rv, t, X, pp):
    """intr: [f, (cx, cy), k1..knk]; rv (N,3), t (N,3), X (N,3)."""
    Rm = Rotation.from_rotvec(rv)
    pc = Rm.apply(X) + t
    x = pc[:, :2] / pc[:, 2:3]
    f = intr[0]
    if pp is None:
        c, ks = intr[1:3], intr[3 : 3 + nk]
    else:
        c, ks = pp, intr[1 : 1 + nk]
    r2 = np.sum(x * x, 1)
    d = np.ones_like(r2)
    rp = np.ones_like(r2)
    for k in ks:
        rp = rp * r2
        d = d + k * rp
    return f * x * d[:, None] + c


class Problem:
    def __init__(
        self,
        model,
        points,
        working,
        used,
        nk=2,
        pp_free=False,
        gcp_w=1.0,
        loss="linear",
        scale=1.0,
        fixed=None,
        pp=None,
        gcp_loss="linear",
        gcp_scale=1.0,
        gcp_sigma=None,
    ):
        self.model, self.nk, self.pp_free, self.gcp_w = model, nk, pp_free, gcp_w
        self.loss, self.fscale = loss, scale
        self.gcp_loss, self.gcp_scale = gcp_loss, gcp_scale
        self.fixed = None if fixed is None else np.asarray(fixed, float)
        if pp is not None:
            pp_given = np.asarray(pp, float)
        cam = model.cameras[min(model.cameras)]
        p = cam.params
        self.f0 = p[0]
        self.pp0 = np.array(p[1:3]) if pp is None else pp_given
        ks = list(p[3:]) + [0.0] * 8
        self.k0 = np.array(ks[:nk])
        self.imgs = sorted(model.images.values(), key=lambda im: im.name)
        self.names = [im.name for im in self.imgs]
        pidx = model.point_index()
        obs_i, obs_p, obs_uv = [], [], []
        for i, im in enumerate(self.imgs):
            for kp, pid in zip(im.keypoints, im.point3D_ids):
                if pid >= 0:
                    obs_i.append(i)
                    obs_p.append(pidx[int(pid)])
                    obs_uv.append(kp)
        self.obs_i, self.obs_p, self.obs_uv = np.array(obs_i), np.array(obs_p), np.array(obs_uv)
        self.X0 = model.points_xyz.copy()
        g_i, g_X, g_uv = [], [], []
        for n in used:
            for i, nm in enumerate(self.names):
                if n in working.get(nm, {}):
                    g_i.append(i)
                    g_X.append(points[n])
                    g_uv.append(working[nm][n])
        self.g_i, self.g_X, self.g_uv = np.array(g_i, int), np.array(g_X).reshape(-1, 3), np.array(g_uv).reshape(-1, 2)
        # gcp_sigma: the control points are parameters held by a prior of that many ground units per axis
        # (their measures join the tie observations, weighted gcp_w); None: held fixed
        self.n_tie_pts = len(self.X0)
        self.is_g = np.zeros(len(self.obs_i), bool)
        self.prior_P = np.zeros((0, 3))
        self.prior_w = 0.0
        if gcp_sigma is not None:
            pid = {n: self.n_tie_pts + k for k, n in enumerate(used)}
            gp = np.array([pid[n] for n in used for nm in self.names if n in working.get(nm, {})], int)
            self.obs_i = np.concatenate([self.obs_i, self.g_i])
            self.obs_p = np.concatenate([self.obs_p, gp])
            self.obs_uv = np.concatenate([self.obs_uv, self.g_uv])
            self.is_g = np.concatenate([self.is_g, np.ones(len(gp), bool)])
            self.prior_P = np.array([points[n] for n in used], float)
            self.prior_w = 1.0 / float(gcp_sigma) ** 2
            self.X0 = np.concatenate([self.X0, self.prior_P])
            self.g_i, self.g_X, self.g_uv = np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 2))
        self.rv0 = np.array([Rotation.from_matrix(im.cam_from_world[:3, :3]).as_rotvec() for im in self.imgs])
        self.t0 = np.array([im.cam_from_world[:3, 3] for im in self.imgs])
        self.ni, self.np_ = len(self.imgs), len(self.X0)

    def intr0(self):
        if self.fixed is not None:
            return np.zeros(0)
        return np.concatenate([[self.f0], self.pp0 if self.pp_free else [], self.k0])

    def x0(self):
        return np.concatenate([self.intr0(), self.rv0.ravel(), self.t0.ravel(), self.X0.ravel()])

    def unpack(self, x):
        ni = len(self.intr0())
        intr = x[:ni] if self.fixed is None else self.fixed
        rv = x[ni : ni + 3 * self.ni].reshape(-1, 3)
        t = x[ni + 3 * self.ni : ni + 6 * self.ni].reshape(-1, 3)
        X = x[ni + 6 * self.ni :].reshape(-1, 3)
        return intr, rv, t, X

    def pp(self):
        return None if self.pp_free else self.pp0

    def _blocks(self, x):
        """residuals r (m,), camera Jacobian Jc (m, nc), point Jacobian Jp (m_tie_rows as (n_obs, 2, 3))."""
        intr, rv, t, X = self.unpack(x)
        ni = len(self.intr0())
        nc = ni + 6 * self.ni

        def proj_all(intr, rv, t, X):
            a = project(intr, self.nk, rv[self.obs_i], t[self.obs_i], X[self.obs_p], self.pp())
            b = project(intr, self.nk, rv[self.g_i], t[self.g_i], self.g_X, self.pp())
            return a, b

        a0, b0 = proj_all(intr, rv, t, X)
        no, ng = len(self.obs_i), len(self.g_i)
        Jc_t = np.zeros((no, 2, nc))
        Jc_g = np.zeros((ng, 2, nc))
        eps = 1e-7
        for k in range(ni):
            d = np.zeros(ni)
            h = eps * max(1.0, abs(intr[k]))
            d[k] = h
            a, b = proj_all(intr + np.pad(d, (0, len(intr) - ni)), rv, t, X)
            Jc_t[:, :, k] = (a - a0) / h
            Jc_g[:, :, k] = (b - b0) / h
        for k in range(6):
            h = 1e-7
            rv2, t2 = rv.copy(), t.copy()
            if k < 3:
                rv2[:, k] += h
            else:
                t2[:, k - 3] += h
            a, b = proj_all(intr, rv2, t2, X)
            da, db = (a - a0) / h, (b - b0) / h
            col_t = ni + (self.obs_i * 3 + k if k < 3 else 3 * self.ni + self.obs_i * 3 + (k - 3))
            col_g = ni + (self.g_i * 3 + k if k < 3 else 3 * self.ni + self.g_i * 3 + (k - 3))
            Jc_t[np.arange(no), :, col_t] = da
            Jc_g[np.arange(ng), :, col_g] = db
        Jp = np.zeros((no, 2, 3))
        for k in range(3):
            X2 = X.copy()
            X2[:, k] += 1e-6
            a = project(intr, self.nk, rv[self.obs_i], t[self.obs_i], X2[self.obs_p], self.pp())
            Jp[:, :, k] = (a - a0) / 1e-6
        rt = a0 - self.obs_uv
        rg = b0 - self.g_uv
        return rt, rg, Jc_t, Jc_g, Jp

    def _weights(self, rt, rg):
        wt = np.ones(len(rt))
        wg = np.full(len(rg), self.gcp_w)
        if self.loss == "huber":
            e = np.linalg.norm(rt, axis=1)
            wt = np.where(e > self.fscale, self.fscale / np.maximum(e, 1e-12), 1.0)
        wt[self.is_g] = self.gcp_w
        eg, sg = np.linalg.norm(rg, axis=1), self.gcp_scale
        if self.gcp_loss == "huber":
            wg = wg * np.where(eg > sg, sg / np.maximum(eg, 1e-12), 1.0)
        elif self.gcp_loss == "cauchy":
            wg = wg / (1 + (eg / sg) ** 2)
        return wt, wg

    def cost(self, x):
        intr, rv, t, X = self.unpack(x)
        rt = project(intr, self.nk, rv[self.obs_i], t[self.obs_i], X[self.obs_p], self.pp()) - self.obs_uv
        rg = project(intr, self.nk, rv[self.g_i], t[self.g_i], self.g_X, self.pp()) - self.g_uv
        e = np.linalg.norm(rt, axis=1)
        if self.loss == "huber":
            ct = np.where(e <= self.fscale, e**2, 2 * self.fscale * e - self.fscale**2)
        else:
            ct = e**2
        ct = ct[~self.is_g].sum() + self.gcp_w * (e[self.is_g] ** 2).sum()
        ct += self.prior_w * np.sum((X[self.n_tie_pts :] - self.prior_P) ** 2)
        eg, sg = np.linalg.norm(rg, axis=1), self.gcp_scale
        if self.gcp_loss == "huber":
            cg = np.where(eg <= sg, eg**2, 2 * sg * eg - sg**2).sum()
        elif self.gcp_loss == "cauchy":
            cg = (sg**2 * np.log1p((eg / sg) ** 2)).sum()
        else:
            cg = (eg**2).sum()
        return ct + self.gcp_w * cg

    def solve(self, iters=100):
        x = self.x0()
        lam = 1e-3
        ni = len(self.intr0())
        nc = ni + 6 * self.ni
        cost = self.cost(x)
        for _ in range(iters):
            rt, rg, Jc_t, Jc_g, Jp = self._blocks(x)
            wt, wg = self._weights(rt, rg)
            U = np.einsum("o,oai,oaj->ij", wt, Jc_t, Jc_t) + np.einsum("o,oai,oaj->ij", wg, Jc_g, Jc_g)
            gc = np.einsum("o,oai,oa->i", wt, Jc_t, rt) + np.einsum("o,oai,oa->i", wg, Jc_g, rg)
            Vo = np.einsum("o,oai,oaj->oij", wt, Jp, Jp)
            Wo = np.einsum("o,oai,oaj->oij", wt, Jc_t, Jp)
            go = np.einsum("o,oai,oa->oi", wt, Jp, rt)
            V = np.zeros((self.np_, 3, 3))
            W = np.zeros((self.np_, nc, 3))
            gp = np.zeros((self.np_, 3))
            np.add.at(V, self.obs_p, Vo)
            np.add.at(W, self.obs_p, Wo)
            np.add.at(gp, self.obs_p, go)
            if self.prior_w:
                k = self.n_tie_pts
                V[k:] += self.prior_w * np.eye(3)[None]
                gp[k:] += self.prior_w * (self.unpack(x)[3][k:] - self.prior_P)
            while True:
                Ud = U + lam * np.diag(np.diag(U))
                Vd = V + lam * np.einsum("pii->pi", V)[:, :, None] * np.eye(3)[None]
                Vinv = np.linalg.inv(Vd)
                WVi = np.einsum("pci,pij->pcj", W, Vinv)
                S = Ud - np.einsum("pcj,pdj->cd", WVi, W)
                rhs = -gc + np.einsum("pcj,pj->c", WVi, gp)
                dc = np.linalg.solve(S, rhs)
                dp = -np.einsum("pij,pj->pi", Vinv, gp + np.einsum("pci,c->pi", W, dc))
                xn = x + np.concatenate([dc, dp.ravel()])
                cn = self.cost(xn)
                if cn < cost:
                    lam = max(lam / 3, 1e-9)
                    break
                lam *= 4
                if lam > 1e8:
                    break
            if lam > 1e8:
                break
            rel = (cost - cn) / cost
            x, cost = xn, cn
            if rel < 1e-12:
                break
        self.x = x
        return cost

    def centres(self):
        intr, rv, t, X = self.unpack(self.x)
        R = Rotation.from_rotvec(rv).as_matrix()
        return {n: -R[i].T @ t[i] for i, n in enumerate(self.names)}

    def triangulate(self, name, working, points):
        intr, rv, t, X = self.unpack(self.x)
        obs = [(i, working[nm][name]) for i, nm in enumerate(self.names) if name in working.get(nm, {})]
        ii = np.array([o[0] for o in obs])
        uv = np.array([o[1] for o in obs])

        def f(P):
            return (project(intr, self.nk, rv[ii], t[ii], np.tile(P, (len(ii), 1)), self.pp()) - uv).ravel()

        return least_squares(f, points[name]).x


def shifted(working, model, shift_px):
    """Working measures with [du, dv] stored-photo pixels added (the wall's photos: EXIF orientation 8,
    1728x1152 stored, so a stored (du, dv) is (dv, -du) in the portrait working copy, times its scale)."""
    s = model.cameras[min(model.cameras)].width / 1152
    d = s * np.array([shift_px[1], -shift_px[0]], float)
    return {ph: {n: np.asarray(uv, float) + d for n, uv in m.items()} for ph, m in working.items()}


def vce3(pb):
    """Variance components of three groups after pb.solve() with control points held by a prior
    (gcp_sigma): (s2_tie px^2, s2_measures px^2, s2_positions ground units^2 per axis), each group's squared
    residuals over its redundancy (the hat matrix's share, with the points' and cameras' covariance)."""
    rt, _, Jc_t, _, Jp = pb._blocks(pb.x)
    ni = len(pb.intr0())
    nc = ni + 6 * pb.ni
    wt = np.where(pb.is_g, pb.gcp_w, 1.0)
    U = np.einsum("o,oai,oaj->ij", wt, Jc_t, Jc_t)
    V = np.zeros((pb.np_, 3, 3))
    W = np.zeros((pb.np_, nc, 3))
    np.add.at(V, pb.obs_p, np.einsum("o,oai,oaj->oij", wt, Jp, Jp))
    np.add.at(W, pb.obs_p, np.einsum("o,oai,oaj->oij", wt, Jc_t, Jp))
    k0 = pb.n_tie_pts
    V[k0:] += pb.prior_w * np.eye(3)[None]
    Vinv = np.linalg.inv(V)
    C = np.linalg.inv(U - np.einsum("pci,pij,pdj->cd", W, Vinv, W))
    red_g, red_x = 0.0, 0.0
    cov_pp, cov_cp = {}, {}
    for p in range(k0, pb.np_):
        WV = W[p] @ Vinv[p]
        cov_pp[p] = Vinv[p] + WV.T @ C @ WV
        cov_cp[p] = -C @ WV
        red_x += 3 - pb.prior_w * np.trace(cov_pp[p])
    for o in np.flatnonzero(pb.is_g):
        p, Jc, Jq = pb.obs_p[o], Jc_t[o], Jp[o]
        h = np.trace(Jc @ C @ Jc.T) + 2 * np.trace(Jc @ cov_cp[p] @ Jq.T) + np.trace(Jq @ cov_pp[p] @ Jq.T)
        red_g += 2 - pb.gcp_w * h
    red_t = 2 * len(rt) + 3 * (pb.np_ - k0) - nc - 3 * pb.np_ - red_g - red_x
    X = pb.unpack(pb.x)[3][k0:]
    s2t = float(np.sum(rt[~pb.is_g] ** 2) / red_t)
    s2g = float(np.sum(rt[pb.is_g] ** 2) / red_g)
    s2x = float(np.sum((X - pb.prior_P) ** 2) / red_x)
    return s2t, s2g, s2x, float(red_t), float(red_g), float(red_x)


def vce3_weights(model, points, working, used, rounds=8, **kw) -> tuple[float, float]:
    """(gcp_w, gcp_sigma) from three variance components (`vce3`), re-estimated `rounds` times."""
    w, sig = 1.0, 0.01
    for _ in range(rounds):
        pb = Problem(model, points, working, used, **{**kw, "gcp_w": w, "gcp_sigma": sig})
        pb.solve()
        s2t, s2g, s2x, rt, rg, rx = vce3(pb)
        print(
            f"  weight {w:.4f}, sigma {sig * 100:.3f} cm: tie points {np.sqrt(s2t):.3f} px, measures "
            f"{np.sqrt(s2g):.3f} px, positions {np.sqrt(s2x) * 100:.3f} cm per axis (redundancy {rt:.1f} / "
            f"{rg:.2f} / {rx:.2f})",
            flush=True,
        )
        w, sig = s2t / s2g, float(np.sqrt(s2x / s2t))
    return float(w), float(sig)


def vce_weight(model, points, working, used, rounds=6, **kw) -> float:
    """The control measures' weight from the two observation groups' variance components (`vce`), settled."""
    w = 1.0
    for _ in range(rounds):
        pb = Problem(model, points, working, used, **{**kw, "gcp_w": w})
        pb.solve()
        s2t, s2g, _, _ = vce(pb)
        w = s2t / s2g
    return float(w)


def _normal_blocks(pb):
    """After pb.solve(): the residuals (rt, rg), the control measures' camera Jacobian Jc_g, their weights (wt,
    wg), the number of intrinsics ni and of camera parameters nc, and the normal equations' blocks U (nc, nc)
    cameras, V (points, 3, 3) points (no prior), W (points, nc, 3)."""
    rt, rg, Jc_t, Jc_g, Jp = pb._blocks(pb.x)
    ni = len(pb.intr0())
    nc = ni + 6 * pb.ni
    wt, wg = pb._weights(rt, rg)
    U = np.einsum("o,oai,oaj->ij", wt, Jc_t, Jc_t) + np.einsum("o,oai,oaj->ij", wg, Jc_g, Jc_g)
    V = np.zeros((pb.np_, 3, 3))
    W = np.zeros((pb.np_, nc, 3))
    np.add.at(V, pb.obs_p, np.einsum("o,oai,oaj->oij", wt, Jp, Jp))
    np.add.at(W, pb.obs_p, np.einsum("o,oai,oaj->oij", wt, Jc_t, Jp))
    return rt, rg, Jc_g, wt, wg, ni, nc, U, V, W


def centre_sigma(pb) -> dict:
    """{photo: standard deviation (ground units, 3D: sqrt of the trace) of its camera centre} after
    pb.solve(), from the normal equations scaled by the a-posteriori unit variance. The control points'
    positions count as exact (or as their prior), so this is what the measures' noise alone leaves."""
    rt, rg, Jc_g, wt, wg, ni, nc, U, V, W = _normal_blocks(pb)
    V[pb.n_tie_pts :] += pb.prior_w * np.eye(3)[None]
    X = pb.unpack(pb.x)[3]
    ssr = float(np.sum(wt[:, None] * rt**2) + np.sum(wg[:, None] * rg**2))
    ssr += pb.prior_w * float(np.sum((X[pb.n_tie_pts :] - pb.prior_P) ** 2))
    n_obs = 2 * (len(rt) + len(rg)) + 3 * len(pb.prior_P)
    s2 = ssr / (n_obs - nc - 3 * pb.np_)
    C = s2 * np.linalg.inv(U - np.einsum("pci,pij,pdj->cd", W, np.linalg.inv(V), W))
    _, rv, t, _ = pb.unpack(pb.x)
    out = {}
    for i, name in enumerate(pb.names):
        idx = [ni + 3 * i + k for k in range(3)] + [ni + 3 * pb.ni + 3 * i + k for k in range(3)]

        def centre(q, i=i):
            return -Rotation.from_rotvec(q[:3]).as_matrix().T @ q[3:]

        q0 = np.concatenate([rv[i], t[i]])
        J = np.stack([(centre(q0 + 1e-7 * e) - centre(q0)) / 1e-7 for e in np.eye(6)], axis=1)
        out[name] = float(np.sqrt(np.trace(J @ C[np.ix_(idx, idx)] @ J.T)))
    return out


def physical(pb, scale) -> dict:
    """The intrinsics' physical sense: principal point offset from the image centre (fraction of each side),
    and whether the radial profile r (1 + k1 r^2 + ...) rises all the way to the image's corners."""
    intr = pb.unpack(pb.x)[0]
    cam = pb.model.cameras[min(pb.model.cameras)]
    pp = np.asarray(pb.pp() if pb.pp() is not None else intr[1:3], float)
    ks = intr[3 : 3 + pb.nk] if pb.pp() is None else intr[1 : 1 + pb.nk]
    size = np.array([cam.width, cam.height], float)
    corners = np.array([[0, 0], [cam.width, 0], [0, cam.height], [cam.width, cam.height]], float)
    r_max = float(np.max(np.linalg.norm(corners - pp, axis=1)) / intr[0])
    r = np.linspace(0, r_max, 400)
    prof = r * (1 + sum(k * r ** (2 * (i + 1)) for i, k in enumerate(ks)))
    return {
        "pp_offset_frac": ((pp - size / 2) / size).tolist(),
        "pp_full_px": (pp / scale).tolist(),
        "radial_monotone": bool(np.all(np.diff(prof) > 0)),
        "radial_at_corner_px": float((prof[-1] - r_max) * intr[0] / scale),
    }


def run(model, points, working, used, cams, loo=True, micmac_intr=False, shift_px=None, vce=False, vce3=False, **kw):
    """One variant's figures. Pixels in the stored photo's size (full size); lengths in ground units."""
    scale = model.cameras[min(model.cameras)].width / 1152
    if shift_px is not None:
        working = shifted(working, model, shift_px)
    if micmac_intr:
        kw = dict(kw)
        mm = micmac_working(cams, model)
        if micmac_intr == "pp":
            kw["pp"] = mm[1:3]
        else:
            kw["fixed"] = np.concatenate([mm[:1], mm[3:]])
            kw["pp"] = mm[1:3]
            kw["nk"] = 4
    if vce:
        kw = {**kw, "gcp_w": vce_weight(model, points, working, used, **kw)}
    if vce3:
        w, sig = vce3_weights(model, points, working, used, **kw)
        kw = {**kw, "gcp_w": w, "gcp_sigma": sig}
    pb = Problem(model, points, working, used, **kw)
    pb.solve()
    intr = pb.unpack(pb.x)[0]
    ce = ground_centre_distances(pb.centres(), {n: c.centre for n, c in cams.items()})
    res = {n: float(np.linalg.norm(pb.triangulate(n, working, points) - points[n])) for n in used}
    tie = pb._blocks(pb.x)[0][~pb.is_g]
    # the measures reprojected from the points' given positions by the adjusted cameras
    _, rv, t, _ = pb.unpack(pb.x)
    mi = [(i, n) for n in used for i, nm in enumerate(pb.names) if n in working.get(nm, {})]
    ii = np.array([i for i, _ in mi])
    d = (
        project(intr, pb.nk, rv[ii], t[ii], np.array([points[n] for _, n in mi]), pb.pp())
        - np.array([working[pb.names[i]][n] for i, n in mi])
    ) / scale
    out = {
        "config": {k: v for k, v in kw.items() if k not in ("fixed", "pp")},
        "focal": intr[0],
        "focal_full_px": float(intr[0] / scale),
        "intr": [float(v) for v in intr],
        "centres": ce,
        "residuals": res,
        "rms": float(np.sqrt(np.mean(np.square(list(res.values()))))),
        "tie_rms_px": float(np.sqrt(np.mean(np.sum(tie**2, 1)))),
        "tie_rms_full_px": float(np.sqrt(np.mean(np.sum(tie**2, 1))) / scale),
        "measures_full_px": {
            "median": float(np.median(np.linalg.norm(d, axis=1))),
            "rms": float(np.sqrt(np.mean(np.sum(d**2, 1)))),
            "axis_median": float(np.median(np.abs(d))),
            "axis_min": float(np.abs(d).min()),
            "axis_max": float(np.abs(d).max()),
        },
        "physical": physical(pb, scale),
        "centre_sigma": centre_sigma(pb),
    }
    if pb.prior_w:
        out["points_moved"] = {
            n: float(np.linalg.norm(pb.unpack(pb.x)[3][pb.n_tie_pts + k] - points[n])) for k, n in enumerate(used)
        }
    if loo:
        lo = {}
        for n in used:
            rest = [k for k in used if k != n]
            p2 = Problem(model, points, working, rest, **kw)
            p2.solve()
            lo[n] = float(np.linalg.norm(p2.triangulate(n, working, points) - points[n]))
        out["loo"] = lo
        out["loo_rms"] = float(np.sqrt(np.mean(np.square(list(lo.values())))))
    return out


def micmac_working(cams, model):
    """MicMac's intrinsics in working-copy pixels: [f, cx, cy, k1..k4] (normalised radial terms)."""
    from occlusar.sfm.gcp import working_pixels as wp

    c = cams[min(cams)]
    cam = model.cameras[min(model.cameras)]
    s = cam.width / 1152
    pp = wp(np.array([c.pp]), (1728, 1152), 8, (cam.width, cam.height))[0]
    ks = [k * c.focal ** (2 * (i + 1)) for i, k in enumerate(c.radial)]
    return np.array([c.focal * s, pp[0], pp[1], *ks])


def vce(pb):
    """Variance components of tie and control observations after pb.solve(): (s2_tie, s2_gcp, red_tie, red_gcp)."""
    rt, rg, Jc_g, wt, wg, ni, nc, U, V, W = _normal_blocks(pb)
    Vinv = np.linalg.inv(V)
    S = U - np.einsum("pci,pij,pdj->cd", W, Vinv, W)
    C = np.linalg.inv(S)
    hg = wg[:, None] * np.einsum("oai,ij,oaj->oa", Jc_g, C, Jc_g)
    red_g = float(np.sum(1 - hg))
    n_t = 2 * len(rt)
    n_par = nc + 3 * pb.np_
    red_t = n_t + 2 * len(rg) - n_par - red_g
    s2t = float(np.sum(wt[:, None] * rt**2) / red_t)
    s2g = float(np.sum(rg**2) / red_g)
    return s2t, s2g, red_t, red_g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ws", type=Path)
    ap.add_argument("configs", nargs="?", default='[{"nk": 2}]')
    ap.add_argument("--vce", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="write every variant's figures here")
    ap.add_argument("--blind", action="store_true", help="print no distance to MicMac's centres (JSON keeps them)")
    a = ap.parse_args()
    points, working, cams, model, used = load(a.ws)
    scale = model.cameras[min(model.cameras)].width / 1152  # portrait working copies of 1728x1152 photos
    if a.vce:
        w = 1.0
        for _ in range(6):
            pb = Problem(model, points, working, used, nk=2, gcp_w=w)
            pb.solve()
            s2t, s2g, _, _ = vce(pb)
            ce = ground_centre_distances(pb.centres(), {n: c.centre for n, c in cams.items()})
            print(
                f"weight {w:.4f}: tie points {np.sqrt(s2t):.3f} px, control measures {np.sqrt(s2g):.3f} px per axis; "
                f"focal {pb.unpack(pb.x)[0][0] / scale:.1f} px, centres "
                f"{' '.join(f'{v * 100:.2f}' for v in ce.values())} cm",
                flush=True,
            )
            w = s2t / s2g
        return
    outs = []
    for kw in json.loads(a.configs):
        o = run(model, points, working, used, cams, **kw)
        outs.append({"variant": kw, **o})
        if a.json:
            a.json.write_text(json.dumps(outs, indent=1))
        c = list(o["centres"].values())
        centres = f"centres {min(c) * 100:.2f}-{max(c) * 100:.2f} cm [{' '.join(f'{v * 100:.2f}' for v in c)}], "
        print(
            json.dumps(kw),
            f"focal {o['focal'] / scale:.1f} px, {'' if a.blind else centres}"
            f"control points RMS {o['rms'] * 100:.3f} cm in the fit, "
            f"{o.get('loo_rms', float('nan')) * 100:.3f} cm left out; tie points {o['tie_rms_full_px']:.3f} px; "
            f"measures median {o['measures_full_px']['median']:.3f} px; centres' standard deviation "
            f"{' '.join(f'{v * 100:.2f}' for v in o['centre_sigma'].values())} cm; "
            f"intrinsics {np.round(o['intr'][1:], 4).tolist()}",
            flush=True,
        )


if __name__ == "__main__":
    main()
