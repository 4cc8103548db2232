"""Stereo ORB VO core: stereo accuracy on real Middlebury data, PnP on synthetic geometry,
keyframe selection, mount/ground plane, stamp pairing, and ATE on a synthetic farm bag."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.odometry.external import ExternalOdometry, PoseBuffer
from osiris_ros.odometry.features import Features, OrbExtractor, to_gray
from osiris_ros.odometry.keyframes import (
    KeyframeConfig,
    KeyframeSelector,
    ViewConfig,
    ViewSelector,
    relative_motion,
)
from osiris_ros.odometry.stereo import StereoCamera, StereoMatcher
from osiris_ros.odometry.tracking import LocalMap, Tracker, invert, transform
from osiris_ros.odometry.world import (
    MountConfig,
    base_T_camera,
    fit_ground_plane,
    mount_from_ground_plane,
    rot_x,
    rot_y,
)

# Calibration of the down-sampled pair, from its SOURCE.txt.
MB_F, MB_CX, MB_CY, MB_DOFFS, MB_BASELINE = 994.978, 311.193, 254.877, 31.086, 0.193001


def zed_like_camera(width: int = 672, height: int = 376, f: float = 263.4, baseline: float = 0.12):
    P = np.array([[f, 0, (width - 1) / 2, 0], [0, f, (height - 1) / 2, 0], [0, 0, 1, 0]])
    Pr = P.copy()
    Pr[0, 3] = -f * baseline
    return StereoCamera.from_projections(P, Pr, width, height)


@pytest.fixture(scope="module")
def middlebury(real_data: Path):
    root = real_data / "middlebury_motorcycle_skimage"
    left = cv2.imread(str(root / "motorcycle_left.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(root / "motorcycle_right.png"), cv2.IMREAD_GRAYSCALE)
    gt = np.load(root / "motorcycle_disp.npz")["arr_0"]
    P = np.array([[MB_F, 0, MB_CX, 0], [0, MB_F, MB_CY, 0], [0, 0, 1, 0]])
    Pr = P.copy()
    Pr[0, 2] += MB_DOFFS
    Pr[0, 3] = -MB_F * MB_BASELINE
    cam = StereoCamera.from_projections(P, Pr, left.shape[1], left.shape[0])
    return cam, left, right, gt


def test_stereo_camera_from_camera_info_projections(middlebury):
    cam = middlebury[0]
    assert cam.baseline == pytest.approx(MB_BASELINE)
    assert cam.doffs == pytest.approx(MB_DOFFS)
    assert cam.disparity_to_depth(np.array([40.0]))[0] == pytest.approx(MB_F * MB_BASELINE / (40 + MB_DOFFS))


def test_stereo_subpixel_disparity_matches_middlebury_ground_truth(middlebury):
    cam, left, right, gt = middlebury
    orb = OrbExtractor()
    fl, fr = orb.detect(left), orb.detect(right)
    m = StereoMatcher(cam).match(fl, fr, left, right)
    xy = np.rint(fl.xy[m.left_idx]).astype(int)
    d_gt = gt[xy[:, 1], xy[:, 0]]
    known = np.isfinite(d_gt)
    err = m.disparity[known] - d_gt[known]
    assert known.sum() >= 120
    assert np.median(np.abs(err)) < 0.3  # sub-pixel
    assert np.mean(np.abs(err) < 1.0) >= 0.85
    assert abs(np.median(err)) < 0.15  # no bias from the parabola fit or the doffs handling
    # Triangulated depth against the structured-light depth.
    z_gt = MB_F * MB_BASELINE / (d_gt[known] + MB_DOFFS)
    rel = np.abs(m.points[known, 2] - z_gt) / z_gt
    assert np.median(rel) < 0.01


def test_bucketing_spreads_features_over_the_image(middlebury):
    left = middlebury[1]
    f = OrbExtractor().detect(left)
    h, w = left.shape
    cells = np.unique((f.xy[:, 1] // (h / 4)).astype(int) * 4 + (f.xy[:, 0] // (w / 4)).astype(int))
    assert len(f) > 500 and len(cells) >= 14  # at least 14 of 16 image quarters-of-quarters populated


def test_to_gray_accepts_zed_encodings_and_rejects_others():
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., 2] = 255  # red
    assert to_gray(bgra)[0, 0] == 76  # ITU-R 601 luma of pure red
    with pytest.raises(ValueError, match="8-bit"):
        to_gray(np.zeros((4, 5), np.float32))


def _synthetic_map(rng, cam, n=600):
    pts = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-1, 1.5, n), rng.uniform(2, 12, n)])
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    lm = LocalMap(5)
    lm.add(pts, desc, 0)
    return lm


def _observe(rng, cam, lm, T_wc, outlier_frac=0.2, noise_px=0.5):
    pc = transform(invert(T_wc), lm.points)
    uv = cam.project(pc)
    vis = (
        (pc[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    )
    idx = np.flatnonzero(vis)
    xy = uv[idx] + rng.normal(0, noise_px, (len(idx), 2))
    out = rng.random(len(idx)) < outlier_frac
    ang = rng.uniform(0, 2 * np.pi, out.sum())
    xy[out] += rng.uniform(10, 40, out.sum())[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    desc = lm.desc[idx].copy()
    flips = rng.integers(0, 32, (len(idx), 4))
    np.bitwise_xor.at(desc, (np.arange(len(idx))[:, None], flips), np.uint8(1))
    return Features(xy.astype(np.float32), np.zeros(len(idx), np.int32), desc), idx, out


@pytest.mark.parametrize("predicted", [True, False])
def test_pnp_tracking_recovers_pose_on_synthetic_geometry(predicted):
    rng = np.random.default_rng(3)
    cam = zed_like_camera()
    lm = _synthetic_map(rng, cam)
    T = np.eye(4)
    T[:3, :3] = rot_y(np.radians(6)) @ rot_x(np.radians(1.5))
    T[:3, 3] = [0.08, -0.03, 0.35]
    feats, idx, out = _observe(rng, cam, lm, T)
    T_pred = T.copy() if predicted else np.eye(4)
    if predicted:  # a prediction a few cm / a degree off, as constant velocity gives
        T_pred[:3, 3] += [0.03, 0.0, -0.04]
        T_pred[:3, :3] = rot_y(np.radians(1.0)) @ T_pred[:3, :3]
    res = Tracker(cam).track(feats, lm, T_pred)
    assert res.ok
    assert res.guided == predicted  # a 35 cm / 6 deg wrong guess needs the global re-matching
    assert np.linalg.norm(res.T_wc[:3, 3] - T[:3, 3]) < 0.01
    _, dr = relative_motion(res.T_wc, T)
    assert dr < 0.2
    # Inliers are true correspondences only.
    pos = np.searchsorted(idx, res.map_idx)
    assert np.all(idx[pos] == res.map_idx) and not out[pos].any()
    assert len(res.map_idx) >= 0.8 * (~out).sum()


def test_tracking_fails_cleanly_without_enough_matches():
    rng = np.random.default_rng(4)
    cam = zed_like_camera()
    lm = _synthetic_map(rng, cam)
    feats = Features(
        rng.uniform(0, 300, (100, 2)).astype(np.float32),
        np.zeros(100, np.int32),
        rng.integers(0, 256, (100, 32), dtype=np.uint8),
    )
    res = Tracker(cam).track(feats, lm, np.eye(4))
    assert not res.ok and len(res.map_idx) == 0


def test_keyframe_selector_thresholds():
    sel = KeyframeSelector(
        KeyframeConfig(min_translation_m=0.4, min_rotation_deg=12.0, min_tracked_ratio=0.5)
    )
    T = np.eye(4)
    assert sel.decide(T) == "first"
    sel.accept(T)
    T1 = np.eye(4)
    T1[2, 3] = 0.39
    assert sel.decide(T1, 0.9) is None
    T1[2, 3] = 0.41
    assert sel.decide(T1, 0.9) == "translation"
    T2 = np.eye(4)
    T2[:3, :3] = rot_y(np.radians(12.5))
    assert sel.decide(T2, 0.9) == "rotation"
    assert sel.decide(np.eye(4), 0.45) == "tracked_ratio"


def test_view_selector_spacing_and_waiting_for_the_pipeline():
    def at(x=0.0, yaw_deg=0.0):
        T = np.eye(4)
        T[:3, :3] = rot_y(np.radians(yaw_deg))
        T[2, 3] = x
        return T

    sel = ViewSelector(ViewConfig(min_translation_m=0.2, min_rotation_deg=6.0, wait_for_pipeline=True))
    assert not sel.due(at())  # nothing out yet: the first frame is a keyframe anyway
    sel.published(100, at())
    assert not sel.due(at(0.19)) and sel.due(at(0.21)) and sel.due(at(0.0, 6.5)) and not sel.due(at(0.0, 5.5))
    # lock-step (the player waits for every bundle) or no pipeline end to hear from: no waiting
    assert sel.ready(pipeline_waits=False)
    # live: only once the pipeline finished the last bundle out
    assert not sel.ready(pipeline_waits=True)
    sel.finished(99)
    assert not sel.ready(pipeline_waits=True)
    sel.finished(100)
    assert sel.ready(pipeline_waits=True)
    sel.published(200, at(0.21))  # spacing counts from the last bundle out
    assert not sel.due(at(0.3)) and sel.due(at(0.42)) and not sel.ready(pipeline_waits=True)
    sel.finished(150)  # an older stamp never moves the acknowledgement back
    sel.finished(200)
    assert sel.done_stamp == 200 and sel.ready(pipeline_waits=True)
    never = ViewSelector(ViewConfig(min_translation_m=0.0))
    never.published(0, at())
    assert not never.due(at(5.0, 90.0))
    patient = ViewSelector(ViewConfig(min_translation_m=0.2, wait_for_pipeline=False))
    patient.published(0, at())
    assert patient.ready(pipeline_waits=True)


def test_mount_transform_follows_conventions():
    T = base_T_camera(0.7, 10.0)
    # Optical z (forward) points along base x, tilted 10 deg down; optical x is base -y.
    fwd = T[:3, :3] @ [0, 0, 1]
    assert fwd == pytest.approx([np.cos(np.radians(10)), 0, -np.sin(np.radians(10))])
    assert T[:3, :3] @ [1, 0, 0] == pytest.approx([0, -1, 0])
    assert T[:3, 3] == pytest.approx([0, 0, 0.7])


def test_ground_plane_fit_recovers_camera_height_pitch_roll():
    rng = np.random.default_rng(5)
    T_bc = base_T_camera(0.82, 13.0, 2.0)
    ground = np.column_stack([rng.uniform(1, 8, 400), rng.uniform(-2, 2, 400), rng.normal(0, 0.005, 400)])
    clutter = np.column_stack([rng.uniform(1, 8, 100), rng.uniform(-2, 2, 100), rng.uniform(0.2, 1.5, 100)])
    pts_cam = transform(invert(T_bc), np.vstack([ground, clutter]))
    plane = fit_ground_plane(pts_cam, MountConfig())
    assert plane is not None
    h, pitch, roll = mount_from_ground_plane(*plane)
    assert h == pytest.approx(0.82, abs=0.01)
    assert pitch == pytest.approx(13.0, abs=0.3)
    assert roll == pytest.approx(2.0, abs=0.3)


def test_pose_buffer_interpolates_and_external_odometry_reanchors():
    buf = PoseBuffer(tolerance_ns=50_000_000)
    T0, T1 = np.eye(4), np.eye(4)
    T0[:3, 3] = [5.0, 2.0, 0.0]
    T1[:3, :3] = rot_y(0.0) @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # yaw 90 deg
    T1[:3, 3] = [6.0, 2.0, 0.0]
    buf.add(1_000_000_000, T0)
    buf.add(1_040_000_000, T1)
    T = buf.lookup(1_010_000_000)
    assert T[:3, 3] == pytest.approx([5.25, 2.0, 0.0])
    assert np.degrees(np.arctan2(T[1, 0], T[0, 0])) == pytest.approx(22.5)
    assert buf.lookup(1_200_000_000) is None
    ext = ExternalOdometry(MountConfig(camera_height=0.7, camera_pitch_deg=10.0))
    r0 = ext.process(1_000_000_000, T0)
    r1 = ext.process(1_040_000_000, T1)
    assert r0.pose_base == pytest.approx(np.eye(4)) and r0.is_keyframe
    assert r1.pose_base[:3, 3] == pytest.approx([1.0, 0.0, 0.0])
    assert r1.is_keyframe and r1.keyframe_reason == "translation"
    assert r1.pose_cam == pytest.approx(r1.pose_base @ base_T_camera(0.7, 10.0))


def test_vo_on_synthetic_farm_meets_ate_bound_without_tracking_loss(small_farm):  # noqa: F811
    from osiris_ros.odometry.offline import evaluate, ground_truth, run_bag
    from osiris_ros.playback.bag_source import BagSource

    results = run_bag(small_farm.bag)
    with BagSource(small_farm.bag) as bag:
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    fig = evaluate(results, gt_stamps, gt_poses)
    assert fig["frames"] == fig["matched_frames"] == len(gt_stamps)
    assert fig["distance_m"] > 2.0
    assert fig["tracking_losses"] == 0
    assert fig["ate_rmse_m"] <= 0.01 * fig["distance_m"] + 0.02
    assert fig["ate_rmse_unaligned_m"] <= 0.01 * fig["distance_m"] + 0.03
    assert fig["keyframes"] >= fig["distance_m"] / 0.4 - 1  # a keyframe at least every 0.4 m (+ first)
    assert fig["keyframe_spacing_max_m"] < 0.5


def test_vo_reinitialises_after_tracking_loss_and_continues_the_trajectory(small_farm):  # noqa: F811
    from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[:30]
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    gt = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
    vo = StereoVO(cam)
    results = []
    for k, f in enumerate(frames):
        if k == 15:  # lens covered: a featureless frame
            blank = np.full_like(f.left, 128)
            results.append(vo.process(f.stamp_ns, blank, blank))
        else:
            results.append(vo.process(f.stamp_ns, f.left, f.right))
    statuses = [r.status for r in results]
    assert statuses[15] == "lost" and not results[15].is_keyframe
    assert "lost" not in statuses[:15] and "lost" not in statuses[17:]
    # The lost frame's pose is the constant-velocity prediction: close to the truth, no jump.
    err = [np.linalg.norm(r.pose_base[:3, 3] - gt[r.stamp_ns][:3, 3]) for r in results]
    assert err[15] < 0.03 and max(err) < 0.06
    step = [
        np.linalg.norm(b.pose_base[:3, 3] - a.pose_base[:3, 3])
        for a, b in zip(results, results[1:], strict=False)
    ]
    assert max(step) < 0.12  # 1 m/s at 15 Hz = 0.067 m per frame


def test_body_twist_of_a_turning_robot():
    from osiris_ros.odometry.keyframes import body_twist

    T0, T1 = np.eye(4), np.eye(4)
    T0[:3, 3] = [2.0, 1.0, 0.0]
    yaw = 0.1
    T1[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T1[:3, 3] = [2.0, 1.5, 0.0]  # moved 0.5 m to the left in the world = along +y of T0
    v, w = body_twist(T0, T1, 0.5)
    assert w == pytest.approx([0, 0, 0.2])
    assert v == pytest.approx(T1[:3, :3].T @ [0, 1.0, 0])


def test_orb_keypoints_of_all_octaves_share_level0_pixel_coordinates():
    """The same corners found at octaves 1-3 and at octave 0 agree to a tenth of a pixel."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    img = np.full((376, 672), 60, np.uint8)
    for _ in range(400):
        x, y, s = rng.integers(10, 632), rng.integers(10, 336), rng.integers(12, 30)
        img[y : y + s, x : x + s] = rng.integers(120, 255)
    img = cv2.GaussianBlur(img, (3, 3), 0.7)
    orb = OrbExtractor()
    kps = orb._orb.detect(img, None)  # all detections, before bucketing
    raw = np.array([k.pt for k in kps])
    octave = np.array([k.octave for k in kps])
    fixed = orb._level0_coordinates(raw, octave, img.shape)
    for xy, bound in ((raw, None), (fixed, 0.1)):
        tree = cKDTree(xy[octave == 0])
        worst = 0.0
        for level in (1, 2, 3):
            d, i = tree.query(xy[octave == level], distance_upper_bound=4)
            ok = np.isfinite(d)
            assert ok.sum() > 300
            worst = max(worst, np.abs((xy[octave == level][ok] - xy[octave == 0][i[ok]]).mean(axis=0)).max())
        if bound is None:
            assert worst > 0.2  # OpenCV's own coordinates are biased at higher octaves
        else:
            assert worst < bound


