"""keyframe_node in its own process over real DDS, fed stereo pairs of a synthetic farm run."""

from __future__ import annotations

import signal

import numpy as np
import pytest
from ros_harness import TopicHarness, ros_params
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from msg_adapters import image_to_numpy, stamp_to_ns
from msg_adapters.camera_info import camera_info_to_model, model_to_camera_info
from msg_adapters.compressed import compressed_to_numpy
from msg_adapters.images import numpy_to_image
from msg_adapters.poses import odometry_to_matrix, pose_stamped_to_matrix
from msg_adapters.stamps import make_header
from osiris_ros.odometry.world import base_T_camera
from osiris_ros.playback.bag_source import BagSource

ZED = "/zed/zed_node"
N_FRAMES = 12


def read_frames(bag_path, n):
    """First n stereo pairs (bgr arrays, stamp) and both CameraInfo models of the bag."""
    frames, infos, pending = [], {}, {}
    with BagSource(bag_path) as bag:
        for m in bag.messages():
            if m.topic.endswith("camera_info") and m.topic not in infos:
                infos[m.topic] = camera_info_to_model(bag.deserialize(m.cdr, m.msgtype))
            elif "image_rect_color" in m.topic:
                msg = bag.deserialize(m.cdr, m.msgtype)
                img = compressed_to_numpy(msg, m.topic) if "compressed" in m.topic else image_to_numpy(msg)
                side = "left" if "/left/" in m.topic else "right"
                pending.setdefault(stamp_to_ns(msg.header.stamp), {})[side] = np.ascontiguousarray(img)
            done = [s for s, p in pending.items() if len(p) == 2]
            for s in sorted(done):
                frames.append((s, pending.pop(s)))
            if len(frames) >= n and len(infos) == 2:
                break
    return frames[:n], infos[f"{ZED}/left/camera_info"], infos[f"{ZED}/right/camera_info"]


class Harness(TopicHarness):
    """Test-process side: publishers of the ZED topics, subscribers of the node's outputs."""

    def __init__(self, context):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CameraInfo, Image

        from osiris_ros.nodes.qos import reliable_qos

        super().__init__(context, "keyframe_test")
        q = reliable_qos()
        self.pub_img = {
            s: self.node.create_publisher(Image, f"{ZED}/{s}/image_rect_color", q) for s in ("left", "right")
        }
        self.pub_info = {
            s: self.node.create_publisher(CameraInfo, f"{ZED}/{s}/camera_info", q) for s in ("left", "right")
        }
        self.odom, self.kf_pose, self.kf_img, self.kf_info = (
            [],
            [],
            {"left": [], "right": []},
            {"left": [], "right": []},
        )
        self.node.create_subscription(Odometry, "/osiris/odometry", self.odom.append, q)
        self.node.create_subscription(PoseStamped, "/osiris/keyframe/pose", self.kf_pose.append, q)
        for s in ("left", "right"):
            self.node.create_subscription(Image, f"/osiris/keyframe/{s}/image_rect", self.kf_img[s].append, q)
            self.node.create_subscription(
                CameraInfo, f"/osiris/keyframe/{s}/camera_info", self.kf_info[s].append, q
            )

    def wait_connected(self, timeout=20.0):
        pubs = [*self.pub_img.values(), *self.pub_info.values()]
        return self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), timeout)

    def publish_infos(self, left, right, stamp):
        for s, model in (("left", left), ("right", right)):
            self.pub_info[s].publish(model_to_camera_info(model, make_header(stamp, model.frame_id)))

    def publish_pair(self, stamp, left, right, encoding="bgr8"):
        for s, img in (("left", left), ("right", right)):
            self.pub_img[s].publish(
                numpy_to_image(img, encoding, make_header(stamp, f"zed_{s}_camera_optical_frame"))
            )


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    yield h
    h.close()


def start_with_odometry_topic(small_farm, spawn_node, harness, source: str):  # noqa: F811
    """keyframe_node with ``odometry_source`` = ``source`` reading the odometry topic /test/odom, the
    harness connected to it and the camera infos sent: (frames, true base poses by stamp, process,
    the /test/odom publisher)."""
    from nav_msgs.msg import Odometry

    from osiris_ros.nodes.qos import reliable_qos
    from osiris_ros.odometry.offline import ground_truth

    frames, linfo, rinfo = read_frames(small_farm.bag, N_FRAMES)
    with BagSource(small_farm.bag) as bag:
        gt_stamps, gt_poses = ground_truth(bag, "/ground_truth/odom")
    gt = dict(zip(gt_stamps.tolist(), gt_poses, strict=True))
    params = ros_params(reliable_sensors="true", odometry_source=source,  # keyframes only (no views)
                        **{"topics.external_odometry": "/test/odom", "views.min_translation_m": "0.0"})
    proc = spawn_node("osiris_ros.nodes.keyframe_node", params)
    pub_odom = harness.node.create_publisher(Odometry, "/test/odom", reliable_qos())
    assert harness.wait_connected(), proc.log()
    assert harness.spin_until(lambda: pub_odom.get_subscription_count() > 0, 10.0), proc.log()
    harness.publish_infos(linfo, rinfo, frames[0][0])
    harness.spin_until(lambda: False, 0.5)
    return frames, gt, proc, pub_odom


