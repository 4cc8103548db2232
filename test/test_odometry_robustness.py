"""Stereo VO robustness (issue 10): one-to-one relocalisation matches, thresholds that travel across
cameras, motion recovery from optical flow, and the trajectory evaluation (RPE pairs taken on the
reference, > 1 m frame steps, ground-truth frame ids)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.eval.trajectory import distance_pairs, trajectory_errors
from osiris_ros.odometry.features import Features
from osiris_ros.odometry.stereo import StereoCamera, StereoConfig, StereoMatcher
from osiris_ros.odometry.tracking import LocalMap, Tracker, one_to_one


def _camera(width=672, height=376, f=276.8, baseline=0.12) -> StereoCamera:
    P = np.array([[f, 0, (width - 1) / 2, 0], [0, f, (height - 1) / 2, 0], [0, 0, 1, 0]])
    Pr = P.copy()
    Pr[0, 3] = -f * baseline
    return StereoCamera.from_projections(P, Pr, width, height)


def test_one_to_one_keeps_each_side_once_and_the_closest_pairs():
    a = np.array([0, 0, 1, 2, 2, 3])
    b = np.array([5, 6, 6, 7, 8, 8])
    d = np.array([10, 3, 5, 9, 1, 2])
    keep = one_to_one(a, b, d)
    pairs = {(int(a[k]), int(b[k])) for k in keep}
    assert pairs == {(0, 6), (2, 8)}  # the closest pair of each contested side wins


def test_global_relocalisation_matches_are_unique_per_map_point():
    """Many keypoints resembling one map point (repeated texture) must not become many matches."""
    rng = np.random.default_rng(1)
    lm = LocalMap(5)
    desc = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    lm.add(rng.normal(size=(300, 3)) + [0, 0, 8], desc, 0)
    true = desc[:120].copy()
    np.bitwise_xor.at(true, (np.arange(120)[:, None], rng.integers(0, 32, (120, 3))), np.uint8(1))
    clones = np.repeat(desc[7:8], 80, axis=0)  # 80 keypoints that all look like map point 7
    np.bitwise_xor.at(clones, (np.arange(80)[:, None], rng.integers(0, 32, (80, 2))), np.uint8(2))
    fdesc = np.vstack([true, clones])
    feats = Features(rng.uniform(0, 600, (200, 2)).astype(np.float32), np.zeros(200, np.int32), fdesc)
    mi, fi = Tracker(_camera()).match_global(feats, lm)
    assert len(np.unique(mi)) == len(mi) and len(np.unique(fi)) == len(fi)
    assert (mi == 7).sum() == 1
    assert len(mi) >= 115  # the 120 true pairs (minus map point 7's contest) survive
    ok = fi < 120
    assert np.all(mi[ok] == fi[ok])


def test_stereo_depth_cut_is_a_disparity_so_it_travels_across_baselines():
    """The same min_disparity_px keeps far points of a wide-baseline rig that 50 baselines cut."""
    zed, car = _camera(), _camera(1241, 376, 718.0, 0.54)
    cfg = StereoConfig()
    for cam in (zed, car):
        m = StereoMatcher(cam, cfg)
        assert m.min_disp == pytest.approx(cfg.min_disparity_px)
        far = cam.disparity_to_depth(np.array([m.min_disp]))[0]
        assert far == pytest.approx(cam.fx * cam.baseline / cfg.min_disparity_px)
    assert car.fx * car.baseline / cfg.min_disparity_px > 100.0  # 50 baselines would be 27 m
    assert StereoMatcher(car, StereoConfig(max_depth_m=30.0)).min_disp == pytest.approx(718 * 0.54 / 30)


def _middlebury(real_data: Path):
    """The real Middlebury pair (test/data, calibration from its SOURCE.txt) and its disparity."""
    import cv2

    root = real_data / "middlebury_motorcycle_skimage"
    left = cv2.imread(str(root / "motorcycle_left.png"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(root / "motorcycle_right.png"), cv2.IMREAD_GRAYSCALE)
    P = np.array([[994.978, 0, 311.193, 0], [0, 994.978, 254.877, 0], [0, 0, 1, 0]])
    Pr = P.copy()
    Pr[0, 2] += 31.086
    Pr[0, 3] = -994.978 * 0.193001
    cam = StereoCamera.from_projections(P, Pr, left.shape[1], left.shape[0])
    return cam, left, right, np.load(root / "motorcycle_disp.npz")["arr_0"]


def test_stereo_patch_check_is_invariant_to_camera_gain(real_data: Path):
    """A right image with 1.6x contrast (another exposure) keeps the same stereo points."""

    from osiris_ros.odometry.features import OrbExtractor

    cam, left, right, _ = _middlebury(real_data)
    bright = np.clip((right.astype(np.float32) - 128) * 1.6 + 140, 0, 255).astype(np.uint8)
    orb = OrbExtractor()
    fl = orb.detect(left)
    m = StereoMatcher(cam)
    same = m.match(fl, orb.detect(right), left, right)
    gained = m.match(fl, orb.detect(bright), left, bright)
    assert len(same) > 150
    assert len(gained) >= 0.9 * len(same)


def _poses_along_arc(n: int, step: float, yaw_step_deg: float) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    yaw = np.radians(yaw_step_deg) * np.arange(n)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw)
    heading = np.r_[0.0, yaw[:-1]]
    T[:, 0, 3] = np.cumsum(step * np.cos(heading)) - step
    T[:, 1, 3] = np.cumsum(step * np.sin(heading))
    return T


def test_rpe_pairs_come_from_the_reference_with_frame_steps_over_one_metre():
    ref = _poses_along_arc(60, 1.5, 1.0)  # 1.5 m per frame, like a car at 15 m/s and 10 Hz
    est = ref.copy()
    est[:, :3, 3] *= 1.01  # 1 % scale error: every relative translation 1 % too long
    stamps = 1_000_000_000 + np.arange(60) * 100_000_000
    fig = trajectory_errors(stamps, list(est), stamps, list(ref))
    assert fig["matched_frames"] == 60 and fig["max_frame_step_m"] == pytest.approx(1.5, abs=1e-6)
    assert fig["rpe_frame_trans_rmse_m"] == pytest.approx(0.015, rel=0.02)
    i, j = distance_pairs(ref[:, :3, 3], 10.0)
    assert len(i) == fig["rpe_distance_pairs"] > 40 and np.all(j - i == 7)  # 7 x 1.5 m >= 10 m
    assert fig["rpe_distance_trans_pct"] == pytest.approx(1.0 * 10.5 / 10.0, rel=0.05)
    # An estimate that stalls for 10 frames: pairs stay those of the reference, errors stay bounded.
    stalled = ref.copy()
    stalled[20:30] = ref[20]
    stalled[30:] = ref[20] @ np.linalg.inv(ref[30]) @ ref[30:]
    fig = trajectory_errors(stamps, list(stalled), stamps, list(ref))
    assert fig["rpe_distance_pairs"] == len(i)
    assert fig["rpe_frame_trans_rmse_m"] == pytest.approx(np.sqrt(10 * 1.5**2 / 59), rel=0.1)


def _odometry_bag(path: Path, frame: str, child: str, poses: np.ndarray) -> Path:
    from rosbags.rosbag2 import Writer
    from scipy.spatial.transform import Rotation

    from osiris_ros.sim.bag_writer import TYPESTORE

    t = TYPESTORE.types
    with Writer(path, version=9) as w:
        conn = w.add_connection("/ground_truth/odom", "nav_msgs/msg/Odometry", typestore=TYPESTORE)
        for k, T in enumerate(poses):
            ns = 1_000_000_000 + k * 100_000_000
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            msg = t["nav_msgs/msg/Odometry"](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                    frame_id=frame,
                ),
                child_frame_id=child,
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=t["geometry_msgs/msg/Pose"](
                        position=t["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                        orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            w.write(conn, ns, TYPESTORE.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
    return path


def test_ground_truth_in_another_frame_is_an_error_unless_declared(tmp_path):
    from osiris_ros.odometry.offline import ground_truth
    from osiris_ros.playback.bag_source import BagSource

    poses = _poses_along_arc(5, 1.0, 2.0)
    poses[:, :3, 3] += [10.0, -3.0, 0.5]  # a world that is not odom (not at the first pose)
    good = _odometry_bag(tmp_path / "good", "odom", "base_link", poses)
    other = _odometry_bag(tmp_path / "other", "map", "gps_antenna", poses)
    with BagSource(good) as bag:
        stamps, got = ground_truth(bag, "/ground_truth/odom")
    assert len(stamps) == 5 and np.allclose(got[2], poses[2], atol=1e-9)  # as recorded
    expected = "'gps_antenna' in 'map'.*ground-truth-frames"
    with BagSource(other) as bag, pytest.raises(ValueError, match=expected):
        ground_truth(bag, "/ground_truth/odom")
    with BagSource(other) as bag:
        _, got = ground_truth(bag, "/ground_truth/odom", treat_as=("map", "gps_antenna"))
    assert np.allclose(got[0], np.eye(4), atol=1e-9)  # explicit conversion: re-anchored at the start
    assert np.allclose(got[3], np.linalg.inv(poses[0]) @ poses[3], atol=1e-9)


def test_vo_follows_four_times_faster_motion_without_loss(small_farm):  # noqa: F811
    """Every 4th frame (0.27 m and up to 4x the yaw per frame): the constant-velocity prior is wrong
    at the start, flow re-seeds it, and no frame is lost."""
    from osiris_ros.odometry.offline import BagTopics, evaluate, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[::4]
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    vo = StereoVO(cam)
    results = [vo.process(f.stamp_ns, f.left, f.right) for f in frames]
    fig = evaluate(results, gt_stamps, gt_poses)
    assert fig["tracking_losses"] == 0 and results[0].status == "initialized"
    assert fig["ate_rmse_m"] <= 0.01 * fig["distance_m"] + 0.02
    assert fig["rpe_frame_trans_rmse_m"] < 0.03


def test_dropped_frames_keep_the_guided_search_on_the_map(small_farm):  # noqa: F811
    """Every frame, then only every 5th (a machine too busy for the camera): the constant-velocity
    prior is scaled to the stamp gap, so the projection-guided search still finds the map without
    the optical-flow fallback (disabled here). Unscaled, the prior is a fifth of the motion and
    frames are lost (measured: 1 of 16, ATE 0.13 m against 0.005 m)."""
    from osiris_ros.odometry.flow import FlowConfig
    from osiris_ros.odometry.offline import BagTopics, evaluate, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO, VOConfig
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    frames = frames[:10] + frames[10::5]
    vo = StereoVO(cam, VOConfig(flow=FlowConfig(min_inliers=10**6)))  # no flow pose: the prior alone
    results = [vo.process(f.stamp_ns, f.left, f.right) for f in frames]
    assert [r.status for r in results[1:]] == ["ok"] * (len(frames) - 1)
    fig = evaluate(results, gt_stamps, gt_poses)
    assert fig["ate_rmse_m"] <= 0.01 * fig["distance_m"] + 0.02


def test_vo_looks_at_the_right_image_only_when_it_needs_it(small_farm):  # noqa: F811
    """The right image (here a function, as keyframe_node's lazy decoding) is asked for at the
    start and for keyframes only; a bad one on such a frame raises before the VO's state changes."""
    from osiris_ros.odometry.offline import BagTopics, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[:20]
    asked: list[int] = []

    def right_of(f):
        return lambda: asked.append(f.stamp_ns) or f.right

    lazy, eager = StereoVO(cam), StereoVO(cam)
    for f in frames:
        a, b = lazy.process(f.stamp_ns, f.left, right_of(f)), eager.process(f.stamp_ns, f.left, f.right)
        assert np.array_equal(a.pose_base, b.pose_base) and a.is_keyframe == b.is_keyframe
        if not a.is_keyframe:
            assert f.stamp_ns not in asked
    assert 0 < len(asked) < len(frames)  # the start and the keyframes
    f = frames[-1]
    later = f.stamp_ns + (f.stamp_ns - frames[-2].stamp_ns)
    lazy.selector.last_pose = None  # the next frame must be a keyframe ("first")
    before = (lazy.T_wc.copy(), lazy.velocity.copy(), lazy.kf_id)
    with pytest.raises(ValueError, match="right image"):
        lazy.process(later, f.left, lambda: f.right[:, :-2])
    assert np.array_equal(lazy.T_wc, before[0]) and np.array_equal(lazy.velocity, before[1])
    assert lazy.kf_id == before[2]


def test_se3_power_carries_the_screw_motion_on():
    from scipy.spatial.transform import Rotation

    from osiris_ros.odometry.tracking import se3_power

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.02, 0.05, -0.01]).as_matrix()
    T[:3, 3] = [0.05, -0.01, 0.06]
    assert np.allclose(se3_power(T, 3.0), T @ T @ T, atol=1e-12)
    assert np.allclose(se3_power(se3_power(T, 0.5), 2.0), T, atol=1e-12)
    assert np.allclose(se3_power(T, 1.0), T, atol=1e-12)
    assert np.allclose(se3_power(np.eye(4), 2.5), np.eye(4))