def _tilt_deg(R_est: np.ndarray, R_true: np.ndarray, up: np.ndarray) -> float:  # noqa: N803
    """Angle between the world's up seen in the estimated and in the true camera frame."""
    a, b = R_est.T @ up, R_true.T @ up
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _lane_drive(n: int, step: float = 0.35):
    """Camera poses (VO world = optical frame of the first one: up is -y) driving +z down a 2.5 m lane
    with slight roll/pitch vibration, and the lane's points: ground, two hedges 1.8 m high."""
    rng = np.random.default_rng(3)
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = rot_x(np.radians(0.3 * np.sin(0.7 * k))) @ rot_y(np.radians(0.2 * np.sin(0.5 * k)))
        T[k, :3, 3] = [0.05 * np.sin(0.2 * k), 0.0, step * k]
    m = 60 * n
    side = rng.choice([-1.25, 1.25], m) + rng.normal(0, 0.2, m)
    ground = rng.random(m) < 0.4
    X = np.column_stack([
        np.where(ground, rng.uniform(-1.2, 1.2, m), side),
        np.where(ground, 0.7, rng.uniform(-1.1, 0.7, m)),  # y down: the ground 0.7 m below the camera
        rng.uniform(1.0, step * n + 8.0, m),
    ])
    return T, X


