"""StereoVO: the ego-motion stage of Osiris (paper III-A; ORB-SLAM-style stereo VO).

Per frame: ORB on the rectified left image, tracking against the local map
(tracking.py). When the keyframe selector fires, ORB on the right image, row-constrained
stereo matching and triangulation (stereo.py) add the keyframe's new points to the
local map. If tracking is lost the pose continues from the last good one with a
constant-velocity prediction and the local map is re-initialised from this frame's
stereo points (status "lost"), so the trajectory never jumps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from osiris_ros.settings import setting

from .features import FeatureConfig, Features, OrbExtractor
from .keyframes import KeyframeConfig, KeyframeSelector
from .stereo import StereoCamera, StereoConfig, StereoMatcher
from .tracking import LocalMap, Tracker, TrackingConfig, invert, transform
from .world import MountConfig, base_T_camera, fit_ground_plane, mount_from_ground_plane

log = logging.getLogger(__name__)


@dataclass
class VOConfig:
    features: FeatureConfig = field(default_factory=FeatureConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    mount: MountConfig = field(default_factory=MountConfig)
    local_map_keyframes: int = setting(5, "keyframes whose points form the local map", lo=1)
    min_stereo_points: int = setting(50, "a keyframe needs this many triangulated points", lo=1)
    constant_velocity: bool = setting(True, "predict with the last inter-frame motion")


@dataclass
class VOResult:
    stamp_ns: int
    pose_base: np.ndarray  # 4x4 base_link in odom
    pose_cam: np.ndarray  # 4x4 left optical frame in odom
    is_keyframe: bool
    tracked: int  # map points matched before outlier rejection
    n_inliers: int
    status: str  # "initialized" | "ok" | "recovered" (global re-matching) | "lost" (map re-initialised)
    keyframe_reason: str | None = None


class StereoVO:
    """Stereo ORB visual odometry with keyframe selection for one rectified camera pair."""

    def __init__(self, cam: StereoCamera, cfg: VOConfig | None = None):
        self.cam = cam
        self.cfg = cfg or VOConfig()
        c = self.cfg
        self.orb = OrbExtractor(c.features)
        self.stereo = StereoMatcher(cam, c.stereo, c.features.scale_factor)
        self.tracker = Tracker(cam, c.tracking, c.features.scale_factor)
        self.selector = KeyframeSelector(c.keyframes)
        self.map = LocalMap(c.local_map_keyframes)
        self.T_base_cam = base_T_camera(
            c.mount.camera_height, c.mount.camera_pitch_deg, c.mount.camera_roll_deg
        )
        self.T_wc: np.ndarray | None = None  # camera pose in the VO world (= first camera frame)
        self.T_odom_c0 = self.T_base_cam.copy()  # the VO world in odom (base_link of the first frame)
        self.velocity = np.eye(4)
        self.kf_id = -1
        self.kf_tracked: int | None = None  # inliers of the first frame tracked after the last keyframe

    def process(self, stamp_ns: int, left_gray: np.ndarray, right_gray: np.ndarray) -> VOResult:
        """Track one rectified stereo pair (8-bit grey, the CameraInfo size)."""
        for name, img in (("left", left_gray), ("right", right_gray)):
            if img.shape != (self.cam.height, self.cam.width) or img.dtype != np.uint8:
                raise ValueError(
                    f"{name} image must be uint8 {self.cam.height}x{self.cam.width} (from CameraInfo), "
                    f"got {img.dtype} {img.shape}"
                )
        feats = self.orb.detect(left_gray)
        if self.T_wc is None:
            return self._initialise(stamp_ns, feats, left_gray, right_gray)
        T_pred = self.T_wc @ self.velocity if self.cfg.constant_velocity else self.T_wc
        tr = self.tracker.track(feats, self.map, T_pred)
        if not tr.ok:
            return self._lost(stamp_ns, feats, left_gray, right_gray, T_pred, tr.n_matches)
        self.velocity = invert(self.T_wc) @ tr.T_wc
        self.T_wc = tr.T_wc
        if self.kf_tracked is None:
            self.kf_tracked = len(tr.map_idx)
        ratio = len(tr.map_idx) / max(self.kf_tracked, 1)
        reason = self.selector.decide(self.T_wc, ratio)
        is_kf = False
        if reason is not None:
            is_kf = self._add_keyframe(feats, left_gray, right_gray, tr.map_idx, tr.feat_idx)
        status = "ok" if tr.guided else "recovered"
        return self._result(stamp_ns, is_kf, tr.n_matches, len(tr.map_idx), status, reason if is_kf else None)

    # -- internals ---------------------------------------------------------------------------
    def _result(self, stamp_ns, is_kf, tracked, inliers, status, reason) -> VOResult:
        pose_cam = self.T_odom_c0 @ self.T_wc
        return VOResult(
            stamp_ns, pose_cam @ invert(self.T_base_cam), pose_cam, is_kf, tracked, inliers, status, reason
        )

    def _initialise(self, stamp_ns, feats, left_gray, right_gray) -> VOResult:
        self.T_wc = np.eye(4)
        right = self.orb.detect(right_gray)
        sm = self.stereo.match(feats, right, left_gray, right_gray)
        if self.cfg.mount.estimate_ground:
            self._estimate_mount(feats, sm)
        self.T_odom_c0 = self.T_base_cam.copy()  # after a ground-plane estimate of the mount
        is_kf = self._seed(feats, sm, np.zeros(0, np.int64), np.zeros(0, np.int64))
        if not is_kf:
            log.warning(
                "VO start: only %d stereo points (need %d); retrying next frame",
                len(sm),
                self.cfg.min_stereo_points,
            )
            self.T_wc = None
            pose = self.T_base_cam
            return VOResult(stamp_ns, np.eye(4), pose, False, 0, 0, "lost", None)
        return self._result(stamp_ns, True, len(sm), len(sm), "initialized", "first")

    def _estimate_mount(self, feats: Features, sm) -> None:
        lower = feats.xy[sm.left_idx, 1] > self.cam.height * 0.5
        plane = fit_ground_plane(sm.points[lower], self.cfg.mount)
        if plane is None:
            log.warning("ground plane not found in the first frame; using the configured camera mount")
            return
        h, pitch, roll = mount_from_ground_plane(*plane)
        log.info("ground plane: camera height %.3f m, pitch %.2f deg, roll %.2f deg", h, pitch, roll)
        self.T_base_cam = base_T_camera(h, pitch, roll)

    def _add_keyframe(self, feats, left_gray, right_gray, map_idx, feat_idx) -> bool:
        right = self.orb.detect(right_gray)
        sm = self.stereo.match(feats, right, left_gray, right_gray)
        return self._seed(feats, sm, map_idx, feat_idx)

    def _seed(self, feats, sm, map_idx, feat_idx) -> bool:
        """Make the current frame a keyframe: re-observed points stay, new stereo points join."""
        if len(sm) < self.cfg.min_stereo_points and len(map_idx) < self.cfg.min_stereo_points:
            return False
        self.kf_id += 1
        self.map.touch(map_idx, self.kf_id)
        new = ~np.isin(sm.left_idx, feat_idx)
        pts_w = transform(self.T_wc, sm.points[new])
        self.map.add(pts_w, feats.desc[sm.left_idx[new]], self.kf_id)
        self.map.prune(self.kf_id)
        self.kf_tracked = None
        self.selector.accept(self.T_wc)
        return True

    def _lost(self, stamp_ns, feats, left_gray, right_gray, T_pred, n_matches) -> VOResult:
        """Continue from the prediction and rebuild the local map from this frame."""
        log.warning("tracking lost at %d ns (%d matches); re-initialising the local map", stamp_ns, n_matches)
        self.T_wc = T_pred
        self.map.reset()
        right = self.orb.detect(right_gray)
        sm = self.stereo.match(feats, right, left_gray, right_gray)
        self._seed(feats, sm, np.zeros(0, np.int64), np.zeros(0, np.int64))
        return self._result(stamp_ns, False, n_matches, 0, "lost", None)
