"""Dense depth of a rectified stereo pair by semi-global matching (Hirschmüller, PAMI 2008).

OpenCV's StereoSGBM on the rectified left/right images, disparity -> metric z-depth with
Z = fx * B / (d + doffs) (doffs = cx_right - cx_left, zero for ZED rectified pairs). Pixels whose
disparity is invalid, below ``min_disparity_px`` or beyond ``max_depth`` are NaN, the unknown value of
``/osiris/keyframe/depth``. This is the classical backend of depth_node; the paper's learned
PyDNet2-style network has no weights we can ship yet.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from osiris_ros.settings import setting


@dataclass(frozen=True)
class StereoDepthConfig:
    """``max_depth`` [m]: beyond it stereo on a 0.12 m baseline is too coarse to map with.
    ``min_depth`` [m] sets the disparity search range; ``block_size`` [px] is the matching window;
    ``uniqueness`` [%] rejects ambiguous matches; ``speckle_*`` removes small disparity blobs."""

    min_depth: float = setting(0.5, "m; nearest depth, sets the disparity search range", lo=0, lo_open=True)
    max_depth: float = setting(10.0, "m; farther depth is unknown (NaN)", lo=0, lo_open=True)
    block_size: int = setting(5, "px; SGBM matching window (odd)", lo=1, hi=51)
    uniqueness: int = setting(10, "%; SGBM uniqueness ratio", lo=0, hi=100)
    speckle_window: int = setting(100, "px; disparity blobs smaller than this are removed (0 = off)", lo=0)
    speckle_range: int = setting(2, "px; disparity variation within one speckle blob", lo=0)
    min_disparity_px: float = setting(1.0, "px; smaller disparities are unknown", lo=0)


class StereoDepth:
    """Rectified stereo pair -> float32 z-depth image in metres (NaN = unknown)."""

    def __init__(self, fx: float, baseline: float, config: StereoDepthConfig | None = None,
                 doffs: float = 0.0) -> None:
        if not (fx > 0 and baseline > 0):
            raise ValueError(f"StereoDepth: fx and baseline must be > 0, got fx={fx}, baseline={baseline}")
        self.fx, self.baseline, self.doffs = float(fx), float(baseline), float(doffs)
        self.config = config or StereoDepthConfig()
        c = self.config
        max_disp = fx * baseline / c.min_depth - doffs
        num_disp = int(np.ceil(max(max_disp, 16) / 16.0) * 16)
        channels = 1
        self._sgbm = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=num_disp,
            blockSize=c.block_size,
            P1=8 * channels * c.block_size**2,
            P2=32 * channels * c.block_size**2,
            uniquenessRatio=c.uniqueness,
            speckleWindowSize=c.speckle_window,
            speckleRange=c.speckle_range,
            disp12MaxDiff=1,
            mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
        )

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Sub-pixel disparity (float32 px, NaN = invalid) of a rectified pair (gray or BGR)."""
        if left.shape != right.shape:
            raise ValueError(f"StereoDepth: left {left.shape} and right {right.shape} images differ in size")
        gray_l, gray_r = (cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) if i.ndim == 3 else i for i in (left, right))
        disp = self._sgbm.compute(gray_l, gray_r).astype(np.float32) / 16.0
        disp[disp < self.config.min_disparity_px] = np.nan
        return disp

    def depth(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """z-depth [m] float32, NaN where unknown or beyond ``max_depth``."""
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (self.fx * self.baseline) / (self.disparity(left, right) + self.doffs)
        z[~(z <= self.config.max_depth)] = np.nan
        return z.astype(np.float32)