def test_vo_start_failure_is_initializing_not_a_loss(small_farm):  # noqa: F811
    from osiris_ros.odometry.offline import BagTopics, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[:6]
    vo = StereoVO(cam)
    blank = np.full_like(frames[0].left, 90)
    r0 = vo.process(frames[0].stamp_ns, blank, blank)
    assert r0.status == "initializing" and not r0.is_keyframe
    statuses = [vo.process(f.stamp_ns, f.left, f.right).status for f in frames[1:]]
    assert statuses[0] == "initialized" and set(statuses[1:]) == {"ok"}


def test_dead_reckoning_is_bounded_in_time(small_farm):  # noqa: F811
    """Lens covered for 2 s: constant velocity for max_dead_reckoning_s, then the pose holds."""
    from osiris_ros.odometry.offline import BagTopics, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO, VOConfig
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[:10]
    vo = StereoVO(cam, VOConfig(max_dead_reckoning_s=0.5))
    for f in frames:
        vo.process(f.stamp_ns, f.left, f.right)
    blank = np.full_like(frames[0].left, 128)
    dt = frames[1].stamp_ns - frames[0].stamp_ns
    out = [vo.process(frames[-1].stamp_ns + k * dt, blank, blank) for k in range(1, 31)]
    assert all(r.status == "lost" and not r.is_keyframe for r in out)
    x = np.array([r.pose_base[0, 3] for r in out])
    moving = int(0.5e9 // dt)
    assert np.all(np.diff(x[:moving]) > 0.03)  # ~1 m/s continued for 0.5 s
    assert np.allclose(x[moving + 1 :], x[moving + 1])  # then held


def _window_errors(ba, truth) -> list[float]:
    from osiris_ros.odometry.tracking import invert

    pairs = zip(ba.window, truth, strict=True)
    return [float(np.linalg.norm(invert(o.T_cw)[:3, 3] - T[:3, 3])) for o, T in pairs]


def test_local_bundle_adjustment_removes_pose_drift_on_synthetic_geometry():
    """Five keyframes with 2-3 cm pose errors and exact stereo/mono observations (0.3 px noise):
    the window's free poses come back to within a few millimetres, the fixed one does not move."""
    from osiris_ros.odometry.local_ba import BAConfig, KeyframeObservations, LocalBundleAdjuster
    from osiris_ros.odometry.tracking import invert, transform
    from osiris_ros.odometry.world import base_T_camera, rot_y

    rng = np.random.default_rng(0)
    cam = _camera()
    X = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-1, 1, 300), rng.uniform(2, 10, 300)])
    for planar in (False, True):
        lm = LocalMap(10)
        ids = lm.add(X + rng.normal(0, 0.03, X.shape), np.zeros((300, 32), np.uint8), 0)
        ba = LocalBundleAdjuster(cam, BAConfig(planar_prior=planar, max_evaluations=5))
        truth = []
        for k in range(5):
            T = np.eye(4)
            T[:3, :3] = rot_y(np.radians(2 * k))
            T[:3, 3] = [0.05 * k, 0, 0.3 * k]
            truth.append(T)
            noisy = T.copy()
            if k:
                noisy[:3, 3] += rng.normal(0, 0.02, 3)
            pc = transform(invert(T), X)
            uv = cam.project(pc) + rng.normal(0, 0.3, (300, 2))
            ur = np.where(np.arange(300) % 2 == 0, uv[:, 0] - cam.fx * cam.baseline / pc[:, 2], np.nan)
            ba.add(KeyframeObservations(k, invert(noisy), ids, uv, np.ones(300), ur))
        before = _window_errors(ba, truth)
        assert ba.optimise(lm, base_T_camera(0.7, 0.0))
        after = _window_errors(ba, truth)
        assert after[0] == pytest.approx(0.0, abs=1e-12)  # the gauge keyframe is fixed
        assert max(before[1:]) > 0.015 and max(after[1:]) < 0.005
        assert ba.last_cost[1] < 0.05 * ba.last_cost[0]


