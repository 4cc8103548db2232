"""Frame-to-local-map tracking: projection-guided matching, PnP RANSAC, Levenberg-Marquardt.

The local map holds the stereo-triangulated points of the most recent keyframes (a
point stays while some recent keyframe re-observed it). A frame is tracked by
projecting the local map with a constant-velocity prediction, matching ORB
descriptors inside a search radius (ratio test, one map point per keypoint), and
solving the pose with EPnP-RANSAC (Lepetit et al. 2009) followed by a non-linear
least-squares refinement of the reprojection error (cv2.solvePnPRefineLM), then a
second, tighter projection pass with the refined pose (ORB-SLAM's "track local map").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from osiris_ros.settings import setting

from .features import Features
from .stereo import NO_CANDIDATE, StereoCamera, hamming


@dataclass
class TrackingConfig:
    search_radius_px: float = setting(20.0, "px; projection-guided search radius", lo=0, lo_open=True)
    refine_radius_px: float = setting(5.0, "px; search radius of the pass with the estimated pose", lo=0)
    max_candidates: int = setting(8, "nearest keypoints examined per projected map point", lo=1)
    max_hamming: int = setting(64, "ORB descriptor distance accepted (of 256 bits)", lo=0, hi=256)
    ratio: float = setting(0.9, "Lowe ratio between the two best candidates", lo=0, lo_open=True, hi=1)
    reproj_px: float = setting(2.0, "px; inlier reprojection error at octave 0", lo=0, lo_open=True)
    ransac_iterations: int = setting(100, "PnP RANSAC iterations", lo=1)
    min_inliers: int = setting(25, "fewer PnP inliers = tracking lost", lo=3)
    min_matches_guided: int = setting(40, "below it the guided search falls back to global matching", lo=0)


def best_two_rows(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of a (N, k) distance table: column of the smallest (the first of equal ones), that
    distance and the second smallest (ties count twice; one column: the second is NO_CANDIDATE)."""
    n, k = dist.shape
    col = np.argmin(dist, axis=1) if k else np.zeros(n, np.int64)
    best = dist[np.arange(n), col] if k else np.full(n, NO_CANDIDATE, np.int64)
    second = np.partition(dist, 1, axis=1)[:, 1] if k > 1 else np.full(n, NO_CANDIDATE, np.int64)
    return col, best, second


