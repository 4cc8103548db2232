"""Row-constrained stereo matching of ORB features and triangulation (paper III-A).

For a rectified pair every left keypoint is matched against right keypoints lying in
a narrow band around the same row (band grows with the ORB octave) and inside the
disparity range allowed by [min_depth, max_depth]; the best Hamming distance must pass
Lowe's ratio test. The integer match is then refined to sub-pixel disparity by a
zero-mean SAD patch search along the left keypoint's row of the right image and a
parabola fit of the cost (the stereo scheme of ORB-SLAM2, Mur-Artal & Tardós 2017); the
patches are also normalised by their contrast, so the acceptance threshold is relative
and holds for any exposure or gain difference between the cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from osiris_ros.settings import setting

from .features import Features


@dataclass(frozen=True)
class StereoCamera:
    """Rectified stereo pair: left intrinsics, baseline (m) and principal-point offset (px)."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float  # metres, = -P_right[0,3] / P_right[0,0]
    doffs: float  # cx_right - cx_left (px), 0 for ROS-rectified pairs
    width: int
    height: int

    @classmethod
    def from_projections(
        cls, p_left: np.ndarray, p_right: np.ndarray, width: int, height: int
    ) -> StereoCamera:
        """Build from the 3x4 projection matrices P of the left and right CameraInfo."""
        p_left = np.asarray(p_left, float).reshape(3, 4)
        p_right = np.asarray(p_right, float).reshape(3, 4)
        baseline = -(p_right[0, 3] - p_left[0, 3]) / p_right[0, 0]
        if not baseline > 0:
            raise ValueError(
                f"right camera P must encode a positive baseline (P[0,3] < 0), got P={p_right[0]}"
            )
        return cls(
            fx=float(p_left[0, 0]),
            fy=float(p_left[1, 1]),
            cx=float(p_left[0, 2]),
            cy=float(p_left[1, 2]),
            baseline=float(baseline),
            doffs=float(p_right[0, 2] - p_left[0, 2]),
            width=int(width),
            height=int(height),
        )

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], float)

    def disparity_to_depth(self, disparity: np.ndarray) -> np.ndarray:
        return self.fx * self.baseline / (disparity + self.doffs)

    def depth_to_disparity(self, depth: float) -> float:
        return self.fx * self.baseline / depth - self.doffs

    def backproject(self, xy: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (N,2) with depths (N,) -> points (N,3) in the left optical frame."""
        x = (xy[:, 0] - self.cx) * depth / self.fx
        y = (xy[:, 1] - self.cy) * depth / self.fy
        return np.column_stack([x, y, depth])

    def project(self, pts: np.ndarray) -> np.ndarray:
        """Points (N,3) in the left optical frame -> pixels (N,2)."""
        z = pts[:, 2]
        return np.column_stack([self.fx * pts[:, 0] / z + self.cx, self.fy * pts[:, 1] / z + self.cy])


@dataclass
class StereoConfig:
    """Stereo matching thresholds; all relative (pixels of disparity, patch contrast) or in metres,
    so that one set of defaults holds for a 0.12 m ZED at VGA and a 0.54 m car rig at 1241 px."""

    row_band_px: float = setting(1.5, "px; epipolar band half-width at octave 0", lo=0)
    max_hamming: int = setting(60, "ORB descriptor distance accepted (of 256 bits)", lo=0, hi=256)
    ratio: float = setting(0.85, "Lowe ratio best / second best in the band", lo=0, lo_open=True, hi=1)
    min_depth: float = setting(0.3, "m; nearest stereo point", lo=0, lo_open=True)
    # Farthest point, by disparity: the relative depth error is sigma_d / d (sigma_d ~ 0.1-0.2 px
    # sub-pixel), so 3 px keeps points known to ~5 %: 11 m for a ZED 2i at VGA, 21 m at HD720,
    # 130 m for a 0.54 m, 718 px car rig. Farther points bias the translation of frame-to-map PnP.
    min_disparity_px: float = setting(3.0, "px; farthest stereo point, by its disparity", lo=0)
    max_depth_m: float = setting(0.0, "m; optional metric cut of far stereo points (0 = none)", lo=0)
    patch_half: int = setting(5, "px; SAD patch half size at level 0", lo=1)
    search_half: int = setting(3, "px; sub-pixel search half range around the ORB match", lo=0)
    # Accepted patch residual, relative to the patch's own contrast: the mean absolute difference of
    # the zero-mean, contrast-normalised patches (0 = identical, ~1.1 = unrelated texture). Invariant
    # to the gain and offset differences between the two cameras (exposure, vignetting).
    max_patch_residual: float = setting(
        0.6, "stereo patch residual relative to the patch contrast (0 = identical)", lo=0, lo_open=True
    )
    min_patch_contrast: float = setting(1.5, "grey levels; flatter patches are not matched", lo=0)
    # Low texture: with fewer ORB stereo matches than this, the unmatched left keypoints are
    # searched directly along their row (normalised cross-correlation, then the sub-pixel fit).
    direct_search_below: int = setting(150, "stereo points under which the row search runs (0: never)", lo=0)
    direct_max_disparity_px: float = setting(128.0, "px; widest disparity of the row search", lo=1)
    direct_min_ncc: float = setting(0.9, "least normalised correlation of a row-search match", lo=0, hi=1)
    direct_ncc_margin: float = setting(0.05, "a second peak this close to the best: ambiguous", lo=0, hi=1)


@dataclass
class StereoMatches:
    """Left keypoints with a stereo match: index into the left Features, disparity, 3-D point."""

    left_idx: np.ndarray  # (M,) int
    disparity: np.ndarray  # (M,) float px (x_left - x_right)
    points: np.ndarray  # (M, 3) left optical frame, metres

    def __len__(self) -> int:
        return len(self.left_idx)


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamming distance between two (N,32) uint8 descriptor arrays."""
    return np.bitwise_count(np.bitwise_xor(a, b)).sum(axis=-1, dtype=np.int32)


NO_CANDIDATE = np.iinfo(np.int32).max
"""The descriptor distance of a missing candidate (larger than any Hamming distance)."""


def best_two(group: np.ndarray, dist: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per group: position (in the pair arrays) of the best pair, its distance, second-best distance.

    Groups without a candidate get position -1; groups with one candidate get second = NO_CANDIDATE.
    """
    big = NO_CANDIDATE
    best_pos = np.full(n_groups, -1, np.int64)
    best_d = np.full(n_groups, big, np.int64)
    second_d = np.full(n_groups, big, np.int64)
    if len(group) == 0:
        return best_pos, best_d, second_d
    order = np.lexsort((dist, group))
    g = group[order]
    first = np.r_[True, g[1:] != g[:-1]]
    best_pos[g[first]] = order[first]
    best_d[g[first]] = dist[order[first]]
    nxt = np.flatnonzero(first[:-1] & ~first[1:]) + 1  # second element of groups with >= 2 pairs
    second_d[g[nxt]] = dist[order[nxt]]
    return best_pos, best_d, second_d


class StereoMatcher:
    """Match left to right ORB features along rows and triangulate with sub-pixel disparity."""

    def __init__(self, cam: StereoCamera, cfg: StereoConfig | None = None, scale_factor: float = 1.2):
        self.cam = cam
        self.cfg = cfg or StereoConfig()
        self.scale_factor = scale_factor
        c = self.cfg
        far = cam.depth_to_disparity(c.max_depth_m) if c.max_depth_m > 0 else 0.0
        self.min_disp = max(c.min_disparity_px, far)
        self.max_disp = cam.depth_to_disparity(self.cfg.min_depth)

    def match(
        self, left: Features, right: Features, left_img: np.ndarray, right_img: np.ndarray
    ) -> StereoMatches:
        c = self.cfg
        empty = StereoMatches(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)))
        if len(left) == 0 or len(right) == 0:
            return empty
        # Candidate pairs: right keypoints within the row band, disparity range and +-1 octave.
        r_order = np.argsort(right.xy[:, 1], kind="stable")
        yr = right.xy[r_order, 1]
        band = c.row_band_px * self.scale_factor ** left.octave.astype(np.float32)
        lo = np.searchsorted(yr, left.xy[:, 1] - band, side="left")
        hi = np.searchsorted(yr, left.xy[:, 1] + band, side="right")
        counts = hi - lo
        li = np.repeat(np.arange(len(left)), counts)
        offs = np.arange(len(li)) - np.repeat(np.cumsum(counts) - counts, counts)
        rj = r_order[np.repeat(lo, counts) + offs]
        d = left.xy[li, 0] - right.xy[rj, 0]
        ok = (
            (d >= self.min_disp - 1)
            & (d <= self.max_disp + 1)
            & (np.abs(left.octave[li] - right.octave[rj]) <= 1)
        )
        li, rj = li[ok], rj[ok]
        dist = hamming(left.desc[li], right.desc[rj])
        pos, best_d, second_d = best_two(li, dist, len(left))
        good = (pos >= 0) & (best_d <= c.max_hamming) & (best_d < c.ratio * second_d)
        lidx = np.flatnonzero(good)
        ridx = rj[pos[good]]
        # Sub-pixel refinement along the left keypoint's row of the right image.
        disp, valid = self._subpixel(left.xy[lidx], right.xy[ridx], left_img, right_img)
        valid &= (disp >= self.min_disp) & (disp <= self.max_disp)
        lidx, disp = lidx[valid], disp[valid]
        # One right keypoint may not serve two left keypoints: drop ambiguous ones.
        _, inv, cnt = np.unique(ridx[valid], return_inverse=True, return_counts=True)
        uniq = cnt[inv] == 1
        lidx, disp = lidx[uniq], disp[uniq]
        if len(lidx) < c.direct_search_below:  # low texture: search the rows of the unmatched ones
            rest = np.setdiff1d(np.arange(len(left)), lidx)
            d_idx, d_disp = self._direct(left.xy[rest], left_img, right_img)
            lidx, disp = np.r_[lidx, rest[d_idx]], np.r_[disp, d_disp]
        if len(lidx) == 0:
            return empty
        depth = self.cam.disparity_to_depth(disp)
        pts = self.cam.backproject(left.xy[lidx].astype(float), depth)
        return StereoMatches(lidx, disp, pts)

    def _direct(
        self, xy_l: np.ndarray, left_img: np.ndarray, right_img: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Row search of the right image for left keypoints without an ORB match (low texture).

        Zero-mean normalised cross-correlation of the level-0 patch along the row over the
        disparity range (capped at direct_max_disparity_px); a match needs a high, unique peak
        (no other peak within direct_ncc_margin outside +-2 px), then the same sub-pixel
        refinement and patch check as the ORB matches. Returns (positions in xy_l, disparities).
        """
        c = self.cfg
        w, h, width = c.patch_half, left_img.shape[0], left_img.shape[1]
        d_lo = int(np.floor(self.min_disp))
        d_hi = int(np.ceil(min(self.max_disp, c.direct_max_disparity_px)))
        keep, found = [], []
        for i, (x, y) in enumerate(np.rint(xy_l).astype(np.int64)):
            if y - w < 0 or y + w >= h or x - w < 0 or x + w >= width:
                continue
            x0 = max(x - d_hi - w, 0)
            x1 = min(x - d_lo + w + 1, width)
            if x1 - x0 < 2 * w + 1 + 4:
                continue
            tpl = left_img[y - w : y + w + 1, x - w : x + w + 1]
            if tpl.std() < c.min_patch_contrast:
                continue
            score = cv2.matchTemplate(right_img[y - w : y + w + 1, x0:x1], tpl, cv2.TM_CCOEFF_NORMED)[0]
            k = int(np.argmax(score))
            if score[k] < c.direct_min_ncc:
                continue
            others = np.r_[score[: max(k - 2, 0)], score[k + 3 :]]
            if len(others) and others.max() > score[k] - c.direct_ncc_margin:
                continue  # repetitive texture along the row: ambiguous
            keep.append(i)
            found.append(x0 + w + k)
        if not keep:
            return np.zeros(0, np.int64), np.zeros(0)
        keep = np.array(keep, np.int64)
        xr = np.column_stack([np.array(found, float), xy_l[keep, 1]])
        disp, valid = self._subpixel(xy_l[keep], xr, left_img, right_img)
        valid &= (disp >= self.min_disp) & (disp <= self.max_disp)
        return keep[valid], disp[valid]

    def _subpixel(
        self, xy_l: np.ndarray, xy_r: np.ndarray, left_img: np.ndarray, right_img: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Zero-mean SAD search of a level-0 patch along the row, parabola fit of the cost minimum."""
        c = self.cfg
        w, s = c.patch_half, c.search_half
        h, width = left_img.shape
        xl = np.rint(xy_l[:, 0]).astype(np.int64)
        yl = np.rint(xy_l[:, 1]).astype(np.int64)
        xr = np.rint(xy_r[:, 0]).astype(np.int64)
        inside = (yl - w >= 0) & (yl + w < h) & (xl - w >= 0) & (xl + w < width)
        inside &= (xr - w - s >= 0) & (xr + w + s < width)
        disp = np.zeros(len(xl))
        if not inside.any():
            return disp, inside
        xl_i, yl_i, xr_i = xl[inside], yl[inside], xr[inside]
        dy = np.arange(-w, w + 1)
        rows = (yl_i[:, None] + dy[None, :])[:, :, None]
        lp = left_img[rows, xl_i[:, None, None] + dy[None, None, :]].astype(np.float32)
        strip_cols = xr_i[:, None, None] + np.arange(-w - s, w + s + 1)[None, None, :]
        rs = right_img[rows, strip_cols].astype(np.float32)  # (n, 2w+1, 2w+2s+1)
        win = np.lib.stride_tricks.sliding_window_view(rs, 2 * w + 1, axis=2)  # (n, 2w+1, 2s+1, 2w+1)
        lp0 = lp - lp.mean(axis=(1, 2), keepdims=True)
        win0 = win - win.mean(axis=(1, 3), keepdims=True)
        contrast = np.abs(lp0).mean(axis=(1, 2))  # (n,) mean absolute deviation of the left patch
        lp0 /= np.maximum(contrast, 1e-3)[:, None, None]
        win0 /= np.maximum(np.abs(win0).mean(axis=(1, 3), keepdims=True), 1e-3)
        cost = np.abs(win0 - lp0[:, :, None, :]).sum(axis=(1, 3))  # (n, 2s+1) normalised SAD
        k = np.argmin(cost, axis=1)
        interior = (k > 0) & (k < 2 * s)
        kc = np.clip(k, 1, 2 * s - 1)
        rr = np.arange(len(k))
        cm, c0, cp = cost[rr, kc - 1], cost[rr, kc], cost[rr, kc + 1]
        denom = cm - 2 * c0 + cp
        delta = np.where(denom > 0, 0.5 * (cm - cp) / np.where(denom > 0, denom, 1), 0.0)
        delta = np.clip(delta, -1.0, 1.0)
        residual = cost[rr, k] / (2 * w + 1) ** 2
        x_right = xr_i + (k - s) + delta
        disp[inside] = xl_i - x_right
        valid = inside.copy()
        valid[inside] = interior & (residual <= c.max_patch_residual) & (contrast >= c.min_patch_contrast)
        return disp, valid