def test_gravity_prior_brings_a_tilted_vo_back_to_gravity_along_a_lane():
    """A VO whose world has drifted 1.5 deg in roll/pitch (its map and poses tilted) drives 35
    keyframes down a vineyard-like lane, each keyframe tracked (exact relative motion), its new points
    triangulated from its own estimate and the sliding-window BA run, with 0.3 px observations.
    Without the IMU the tilt stays (the window's gauge holds it); with each keyframe's gravity
    (truth + 0.15 deg noise, sigma 0.29 deg as gravity.py gives) the tilt at the end is < 0.3 deg."""
    from osiris_ros.odometry.local_ba import BAConfig, KeyframeObservations, LocalBundleAdjuster
    from osiris_ros.odometry.world import rot_x as rx

    cam = zed_like_camera()
    n = 35
    T_true, X = _lane_drive(n)
    up = np.array([0.0, -1.0, 0.0])
    from scipy.spatial.transform import Rotation

    R_err = Rotation.from_euler("xz", [1.1, 1.0], degrees=True).as_matrix()  # pitch and roll: 1.49 deg
    tilt_end = {}
    for with_imu in (False, True):
        rng = np.random.default_rng(5)
        lm, ids_of = LocalMap(5), {}
        ba = LocalBundleAdjuster(cam, BAConfig(window_keyframes=5))
        T_est = np.eye(4)
        T_est[:3, :3] = R_err  # the drifted start (its position is right)
        for k in range(n):
            if k:
                T_est = T_est @ invert(T_true[k - 1]) @ T_true[k]  # tracked: the true motion
            pc = transform(invert(T_true[k]), X)
            uv = cam.project(pc)
            vis = np.flatnonzero((pc[:, 2] > 0.8) & (pc[:, 2] < 10) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width)
                                 & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height))
            new = np.array([i for i in vis if i not in ids_of], np.int64)
            if len(new):  # triangulated from this keyframe's estimate, 1 % depth noise
                p_new = pc[new] * (1 + rng.normal(0, 0.01, (len(new), 1)))
                for i, pid in zip(new, lm.add(transform(T_est, p_new), np.zeros((len(new), 32), np.uint8), k),
                                  strict=True):
                    ids_of[i] = pid
            ids = np.array([ids_of[i] for i in vis])
            keep = lm.index_of(ids) >= 0
            vis, ids = vis[keep], ids[keep]
            lm.touch(lm.index_of(ids), k)
            xy = uv[vis] + rng.normal(0, 0.3, (len(vis), 2))
            ur = np.where(np.arange(len(vis)) % 2 == 0, xy[:, 0] - cam.fx * cam.baseline / pc[vis, 2], np.nan)
            g_up = T_true[k, :3, :3].T @ up  # truth + noise, like a measurement
            g_up = rx(np.radians(rng.normal(0, 0.1))) @ rot_y(np.radians(rng.normal(0, 0.1))) @ g_up
            ba.add(KeyframeObservations(k, invert(T_est), ids, xy, np.ones(len(vis)), ur,
                                        g_up if with_imu else None, np.radians(0.29)))
            if ba.optimise(lm, None, up if with_imu else None):
                T_est = invert(ba.window[-1].T_cw)
            lm.prune(k)
        tilt_end[with_imu] = _tilt_deg(T_est[:3, :3], T_true[-1, :3, :3], up)
    assert tilt_end[False] > 1.2, tilt_end  # vision alone keeps the drifted tilt
    assert tilt_end[True] < 0.3, tilt_end


