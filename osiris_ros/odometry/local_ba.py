"""Sliding-window local bundle adjustment over the last keyframes (ORB-SLAM2's local BA, Mur-Artal &
Tardós 2017; Triggs et al. 2000) against the slow drift of frame-to-map tracking.

The window holds the last `window_keyframes` keyframes with their observations (map point id,
left pixel, octave scale and, for stereo-matched keypoints, the right image column). The oldest
keyframe is fixed (the gauge); the other poses and every map point seen by at least two keyframes
of the window are refined by minimising the robust (Huber) reprojection error, left (u, v) and
right (u_r) for stereo observations, each divided by its octave's pixel scale, by Levenberg-
Marquardt with iteratively reweighted Huber weights on the sparse normal equations: each residual
depends on one pose and one point, so the points are eliminated by the Schur complement (3x3 blocks)
and only the 6(K-1) pose unknowns are solved densely (Triggs et al., section 6). (scipy's
least_squares with a sparse Jacobian and LSMR steps converged ~10x slower on these problems.)
Optional planar-motion prior for ground robots: the base's roll, pitch and height stay those of
the window's fixed keyframe within `planar_sigma_deg` / `planar_sigma_m`.
Gravity prior (with an IMU, gravity.py): each keyframe's up direction in its camera frame,
R_cw up_w, stays the accelerometer's within that measurement's sigma, Huber-robust at
`huber_sigmas` (a gravity-direction factor as in visual-inertial estimators: OKVIS, Leutenegger et
al. 2015; VINS-Mono's gravity alignment, Qin et al. 2018), so roll and pitch no longer drift. Gravity
makes roll and pitch observable, so the gauge is then only the oldest keyframe's position and yaw
(held by a stiff anchor): its roll and pitch are free too, and the whole window tilts back to
gravity instead of only the newer keyframes bending away from a drifted oldest one.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from osiris_ros.settings import setting

from .stereo import StereoCamera
from .tracking import LocalMap, skew


@dataclass
class BAConfig:
    enabled: bool = setting(True, "run the local bundle adjustment at each keyframe")
    window_keyframes: int = setting(5, "keyframes of the sliding window (the oldest is fixed)", lo=2)
    max_evaluations: int = setting(5, "Levenberg-Marquardt iterations per run", lo=1)
    huber_px: float = setting(2.0, "px; Huber threshold of the reprojection error", lo=0, lo_open=True)
    planar_prior: bool = setting(False, "ground robot: keep the base's roll, pitch and height (weak prior)")
    planar_sigma_deg: float = setting(2.0, "deg; roll/pitch tolerance of that prior", lo=0, lo_open=True)
    planar_sigma_m: float = setting(0.05, "m; height tolerance of the planar prior", lo=0, lo_open=True)


@dataclass
class KeyframeObservations:
    kf_id: int
    T_cw: np.ndarray  # world -> camera
    ids: np.ndarray  # (N,) map point ids
    xy: np.ndarray  # (N, 2) left pixels
    sigma: np.ndarray  # (N,) px, octave scale
    u_right: np.ndarray  # (N,) right image column, NaN without a stereo match
    up: np.ndarray | None = None  # (3,) measured up (against gravity) in this camera frame (IMU)
    up_sigma: float = 0.0  # rad, its standard deviation


def _sum_by(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sums of ``values`` (N, ...) per ``index`` (N,) in 0..n-1: (n, ...) (one bincount, not np.add.at)."""
    per = int(np.prod(values.shape[1:]))
    flat = (index[:, None] * per + np.arange(per)).ravel()
    return np.bincount(flat, weights=values.reshape(-1), minlength=n * per).reshape((n, *values.shape[1:]))


