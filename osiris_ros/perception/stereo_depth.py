"""Dense depth of a rectified stereo pair by semi-global matching (Hirschmüller, PAMI 2008).

OpenCV's StereoSGBM on the rectified left/right images, then the post-processing of Hirschmüller's
paper (section 4) and of the Middlebury-era matchers, all with relative parameters so that they hold
on any camera:

1. **Left-right consistency.** SGBM runs a second time on the mirrored pair (right image as the
   reference); a left disparity d at x survives if the right disparity at x - d agrees within
   ``lr_tolerance_px``. Both images are padded by the disparity range first, so the left image's
   first columns keep the far matches they have. Occluded pixels and mismatches fail this test.
   ``lr_check="ordering"`` halves the matching cost with a check from the left disparities alone:
   x - d must land inside the right image and must not be hidden there by a nearer left pixel (one
   to its right whose x' - d' falls more than ``lr_tolerance_px`` left of x - d). OpenCV's internal
   ``disp12MaxDiff=1`` check removes no pixel of the demo keyframes; the mirrored pass removes 1 %
   more of their pixels than the ordering check, mostly near foliage at the image sides, 3 % of
   whose plant pixels are > 0.3 m off (1.1 % of the rest): without it, plant pixels > 0.3 m off
   1.08 -> 1.12 %, delta >= 1.25 0.08 -> 0.12 %, and the mapping's produce recall 0.975 -> 0.966.
2. **Depth discontinuities.** A matching window that straddles a silhouette gives its pixels the
   depth of the other surface (plant pixels thrown onto the background). Pixels where neighbouring
   disparities differ by more than ``discontinuity_jump`` relative (= a relative depth jump), but at
   least ``disparity_noise_px`` (the sub-pixel matching noise), or that are the nearer side of a hole
   (the pixels beyond its run of unknown pixels, along the row or the column, are farther by more than
   that jump; or the run reaches the image border) are silhouette pixels; everything within half the
   matching window of one is invalidated (``discontinuity_radius_px``, default ``block_size // 2``).
   The far side of an occlusion hole is kept: a far plant seen through a gap of the near line borders
   the holes the near bushes leave in the other view, and invalidating every pixel beside an unknown
   one removed three quarters of its pixels (the demo's far line: 8 of its 19 plants without any
   surface in the map).
3. **Speckles.** Connected regions of similar depth (neighbours within ``speckle_rel_range``
   relative, at least ``disparity_noise_px``) smaller than ``speckle_max_area`` of the image are
   removed (``cv2.filterSpeckles`` on a warped disparity whose unit step is that range). The default,
   126 px at VGA, is OpenCV's usual speckle window (50-200 px): a mismatch blob is as big as the
   matching window and the SGM paths make it, whatever the depth, while a plant seen at 7 m through a
   gap of the near line is a patch of a few hundred pixels (0.005 of the image removed them).
4. **Confidence** in [0, 1] per pixel: left-right agreement x distance to the nearest silhouette
   (1 beyond twice the window) x local texture (grey variance in the window against the sensor
   noise ``noise_grey``, the textureless-region term of matching-confidence measures, Hu & Mordohai,
   PAMI 2012). Pixels below ``min_confidence`` are unknown; depth_node publishes the rest.

Disparity -> metric z-depth with Z = fx * B / (d + doffs) (doffs = cx_right - cx_left, zero for ZED
rectified pairs). Unknown pixels, disparities below ``min_disparity_px`` and depth beyond
``max_depth`` or beyond the range where the expected depth error sigma_z = Z^2 sigma_d / (fx B)
exceeds ``max_depth_error`` (sigma_d = ``disparity_noise_px``, sub-pixel matching noise; 0.6 m, half
a plant's width, reached at 8.9 m for a ZED 2i at VGA, beyond ``max_depth`` at HD720) are NaN, the
unknown value of ``/osiris/keyframe/depth``: farther stereo depth scatters plant labels along the
rays further than the plants are wide. (At 0.3 m, 6.3 m at VGA, it cut off the far planting lines
seen through the near one's gaps at 6-8 m, which the mapping fuses over several keyframes.)
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from osiris_ros.odometry.features import to_gray
from osiris_ros.settings import setting

_INVALID_Q = np.iinfo(np.int16).min  # quantised log-disparity of unknown pixels (speckle filter)


@dataclass(frozen=True)
class StereoDepthConfig:
    """``max_depth`` [m]: beyond it stereo on a 0.12 m baseline is too coarse to map with.
    ``min_depth`` [m] sets the disparity search range (the matching cost is proportional to it, as
    fx B / min_depth): 0.7 m, as the nearest ground a camera 0.7 m up, pitched 10 deg down, sees at
    the bottom of a ZED 2i's 68 deg vertical view is at z = 0.8 m (0.78 m is the nearest true depth
    of the demo keyframes); foliage nearer than min_depth is out of the search range (mostly
    unknown, see the tests). 0.5 m searched 80 disparities at VGA where 48 do. ``block_size`` [px]
    is the matching window; ``uniqueness`` [%] rejects ambiguous matches. The post-processing
    parameters are described in the module docstring; ``discontinuity_radius_px`` < 0 means half the
    matching window."""

    min_depth: float = setting(0.7, "m; nearest depth, sets the disparity search range", lo=0, lo_open=True)
    max_depth: float = setting(10.0, "m; farther depth is unknown (NaN)", lo=0, lo_open=True)
    block_size: int = setting(5, "px; SGBM matching window (odd)", lo=1, hi=51)
    uniqueness: int = setting(10, "%; SGBM uniqueness ratio", lo=0, hi=100)
    min_disparity_px: float = setting(1.0, "px; smaller disparities are unknown", lo=0)
    lr_tolerance_px: float = setting(1.0, "px; left-right consistency tolerance", lo=0,
                                     lo_open=True)
    lr_check: str = setting("mirrored", "left-right check: a mirrored second SGBM pass, or the occlusion "
                            "ordering of the left disparities (half the matching cost, a little less "
                            "accurate)", choices=("mirrored", "ordering"))
    discontinuity_jump: float = setting(
        0.1, "relative disparity (= depth) jump between neighbours that marks a silhouette",
        lo=0, lo_open=True)
    discontinuity_radius_px: int = setting(-1, "px invalidated around silhouettes (-1 = block_size // 2)",
                                           lo=-1)
    speckle_rel_range: float = setting(0.05, "relative depth range within one speckle region",
                                       lo=0, lo_open=True)
    speckle_max_area: float = setting(0.0005, "share of the image; smaller regions are removed (0 = off)",
                                      lo=0, hi=1, hi_open=True)
    noise_grey: float = setting(2.0, "grey levels; image noise of the confidence's texture term", lo=0)
    min_confidence: float = setting(0.0, "pixels of lower confidence are unknown", lo=0, hi=1)
    disparity_noise_px: float = setting(0.25, "px; sub-pixel matching noise (floor of the ranges above)",
                                        lo=0, lo_open=True)
    max_depth_error: float = setting(0.6, "m; farther than where the expected depth error reaches this "
                                     "is unknown", lo=0, lo_open=True)

    def __post_init__(self) -> None:
        if self.block_size % 2 == 0 or not self.max_depth > self.min_depth:
            raise ValueError(f"StereoDepthConfig: block_size={self.block_size} must be odd and "
                             f"max_depth={self.max_depth} > min_depth={self.min_depth}")

    @property
    def radius_px(self) -> int:
        return self.block_size // 2 if self.discontinuity_radius_px < 0 else self.discontinuity_radius_px


@dataclass
class StereoResult:
    depth: np.ndarray  # float32 z-depth [m], NaN = unknown
    confidence: np.ndarray  # float32 [0, 1], 0 where depth is unknown
    disparity: np.ndarray  # float32 px, NaN = invalid (after all checks)


class StereoDepth:
    """Rectified stereo pair -> float32 z-depth image in metres (NaN = unknown) and its confidence."""

    def __init__(self, fx: float, baseline: float, config: StereoDepthConfig | None = None,
                 doffs: float = 0.0) -> None:
        if not (fx > 0 and baseline > 0):
            raise ValueError(f"StereoDepth: fx and baseline must be > 0, got fx={fx}, baseline={baseline}")
        self.fx, self.baseline, self.doffs = float(fx), float(baseline), float(doffs)
        self.config = c = config or StereoDepthConfig()
        # the range where the expected depth error z^2 sigma_d / (f B) stays within max_depth_error
        self.max_range = min(c.max_depth, float(np.sqrt(c.max_depth_error * fx * baseline
                                                        / c.disparity_noise_px)))
        max_disp = fx * baseline / c.min_depth - doffs
        self.num_disp = int(np.ceil(max(max_disp, 16) / 16.0) * 16)
        self._sgbm_args = dict(
            minDisparity=0,
            numDisparities=self.num_disp,
            blockSize=c.block_size,
            P1=8 * c.block_size**2,
            P2=32 * c.block_size**2,
            uniquenessRatio=c.uniqueness,
            speckleWindowSize=0,  # speckles are removed with a relative range below
            disp12MaxDiff=1,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )
        self._sgbm = cv2.StereoSGBM_create(**self._sgbm_args)
        self._sgbm_right = None
        if c.lr_check == "mirrored":
            # the mirrored pass runs beside the left one (OpenCV releases the GIL): two cores, half the wall
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sgbm_right")
            self._sgbm_right = cv2.StereoSGBM_create(**self._sgbm_args)  # one matcher per thread

    def _raw(self, reference: np.ndarray, other: np.ndarray,
             matcher: cv2.StereoSGBM | None = None) -> np.ndarray:
        """SGBM disparity of ``reference`` (the left image of the pair), float px, NaN = invalid."""
        pad = self.num_disp
        ref = cv2.copyMakeBorder(reference, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        oth = cv2.copyMakeBorder(other, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
        disp = (matcher or self._sgbm).compute(ref, oth)[:, pad:].astype(np.float32)
        disp *= 1.0 / 16.0  # exact: a power of two
        disp[disp < self.config.min_disparity_px] = np.nan
        return disp

    def compute(self, left: np.ndarray, right: np.ndarray) -> StereoResult:
        """Depth, confidence and checked disparity of a rectified pair (8-bit grey, BGR or BGRA)."""
        if left.shape != right.shape:
            raise ValueError(f"StereoDepth: left {left.shape} and right {right.shape} images differ in size")
        gray_l, gray_r = (to_gray(i) for i in (left, right))
        c = self.config
        if self._sgbm_right is None:
            disp = self._raw(gray_l, gray_r)
            lr_error = _ordering_error(disp)
            texture = window_texture(gray_l, c.block_size, c.noise_grey)
        else:
            mirrored = self._pool.submit(
                self._raw, np.ascontiguousarray(gray_r[:, ::-1]), np.ascontiguousarray(gray_l[:, ::-1]),
                self._sgbm_right)
            # after the mirrored pass, in its thread
            later = self._pool.submit(window_texture, gray_l, c.block_size, c.noise_grey)
            disp = self._raw(gray_l, gray_r)
            lr_error = _lr_error(disp, mirrored.result()[:, ::-1])
            texture = later.result()
        disp[~(lr_error < c.lr_tolerance_px)] = np.nan  # (strict: confidence > 0 where known)
        edge_distance = _discontinuity_distance(_warp(disp, c.discontinuity_jump, c.disparity_noise_px))
        disp[edge_distance <= c.radius_px] = np.nan
        warped = _warp(disp, c.speckle_rel_range, c.disparity_noise_px)
        disp[_speckles(warped, int(c.speckle_max_area * disp.size))] = np.nan
        confidence = (
            np.clip(1.0 - lr_error / c.lr_tolerance_px, 0.0, 1.0)
            * np.clip(edge_distance / (2 * c.radius_px + 1), 0.0, 1.0)
            * texture
        ).astype(np.float32)
        disp[confidence < c.min_confidence] = np.nan
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (self.fx * self.baseline) / (disp + self.doffs)
        unknown = ~(z <= self.max_range)
        z[unknown] = np.nan
        confidence[unknown] = 0.0
        return StereoResult(z.astype(np.float32), confidence, disp)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Checked sub-pixel disparity (float32 px, NaN = invalid) of a rectified pair."""
        return self.compute(left, right).disparity

    def depth(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """z-depth [m] float32, NaN where unknown or beyond ``max_depth``."""
        return self.compute(left, right).depth


def _lr_error(disp: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    """|d_L(x) - d_R(x - d_L(x))| per left pixel (NaN where either is unknown or x - d leaves the image).
    The lookup at the rounded x - d is one nearest-neighbour ``cv2.remap`` (same rounding as np.rint)."""
    h, w = disp.shape
    xr = np.arange(w, dtype=np.float32)[None, :] - np.where(np.isnan(disp), np.float32(0.0), disp)
    err = np.abs(cv2.remap(np.ascontiguousarray(disp_right), xr, _row_map(h, w), cv2.INTER_NEAREST) - disp)
    err[xr < 0] = np.nan
    return err


@functools.cache
def _row_map(h: int, w: int) -> np.ndarray:
    """The y map of a remap along rows (float32 (h, w)), made once per image size (read-only)."""
    rows = np.ascontiguousarray(np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w)))
    rows.flags.writeable = False
    return rows