def test_keyframe_node_odometry_every_frame_and_keyframe_bundles(small_farm, spawn_node, harness):  # noqa: F811
    frames, linfo, rinfo = read_frames(small_farm.bag, N_FRAMES)
    assert len(frames) == N_FRAMES
    proc = spawn_node("osiris_ros.nodes.keyframe_node", ["--ros-args", "-p", "reliable_sensors:=true"])
    assert harness.wait_connected(), proc.log()
    h = harness
    # 1. Images before any CameraInfo: one warning, no output; the pairs are held for the info.
    s0, f0 = frames[0]
    h.publish_pair(s0 - 66_666_667, f0["left"][..., :3].copy(), f0["right"][..., :3].copy())
    h.publish_pair(s0, f0["left"][..., :3].copy(), f0["right"][..., :3].copy())
    h.spin_until(lambda: "no CameraInfo yet" in proc.log(), 10.0)
    h.spin_until(lambda: False, 0.5)
    assert proc.log().count("no CameraInfo yet") == 1 and not h.odom
    # 2. CameraInfo: both held pairs are processed (none dropped); then lock-step frames, odometry
    # with exact stamps.
    h.publish_infos(linfo, rinfo, s0)
    assert h.spin_until(lambda: len(h.odom) == 2, 10.0), proc.log()
    bad_at = 5
    sent = [s0 - 66_666_667, s0]
    for k, (stamp, f) in enumerate(frames[1:], start=1):
        if k == bad_at:  # 3. wrong encoding (float image): logged and skipped, node keeps going
            bad = np.zeros(f["left"].shape[:2], np.float32)
            h.publish_pair(stamp - 7, bad, bad, encoding="32FC1")
        if k == bad_at + 2:  # 4. image size differing from CameraInfo: logged and skipped
            small = np.ascontiguousarray(f["left"][::2, ::2, :3])
            h.publish_pair(stamp - 7, small, small)
        left, right = f["left"][..., :3].copy(), f["right"][..., :3].copy()
        h.publish_pair(stamp, left, right)
        sent.append(stamp)
        n_sent = len(sent)
        assert h.spin_until(lambda: len(h.odom) >= n_sent, 15.0), proc.log()  # noqa: B023
    assert proc.poll() is None
    assert [stamp_to_ns(o.header.stamp) for o in h.odom] == sent
    assert all(o.header.frame_id == "odom" and o.child_frame_id == "base_link" for o in h.odom)
    assert "skipping stereo pair" in proc.log() and "32FC1" in proc.log()
    assert (
        f"image {linfo.width // 2}x{linfo.height // 2} != CameraInfo {linfo.width}x{linfo.height}"
        in proc.log()
    )
    # The first frame is at the odom origin; the robot drives forward along +x.
    T0, Tn = odometry_to_matrix(h.odom[0]), odometry_to_matrix(h.odom[-1])
    assert np.allclose(T0, np.eye(4), atol=1e-9)
    assert Tn[0, 3] > 0.3 and abs(Tn[1, 3]) < 0.1
    # Twist in base_link: the demo drive goes straight down the row at 1 m/s.
    speeds = [o.twist.twist.linear.x for o in h.odom[2:]]
    assert np.allclose(speeds, 1.0, atol=0.1) and all(abs(o.twist.twist.angular.z) < 0.1 for o in h.odom)
    # Keyframe bundles: the first frame at least; all parts carry the same original stamps.
    h.spin_until(lambda: len(h.kf_info["right"]) >= len(h.kf_pose) > 0, 5.0)
    kf_stamps = [stamp_to_ns(p.header.stamp) for p in h.kf_pose]
    assert kf_stamps[0] == sent[0] and set(kf_stamps) <= set(sent)
    for s in ("left", "right"):
        assert [stamp_to_ns(m.header.stamp) for m in h.kf_img[s]] == kf_stamps
        assert [stamp_to_ns(m.header.stamp) for m in h.kf_info[s]] == kf_stamps
    assert np.array_equal(image_to_numpy(h.kf_img["left"][0]), frames[0][1]["left"][..., :3])
    assert h.kf_info["right"][0].p[3] == pytest.approx(rinfo.P[0, 3])
    # Keyframe pose = left optical frame = odometry base pose composed with the camera mount.
    odom_by_stamp = {stamp_to_ns(o.header.stamp): odometry_to_matrix(o) for o in h.odom}
    for p in h.kf_pose:
        T_cam = pose_stamped_to_matrix(p)
        expected = odom_by_stamp[stamp_to_ns(p.header.stamp)] @ base_T_camera(0.7, 10.0)
        assert p.header.frame_id == "odom" and np.allclose(T_cam, expected, atol=1e-6)


