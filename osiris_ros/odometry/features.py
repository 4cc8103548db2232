"""ORB features with grid bucketing (paper III-A: ego-motion front end).

ORB (Rublee et al., ICCV 2011) keypoints are detected on the rectified image, then
bucketed on a regular grid so that every cell keeps at most its strongest responses
(the spread that ORB-SLAM obtains with its per-cell FAST thresholds, Mur-Artal et al.
2015). Descriptors are only computed for the kept keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter

import cv2
import numpy as np

from osiris_ros.settings import setting


@dataclass
class FeatureConfig:
    """ORB and bucketing parameters (pixels refer to the full-resolution image)."""

    n_features: int = setting(1200, "ORB keypoints kept per image after bucketing", lo=1)
    scale_factor: float = setting(1.2, "pyramid scale between ORB levels", lo=1, lo_open=True, hi=2)
    n_levels: int = setting(4, "ORB pyramid levels", lo=1, hi=16)
    fast_threshold: int = setting(12, "FAST intensity threshold, grey levels", lo=1, hi=255)
    grid_cols: int = setting(14, "bucketing cells across the image width (square cells)", lo=1)
    oversample: float = setting(2.0, "detected / kept keypoints before bucketing", lo=1)
    # Low texture (grass, sky, blur): cells left with fewer than refill_fraction of their share are
    # detected again with min_fast_threshold (ORB-SLAM's per-cell FAST fallback, 20 -> 7).
    min_fast_threshold: int = setting(
        5, "FAST threshold of the low-texture refill pass, grey levels", lo=1, hi=255
    )
    refill_fraction: float = setting(
        0.25, "cells with fewer keypoints than this share of theirs are refilled (0 = never)", lo=0, hi=1
    )


@dataclass
class Features:
    """Keypoints of one image: pixel positions, pyramid octave, ORB descriptors."""

    xy: np.ndarray  # (N, 2) float32 pixel coordinates
    octave: np.ndarray  # (N,) int pyramid level
    desc: np.ndarray  # (N, 32) uint8 ORB descriptors

    def __len__(self) -> int:
        return len(self.xy)


#: ORB's patch size and image border, px at each pyramid level
PATCH_PX = 19


class OrbExtractor:
    """Grid-bucketed ORB detector/descriptor for one camera resolution."""

    def __init__(self, cfg: FeatureConfig | None = None):
        self.cfg = cfg or FeatureConfig()
        c = self.cfg
        self._orb = cv2.ORB_create(
            nfeatures=int(c.n_features * c.oversample),
            scaleFactor=c.scale_factor,
            nlevels=c.n_levels,
            edgeThreshold=PATCH_PX,
            patchSize=PATCH_PX,
            fastThreshold=c.fast_threshold,
        )
        self._orb_low: cv2.ORB | None = None  # low-threshold detector of the refill pass, made on demand

    def scale(self, octave: np.ndarray) -> np.ndarray:
        """Pixel scale of each keypoint's pyramid level."""
        return self.cfg.scale_factor ** octave.astype(np.float32)

    def detect(self, gray: np.ndarray) -> Features:
        """Detect, bucket and describe ORB keypoints on an 8-bit grey image."""
        if gray.ndim != 2 or gray.dtype != np.uint8:
            raise ValueError(f"ORB needs a 2-D uint8 grey image, got shape {gray.shape} dtype {gray.dtype}")
        kps = self._bucket(self._orb.detect(gray, None), gray.shape)
        if self.cfg.refill_fraction > 0 and len(kps) < self.cfg.n_features:
            kps = self._refill(gray, kps)
        kps, desc = self._orb.compute(gray, kps)
        if desc is None or not kps:
            return Features(np.zeros((0, 2), np.float32), np.zeros(0, np.int32), np.zeros((0, 32), np.uint8))
        xy = keypoint_xy(kps)
        octave = np.fromiter(map(_OCTAVE, kps), np.int32, len(kps))
        return Features(self._level0_coordinates(xy, octave, gray.shape), octave, desc)

    def _cells(self, shape: tuple[int, int]) -> tuple[float, int, int]:
        """Bucketing cell size (px) and the number of cell columns and rows."""
        h, w = shape
        size = w / max(1, self.cfg.grid_cols)
        return size, max(1, int(np.ceil(w / size))), max(1, int(np.ceil(h / size)))

    def _refill(self, gray: np.ndarray, kps: list) -> list:
        """Detect again with the low FAST threshold inside under-filled cells, then re-bucket."""
        mask = self._poor_cells(gray.shape, kps)
        if mask is None:
            return kps
        extra = self._detect_low(gray, mask)
        return self._bucket(tuple(kps) + tuple(extra), gray.shape) if extra else kps

    def _poor_cells(self, shape: tuple[int, int], kps: list) -> np.ndarray | None:
        """Mask (255) of the cells with fewer keypoints than refill_fraction of their share; None if none."""
        c = self.cfg
        size, ncols, nrows = self._cells(shape)
        xy = keypoint_xy(kps)
        cell = (xy[:, 1] // size).astype(np.int64) * ncols + (xy[:, 0] // size).astype(np.int64)
        counts = np.bincount(cell, minlength=ncols * nrows)
        share = c.n_features / (ncols * nrows)
        poor = np.flatnonzero(counts < c.refill_fraction * share)
        if len(poor) == 0:
            return None
        mask = np.zeros(shape, np.uint8)
        for k in poor:
            r, q = divmod(int(k), ncols)
            mask[int(r * size) : int((r + 1) * size), int(q * size) : int((q + 1) * size)] = 255
        return mask

    def _detect_low(self, gray: np.ndarray, mask: np.ndarray) -> tuple:
        """The low-threshold ORB keypoints of the whole image inside `mask`.

        FAST's cost goes with the texture it searches, and a mask only filters its corners
        afterwards: beyond the mask and the detector's reach around it (its patch at the coarsest
        level: corner test, non-maximum suppression, Harris window, orientation patch) the image is
        made flat, so the same keypoints come out for less (searching the whole image at the low
        threshold cost about twice the first detection, on a quarter of the demo's images)."""
        c = self.cfg
        if self._orb_low is None:
            self._orb_low = cv2.ORB_create(
                nfeatures=int(c.n_features * c.oversample), scaleFactor=c.scale_factor, nlevels=c.n_levels,
                edgeThreshold=PATCH_PX, patchSize=PATCH_PX, fastThreshold=c.min_fast_threshold,
            )
        reach = int(np.ceil(PATCH_PX * c.scale_factor ** (c.n_levels - 1)))
        near = cv2.dilate(mask, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8))
        return tuple(self._orb_low.detect(np.where(near > 0, gray, np.uint8(0)), mask))

    def _level0_coordinates(self, xy: np.ndarray, octave: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Exact level-0 pixel coordinates of ORB keypoints.

        OpenCV reports a level-L keypoint as x_L * s^L, but level L is an INTER_LINEAR resize
        to round(W / s^L) x round(H / s^L), which maps pixel centres as x0 = (x_L + 0.5) k - 0.5
        with the per-axis factor k = W / round(W / s^L). The difference (up to ~0.4 px at
        VGA, measured) biases keypoints seen at another octave than when triangulated.
        """
        h, w = shape
        s = self.scale(octave).astype(np.float64)
        kx = w / np.round(w / s)
        ky = h / np.round(h / s)
        out = np.empty_like(xy)
        out[:, 0] = (xy[:, 0] / s + 0.5) * kx - 0.5
        out[:, 1] = (xy[:, 1] / s + 0.5) * ky - 0.5
        return out

    def _bucket(self, kps: tuple, shape: tuple[int, int]) -> list:
        """Keep at most n_features / n_cells strongest keypoints per grid cell (ties by response)."""
        if not kps:
            return []
        c = self.cfg
        size, ncols, nrows = self._cells(shape)
        xy = keypoint_xy(kps)
        resp = np.fromiter(map(_RESPONSE, kps), np.float32, len(kps))
        cell = (xy[:, 1] // size).astype(np.int64) * ncols + (xy[:, 0] // size).astype(np.int64)
        order = np.lexsort((-resp, cell))
        cell_sorted = cell[order]
        first = np.searchsorted(cell_sorted, cell_sorted, side="left")
        rank = np.arange(len(order)) - first
        rank_of = np.empty_like(rank)
        rank_of[order] = rank
        per_cell = max(1, int(np.ceil(c.n_features / (ncols * nrows))) * 2)
        keep = np.flatnonzero(rank_of < per_cell)
        if len(keep) > c.n_features:
            # Round-robin over cells (rank within its cell first), response breaks ties.
            keep = keep[np.lexsort((-resp[keep], rank_of[keep]))[: c.n_features]]
        return [kps[i] for i in keep]


_OCTAVE, _RESPONSE = attrgetter("octave"), attrgetter("response")


def keypoint_xy(kps) -> np.ndarray:
    """(N, 2) float32 positions of cv2.KeyPoints (cv2.KeyPoint_convert: one C++ loop; reading
    ``k.pt`` in Python costs ~1 us per keypoint, milliseconds per image)."""
    if not kps:
        return np.zeros((0, 2), np.float32)
    return cv2.KeyPoint_convert(kps).reshape(-1, 2)


def to_gray(img: np.ndarray) -> np.ndarray:
    """8-bit grey from mono8 (H,W), BGR (H,W,3) or BGRA (H,W,4) arrays (ZED publishes bgra8)."""
    if img.dtype != np.uint8:
        raise ValueError(f"stereo VO needs 8-bit images (mono8, bgr8, bgra8), got dtype {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"stereo VO needs a grey, BGR or BGRA image, got shape {img.shape}")