def _exp_se3(d: np.ndarray) -> np.ndarray:
    """(K, 4, 4) transforms of increments d = (rotation vector, translation), applied on the left."""
    out = np.tile(np.eye(4), (len(d), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(d[:, :3]).as_matrix()
    out[:, :3, 3] = d[:, 3:]
    return out


def T_cb_inv_base(T_cw0: np.ndarray, T_cb: np.ndarray) -> np.ndarray:  # noqa: N802
    """Inverse of the fixed keyframe's base pose in the VO world (the planar prior's reference)."""
    return np.linalg.inv(np.linalg.inv(T_cw0) @ T_cb)


def planar_residual(T_cw: np.ndarray, T_cb: np.ndarray, B0_inv: np.ndarray, c: BAConfig) -> np.ndarray:  # noqa: N803
    """Roll/pitch (base z axis off the reference vertical) and height of a keyframe's base, over sigma."""
    B = B0_inv @ np.linalg.inv(T_cw) @ T_cb
    return np.r_[B[:2, 2] / np.radians(c.planar_sigma_deg), B[2, 3] / c.planar_sigma_m]


#: the oldest keyframe's anchor when gravity sets roll and pitch: its camera centre (m) and yaw (rad)
ANCHOR_SIGMA_M, ANCHOR_SIGMA_RAD = 1e-4, 1e-5


def anchor_residual(T_cw: np.ndarray, T0_cw: np.ndarray, up_world: np.ndarray) -> np.ndarray:  # noqa: N803
    """The oldest keyframe's camera centre and yaw about up_world against where it was, over sigma:
    the gauge (translation, yaw) when its roll and pitch are left to the gravity prior."""
    R, R0 = T_cw[:3, :3], T0_cw[:3, :3]
    c, c0 = -R.T @ T_cw[:3, 3], -R0.T @ T0_cw[:3, 3]
    M = R.T @ R0  # the world-frame rotation change: its (small) rotation vector from the skew part
    yaw = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) @ up_world
    return np.r_[(c - c0) / ANCHOR_SIGMA_M, yaw / ANCHOR_SIGMA_RAD]


def anchor_jacobian(T_cw: np.ndarray, T0_cw: np.ndarray, up_world: np.ndarray) -> tuple:  # noqa: N803
    """(residual, 4x6 numeric Jacobian wrt the left pose increment) of :func:`anchor_residual`."""
    r0 = anchor_residual(T_cw, T0_cw, up_world)
    J = np.zeros((4, 6))
    for j in range(6):
        d = np.zeros((1, 6))
        d[0, j] = 1e-7
        J[:, j] = (anchor_residual(_exp_se3(d)[0] @ T_cw, T0_cw, up_world) - r0) / 1e-7
    return r0, J


def gravity_terms(T: np.ndarray, kfs: list, up_world: np.ndarray, huber: float, first: int = 1) -> list:  # noqa: N803
    """(keyframe, residual, 3x6 Jacobian wrt the left pose increment, Huber IRLS weight, Huber cost) of
    the gravity prior of each free keyframe (from `first`) with an up measurement:
    r = (R_cw up_w - up) / sigma."""
    out = []
    for k in range(first, len(T)):
        o = kfs[k]
        if o.up is None or o.up_sigma <= 0:
            continue
        p = T[k, :3, :3] @ up_world
        r = (p - o.up) / o.up_sigma
        J = np.zeros((3, 6))
        J[:, :3] = -skew(p[None])[0] / o.up_sigma  # d(exp(d) R up_w) = d x (R up_w)
        e = float(np.linalg.norm(r))
        w = 1.0 if e <= huber else huber / e
        out.append((k, r, J, w, e**2 if e <= huber else 2 * huber * e - huber**2))
    return out


def planar_jacobians(T: np.ndarray, T_cb: np.ndarray, B0_inv: np.ndarray, c: BAConfig) -> list:  # noqa: N803
    """(residual, 3x6 numeric Jacobian wrt the left pose increment) of keyframes 1.. of the window."""
    out = []
    for k in range(1, len(T)):
        r0 = planar_residual(T[k], T_cb, B0_inv, c)
        J = np.zeros((3, 6))
        for j in range(6):
            d = np.zeros((1, 6))
            d[0, j] = 1e-6
            J[:, j] = (planar_residual(_exp_se3(d)[0] @ T[k], T_cb, B0_inv, c) - r0) / 1e-6
        out.append((r0, J))
    return out


class LocalBundleAdjuster:
    """Keeps the window of keyframe observations and refines it in place (poses and map points)."""

    def __init__(self, cam: StereoCamera, cfg: BAConfig | None = None):
        self.cam = cam
        self.cfg = cfg or BAConfig()
        self.window: deque[KeyframeObservations] = deque(maxlen=self.cfg.window_keyframes)
        self.last_cost: tuple[float, float] | None = None  # (initial, final) squared error of the last run
        self.runs = 0
        self.cpu_seconds = 0.0  # thread CPU time spent in optimise (for benchmarks)

    def reset(self) -> None:
        self.window.clear()

    def add(self, obs: KeyframeObservations) -> None:
        self.window.append(obs)

    def optimise(self, local_map: LocalMap, T_base_cam: np.ndarray | None = None,
                 up_world: np.ndarray | None = None, huber_sigmas: float = 2.0) -> bool:
        """Refine the window's free poses and its multiply-seen map points (updated in place).

        `up_world`: the up direction in the VO world (IMU); with it, keyframes that carry an up
        measurement get the gravity prior (Huber at `huber_sigmas`)."""
        t0 = time.thread_time()
        try:
            return self._optimise(local_map, T_base_cam, up_world, huber_sigmas)
        finally:
            self.cpu_seconds += time.thread_time() - t0

    def _optimise(self, local_map: LocalMap, T_base_cam: np.ndarray | None, up_world: np.ndarray | None,
                  huber_sigmas: float) -> bool:
        c, cam = self.cfg, self.cam
        kfs = list(self.window)
        if not c.enabled or len(kfs) < 3:
            return False
        kf = np.concatenate([np.full(len(o.ids), k) for k, o in enumerate(kfs)])
        ids = np.concatenate([o.ids for o in kfs])
        xy = np.concatenate([o.xy for o in kfs])
        sigma = np.concatenate([o.sigma for o in kfs])
        ur = np.concatenate([o.u_right for o in kfs])
        midx = local_map.index_of(ids)
        uniq, inv = np.unique(ids, return_inverse=True)
        n_kf = np.zeros(len(uniq), np.int64)
        np.add.at(n_kf, inv, 1)
        use = (midx >= 0) & (n_kf[inv] >= 2)
        if use.sum() < 30:
            return False
        single = (midx >= 0) & (n_kf[inv] == 1)  # points only one keyframe of the window sees
        single_kf, single_idx = kf[single], midx[single]
        kf, ids, xy, sigma, ur, midx = kf[use], ids[use], xy[use], sigma[use], ur[use], midx[use]
        pts_idx, pt = np.unique(midx, return_inverse=True)
        X = local_map.points[pts_idx].copy()
        K, P, n = len(kfs), len(pts_idx), len(kf)
        T = np.stack([o.T_cw for o in kfs])
        stereo = np.isfinite(ur)
        obs = np.column_stack([xy, np.where(stereo, ur, 0.0)])
        isg = 1.0 / sigma
        # with gravity the oldest keyframe is free too, anchored in position and yaw only
        g0 = 0 if up_world is not None and any(o.up is not None for o in kfs) else 1
        free = kf >= g0
        kf_free, pt_free = kf[free], pt[free]
        bf = cam.fx * cam.baseline
        T_cb = np.linalg.inv(T_base_cam) if c.planar_prior and T_base_cam is not None else None
        B0_inv = None if T_cb is None else T_cb_inv_base(T[0], T_cb)

        def project(T, X):
            pc = np.einsum("nij,nj->ni", T[kf, :3, :3], X[pt]) + T[kf, :3, 3]
            z = np.maximum(pc[:, 2], 1e-3)
            u = cam.fx * pc[:, 0] / z + cam.cx
            v = cam.fy * pc[:, 1] / z + cam.cy
            r = np.column_stack([u, v, u - bf / z + cam.doffs]) - obs
            r[~stereo, 2] = 0.0
            return pc, z, r * isg[:, None]

        T0_start = kfs[0].T_cw.copy()

        def gravity(T):
            """The gravity terms and the oldest keyframe's anchor residual (None when it is fixed)."""
            if up_world is None:
                return [], None
            anchor = anchor_residual(T[0], T0_start, up_world) if g0 == 0 else None
            return gravity_terms(T, kfs, up_world, huber_sigmas, g0), anchor

        def robust_cost(r, priors, grav):
            terms, anchor = grav
            e = np.linalg.norm(r, axis=1)
            h = c.huber_px
            reprojection = float(np.sum(np.where(e <= h, e**2, 2 * h * e - h**2)))
            gravity_cost = sum(g[4] for g in terms) + (0.0 if anchor is None else float(anchor @ anchor))
            return reprojection + sum(float(p @ p) for p in priors) + gravity_cost

        def prior_terms(T):
            if B0_inv is None:
                return []
            return [planar_residual(T[k], T_cb, B0_inv, c) for k in range(1, K)]

        pc, z, r = project(T, X)
        R_obs = T[kf, :3, :3]
        grav = gravity(T)
        cost0 = cost = robust_cost(r, prior_terms(T), grav)
        lam = 1e-3
        for _ in range(c.max_evaluations):
            # Jacobians at the current state: left-multiplied pose increment (rotation, translation).
            iz = 1.0 / z
            A = np.zeros((n, 3, 3))  # d(u, v, u_r)/d(camera point), over sigma
            A[:, 0, 0] = cam.fx * iz
            A[:, 0, 2] = -cam.fx * pc[:, 0] * iz**2
            A[:, 1, 1] = cam.fy * iz
            A[:, 1, 2] = -cam.fy * pc[:, 1] * iz**2
            A[:, 2] = A[:, 0]
            A[:, 2, 2] += bf * iz**2
            A[~stereo, 2] = 0.0
            A *= isg[:, None, None]
            Jx = A @ R_obs  # d(residual)/d(world point)
            Jp = np.concatenate([-(A @ skew(pc)), A], axis=2)  # d(residual)/d(pose increment)
            e = np.linalg.norm(r, axis=1)
            w = np.where(e <= c.huber_px, 1.0, c.huber_px / np.maximum(e, 1e-12))  # IRLS Huber weights
            # Normal equations, points eliminated by the Schur complement (block 3x3 per point).
            wJx, wr = w[:, None, None] * Jx, w[:, None] * r
            JxT, JpT = Jx.transpose(0, 2, 1), Jp.transpose(0, 2, 1)
            Hxx = _sum_by(pt, JxT @ wJx, P)
            gx = _sum_by(pt, np.einsum("nbi,nb->ni", Jx, wr), P)
            Hpp = _sum_by(kf, JpT @ (w[:, None, None] * Jp), K)
            gp = _sum_by(kf, np.einsum("nbi,nb->ni", Jp, wr), K)
            planar = planar_jacobians(T, T_cb, B0_inv, c) if B0_inv is not None else []
            for k, (rp, Jk) in enumerate(planar, 1):
                Hpp[k] += Jk.T @ Jk
                gp[k] += Jk.T @ rp
            for k, rg, Jg, wg, _ in grav[0]:  # IRLS Huber weights, like the reprojection terms
                Hpp[k] += wg * Jg.T @ Jg
                gp[k] += wg * Jg.T @ rg
            if grav[1] is not None:  # the oldest keyframe's anchor (position, yaw)
                ra, Ja = anchor_jacobian(T[0], T0_start, up_world)
                Hpp[0] += Ja.T @ Ja
                gp[0] += Ja.T @ ra
            Hxx_d = Hxx + lam * (np.einsum("pii->pi", Hxx)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
            Hinv = np.linalg.inv(Hxx_d)
            # pose-point blocks W = sum w Jp^T Jx, one per (point, free keyframe) seen, and W Hinv; laid
            # out (keyframe, 6, point, 3) so that the Schur complement sums over (point, 3) contiguously
            W_obs = JpT[free] @ wJx[free]
            B = np.zeros((K, 6, P, 3))
            B[kf_free, :, pt_free, :] = W_obs
            BH = np.zeros((K, 6, P, 3))
            BH[kf_free, :, pt_free, :] = W_obs @ Hinv[pt_free]
            m = 6 * (K - g0)  # the oldest keyframe is fixed (gauge) without gravity
            B2, BH2 = B[g0:].reshape(m, 3 * P), BH[g0:].reshape(m, 3 * P)
            Hpp, gp = Hpp[g0:], gp[g0:]
            # numpy's own loops, not BLAS: a threaded BLAS call spins its idle threads for far longer
            # than this product takes (~100 ms of CPU against ~3 ms on a loaded 2-core machine)
            S = -np.einsum("ij,kj->ik", BH2, B2)
            Hpp_d = Hpp + lam * np.einsum("kii->ki", Hpp)[:, :, None] * np.eye(6)
            for k in range(K - g0):
                S[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] += Hpp_d[k]
            bs = gp - np.einsum("ij,j->i", BH2, gx.ravel()).reshape(K - g0, 6)
            try:
                dp = np.linalg.solve(S + 1e-9 * np.eye(len(S)), -bs.ravel()).reshape(K - g0, 6)
            except np.linalg.LinAlgError:
                break
            dx = -np.einsum("pab,pb->pa", Hinv, gx + np.einsum("ij,i->j", B2, dp.ravel()).reshape(P, 3))
            T_new = T.copy()
            T_new[g0:] = np.einsum("kij,kjl->kil", _exp_se3(dp), T[g0:])
            X_new = X + dx
            pc_n, z_n, r_n = project(T_new, X_new)
            grav_n = gravity(T_new)
            cost_n = robust_cost(r_n, prior_terms(T_new), grav_n)
            if cost_n < cost:
                T, X, pc, z, r, cost, grav = T_new, X_new, pc_n, z_n, r_n, cost_n, grav_n
                R_obs = T[kf, :3, :3]
                lam = max(lam / 3.0, 1e-7)
                if np.abs(dp).max() < 1e-7:
                    break
            else:
                lam *= 5.0
        self.last_cost = (cost0, cost)
        if g0 == 0:  # the whole window may tilt: points seen by one keyframe only move with it
            for k in range(K):
                sel = single_idx[single_kf == k]
                if len(sel):
                    M = np.linalg.inv(T[k]) @ kfs[k].T_cw
                    local_map.points[sel] = local_map.points[sel] @ M[:3, :3].T + M[:3, 3]
        for k, o in enumerate(kfs):
            o.T_cw = T[k].copy()
        local_map.points[pts_idx] = X
        self.runs += 1
        return True