def _ordering_error(disp: np.ndarray) -> np.ndarray:
    """How far [px] a nearer pixel to the right of each left pixel lands left of it in the right
    image, max(0, (x - d) - min over x' > x of (x' - d')): > 0 = hidden there (occluded); NaN where
    d is unknown or x - d leaves the image."""
    xr = np.arange(disp.shape[1], dtype=np.float32)[None, :] - disp
    landed = np.where(np.isnan(xr), np.inf, xr)  # unknown pixels hide nothing
    right_min = np.full_like(landed, np.inf)
    right_min[:, :-1] = np.minimum.accumulate(landed[:, :0:-1], axis=1)[:, ::-1]
    err = np.maximum(xr - right_min, 0.0)
    err[~(xr >= 0)] = np.nan
    return err


def _warp(disp: np.ndarray, rel: float, min_px: float) -> np.ndarray:
    """Disparity warped so that a unit step is a disparity change of max(rel * d, min_px): relative at
    near range (a jump of depth by a share), absolute where the relative step would fall below the
    matching noise (far range). f(d) = d / m below d0 = m / rel, d0 / m + log(d / d0) / rel above
    (computed in place: one temporary, not the two branches of an np.where)."""
    d0 = min_px / rel
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.divide(disp, d0)
        np.log(out, out=out)
        out /= rel
        out += d0 / min_px
        small = disp < d0
    out[small] = disp[small] / min_px
    return out


