"""Far depth from the keyframe sequence: plane-sweep multi-view stereo (Collins, CVPR 1996;
Gallup et al., CVPR 2007), filling the pixels where the 0.12 m stereo baseline is too short.

Between keyframes the camera moves forward by ~0.4 m; a point 4.5 m to the side and 5 m ahead moves
~4x its stereo disparity in the image. :class:`MultiViewDepth` keeps the left grey images and poses of
the last keyframes and sweeps the current left image against the nearest ``views`` of them within
``min_baseline``..``max_baseline`` (and the current right image, when given):

1. **Hypotheses.** Fronto-parallel planes z = const in the current (reference) camera, uniform in
   inverse depth from ``1/sweep_from`` to ``1/sweep_to``; depth is kept only within ``min_depth``..
   ``max_depth``: the guard planes let a nearer or farther surface win a plane outside the band
   instead of a wrong one inside it. As many planes as make neighbouring ones at most
   ``plane_step_px`` apart in the image of the view with the most parallax (at most ``max_planes``).
   Plane k maps a reference pixel x to ``K (R + t e3^T / z_k) K^-1 x`` in a source view (R, t the
   source camera's pose relative to the reference one).
2. **Cost.** Each source image is warped onto the reference by each plane's homography and compared
   by zero-mean normalised cross-correlation over a ``window`` (box filters), cost = 1 - ZNCC in
   [0, 2]: invariant to the gain and offset of the images (exposure).
3. **Occlusion.** The matching cost of a pixel at a plane is the mean of its ``best_views`` lowest
   over the views (Kang, Szeliski and Chai, CVPR 2001): a far surface seen through a gap of a near one
   is hidden in some views, visible in others. The current right image's cost joins that mean at
   every pixel: the stereo pair rules out the depths it can (a near surface is far off its epipolar
   position at a band depth). A view whose image position of the pixel moves less than
   ``min_parallax_px`` over the whole depth band (pixels near its epipole, straight ahead of a
   forward motion) cannot tell the depths apart and does not vote.
4. **Winner-take-all** over the planes, kept only where the best ZNCC reaches ``min_ncc``, the next
   best cost outside the winner's neighbours is at least ``1 + uniqueness`` times the best, the
   winner is not at either end of the sweep, and every 3x3 patch of the reference window has texture
   (grey variance against the sensor noise ``noise_grey``; a window half on a flat region, sky beside
   a canopy, matches its textured half anywhere along the edge).
   Parabola fit of the cost over the three planes around the winner gives sub-plane inverse depth.
5. **Expected error.** The image motion of the pixel per unit inverse depth, g [px m], in the
   ``best_views``-th most moving voting view gives sigma_z = z^2 sigma_px / g (sigma_px =
   ``matching_noise_px``); pixels whose sigma_z exceeds ``max_depth_error`` are unknown.

:func:`fuse_with_stereo` keeps stereo depth where it is known and no worse than the sweep's
(sigma_z = z^2 sigma_d / (f B)) and fills the rest; a swept pixel whose window reaches a stereo pixel
nearer than it by more than ``occluder_jump`` (relative) is dropped: its window straddles the
silhouette of a near surface, which the band does not hold. The sweep runs at ``scale`` of the image
(speed) and its depth is brought back to full size by nearest neighbour.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from osiris_ros.odometry.features import to_gray
from osiris_ros.perception.stereo_depth import StereoDepth, window_texture
from osiris_ros.settings import setting


@dataclass(frozen=True)
class MultiViewDepthConfig:
    """Plane sweep over the last keyframes (module docstring). Physical parameters: the depth band
    [m], the keyframe baselines [m], pixel figures at full resolution unless named ``window``."""

    enabled: bool = setting(False, "fill far stereo depth by a plane sweep over the previous keyframes "
                            "(sgbm backend; needs the keyframe pose)")
    min_depth: float = setting(4.0, "m; near end of the sweep (where stereo becomes coarse)",
                               lo=0, lo_open=True)
    max_depth: float = setting(10.0, "m; far end of the sweep", lo=0, lo_open=True)
    sweep_to: float = setting(20.0, "m; the planes end here, beyond max_depth, so that a farther surface "
                              "wins a plane outside the band", lo=0, lo_open=True)
    sweep_from: float = setting(2.5, "m; the planes start here, nearer than min_depth, so that a nearer "
                                "surface wins a plane outside the band (unknown) instead of a wrong one in "
                                "it", lo=0, lo_open=True)
    views: int = setting(2, "previous keyframes matched against", lo=1)
    best_views: int = setting(1, "the matching cost of a pixel is the mean of its best views' (occlusion)",
                              lo=1)
    min_baseline: float = setting(0.2, "m; nearer previous keyframes are not used", lo=0)
    max_baseline: float = setting(2.5, "m; farther previous keyframes are not used", lo=0, lo_open=True)
    scale: float = setting(0.5, "image scale of the sweep", lo=0, hi=1, lo_open=True)
    window: int = setting(5, "px at the sweep's scale; ZNCC window (odd)", lo=3, hi=31)
    plane_step_px: float = setting(1.0, "px; largest image step between neighbouring depth planes",
                                   lo=0, lo_open=True)
    max_planes: int = setting(48, "depth planes at most", lo=3)
    min_parallax_px: float = setting(4.0, "px; a view moving the pixel less over the band does not vote",
                                     lo=0)
    min_ncc: float = setting(0.75, "lowest ZNCC of a match", lo=-1, hi=1)
    uniqueness: float = setting(0.2, "next-best cost (outside the winner's neighbours) must exceed "
                                "the best by this share", lo=0)
    noise_grey: float = setting(2.0, "grey levels; image noise of the texture test", lo=0)
    min_texture: float = setting(0.5, "var / (var + noise^2) of every 3x3 patch of the reference window "
                                 "at least", lo=0, hi=1)
    matching_noise_px: float = setting(0.5, "px; sub-pixel matching noise (expected error)",
                                       lo=0, lo_open=True)
    max_depth_error: float = setting(0.6, "m; pixels whose expected depth error exceeds this are unknown",
                                     lo=0, lo_open=True)
    occluder_jump: float = setting(0.15, "relative; a stereo pixel this much nearer within the window "
                                   "drops a swept pixel", lo=0)

    def __post_init__(self) -> None:
        if (self.window % 2 == 0 or not self.max_depth > self.min_depth
                or self.max_baseline < self.min_baseline):
            raise ValueError(f"MultiViewDepthConfig: window={self.window} must be odd, max_depth="
                             f"{self.max_depth} > min_depth={self.min_depth}, max_baseline="
                             f"{self.max_baseline} >= min_baseline={self.min_baseline}")


@dataclass
class SweepResult:
    depth: np.ndarray  # float32 z-depth [m] at full resolution, NaN = unknown
    sigma: np.ndarray  # float32 expected depth error [m], NaN where unknown
    views: int  # source views swept against


@dataclass
class _View:
    gray: np.ndarray  # float32 at the sweep's scale
    T_odom_cam: np.ndarray  # noqa: N815


class MultiViewDepth:
    """Stateful sweep stage: :meth:`compute` the current keyframe against the held ones, :meth:`add`
    it afterwards (:meth:`process` does both)."""

    def __init__(self, K: np.ndarray, width: int, height: int,  # noqa: N803
                 config: MultiViewDepthConfig | None = None, baseline: float = 0.0) -> None:
        self.baseline = float(baseline)
        self.config = c = config or MultiViewDepthConfig()
        self.size = (width, height)
        self.small = (max(int(round(width * c.scale)), c.window), max(int(round(height * c.scale)), c.window))
        sx, sy = self.small[0] / width, self.small[1] / height
        K = np.asarray(K, float)  # noqa: N806
        self.K = np.array([[K[0, 0] * sx, 0, (K[0, 2] + 0.5) * sx - 0.5],
                           [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0, 0, 1]])
        self.K_inv = np.linalg.inv(self.K)
        self.px_scale = 1.0 / sx  # full-resolution px per sweep px
        self._held: deque[_View] = deque(maxlen=c.views + 8)  # a few spare: some may be too near
        ys, xs = np.mgrid[0:self.small[1], 0:self.small[0]].astype(np.float64)
        self._rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ self.K_inv.T  # (h, w, 3), z = 1

    def _prepare(self, image: np.ndarray) -> np.ndarray:
        gray = to_gray(image)
        if gray.shape[::-1] != self.size:
            raise ValueError(f"MultiViewDepth: image {gray.shape[1]}x{gray.shape[0]} px, expected "
                             f"{self.size[0]}x{self.size[1]}")
        return cv2.resize(gray, self.small, interpolation=cv2.INTER_AREA).astype(np.float32)

    def add(self, image: np.ndarray, T_odom_cam: np.ndarray) -> None:  # noqa: N803
        self._held.append(_View(self._prepare(image), np.asarray(T_odom_cam, float)))

    def reset(self) -> None:
        self._held.clear()

    def process(self, image: np.ndarray, T_odom_cam: np.ndarray,  # noqa: N803
                right: np.ndarray | None = None) -> SweepResult:
        result = self.compute(image, T_odom_cam, right)
        self.add(image, T_odom_cam)
        return result

    @property
    def radius_px(self) -> int:
        """Half the matching window in full-resolution pixels."""
        return int(np.ceil((self.config.window // 2) / self.config.scale))

    def fill(self, stereo_depth: np.ndarray, stereo_error: np.ndarray, image: np.ndarray,
             T_odom_cam: np.ndarray, right: np.ndarray | None = None) -> np.ndarray:  # noqa: N803
        """Stereo depth (and its expected error) of this keyframe filled by the sweep
        (:func:`fuse_with_stereo`); the keyframe is held for the next ones."""
        return fuse_with_stereo(stereo_depth, stereo_error, self.process(image, T_odom_cam, right),
                                self.config, self.radius_px)

    def fill_sgbm(self, stereo: StereoDepth, depth: np.ndarray, image: np.ndarray, T_odom_cam: np.ndarray,
                  right: np.ndarray | None = None) -> np.ndarray:  # noqa: N803
        """:meth:`fill` of ``depth`` from ``stereo`` (SGBM), with that matcher's expected error."""
        error = stereo_sigma(depth, stereo.fx, stereo.baseline, stereo.config.disparity_noise_px)
        return self.fill(depth, error, image, T_odom_cam, right)

    def _sources(self, T_odom_cam: np.ndarray) -> list[tuple[_View, np.ndarray]]:  # noqa: N803
        """The nearest-in-time held views within the baselines, with T_source_reference."""
        c, out = self.config, []
        for view in reversed(self._held):
            T_src_ref = np.linalg.inv(view.T_odom_cam) @ T_odom_cam  # noqa: N806
            if c.min_baseline <= np.linalg.norm(T_src_ref[:3, 3]) <= c.max_baseline:
                out.append((view, T_src_ref))
            if len(out) == c.views:
                break
        return out

    def compute(self, image: np.ndarray, T_odom_cam: np.ndarray,  # noqa: N803
                right: np.ndarray | None = None) -> SweepResult:
        """Depth of ``image`` (taken at ``T_odom_cam``, the left optical frame) from the held views;
        with ``right`` (the rectified right image of the same keyframe, constructor's ``baseline``)
        its matching cost joins every pixel's."""
        c = self.config
        ref = self._prepare(image)
        h, w = ref.shape
        sources = self._sources(np.asarray(T_odom_cam, float))
        unknown = np.full(self.size[::-1], np.nan, np.float32)
        if not sources:
            return SweepResult(unknown, unknown.copy(), 0)
        win = (c.window, c.window)
        mu_r = cv2.blur(ref, win)
        var_r = np.maximum(cv2.blur(ref * ref, win) - mu_r * mu_r, 0.0)
        texture = _texture(ref, c.window, c.noise_grey)
        inv_near, inv_far = 1.0 / min(c.sweep_from, c.min_depth), 1.0 / max(c.sweep_to, c.max_depth)
        # image motion per unit inverse depth (g, px m at sweep scale) of every pixel in every view
        gains = [self._gain(T) for _, T in sources]
        # a view votes where the pixel moves at least min_parallax_px over the band
        votes = [g * (1.0 / c.min_depth - 1.0 / c.max_depth) * self.px_scale >= c.min_parallax_px
                 for g in gains]
        reach = max((float(np.percentile(g[v], 99)) * (inv_near - inv_far) if v.any() else 0.0)
                    for g, v in zip(gains, votes, strict=True))  # px the sweep moves a pixel, at most
        if reach <= 0:
            return SweepResult(unknown, unknown.copy(), len(sources))
        n = int(np.clip(np.ceil(reach / c.plane_step_px) + 1, 3, c.max_planes))
        inv_z = np.linspace(inv_far, inv_near, n)  # index 0 = far end
        stats = (ref, mu_r, var_r)
        costs = np.stack([self._plane_costs(stats, view.gray, T, inv_z, vote)
                          for (view, T), vote in zip(sources, votes, strict=True)])
        best_k = min(c.best_views, len(sources))
        with np.errstate(invalid="ignore"):  # inf where fewer than best_k views vote
            if best_k == 1:
                cost = costs.min(axis=0)
            else:
                cost = np.sort(costs, axis=0)[:best_k].mean(axis=0)
            if right is not None and self.baseline > 0:
                T_right = np.eye(4)  # noqa: N806  (reference point -> right camera)
                T_right[0, 3] = -self.baseline
                stereo = self._plane_costs(stats, self._prepare(right), T_right, inv_z, np.ones((h, w), bool))
                cost = (cost * best_k + stereo) / (best_k + 1)
        # the parallax the match rests on: the best_k-th largest of the voting views' (px m, full size)
        gain = -np.sort(-np.stack([g * v for g, v in zip(gains, votes, strict=True)]), axis=0)[best_k - 1]
        z, sigma = self._select(cost, inv_z, texture, gain * self.px_scale)
        full = self.size
        return SweepResult(cv2.resize(z, full, interpolation=cv2.INTER_NEAREST),
                           cv2.resize(sigma, full, interpolation=cv2.INTER_NEAREST), len(sources))

    def _plane_costs(self, stats: tuple[np.ndarray, np.ndarray, np.ndarray], gray: np.ndarray,
                     T: np.ndarray, inv_z: np.ndarray, vote: np.ndarray) -> np.ndarray:  # noqa: N803
        """1 - ZNCC of the reference against ``gray`` (source at T_source_reference) warped by each
        plane's homography, (planes, h, w); inf where the window leaves the source image or the view
        does not vote."""
        ref, mu_r, var_r = stats
        h, w = ref.shape
        win = (self.config.window, self.config.window)
        m = self.config.window // 2 + 1.0  # the window's margin inside the source image
        corners = np.array([[m, m, 1], [w - 1 - m, m, 1], [w - 1 - m, h - 1 - m, 1], [m, h - 1 - m, 1]]).T
        A = self.K @ T[:3, :3] @ self.K_inv  # noqa: N806
        b = (self.K @ T[:3, 3])[:, None] @ self.K_inv[2:3, :]
        inv_std_r = 1.0 / np.sqrt(var_r + 1e-3)
        out = np.empty((len(inv_z), h, w), np.float32)
        inside = np.empty((h, w), np.uint8)
        for k, iz in enumerate(inv_z):
            H = A + b * iz  # noqa: N806  (reference pixel -> source pixel)
            warped = cv2.warpPerspective(gray, H, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                         borderMode=cv2.BORDER_REPLICATE)
            mu_w = cv2.blur(warped, win)
            var_w = cv2.blur(cv2.multiply(warped, warped), win)
            var_w -= mu_w * mu_w
            np.maximum(var_w, 1e-3, out=var_w)
            cov = cv2.blur(cv2.multiply(ref, warped), win)
            cov -= mu_r * mu_w
            cov *= inv_std_r
            cov /= cv2.sqrt(var_w)
            np.subtract(1.0, cov, out=out[k])
            # the reference pixels whose window lies inside the source image: the source rectangle
            # (less the margin) mapped back, a convex quadrilateral while the plane is in front of both
            q = np.linalg.solve(H, corners)
            inside.fill(0)
            if np.all(q[2] > 0):
                cv2.fillConvexPoly(inside, np.rint(q[:2] / q[2]).T.astype(np.int32), 1)
            else:
                inside[...] = 1  # (never in a forward sweep) the border replicate stands
            out[k][inside == 0] = np.inf
        out[:, ~vote] = np.inf
        return out

    def _gain(self, T: np.ndarray) -> np.ndarray:  # noqa: N803
        """|d x_src / d(1/z)| [px m at sweep scale] of each reference pixel, at the band's middle."""
        c = self.config
        z_mid = 2.0 / (1.0 / c.min_depth + 1.0 / c.max_depth)
        R, t = T[:3, :3], T[:3, 3]  # noqa: N806
        p = self._rays @ R.T  # R ray (z = 1 ray of the reference pixel)
        q = p + t / z_mid  # source point / z_ref
        fx, fy = self.K[0, 0], self.K[1, 1]
        # x = fx q_x / q_z + cx; dq/d(1/z) = t
        dx = fx * (t[0] * q[..., 2] - q[..., 0] * t[2]) / (q[..., 2] ** 2)
        dy = fy * (t[1] * q[..., 2] - q[..., 1] * t[2]) / (q[..., 2] ** 2)
        g = np.hypot(dx, dy)
        g[~(q[..., 2] > 1e-3)] = 0.0  # behind the source camera
        return g.astype(np.float32)

    def _select(self, cost: np.ndarray, inv_z: np.ndarray, texture: np.ndarray,
                g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Winner-take-all depth and its expected error (sweep scale, float32, NaN = unknown)."""
        c = self.config
        n, h, w = cost.shape
        best = np.argmin(cost, axis=0)
        rows, cols = np.mgrid[0:h, 0:w]
        c_best = cost[best, rows, cols]
        masked = cost.copy()
        for off in (-1, 0, 1):
            masked[np.clip(best + off, 0, n - 1), rows, cols] = np.inf
        c_second = masked.min(axis=0)
        interior = (best > 0) & (best < n - 1)
        lo, hi = np.clip(best - 1, 0, n - 1), np.clip(best + 1, 0, n - 1)
        c_lo, c_hi = cost[lo, rows, cols], cost[hi, rows, cols]
        ok = (interior & np.isfinite(c_best) & np.isfinite(c_lo) & np.isfinite(c_hi)
              & (c_best <= 1.0 - c.min_ncc) & (c_second >= (1.0 + c.uniqueness) * c_best)
              & (texture >= c.min_texture))
        with np.errstate(invalid="ignore", divide="ignore"):
            denom = c_lo - 2.0 * c_best + c_hi
            offset = np.where(denom > 0, 0.5 * (c_lo - c_hi) / denom, 0.0)
        step = inv_z[1] - inv_z[0]
        iz = inv_z[best] + np.clip(offset, -0.5, 0.5) * step
        z = np.where(ok, 1.0 / iz, np.nan)
        z[~((z >= c.min_depth) & (z <= c.max_depth))] = np.nan
        with np.errstate(invalid="ignore", divide="ignore"):
            sigma = z * z * c.matching_noise_px / g
        z[~(sigma <= c.max_depth_error)] = np.nan
        sigma[np.isnan(z)] = np.nan
        return z.astype(np.float32), sigma.astype(np.float32)


def _texture(gray: np.ndarray, window: int, noise: float) -> np.ndarray:
    """var / (var + noise^2) of the least textured 3x3 patch in each window: a window half on a flat
    region (sky beside a canopy, a painted patch) matches its textured half anywhere along an edge."""
    return cv2.erode(window_texture(gray, 3, noise), np.ones((window, window), np.uint8))


def stereo_sigma(depth: np.ndarray, fx: float, baseline: float, disparity_noise_px: float) -> np.ndarray:
    """Expected error [m] of stereo depth, z^2 sigma_d / (f B)."""
    return depth * depth * disparity_noise_px / (fx * baseline)


def fuse_with_stereo(stereo: np.ndarray, stereo_err: np.ndarray, sweep: SweepResult,
                     config: MultiViewDepthConfig, radius_px: int) -> np.ndarray:
    """Stereo depth where it is known and no worse than the sweep's; swept depth elsewhere, except
    where a stereo pixel within ``radius_px`` is nearer by more than ``occluder_jump``."""
    z = sweep.depth
    size = 2 * radius_px + 1
    nearest = cv2.erode(np.nan_to_num(stereo, nan=np.inf).astype(np.float32), np.ones((size, size), np.uint8))
    with np.errstate(invalid="ignore"):
        clear = nearest >= z * (1.0 - config.occluder_jump)
        fill = np.isfinite(z) & clear & ~(stereo_err <= sweep.sigma)
    out = stereo.copy()
    out[fill] = z[fill]
    return out