def run_frames(frames, linfo, rinfo, spawn_node, harness, params):
    """keyframe_node with ``params`` over ``frames`` in lock-step: the keyframe poses it published."""
    proc = spawn_node("osiris_ros.nodes.keyframe_node", ros_params(reliable_sensors="true", **params))
    assert harness.wait_connected(), proc.log()
    harness.publish_infos(linfo, rinfo, frames[0][0])
    harness.spin_until(lambda: False, 0.5)
    for n, (stamp, f) in enumerate(frames, start=1):
        harness.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
        assert harness.spin_until(lambda: len(harness.odom) >= n, 15.0), proc.log()  # noqa: B023
    harness.spin_until(lambda: False, 0.5)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=20)
    poses = {stamp_to_ns(p.header.stamp): pose_stamped_to_matrix(p) for p in harness.kf_pose}
    harness.odom.clear()
    harness.kf_pose.clear()
    return poses


def test_keyframe_node_publishes_views_between_keyframes(small_farm, spawn_node, harness):  # noqa: F811
    frames, linfo, rinfo = read_frames(small_farm.bag, N_FRAMES)
    keyframes = run_frames(frames, linfo, rinfo, spawn_node, harness, {"views.min_translation_m": "0.0"})
    bundles = run_frames(frames, linfo, rinfo, spawn_node, harness, {"views.min_translation_m": "0.2"})
    # the VO's keyframes are all there (views do not change the VO), and views between them
    assert set(keyframes) < set(bundles)
    assert all(np.allclose(bundles[s], T, atol=1e-9) for s, T in keyframes.items())
    # consecutive bundles at most the view spacing plus one frame's travel (1 m/s, 15 Hz) apart
    stamps = sorted(bundles)
    centres = np.array([bundles[s][:3, 3] for s in stamps])
    gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert max(gaps) <= 0.2 + 0.07 and len(stamps) >= 0.8 / 0.27
    views = [s for s in stamps if s not in keyframes]
    assert all(np.linalg.norm(bundles[v][:3, 3] - bundles[max(s for s in stamps if s < v)][:3, 3]) >= 0.2
               for v in views)


def test_keyframe_node_takes_ego_motion_from_an_odometry_topic(small_farm, spawn_node, harness):  # noqa: F811
    from msg_adapters.poses import matrix_to_odometry

    frames, gt, proc, pub_odom = start_with_odometry_topic(small_farm, spawn_node, harness, "topic")
    h = harness
    for k, (stamp, f) in enumerate(frames):
        odom = matrix_to_odometry(gt[stamp], stamp, "odom", "base_link")
        if k % 2:  # images first: the node waits for the odometry of that stamp
            h.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
            h.spin_until(lambda: False, 0.1)
            pub_odom.publish(odom)
        else:
            pub_odom.publish(odom)
            h.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
        n = k + 1
        assert h.spin_until(lambda: len(h.odom) >= n, 15.0), proc.log()  # noqa: B023
    stamps = [stamp_to_ns(o.header.stamp) for o in h.odom]
    assert stamps == [s for s, _ in frames]
    T0_inv = np.linalg.inv(gt[stamps[0]])
    for o in h.odom:
        assert np.allclose(odometry_to_matrix(o), T0_inv @ gt[stamp_to_ns(o.header.stamp)], atol=1e-6)
    # Keyframes by motion only: the first frame, then every 0.4 m of camera travel at most.
    h.spin_until(lambda: len(h.kf_pose) >= 2, 5.0)
    kf = [pose_stamped_to_matrix(p) for p in h.kf_pose]
    assert stamp_to_ns(h.kf_pose[0].header.stamp) == stamps[0]
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(kf, kf[1:], strict=False)]
    assert steps and all(0.4 <= s < 0.4 + 0.1 for s in steps)