def _discontinuity_distance(warped: np.ndarray) -> np.ndarray:
    """Distance [px] to the nearest silhouette pixel: a known pixel whose 3x3 neighbourhood's known
    warped disparities (:func:`_warp`) span more than one step, or that is the nearer side of a hole
    (:func:`_hole_borders`)."""
    kernel = np.ones((3, 3), np.uint8)
    unknown = np.isnan(warped)  # (warped disparities are finite or NaN: one mask, not nan_to_num's four)
    hi = cv2.dilate(np.where(unknown, np.float32(-1e6), warped), kernel)  # NaN: no span
    lo = cv2.erode(np.where(unknown, np.float32(1e6), warped), kernel)
    silhouette = (~unknown & (hi - lo > 1.0)) | _hole_borders(warped)
    return cv2.distanceTransform((~silhouette).astype(np.uint8), cv2.DIST_L2, 3)


def _hole_borders(warped: np.ndarray) -> np.ndarray:
    """Known pixels beside a run of unknown ones (along a row or a column) that are more than one
    warped step nearer than the first known pixel beyond the run, or whose run reaches the image
    border.  A hole next to a silhouette is the background the foreground hides from the other view
    (occlusion): the foreground's border pixels may carry its disparity onto the background
    (fattening) and go, while the background's border pixels, a far plant seen through a gap of the
    near line, are measured as well as the rest of it.  A hole inside one surface (a failed match)
    marks nothing."""
    return _row_hole_borders(warped) | _row_hole_borders(np.ascontiguousarray(warped.T)).T


