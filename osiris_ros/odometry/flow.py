"""Frame-to-frame motion from optical flow: the motion prior at start, after a loss and in fast turns.

The keypoints tracked in the previous frame (with their 3-D map points) are followed into the new
image by pyramidal Lucas-Kanade optical flow (Bouguet 2000) with a forward-backward consistency
check (Kalal et al. 2010); the camera pose then follows from PnP RANSAC on those 2-D/3-D pairs.
Unlike the guided map search it needs no motion prediction (the pyramid handles shifts of tens of
pixels), so it seeds the local-map tracking when the constant-velocity model is wrong.

With ``track_frames`` it is also the tracker of the frames between keyframes: following a few
hundred points costs a fraction of detecting and describing ORB on the whole image, and between two
keyframes (a few frames, the map points fixed) nothing else is needed; the front ends of VINS-Mono
(Qin et al. 2018) and OKVIS track this way. A keyframe is still matched by ORB against the local map
(stereo.py, tracking.py), which re-finds points the flow lost and bounds its drift. It is off by
default: the flow keeps following points that ORB matching would have lost, so the tracked-points
keyframe rule fires less and keyframes fall at other moments (on the demo bag 71 instead of 86), and
the VO's yaw is sensitive to where they fall -- measured on our bags: the demo, the car bag and the
hard U-turn track better with it, the vineyard lane drifts 0.3-0.4 deg more in yaw (unaligned ATE
0.18 against 0.03 m) and the U-turn a little more. That sensitivity is the VO's, not the flow's: the
flow's pose of a frame is the ORB pose of the same frame against the same map within 0.04 deg (no
bias), and moving the ORB-only VO's own keyframe rule by 10 % (min_tracked_ratio 0.45 / 0.55) moves
its vineyard ATE from 0.03 to 0.11 / 0.17 m unaligned, while the flow's at min_translation_m 0.44
gives 0.03 (README, "Less VO CPU"). Turn it on where CPU is short (a 2-core robot at 15 Hz) and
check the trajectory on your own bags.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from osiris_ros.settings import setting

from .stereo import StereoCamera
from .tracking import invert, reprojection_errors, rt_to_se3, se3_to_rt, transform


@dataclass
class FlowConfig:
    window_px: int = setting(21, "px; Lucas-Kanade window", lo=3)
    pyramid_levels: int = setting(4, "LK pyramid levels (4 follow shifts of ~2^4 half-windows)", lo=0, hi=8)
    max_fb_error_px: float = setting(1.0, "px; forward-backward flow error accepted", lo=0, lo_open=True)
    reproj_px: float = setting(2.0, "px; PnP RANSAC inlier threshold of the flow pose", lo=0, lo_open=True)
    min_inliers: int = setting(20, "fewer PnP inliers: no flow pose", lo=4)
    max_points: int = setting(400, "previous-frame points followed (evenly subsampled)", lo=1)
    track_frames: bool = setting(
        False, "a frame that makes no keyframe takes its pose from the flow alone (no ORB on it): "
        "about 40 % less VO CPU; off by default (keyframes then fall elsewhere, see flow.py)"
    )
    track_min_inliers: int = setting(
        60, "PnP inliers a frame tracked by flow alone needs; fewer: ORB tracking against the map", lo=4
    )
    track_levels: int = setting(
        2, "LK pyramid levels when the flow starts at the predicted projections (a few px off)", lo=0, hi=8
    )


@dataclass
class FlowEstimate:
    T_wc: np.ndarray  # camera pose in the VO world
    n_inliers: int
    xy: np.ndarray  # (K, 2) inlier positions in the new frame
    points_w: np.ndarray  # (K, 3) their world points


class FlowTracker:
    """Remembers one frame's image and tracked 2-D/3-D points; estimates the next frame's pose."""

    def __init__(self, cam: StereoCamera, cfg: FlowConfig | None = None):
        self.cam = cam
        self.cfg = cfg or FlowConfig()
        self.K = cam.K
        self.prev_gray: np.ndarray | None = None
        self.prev_xy = np.zeros((0, 2), np.float32)
        self.prev_pts = np.zeros((0, 3))

    def remember(self, gray: np.ndarray, xy: np.ndarray, points_w: np.ndarray) -> None:
        """Keep this frame's image and its keypoints with known world points."""
        n = len(xy)
        if n > self.cfg.max_points:
            keep = np.linspace(0, n - 1, self.cfg.max_points).astype(np.int64)
            xy, points_w = xy[keep], points_w[keep]
        self.prev_gray = gray
        self.prev_xy = np.asarray(xy, np.float32).reshape(-1, 2)
        self.prev_pts = np.asarray(points_w, float).reshape(-1, 3)

    def forget(self) -> None:
        self.prev_gray = None
        self.prev_xy = np.zeros((0, 2), np.float32)
        self.prev_pts = np.zeros((0, 3))

    def estimate(self, gray: np.ndarray, T_wc_guess: np.ndarray) -> FlowEstimate | None:
        """Pose of `gray` from the remembered frame, or None (too few points survive)."""
        c = self.cfg
        if self.prev_gray is None or len(self.prev_xy) < c.min_inliers:
            return None
        p1, ok = track_lk(self.prev_gray, gray, self.prev_xy, c.window_px, c.pyramid_levels,
                          c.max_fb_error_px)
        ok &= (p1[:, 0] >= 0) & (p1[:, 0] < self.cam.width) & (p1[:, 1] >= 0) & (p1[:, 1] < self.cam.height)
        if ok.sum() < c.min_inliers:
            return None
        pts, xy = self.prev_pts[ok], p1[ok].astype(np.float64)
        rvec, tvec = se3_to_rt(invert(T_wc_guess))
        found, rvec, tvec, inl = cv2.solvePnPRansac(
            pts, xy, self.K, None, rvec, tvec, useExtrinsicGuess=True, iterationsCount=200,
            reprojectionError=c.reproj_px, confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
        )
        if not found or inl is None or len(inl) < c.min_inliers:
            return None
        inl = inl[:, 0]
        rvec, tvec = cv2.solvePnPRefineLM(pts[inl], xy[inl], self.K, None, rvec, tvec)
        return FlowEstimate(invert(rt_to_se3(rvec, tvec)), len(inl), xy[inl], pts[inl])

    def follow(self, gray: np.ndarray, T_wc_pred: np.ndarray) -> FlowEstimate | None:
        """Pose of the next frame between keyframes from the remembered points and a motion prediction,
        or None (too few inliers: the caller tracks the frame by ORB against the map).

        Each point's flow starts at its map point's projection at the predicted pose, so a shallow
        pyramid suffices and no backward pass is needed: the map point, not the flow's symmetry,
        rejects a bad track. The pose is refined from the prediction by Levenberg-Marquardt with
        inlier gates shrinking from 4 to 1 times ``reproj_px`` (a prediction a few px off is pulled in,
        a track that slid onto other texture is left out).
        """
        c = self.cfg
        if self.prev_gray is None or len(self.prev_xy) < c.track_min_inliers:
            return None
        T_cw = invert(T_wc_pred)
        pc = transform(T_cw, self.prev_pts)
        front = pc[:, 2] > 0.1
        guess = self.prev_xy.copy()
        guess[front] = self.cam.project(pc[front])
        lk = dict(lk_params(c.window_px, c.track_levels), flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(self.prev_gray, gray, self.prev_xy.reshape(-1, 1, 2),
                                             guess.reshape(-1, 1, 2), **lk)
        p1 = p1.reshape(-1, 2)
        ok = (st.ravel() == 1) & front & (p1[:, 0] >= 0) & (p1[:, 0] < self.cam.width) \
            & (p1[:, 1] >= 0) & (p1[:, 1] < self.cam.height)
        pts, xy = self.prev_pts[ok], p1[ok].astype(np.float64)
        inl = np.zeros(len(pts), bool)
        for gate in (4.0, 2.0, 1.0):
            inl = reprojection_errors(self.cam, T_cw, pts, xy) < gate * c.reproj_px
            if inl.sum() < c.track_min_inliers:
                return None
            rvec, tvec = se3_to_rt(T_cw)
            rvec, tvec = cv2.solvePnPRefineLM(pts[inl], xy[inl], self.K, None, rvec, tvec)
            T_cw = rt_to_se3(rvec, tvec)
        inl = reprojection_errors(self.cam, T_cw, pts, xy) < c.reproj_px
        if inl.sum() < c.track_min_inliers:
            return None
        return FlowEstimate(invert(T_cw), int(inl.sum()), xy[inl], pts[inl])


def lk_params(window_px: int, levels: int) -> dict:
    """calcOpticalFlowPyrLK's window, pyramid depth and stopping rule (20 iterations or 0.03 px)."""
    return dict(winSize=(window_px, window_px), maxLevel=levels,
                criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))


def track_lk(src: np.ndarray, dst: np.ndarray, pts: np.ndarray, window_px: int, levels: int,
             max_fb_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Points ``pts`` (N, 2) of grey image ``src`` tracked into ``dst`` by pyramidal Lucas-Kanade, with
    the forward-backward check: (positions in ``dst`` (N, 2) float32, ok (N,) bool: tracked both ways
    and back to within ``max_fb_px`` of the start; a match that is not mutual is a mismatch)."""
    lk = lk_params(window_px, levels)
    p0 = np.asarray(pts, np.float32).reshape(-1, 1, 2)
    if not len(p0):
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(src, dst, p0, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(dst, src, p1, None, **lk)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    return p1.reshape(-1, 2), (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < max_fb_px)