def test_low_texture_refill_finds_corners_where_the_fast_threshold_finds_none():
    """A faint texture (contrast ~6 grey levels, like grass in shade): the low-threshold refill of
    under-filled cells gives many more, well spread keypoints."""
    import cv2

    from osiris_ros.odometry.features import FeatureConfig, OrbExtractor

    rng = np.random.default_rng(2)
    img = rng.normal(0, 1, (376, 672)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    img = np.clip(110 + 6 * img / img.std(), 0, 255).astype(np.uint8)
    plain = OrbExtractor(FeatureConfig(refill_fraction=0.0)).detect(img)
    refilled = OrbExtractor(FeatureConfig()).detect(img)

    def cells(f):
        return len(np.unique((f.xy[:, 1] // 48).astype(int) * 14 + (f.xy[:, 0] // 48).astype(int)))

    assert len(refilled) >= 2 * max(len(plain), 50)
    assert cells(refilled) >= 0.8 * 14 * 8 > cells(plain)


def test_refill_searches_near_the_poor_cells_only_and_finds_what_the_whole_image_gives():
    """Half the image strongly textured, half faint, a flat band between: the refill, which searches
    only around the under-filled cells (the rest made flat), finds exactly the keypoints (position,
    level, response, angle) of a low-threshold search of the whole image masked to those cells."""
    import cv2

    from osiris_ros.odometry.features import PATCH_PX, OrbExtractor

    rng = np.random.default_rng(4)
    img = cv2.GaussianBlur(rng.normal(0, 1, (376, 672)).astype(np.float32), (0, 0), 1.5)
    img = img / img.std()
    img[:, :300] *= 40
    img[:, 300:380] = 0
    img[:, 380:] *= 5
    img = np.clip(120 + img, 0, 255).astype(np.uint8)
    orb = OrbExtractor()
    kps = orb._orb.detect(img, None)
    mask = orb._poor_cells(img.shape, orb._bucket(tuple(kps), img.shape))
    assert mask is not None and 0.2 < (mask > 0).mean() < 0.8
    c = orb.cfg
    whole = cv2.ORB_create(nfeatures=int(c.n_features * c.oversample), scaleFactor=c.scale_factor,
                           nlevels=c.n_levels, edgeThreshold=PATCH_PX, patchSize=PATCH_PX,
                           fastThreshold=c.min_fast_threshold).detect(img, mask)
    near = orb._detect_low(img, mask)

    def rows(kps):
        return sorted((k.pt, k.octave, k.response, k.angle) for k in kps)

    assert len(whole) > 100
    assert rows(near) == rows(whole)


def test_wheel_odometry_carries_the_pose_through_blind_frames(small_farm):  # noqa: F811
    """With wheel odometry (here the ground truth) as the prior, 1.3 s of covered lens are
    bridged by it (status 'odometry', not 'lost'), and vision takes over again afterwards."""
    from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    gt = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
    vo = StereoVO(cam)
    blank = np.full_like(frames[0].left, 128)
    out = []
    for k, f in enumerate(frames):
        blind = 10 <= k < 30
        left, right = (blank, blank) if blind else (f.left, f.right)
        out.append(vo.process(f.stamp_ns, left, right, gt[f.stamp_ns]))
    statuses = [r.status for r in out]
    assert set(statuses[10:30]) == {"odometry"} and "lost" not in statuses
    assert set(statuses[31:]) <= {"ok", "recovered"}
    err = [np.linalg.norm(r.pose_base[:3, 3] - gt[r.stamp_ns][:3, 3]) for r in out]
    assert max(err) < 0.05


def test_car_like_wide_baseline_fast_run_is_tracked_within_one_percent(tmp_path_factory):
    """The vo_car stress profile (0.54 m baseline, 10 Hz, 1.2 m per frame), rendered small: no loss,
    aligned ATE <= 1 % of the distance, and the evaluation copes with > 1 m frame steps."""
    from osiris_ros.odometry.offline import (
        BagTopics,
        evaluate,
        ground_truth,
        mount_from_tf,
        read_camera,
        stereo_frames,
    )
    from osiris_ros.odometry.vo import StereoVO, VOConfig
    from osiris_ros.playback.bag_source import BagSource
    from osiris_ros.sim.dataset import make_farm_bag

    profile = Path(__file__).resolve().parents[1] / "config" / "farms" / "vo_car.yaml"
    out = tmp_path_factory.mktemp("vo_car")
    run = make_farm_bag(profile, out, resolution="620x188", duration=2.5, log=lambda *_: None)
    with BagSource(run.bag) as bag:
        cfg = VOConfig(mount=mount_from_tf(bag, BagTopics()))
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    assert cam.baseline == pytest.approx(0.54) and cfg.mount.camera_height == pytest.approx(1.65)
    vo = StereoVO(cam, cfg)
    fig = evaluate([vo.process(f.stamp_ns, f.left, f.right) for f in frames], gt_stamps, gt_poses)
    assert fig["max_frame_step_m"] > 1.0 and fig["distance_m"] > 25.0
    assert fig["tracking_losses"] == 0
    assert fig["ate_rmse_m"] <= 0.01 * fig["distance_m"]
    assert fig["rpe_frame_trans_rmse_m"] < 0.05


def test_row_search_adds_correct_stereo_points_where_orb_finds_few(real_data: Path):
    """Low texture: left keypoints without an ORB match in the right image are found by the row
    search, with sub-pixel disparities as good as the ORB matches' (Middlebury ground truth)."""

    from osiris_ros.odometry.features import OrbExtractor

    cam, left, right, gt = _middlebury(real_data)
    orb = OrbExtractor()
    fl = orb.detect(left)
    fr = orb.detect(right)
    few = Features(fr.xy[::8], fr.octave[::8], fr.desc[::8])  # a right image where ORB found little
    cfg = StereoConfig(direct_max_disparity_px=256.0)
    orb_only = StereoMatcher(cam, StereoConfig(direct_search_below=0)).match(fl, few, left, right)
    searched = StereoMatcher(cam, cfg).match(fl, few, left, right)
    assert len(orb_only) < cfg.direct_search_below and len(searched) >= 3 * len(orb_only)
    xy = np.rint(fl.xy[searched.left_idx]).astype(int)
    err = searched.disparity - gt[xy[:, 1], xy[:, 0]]
    known = np.isfinite(err)
    assert known.sum() > 100
    assert np.median(np.abs(err[known])) < 0.3 and np.mean(np.abs(err[known]) < 1.0) >= 0.85


def _flow_pair(small_farm, k: int):  # noqa: F811
    """Frames k and k+1 of the small farm, frame k's stereo points in its camera frame (the world
    here), and the true pose of camera k+1 in that world."""
    from osiris_ros.odometry.features import OrbExtractor
    from osiris_ros.odometry.offline import BagTopics, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.stereo import StereoMatcher
    from osiris_ros.odometry.world import base_T_camera
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))[k:k + 2]
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    gt = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
    orb = OrbExtractor()
    left, right = orb.detect(frames[0].left), orb.detect(frames[0].right)
    sm = StereoMatcher(cam).match(left, right, frames[0].left, frames[0].right)
    T_bc = base_T_camera(0.7, 10.0)
    cam0, cam1 = gt[frames[0].stamp_ns] @ T_bc, gt[frames[1].stamp_ns] @ T_bc
    return cam, frames, left.xy[sm.left_idx], sm.points, np.linalg.inv(cam0) @ cam1


def test_flow_follows_the_next_frame_from_a_rough_prediction(small_farm):  # noqa: F811
    """A frame between keyframes tracked by flow alone (no ORB on it): from a prediction 3 cm and
    0.5 deg off, the pose of the next frame comes within 2 mm and 0.03 deg of the truth, from most
    of the points; a prediction 1 m off gives no pose (the caller then matches ORB), not a wrong one."""
    from scipy.spatial.transform import Rotation

    from osiris_ros.odometry.flow import FlowTracker
    from osiris_ros.odometry.keyframes import relative_motion

    cam, frames, xy, points, T_true = _flow_pair(small_farm, 20)
    assert len(points) > 200
    flow = FlowTracker(cam)
    off = np.eye(4)
    off[:3, :3] = Rotation.from_euler("y", 0.5, degrees=True).as_matrix()
    off[:3, 3] = [0.03, 0.0, 0.0]
    flow.remember(frames[0].left, xy, points)
    est = flow.follow(frames[1].left, T_true @ off)
    assert est is not None and est.n_inliers >= 0.7 * min(len(points), flow.cfg.max_points)
    dt, dr = relative_motion(T_true, est.T_wc)
    assert dt < 0.002 and dr < 0.03
    far = np.eye(4)
    far[:3, 3] = [1.0, 0.0, 0.0]
    assert flow.follow(frames[1].left, T_true @ far) is None


def test_frames_between_keyframes_follow_by_flow_as_well_as_by_orb(small_farm):  # noqa: F811
    """The whole small farm with flow tracking between keyframes (flow.track_frames) and without: every
    frame tracked, ATE and per-frame RPE within the same bounds, the same keyframe spacing rule; asked
    per frame (``flow_only``), the VO does what the setting does."""
    from osiris_ros.odometry.flow import FlowConfig
    from osiris_ros.odometry.offline import BagTopics, evaluate, ground_truth, read_camera, stereo_frames
    from osiris_ros.odometry.vo import StereoVO, VOConfig
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(small_farm.bag) as bag:
        cam = read_camera(bag, BagTopics())
        frames = list(stereo_frames(bag, BagTopics()))
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    figs, runs = {}, {}
    for track in (True, False):
        vo = StereoVO(cam, VOConfig(flow=FlowConfig(track_frames=track)))
        runs[track] = [vo.process(f.stamp_ns, f.left, f.right) for f in frames]
        figs[track] = evaluate(runs[track], gt_stamps, gt_poses)
    # per frame (keyframe_node when it is behind a live camera): the same as the setting
    vo = StereoVO(cam)
    behind = [vo.process(f.stamp_ns, f.left, f.right, flow_only=True) for f in frames]
    assert all(np.array_equal(a.pose_base, b.pose_base) for a, b in zip(behind, runs[True], strict=True))
    # a frame says whether the flow alone tracked it: never a keyframe, never without the setting
    assert [r.flow_only for r in behind] == [r.flow_only for r in runs[True]]
    assert 0 < sum(r.flow_only for r in runs[True]) < len(frames)
    assert not any(r.flow_only for r in runs[False])
    assert not any(r.flow_only and r.is_keyframe for r in runs[True])
    for fig in figs.values():
        assert fig["tracking_losses"] == 0
        assert fig["ate_rmse_m"] <= 0.005 * fig["distance_m"] + 0.01
        assert fig["rpe_frame_trans_rmse_m"] < 0.005 and fig["keyframe_spacing_max_m"] < 0.5
    assert figs[True]["rpe_frame_rot_rmse_deg"] < 1.5 * figs[False]["rpe_frame_rot_rmse_deg"] + 0.02