def _first_of_groups(keys: np.ndarray, dist: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Of the `candidates` positions, those holding the smallest `dist` of their key."""
    order = candidates[np.lexsort((dist[candidates], keys[candidates]))]
    k = keys[order]
    first = np.r_[True, k[1:] != k[:-1]] if len(order) else np.zeros(0, bool)
    return np.sort(order[first])


def one_to_one(a: np.ndarray, b: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Positions of the pairs (a[i], b[i]) kept so that every a and every b appears at most once:
    the closest pair of each b, then, among those, the closest pair of each a."""
    pos = _first_of_groups(np.asarray(b), np.asarray(dist), np.arange(len(a)))
    return _first_of_groups(np.asarray(a), np.asarray(dist), pos)


def se3_to_rt(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    return rvec, T[:3, 3].reshape(3, 1).copy()


def rt_to_se3(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = np.ravel(tvec)
    return T


def transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def reprojection_errors(cam: StereoCamera, T_cw: np.ndarray, pts_w: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Reprojection error (px) of each world point against its pixel; inf behind the camera."""
    pc = transform(T_cw, pts_w)
    err = np.full(len(pc), np.inf)
    front = pc[:, 2] > 0.1
    err[front] = np.linalg.norm(cam.project(pc[front]) - xy[front], axis=1)
    return err


def invert(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def skew(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices [q]x of (N, 3) vectors."""
    S = np.zeros((len(q), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -q[:, 2], q[:, 1], -q[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = q[:, 2], -q[:, 1], q[:, 0]
    return S


def _se3_v(w: np.ndarray) -> np.ndarray:
    """SE(3)'s left Jacobian V(w) of a rotation vector: exp((w, v)) has translation V(w) v."""
    th = float(np.linalg.norm(w))
    K = skew(w[None])[0]
    if th < 1e-9:
        return np.eye(3) + 0.5 * K
    return np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)


def se3_power(T: np.ndarray, a: float) -> np.ndarray:
    """T^a for a rigid transform: the same screw motion (constant twist) carried on for a times as long."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    v = np.linalg.solve(_se3_v(w), T[:3, 3])
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(a * w).as_matrix()
    out[:3, 3] = _se3_v(a * w) @ (a * v)
    return out


class LocalMap:
    """Map points (world frame) with descriptors, persistent ids (increasing, never reused) and the
    id of the last keyframe that saw them."""

    def __init__(self, max_keyframes: int):
        self.max_keyframes = max_keyframes
        self.next_id = 0
        self.reset()

    def __len__(self) -> int:
        return len(self.points)

    def reset(self) -> None:
        self.points = np.zeros((0, 3))
        self.desc = np.zeros((0, 32), np.uint8)
        self.last_kf = np.zeros(0, np.int64)
        self.ids = np.zeros(0, np.int64)

    def add(self, points: np.ndarray, desc: np.ndarray, kf_id: int) -> np.ndarray:
        """Append points; returns their ids."""
        new_ids = np.arange(self.next_id, self.next_id + len(points), dtype=np.int64)
        self.next_id += len(points)
        self.points = np.vstack([self.points, points])
        self.desc = np.vstack([self.desc, desc])
        self.last_kf = np.r_[self.last_kf, np.full(len(points), kf_id, np.int64)]
        self.ids = np.r_[self.ids, new_ids]
        return new_ids

    def index_of(self, ids: np.ndarray) -> np.ndarray:
        """Current indices of point ids (-1 for pruned ones); ids stay sorted, so a binary search."""
        pos = np.searchsorted(self.ids, ids)
        pos = np.minimum(pos, max(len(self.ids) - 1, 0))
        found = (len(self.ids) > 0) & (self.ids[pos] == ids) if len(self.ids) else np.zeros(len(ids), bool)
        return np.where(found, pos, -1)

    def touch(self, idx: np.ndarray, kf_id: int) -> None:
        """Points re-observed by keyframe kf_id stay in the local map."""
        self.last_kf[idx] = kf_id

    def prune(self, kf_id: int) -> None:
        keep = self.last_kf > kf_id - self.max_keyframes
        self.points, self.desc, self.last_kf = self.points[keep], self.desc[keep], self.last_kf[keep]
        self.ids = self.ids[keep]


@dataclass
class TrackResult:
    ok: bool
    T_wc: np.ndarray  # camera -> world pose
    map_idx: np.ndarray  # inlier map points
    feat_idx: np.ndarray  # their keypoints in the frame
    n_matches: int  # matches before outlier rejection
    guided: bool  # False when the global (unguided) fallback was needed


class Tracker:
    """Estimates the pose of a frame against the local map."""

    def __init__(self, cam: StereoCamera, cfg: TrackingConfig | None = None, scale_factor: float = 1.2):
        self.cam = cam
        self.cfg = cfg or TrackingConfig()
        self.scale_factor = scale_factor
        self.K = cam.K
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)

    def track(
        self,
        feats: Features,
        local_map: LocalMap,
        T_wc_pred: np.ndarray,
        fallback_pred: Callable[[], np.ndarray | None] | None = None,
    ) -> TrackResult:
        """Pose of the frame against the local map, from the motion prediction `T_wc_pred`.

        When the guided search finds too few matches, `fallback_pred` (e.g. frame-to-frame optical
        flow, computed only then) gives a second prediction; the appearance-only global matching
        is the last resort.
        """
        c = self.cfg
        fail = TrackResult(False, T_wc_pred, np.zeros(0, np.int64), np.zeros(0, np.int64), 0, True)
        if len(feats) < c.min_inliers or len(local_map) < c.min_inliers:
            return fail
        tree = cKDTree(feats.xy)
        mi, fi = self.match_projected(feats, tree, local_map, invert(T_wc_pred), c.search_radius_px)
        guided = len(mi) >= c.min_matches_guided
        if not guided and fallback_pred is not None:
            T_alt = fallback_pred()
            if T_alt is not None:
                mi2, fi2 = self.match_projected(feats, tree, local_map, invert(T_alt), c.search_radius_px)
                if len(mi2) > len(mi):
                    mi, fi, T_wc_pred = mi2, fi2, T_alt
                    guided = len(mi) >= c.min_matches_guided
        if not guided:
            mi, fi = self.match_global(feats, local_map)
        n_matches = len(mi)
        ok, T_cw, inl = self.solve_pnp(local_map.points[mi], feats, fi, invert(T_wc_pred), use_guess=guided)
        if not ok:
            return TrackResult(False, T_wc_pred, mi[:0], fi[:0], n_matches, guided)
        # Second pass with the estimated pose: more matches, tighter radius, then refine again.
        mi2, fi2 = self.match_projected(feats, tree, local_map, T_cw, c.refine_radius_px)
        if len(mi2) >= inl.sum():
            T_cw, inl = self.refine(local_map.points[mi2], feats, fi2, T_cw)
            mi, fi = mi2, fi2
        else:
            mi, fi = mi[inl], fi[inl]
            inl = np.ones(len(mi), bool)
        if inl.sum() < c.min_inliers:
            return TrackResult(False, T_wc_pred, mi[:0], fi[:0], n_matches, guided)
        return TrackResult(True, invert(T_cw), mi[inl], fi[inl], n_matches, guided)

    def match_projected(
        self, feats: Features, tree: cKDTree, local_map: LocalMap, T_cw: np.ndarray, radius: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Match map points to keypoints near their projection (ratio test, one point per keypoint)."""
        c, cam = self.cfg, self.cam
        pc = transform(T_cw, local_map.points)
        front = np.flatnonzero(pc[:, 2] > 0.1)
        uv = cam.project(pc[front])
        vis = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        front, uv = front[vis], uv[vis]
        if len(front) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        k = min(c.max_candidates, len(feats))
        _, nn = tree.query(uv, k=k, distance_upper_bound=radius)
        nn = nn.reshape(len(front), k)
        valid = nn < len(feats)
        # descriptor distances as a (map point, candidate) table; missing candidates are "far"
        rows = np.broadcast_to(front[:, None], nn.shape)[valid]
        dist = np.full(nn.shape, NO_CANDIDATE, np.int64)
        dist[valid] = hamming(local_map.desc[rows], feats.desc[nn[valid]])
        col, best_d, second_d = best_two_rows(dist)
        good = (best_d < NO_CANDIDATE) & (best_d <= c.max_hamming) & (best_d < c.ratio * second_d)
        m_idx = front[good]
        f_idx = nn[np.flatnonzero(good), col[good]]
        return self._unique(m_idx, f_idx, best_d[good])

    def match_global(self, feats: Features, local_map: LocalMap) -> tuple[np.ndarray, np.ndarray]:
        """Appearance-only matching of the frame against the whole local map (recovery)."""
        c = self.cfg
        knn = self._bf.knnMatch(feats.desc, local_map.desc, k=2)
        rows = [
            (m[0].trainIdx, m[0].queryIdx, m[0].distance)
            for m in knn
            if len(m) == 2 and m[0].distance <= c.max_hamming and m[0].distance < c.ratio * m[1].distance
        ]
        if not rows:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        arr = np.array(rows)
        return self._unique(arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64), arr[:, 2])

    @staticmethod
    def _unique(m_idx: np.ndarray, f_idx: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One-to-one matches: each keypoint keeps its closest map point, then each map point its
        closest keypoint (a map point claimed by several keypoints is one point, not many matches)."""
        keep = one_to_one(m_idx, f_idx, dist)
        return m_idx[keep], f_idx[keep]

    def _threshold(self, feats: Features, f_idx: np.ndarray) -> np.ndarray:
        return self.cfg.reproj_px * self.scale_factor ** feats.octave[f_idx].astype(float)

    def solve_pnp(
        self, pts_w: np.ndarray, feats: Features, f_idx: np.ndarray, T_cw_guess: np.ndarray, use_guess: bool
    ) -> tuple[bool, np.ndarray, np.ndarray]:
        """EPnP RANSAC for the inlier set, then LM refinement from the best starting pose.

        The starting pose is whichever of the RANSAC pose, an SQPnP (Terzakis & Lourakis 2020)
        solution on the RANSAC inliers and the prediction explains most matches: EPnP alone
        is unstable on near-degenerate geometry (its pose then disagrees with its own inliers).
        """
        c = self.cfg
        fail = False, T_cw_guess, np.zeros(len(f_idx), bool)
        if len(f_idx) < c.min_inliers:
            return fail
        xy = feats.xy[f_idx].astype(np.float64)
        rvec, tvec = se3_to_rt(T_cw_guess)
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            pts_w,
            xy,
            self.K,
            None,
            rvec,
            tvec,
            useExtrinsicGuess=use_guess,
            iterationsCount=c.ransac_iterations if use_guess else 5 * c.ransac_iterations,
            reprojectionError=c.reproj_px * 1.5,
            confidence=0.999,
            flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inl is None or len(inl) < c.min_inliers:
            return fail
        starts = [rt_to_se3(rvec, tvec)] + ([T_cw_guess] if use_guess else [])
        ok_sq, r_sq, t_sq = cv2.solvePnP(
            pts_w[inl[:, 0]], xy[inl[:, 0]], self.K, None, flags=cv2.SOLVEPNP_SQPNP
        )
        if ok_sq:
            starts.append(rt_to_se3(r_sq, t_sq))
        thr = self._threshold(feats, f_idx)
        start = max(starts, key=lambda T: int((self._errors(T, pts_w, xy) < thr).sum()))
        T_cw, mask = self.refine(pts_w, feats, f_idx, start)
        return bool(mask.sum() >= c.min_inliers), T_cw, mask

    def _errors(self, T_cw: np.ndarray, pts_w: np.ndarray, xy: np.ndarray) -> np.ndarray:
        return reprojection_errors(self.cam, T_cw, pts_w, xy)

    def refine(
        self, pts_w: np.ndarray, feats: Features, f_idx: np.ndarray, T_cw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Alternate inlier selection (octave-scaled threshold) and LM refinement, twice."""
        xy = feats.xy[f_idx].astype(np.float64)
        thr = self._threshold(feats, f_idx)
        mask = np.zeros(len(f_idx), bool)
        for _ in range(2):
            mask = self._errors(T_cw, pts_w, xy) < thr
            if mask.sum() < 6:
                return T_cw, mask
            rvec, tvec = se3_to_rt(T_cw)
            rvec, tvec = cv2.solvePnPRefineLM(pts_w[mask], xy[mask], self.K, None, rvec, tvec)
            T_cw = rt_to_se3(rvec, tvec)
        return T_cw, mask