def test_keyframe_node_fuses_wheel_odometry_as_prior_and_fallback(small_farm, spawn_node, harness):  # noqa: F811
    """odometry_source vo+topic: the VO runs with the topic as its motion prior; while the images are
    blank (lens covered) the pose follows that odometry, and every frame gets an odometry message."""
    from msg_adapters.poses import matrix_to_odometry

    frames, gt, proc, pub_odom = start_with_odometry_topic(small_farm, spawn_node, harness, "vo+topic")
    h = harness
    for k, (stamp, f) in enumerate(frames):
        pub_odom.publish(matrix_to_odometry(gt[stamp], stamp, "odom", "base_link"))
        left, right = f["left"][..., :3].copy(), f["right"][..., :3].copy()
        if 5 <= k < 9:
            left, right = np.full_like(left, 128), np.full_like(right, 128)
        h.publish_pair(stamp, left, right)
        n = k + 1
        assert h.spin_until(lambda: len(h.odom) >= n, 15.0), proc.log()  # noqa: B023
    stamps = [stamp_to_ns(o.header.stamp) for o in h.odom]
    assert stamps == [s for s, _ in frames]
    T0_inv = np.linalg.inv(gt[stamps[0]])
    pairs = zip(h.odom, stamps, strict=True)
    err = [np.linalg.norm(odometry_to_matrix(o)[:3, 3] - (T0_inv @ gt[s])[:3, 3]) for o, s in pairs]
    assert max(err) < 0.03, err
    assert "tracking lost" not in proc.log()


def test_keyframe_node_reads_the_imu_and_skips_a_bad_imu_message(small_farm, spawn_node, harness):  # noqa: F811
    """The bag's IMU on zed/zed_node/imu/data: each frame waits for the samples up to its stamp, every
    frame gets its odometry; a NaN message and one with no acceleration are logged with the topic and
    what was wrong, and skipped, and the node goes on."""
    from sensor_msgs.msg import Imu

    from osiris_ros.nodes.qos import reliable_qos
    from osiris_ros.odometry.offline import BagTopics, read_imu

    n = 20
    frames, linfo, rinfo = read_frames(small_farm.bag, n + 1)
    with BagSource(small_farm.bag) as bag:
        samples = read_imu(bag, BagTopics().imu)
    proc = spawn_node("osiris_ros.nodes.keyframe_node", ros_params(reliable_sensors="true"))
    pub_imu = harness.node.create_publisher(Imu, f"{ZED}/imu/data", reliable_qos(400))
    h = harness
    assert h.wait_connected(), proc.log()
    assert h.spin_until(lambda: pub_imu.get_subscription_count() > 0, 10.0), proc.log()
    h.publish_infos(linfo, rinfo, frames[0][0])

    def imu_msg(stamp, accel, gyro):
        msg = Imu()
        msg.header = make_header(stamp, "zed_imu_link")
        acc, rate = msg.linear_acceleration, msg.angular_velocity
        acc.x, acc.y, acc.z = (float(a) for a in accel)
        rate.x, rate.y, rate.z = (float(w) for w in gyro)
        msg.orientation_covariance[0] = -1.0
        return msg

    i = 0
    for k, (stamp, f) in enumerate(frames[:n]):
        while i < len(samples) and samples[i][0] <= stamp + 10_000_000:  # up to just past the frame
            if k == 8 and samples[i][0] > stamp:
                pub_imu.publish(imu_msg(samples[i][0] - 1, [np.nan, 0.0, 9.8], [0.0, 0.0, 0.0]))
                pub_imu.publish(imu_msg(samples[i][0] - 2, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
            pub_imu.publish(imu_msg(*samples[i]))
            i += 1
        h.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
        assert h.spin_until(lambda: len(h.odom) >= k + 1, 15.0), proc.log()  # noqa: B023
    # a last frame no IMU sample passes (the end of a bag): it goes on without them, 5 s later (lock-step)
    stamp, f = frames[n]
    h.publish_pair(stamp, f["left"][..., :3].copy(), f["right"][..., :3].copy())
    assert h.spin_until(lambda: len(h.odom) >= n + 1, 15.0), proc.log()
    assert proc.poll() is None
    assert [stamp_to_ns(o.header.stamp) for o in h.odom] == [s for s, _ in frames]
    log = proc.log()
    assert "/zed/zed_node/imu/data: linear_acceleration [nan, 0.0, 9.8] is not finite" in log, log
    assert "/zed/zed_node/imu/data: linear_acceleration has norm 0 m/s^2" in log, log
    assert "tracking lost" not in log
