"""StereoVO: the ego-motion stage of Osiris (paper III-A; ORB-SLAM-style stereo VO).

Per frame: ORB on the rectified left image, tracking against the local map (tracking.py) from a
motion prior (wheel odometry when given, else constant velocity, scaled to the stamp gap when frames
were dropped); when the guided search fails the prior is re-seeded by frame-to-frame optical flow
(flow.py), then by global matching. With ``flow.track_frames`` a frame is first followed by optical
flow from the previous one, and if that tracks it and it makes no keyframe, that is its pose (no
ORB on it); a keyframe is then tracked by ORB from the flow's pose. When the keyframe selector fires, ORB on
the right image, row-constrained stereo matching and triangulation (stereo.py) add the keyframe's
new points to the local map.
If the map cannot be tracked, the pose takes the best remaining estimate: optical flow from the
previous frame ("flow"), else the wheel odometry ("odometry"), else constant-velocity dead
reckoning for at most `max_dead_reckoning_s`, then the pose holds ("lost": the only status that is
a loss); the local map is re-initialised from the current frame when it has enough stereo points,
so the trajectory never jumps and tracking resumes at once.
With an IMU (`add_imu`: stamped specific force and angular rate, e.g. the ZED 2i's), each keyframe
gets the gravity direction measured over the window before it (gravity.py), gravity's direction in
the VO world is fixed from the first `imu.init_keyframes` of them, and the local BA keeps every
keyframe's roll and pitch to it (local_ba.py): without it stereo VO drifts in roll and pitch.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from osiris_ros.settings import setting

from .features import FeatureConfig, Features, OrbExtractor
from .flow import FlowConfig, FlowEstimate, FlowTracker
from .gravity import GravityEstimator, GravityMeasurement, ImuConfig
from .keyframes import KeyframeConfig, KeyframeSelector
from .local_ba import BAConfig, KeyframeObservations, LocalBundleAdjuster
from .stereo import StereoCamera, StereoConfig, StereoMatcher
from .tracking import LocalMap, Tracker, TrackingConfig, invert, se3_power, transform
from .world import MountConfig, base_T_camera, fit_ground_plane, mount_from_ground_plane

log = logging.getLogger(__name__)

#: statuses whose pose is measured (vision or odometry); "lost" = dead reckoning, "initializing" = no pose
MEASURED = ("initialized", "ok", "recovered", "flow", "odometry")
#: stamp gaps within this fraction of the last one are "even" (driver jitter): the motion prior is the
#: last motion as measured; beyond it (a dropped frame is +100 %) it is scaled to the gap
EVEN_GAP = 0.2


@dataclass
class VOConfig:
    features: FeatureConfig = field(default_factory=FeatureConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    mount: MountConfig = field(default_factory=MountConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    ba: BAConfig = field(default_factory=BAConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    local_map_keyframes: int = setting(5, "keyframes whose points form the local map", lo=1)
    min_stereo_points: int = setting(
        30, "stereo points a keyframe (or a re-initialised map) needs", lo=1
    )
    constant_velocity: bool = setting(True, "predict with the last inter-frame motion (without odometry)")
    max_dead_reckoning_s: float = setting(
        1.0, "s; constant-velocity prediction while lost, then the pose holds", lo=0
    )


@dataclass
class VOResult:
    stamp_ns: int
    pose_base: np.ndarray  # 4x4 base_link in odom
    pose_cam: np.ndarray  # 4x4 left optical frame in odom
    is_keyframe: bool
    tracked: int  # map points matched before outlier rejection
    n_inliers: int
    # "initializing" (no stereo start yet) | "initialized" | "ok" | "recovered" (global re-matching)
    # | "flow" (frame-to-frame flow, map re-initialised) | "odometry" (wheel odometry) | "lost"
    status: str
    keyframe_reason: str | None = None
    flow_only: bool = False  # tracked by optical flow alone (no ORB on this frame: flow.track_frames)


class StereoVO:
    """Stereo ORB visual odometry with keyframe selection for one rectified camera pair."""

    def __init__(self, cam: StereoCamera, cfg: VOConfig | None = None):
        self.cam = cam
        self.cfg = cfg or VOConfig()
        c = self.cfg
        self.orb = OrbExtractor(c.features)
        self.stereo = StereoMatcher(cam, c.stereo, c.features.scale_factor)
        self.tracker = Tracker(cam, c.tracking, c.features.scale_factor)
        self.flow = FlowTracker(cam, c.flow)
        self.selector = KeyframeSelector(c.keyframes)
        self.map = LocalMap(c.local_map_keyframes)
        self.ba = LocalBundleAdjuster(cam, c.ba)
        self.T_base_cam = base_T_camera(
            c.mount.camera_height, c.mount.camera_pitch_deg, c.mount.camera_roll_deg
        )
        self.T_wc: np.ndarray | None = None  # camera pose in the VO world (= first camera frame)
        self.T_odom_c0 = self.T_base_cam.copy()  # the VO world in odom (base_link of the first frame)
        self.velocity = np.eye(4)  # camera motion over velocity_dt_ns (constant-velocity prior)
        self.velocity_dt_ns: int | None = None
        self.prev_ns: int | None = None  # stamp of the frame T_wc belongs to
        self.kf_id = -1
        self.kf_tracked: int | None = None  # inliers of the first frame tracked after the last keyframe
        self.kf_flow_tracked: int | None = None  # the same for the first frame tracked by flow alone
        self.last_measured_ns: int | None = None
        self.prev_odom: np.ndarray | None = None  # previous wheel-odometry base pose
        self.gravity = GravityEstimator(c.imu)
        self.frames: deque[tuple[int, np.ndarray]] = deque()  # (stamp, T_wc) of the last frames (IMU)
        self.up_world: np.ndarray | None = None  # up (against gravity) in the VO world, from the IMU
        self._up_samples: list[np.ndarray] = []  # keyframes' up in the world until up_world is fixed
        self.gravity_keyframes = 0  # keyframes that got a gravity measurement

    def add_imu(self, stamp_ns: int, accel: np.ndarray, gyro: np.ndarray) -> None:
        """One IMU sample (IMU frame: specific force m/s^2 with gravity, angular rate rad/s), in stamp
        order; ignored when imu.enabled is false. A non-finite sample or a stamp not after the previous
        one raises ValueError and is not kept."""
        if self.cfg.imu.enabled:
            self.gravity.add(stamp_ns, accel, gyro)

    def process(
        self,
        stamp_ns: int,
        left_gray: np.ndarray,
        right_gray: np.ndarray | Callable[[], np.ndarray],
        odom_base: np.ndarray | None = None,
        flow_only: bool = False,
    ) -> VOResult:
        """Track one rectified stereo pair (8-bit grey, the CameraInfo size).

        `right_gray`: the right image, or a function that gives it: it is needed only at the start, for
        a keyframe or to re-initialise the map, so a caller that decodes it (a compressed stream)
        saves that on the other frames. An image that is not uint8 of the CameraInfo size raises
        ValueError before the VO's state changes (the right one only on a frame that needs it).
        `odom_base`: optional 4x4 base_link pose from wheel odometry at this stamp (any fixed world);
        its motion since the previous frame is the motion prior and the fallback when vision fails.
        `flow_only`: this frame as with ``flow.track_frames`` (tracked by optical flow alone unless it
        makes a keyframe), e.g. while the caller is behind a live camera.
        """
        self._check_image("left", left_gray)
        cache: list[np.ndarray] = []

        def right() -> np.ndarray:
            if not cache:
                img = right_gray() if callable(right_gray) else right_gray
                self._check_image("right", img)
                cache.append(img)
            return cache[0]

        prev_odom = self.prev_odom
        try:
            return self._process(stamp_ns, left_gray, right, odom_base, flow_only)
        except ValueError:
            self.prev_odom = prev_odom  # the frame is skipped: as if it had not come
            raise

    def _check_image(self, name: str, img: np.ndarray) -> None:
        if img.shape != (self.cam.height, self.cam.width) or img.dtype != np.uint8:
            raise ValueError(
                f"{name} image must be uint8 {self.cam.height}x{self.cam.width} (from CameraInfo), "
                f"got {img.dtype} {img.shape}"
            )

    def _process(self, stamp_ns: int, left_gray: np.ndarray, right: Callable[[], np.ndarray],
                 odom_base: np.ndarray | None, flow_only: bool) -> VOResult:
        odom_motion = self._odom_motion(odom_base)
        if self.T_wc is None:
            return self._initialise(stamp_ns, self.orb.detect(left_gray), left_gray, right())
        if odom_motion is not None:
            T_pred = self.T_wc @ odom_motion
        elif self.cfg.constant_velocity:
            T_pred = self.T_wc @ self._constant_velocity(stamp_ns)
        else:
            T_pred = self.T_wc
        flow_cache: list[FlowEstimate | None] = []

        def flow_estimate() -> FlowEstimate | None:
            if not flow_cache:
                flow_cache.append(self.flow.estimate(left_gray, T_pred))
            return flow_cache[0]

        reason = None
        if self.cfg.flow.track_frames or flow_only:
            est = self.flow.follow(left_gray, T_pred)
            if est is not None:
                flow_ref = est.n_inliers if self.kf_flow_tracked is None else self.kf_flow_tracked
                reason = self.selector.decide(est.T_wc, est.n_inliers / flow_ref)
                if reason is None:
                    return self._flow_tracked(stamp_ns, left_gray, est, flow_ref)
                T_pred = est.T_wc  # a keyframe: ORB against the map, from the flow's pose

        def flow_pose() -> np.ndarray | None:
            est = flow_estimate()
            return None if est is None else est.T_wc

        feats = self.orb.detect(left_gray)
        tr = self.tracker.track(feats, self.map, T_pred, flow_pose)
        if not tr.ok:
            return self._lost(stamp_ns, feats, left_gray, right(), T_pred, tr.n_matches,
                              flow_estimate(), odom_motion is not None)
        kf_tracked = len(tr.map_idx) if self.kf_tracked is None else self.kf_tracked
        if reason is None:
            reason = self.selector.decide(tr.T_wc, len(tr.map_idx) / max(kf_tracked, 1))
        right_gray = right() if reason is not None else None  # before the state changes
        self._take_measured(stamp_ns, tr.T_wc)
        self.kf_tracked = kf_tracked
        is_kf = False
        if reason is not None:
            is_kf = self._add_keyframe(feats, left_gray, right_gray, tr.map_idx, tr.feat_idx)
        else:
            self.flow.remember(left_gray, feats.xy[tr.feat_idx], self.map.points[tr.map_idx])
        status = "ok" if tr.guided else "recovered"
        return self._result(stamp_ns, is_kf, tr.n_matches, len(tr.map_idx), status, reason if is_kf else None)

    def _flow_tracked(self, stamp_ns: int, gray: np.ndarray, est: FlowEstimate, flow_ref: int) -> VOResult:
        """A frame between keyframes, tracked by optical flow alone: its pose, and its inliers as the
        points the next frame follows."""
        self._take_measured(stamp_ns, est.T_wc)
        self.kf_flow_tracked = flow_ref
        self.flow.remember(gray, est.xy, est.points_w)
        return self._result(stamp_ns, False, est.n_inliers, est.n_inliers, "ok", None, flow_only=True)

    # -- internals ---------------------------------------------------------------------------
    def _result(self, stamp_ns, is_kf, tracked, inliers, status, reason, flow_only=False) -> VOResult:
        if self.cfg.imu.enabled and len(self.gravity):
            self.frames.append((stamp_ns, self.T_wc.copy()))
            while stamp_ns - self.frames[0][0] > 2.5 * self.cfg.imu.window_s * 1e9:
                self.frames.popleft()
        pose_cam = self.T_odom_c0 @ self.T_wc
        return VOResult(
            stamp_ns, pose_cam @ invert(self.T_base_cam), pose_cam, is_kf, tracked, inliers, status, reason,
            flow_only,
        )

    def _take_measured(self, stamp_ns: int, T_wc: np.ndarray) -> None:
        """This frame's measured pose becomes the VO's: the motion prior, the pose, the stamp."""
        self._measured_motion(stamp_ns, T_wc)
        self.T_wc, self.prev_ns = T_wc, stamp_ns
        self.last_measured_ns = stamp_ns

    def _measured_motion(self, stamp_ns: int, T_wc: np.ndarray) -> None:
        """The constant-velocity prior: the motion from the previous frame to this one, and its gap."""
        self.velocity = invert(self.T_wc) @ T_wc
        self.velocity_dt_ns = stamp_ns - self.prev_ns if self.prev_ns is not None else None

    def _constant_velocity(self, stamp_ns: int) -> np.ndarray:
        """The last inter-frame motion, scaled to this frame's stamp gap when that differs from the
        gap it was measured over by more than EVEN_GAP (a frame dropped by a busy machine or a lossy
        link, or a driver that skips): the same velocity over a longer time is a longer motion.
        Extrapolated at most max_dead_reckoning_s."""
        ref = self.velocity_dt_ns
        if not ref or ref <= 0 or self.prev_ns is None:
            return self.velocity
        gap = min(stamp_ns - self.prev_ns, self.cfg.max_dead_reckoning_s * 1e9)
        if gap <= 0 or abs(gap / ref - 1) <= EVEN_GAP:
            return self.velocity
        return se3_power(self.velocity, gap / ref)

    def _odom_motion(self, odom_base: np.ndarray | None) -> np.ndarray | None:
        """Camera motion since the previous frame from wheel odometry (None without odometry)."""
        if odom_base is None:
            return None
        odom_base = np.asarray(odom_base, float)
        prev, self.prev_odom = self.prev_odom, odom_base
        if prev is None:
            return None
        return invert(self.T_base_cam) @ invert(prev) @ odom_base @ self.T_base_cam

    def _initialise(self, stamp_ns, feats, left_gray, right_gray) -> VOResult:
        self.T_wc, self.prev_ns = np.eye(4), stamp_ns
        right = self.orb.detect(right_gray)
        sm = self.stereo.match(feats, right, left_gray, right_gray)
        if self.cfg.mount.estimate_ground:
            self._estimate_mount(feats, sm)
        self.T_odom_c0 = self.T_base_cam.copy()  # after a ground-plane estimate of the mount
        is_kf = self._seed(feats, sm, np.zeros(0, np.int64), np.zeros(0, np.int64), left_gray)
        if not is_kf:
            log.warning(
                "VO start: only %d stereo points (need %d); retrying next frame",
                len(sm),
                self.cfg.min_stereo_points,
            )
            self.T_wc = None
            self.prev_odom = None
            return VOResult(stamp_ns, np.eye(4), self.T_base_cam.copy(), False, 0, 0, "initializing", None)
        self.last_measured_ns = stamp_ns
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
        return self._seed(feats, sm, map_idx, feat_idx, left_gray)

    def _seed(self, feats, sm, map_idx, feat_idx, left_gray) -> bool:
        """Make the current frame a keyframe: re-observed points stay, new stereo points join."""
        if len(sm) < self.cfg.min_stereo_points and len(map_idx) < self.cfg.min_stereo_points:
            return False
        self.kf_id += 1
        tracked_w = self.map.points[map_idx]
        tracked_ids = self.map.ids[map_idx]
        self.map.touch(map_idx, self.kf_id)
        new = ~np.isin(sm.left_idx, feat_idx)
        pts_w = transform(self.T_wc, sm.points[new])
        new_ids = self.map.add(pts_w, feats.desc[sm.left_idx[new]], self.kf_id)
        self.map.prune(self.kf_id)
        if self.cfg.ba.enabled:
            self._bundle_adjust(feats, sm, feat_idx, tracked_ids, new, new_ids)
            tracked_w = self.map.points[self.map.index_of(tracked_ids)]
            pts_w = self.map.points[self.map.index_of(new_ids)]
        self.kf_tracked = self.kf_flow_tracked = None
        self.selector.accept(self.T_wc)
        # flow memory: this frame's keypoints with a world point (tracked ones and the new ones)
        xy = np.vstack([feats.xy[feat_idx], feats.xy[sm.left_idx[new]]])
        self.flow.remember(left_gray, xy, np.vstack([tracked_w, pts_w]))
        return True

    def _bundle_adjust(self, feats, sm, feat_idx, tracked_ids, new, new_ids) -> None:
        """Add this keyframe's observations to the BA window and refine the window (local_ba.py)."""
        u_right = np.full(len(feats), np.nan)
        u_right[sm.left_idx] = feats.xy[sm.left_idx, 0] - sm.disparity
        f_all = np.r_[feat_idx, sm.left_idx[new]].astype(np.int64)
        g = self._gravity_measurement()
        self.ba.add(KeyframeObservations(
            self.kf_id, invert(self.T_wc), np.r_[tracked_ids, new_ids], feats.xy[f_all].astype(float),
            self.orb.scale(feats.octave[f_all]).astype(float), u_right[f_all],
            None if g is None else g.up_cam, 0.0 if g is None else g.sigma_rad,
        ))
        if self.ba.optimise(self.map, self.T_base_cam, self.up_world, self.cfg.imu.huber_sigmas):
            self.T_wc = invert(self.ba.window[-1].T_cw)

    def _gravity_measurement(self) -> GravityMeasurement | None:
        """Gravity at this keyframe (prev_ns, T_wc) from the IMU; the first ones fix up_world."""
        if not self.cfg.imu.enabled or not len(self.gravity) or not self.frames:
            return None
        g = self.gravity.measure([*self.frames, (self.prev_ns, self.T_wc)], self.T_wc)
        if g is None:
            return None
        self.gravity_keyframes += 1
        if self.up_world is None:
            self._up_samples.append(self.T_wc[:3, :3] @ g.up_cam)
            if len(self._up_samples) >= self.cfg.imu.init_keyframes:
                mean = np.mean(self._up_samples, axis=0)
                self.up_world = mean / np.linalg.norm(mean)
                log.info("gravity fixed in the VO world from %d keyframes (IMU)", len(self._up_samples))
        return g

    def _lost(self, stamp_ns, feats, left_gray, right_gray, T_pred, n_matches, flow, has_odom) -> VOResult:
        """The map could not be tracked: best remaining pose, then the map restarts from this frame."""
        c = self.cfg
        if flow is not None:
            status, T_new = "flow", flow.T_wc
        elif has_odom:
            status, T_new = "odometry", T_pred
        else:
            status = "lost"
            since = (stamp_ns - (self.last_measured_ns or stamp_ns)) * 1e-9
            T_new = T_pred if since <= c.max_dead_reckoning_s else self.T_wc
        if status != "lost":
            self._measured_motion(stamp_ns, T_new)
            self.last_measured_ns = stamp_ns
        elif T_new is self.T_wc:
            self.velocity = np.eye(4)  # dead reckoning exhausted: hold the pose
        self.T_wc, self.prev_ns = T_new, stamp_ns
        right = self.orb.detect(right_gray)
        sm = self.stereo.match(feats, right, left_gray, right_gray)
        is_kf = False
        if len(sm) >= c.min_stereo_points:  # else keep the old map: it may be seen again next frame
            self.map.reset()
            self.ba.reset()
            is_kf = self._seed(feats, sm, np.zeros(0, np.int64), np.zeros(0, np.int64), left_gray)
        elif flow is not None:
            self.flow.remember(left_gray, flow.xy, flow.points_w)
        log.warning(
            "map tracking failed at %d ns (%d matches): pose from %s, map %s",
            stamp_ns, n_matches, {"flow": "optical flow", "odometry": "wheel odometry"}.get(
                status, "dead reckoning"), "re-initialised" if is_kf else "kept",
        )
        is_kf = is_kf and status != "lost"
        return self._result(stamp_ns, is_kf, n_matches, 0, status, "reinitialised" if is_kf else None)