def test_gravity_estimator_removes_the_robots_acceleration_with_the_vo_positions():
    """IMU samples simulated (sim/imu.py) along a drive that accelerates at 0.5 m/s^2, turns and bounces;
    the gravity direction measured at keyframes from them and the frame poses is the true up within
    0.05 deg without noise and bias, within 0.3 deg with the ZED 2i-class noise and bias; a plain
    mean of the accelerometer over the same window is off by more than 1.5 deg. Bad samples raise."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from osiris_ros.odometry.gravity import GravityEstimator, ImuConfig, camera_R_imu
    from osiris_ros.sim.imu import simulate_imu
    from osiris_ros.sim.profile import ImuProfile

    fps, n = 15.0, 90
    t = np.arange(n) / fps
    s = 0.25 * t**2 + 0.3 * t  # m along the lane, accelerating at 0.5 m/s^2
    yaw = 0.15 * np.sin(0.8 * t)
    T_wb = np.tile(np.eye(4), (n, 1, 1))  # base in a gravity-aligned world (z up)
    for k in range(n):
        vib = np.radians(0.4) * np.array([np.sin(9 * t[k]), np.cos(7 * t[k])])
        T_wb[k, :3, :3] = Rotation.from_euler("zyx", [yaw[k], *vib]).as_matrix()
        T_wb[k, :3, 3] = [s[k] * np.cos(0.1), s[k] * np.sin(0.1), 0.003 * np.sin(20 * t[k])]
    T_wc = T_wb @ base_T_camera(0.7, 10.0)
    R_ci = camera_R_imu((0.0, 0.0, 0.0))  # the IMU's axes are the camera's x forward, z up (ZED 2i)
    T_wi = T_wc.copy()
    T_wi[:, :3, :3] = T_wc[:, :3, :3] @ R_ci  # the IMU's axes: R_wi = R_wc R_ci
    stamps = (1_700_000_000 * 10**9 + np.round(t * 1e9)).astype(np.int64)
    errors = {}
    for name, prof, noise in (("exact", ImuProfile(), False), ("noisy", ImuProfile(), True)):
        imu = simulate_imu(t, T_wi, np.array([0, 0, -9.80665]), prof, seed=1, noise=noise)
        est = GravityEstimator(ImuConfig())
        err, plain, i = [], [], 0
        for k in range(20, n, 6):
            while i < len(imu.times) and imu.times[i] <= t[k] + 1e-9:  # samples up to the frame, in order
                est.add(int(stamps[0] + round(imu.times[i] * 1e9)), imu.accel[i], imu.gyro[i])
                i += 1
            frames = [(int(stamps[j]), T_wc[j]) for j in range(k - 20, k + 1)]
            g = est.measure(frames, T_wc[k])
            true_up = T_wc[k, :3, :3].T @ [0, 0, 1.0]
            err.append(np.degrees(np.arccos(np.clip(g.up_cam @ true_up, -1, 1))))
            sel = (imu.times > t[k] - 1.0) & (imu.times <= t[k])
            mean = R_ci @ imu.accel[sel].mean(axis=0)
            plain.append(np.degrees(np.arccos(np.clip(mean @ true_up / np.linalg.norm(mean), -1, 1))))
        errors[name] = (max(err), max(plain))
    assert errors["exact"][0] < 0.05 and errors["noisy"][0] < 0.3, errors
    assert errors["exact"][1] > 1.5, errors  # without the VO's acceleration: starting, turning, bouncing
    est = GravityEstimator(replace(ImuConfig(), window_s=1.0))
    est.add(10, [0, 0, 9.8], [0, 0, 0])
    with pytest.raises(ValueError, match="not after the previous one"):
        est.add(10, [0, 0, 9.8], [0, 0, 0])
    with pytest.raises(ValueError, match="not finite"):
        est.add(20, [0, np.nan, 9.8], [0, 0, 0])
    assert len(est) == 1 and est.measure([(10, np.eye(4))], np.eye(4)) is None  # no window yet