def _row_hole_borders(a: np.ndarray) -> np.ndarray:
    """:func:`_hole_borders` along the rows of ``a`` alone, from the known pixels in row-major order:
    two consecutive ones more than a pixel apart bound a hole (the same row) or are each the end of
    a run reaching the border (two rows)."""
    h, n = a.shape
    v = a.ravel()
    k = np.flatnonzero(np.isfinite(v))
    out = np.zeros(h * n, bool)
    if not k.size:
        return out.reshape(h, n)
    col = k % n
    cur, nxt = k[:-1], k[1:]
    same_row = (nxt - col[1:]) == (cur - col[:-1])
    hole = nxt - cur > 1
    with np.errstate(invalid="ignore"):
        step = v[cur] - v[nxt]  # > 0: the left pixel is nearer
    out[cur[hole & (col[:-1] < n - 1) & (~same_row | (step > 1.0))]] = True
    out[nxt[hole & (col[1:] > 0) & (~same_row | (-step > 1.0))]] = True
    out[k[0]] |= col[0] > 0  # the first and last known pixels face runs that reach the border
    out[k[-1]] |= col[-1] < n - 1
    return out.reshape(h, n)


def _speckles(warped: np.ndarray, max_area: int) -> np.ndarray:
    """Mask of connected regions (4-neighbours within one warped step) of at most ``max_area`` px."""
    if max_area <= 0:
        return np.zeros(warped.shape, bool)
    q = np.where(np.isfinite(warped), np.rint(warped), _INVALID_Q).astype(np.int16)
    filtered = q.copy()
    cv2.filterSpeckles(filtered, _INVALID_Q, max_area, 1)
    return (filtered == _INVALID_Q) & (q != _INVALID_Q)


def window_texture(gray: np.ndarray, block: int, noise: float) -> np.ndarray:
    """var / (var + noise²) of the grey values in the matching window: ~0 where matching is a guess."""
    g = gray.astype(np.float32)
    mean = cv2.blur(g, (block, block))
    var = np.maximum(cv2.blur(g * g, (block, block)) - mean * mean, 0.0)
    return var / (var + noise * noise + 1e-6)
