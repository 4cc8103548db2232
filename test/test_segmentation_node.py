"""segmentation_node over real DDS: the learned backend labels rendered keyframes (IoU vs truth), the
vegetation backend uses the depth stream, bad images are skipped, bad parameters exit 2 in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_harness import TopicHarness
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from msg_adapters import image_to_numpy, stamp_to_ns
from msg_adapters.camera_info import CameraModel, model_to_camera_info
from msg_adapters.images import numpy_to_image
from msg_adapters.stamps import make_header
from osiris_ros.perception.segmentation.metrics import confusion, iou_table
from osiris_ros.semantics import CLASSES
from osiris_ros.sim.farm import load_farm, load_trajectory
from osiris_ros.sim.renderer import StereoRenderer

ROOT = Path(__file__).resolve().parents[1]
KF = "/osiris/keyframe"
NAMES = [c.name for c in CLASSES]


@pytest.fixture(scope="module")
def frames(small_farm):  # noqa: F811
    """Two rendered keyframes of the small demo farm: (left BGR, depth, truth labels), camera."""
    farm = load_farm(small_farm.farm_dir)
    traj = load_trajectory(small_farm.farm_dir)
    renderer = StereoRenderer(farm, nthreads=1)
    out = []
    for k in (5, 35):
        f = renderer.render(traj.T[k] @ farm.T_base_camera)
        depth = f.depth.copy()
        depth[~(depth < 10.0)] = np.nan  # depth_node's max_depth
        out.append((f.left, depth, f.labels))
    renderer.pool.shutdown()
    cam = farm.camera
    frame = "zed_left_camera_optical_frame"
    model = CameraModel(cam.width, cam.height, cam.K, cam.P(), np.zeros(5), frame_id=frame)
    return out, model


class Harness(TopicHarness):
    def __init__(self, context):
        from sensor_msgs.msg import CameraInfo, Image

        from osiris_ros.nodes.qos import reliable_qos

        super().__init__(context, "segmentation_test")
        q = reliable_qos()
        self.pub_left = self.node.create_publisher(Image, f"{KF}/left/image_rect", q)
        self.pub_depth = self.node.create_publisher(Image, f"{KF}/depth", q)
        self.pub_info = self.node.create_publisher(CameraInfo, f"{KF}/left/camera_info", q)
        self.out = []
        self.node.create_subscription(Image, f"{KF}/semantics", self.out.append, q)


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context)
    yield h
    h.close()


def _run(h, proc, frames, camera, with_depth: bool):
    pubs = [h.pub_left, h.pub_info] + ([h.pub_depth] if with_depth else [])
    assert h.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 60.0), proc.log()
    stamps = [1_700_000_000_000_000_000 + k * 66_666_667 for k in range(len(frames))]
    h.pub_info.publish(model_to_camera_info(camera, make_header(stamps[0], camera.frame_id)))
    h.spin_until(lambda: False, 0.3)
    bad = numpy_to_image(np.zeros((8, 8), np.float32), "32FC1", make_header(stamps[0] - 5, camera.frame_id))
    h.pub_left.publish(bad)  # not a colour image: logged, skipped
    if with_depth:
        h.pub_depth.publish(bad)
    for stamp, (left, depth, _) in zip(stamps, frames, strict=True):
        header = make_header(stamp, camera.frame_id)
        h.pub_left.publish(numpy_to_image(left, "bgr8", header))
        if with_depth:
            h.pub_depth.publish(numpy_to_image(depth, "32FC1", header))
    assert h.spin_until(lambda: len(h.out) >= len(frames), 60.0), proc.log()
    assert [stamp_to_ns(m.header.stamp) for m in h.out] == stamps
    c = np.zeros((len(NAMES), len(NAMES)), np.int64)
    for msg, (_, _, truth) in zip(h.out, frames, strict=True):
        assert msg.encoding == "mono8"
        c += confusion(image_to_numpy(msg), truth, len(NAMES))
    return iou_table(c, NAMES), stamps


def test_learned_node_labels_keyframes(frames, spawn_node, harness):
    imgs, camera = frames
    proc = spawn_node("osiris_ros.nodes.segmentation_node", ["--ros-args", "-p", "backend:=learned"])
    iou, stamps = _run(harness, proc, imgs, camera, with_depth=False)
    assert iou["group:plant"] >= 0.8 and iou["group:ground"] >= 0.8 and iou["sky"] >= 0.8, iou
    log = proc.log()
    assert "'blueberry bush'->plant" in log and "produce class ids [3, 4]" in log
    assert proc.poll() is None


def test_vegetation_node_uses_the_depth(frames, spawn_node, harness):
    imgs, camera = frames
    proc = spawn_node("osiris_ros.nodes.segmentation_node", ["--ros-args", "-p", "backend:=vegetation"])
    iou, _ = _run(harness, proc, imgs, camera, with_depth=True)
    assert iou["group:plant"] >= 0.75 and iou["group:ground"] >= 0.85 and iou["sky"] >= 0.85, iou
    assert proc.poll() is None


@pytest.mark.parametrize("reliable", ["false", "true"])
def test_ground_truth_node_labels_where_the_camera_really_was(small_farm, spawn_node, ros_context,  # noqa: F811
                                                              reliable):
    # the keyframe pose is the VO's estimate, 0.3 m beside the true pose on /ground_truth/odom: the
    # labels must be the truth of the image (rendered at the true pose), not of the estimate; a
    # keyframe with no true pose at its stamp is skipped with a line naming the topic. The node reads
    # the true poses best effort, or reliable with reliable_truth (as lock-step sets it)
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image

    from msg_adapters.poses import matrix_to_odometry, matrix_to_pose_stamped
    from osiris_ros.nodes.qos import reliable_qos, sensor_qos
    from osiris_ros.perception.sim_truth import SimulatorTruth

    truth = SimulatorTruth(small_farm.farm_dir)
    traj = load_trajectory(small_farm.farm_dir)
    cam = truth.farm.camera
    camera = CameraModel(cam.width, cam.height, cam.K, cam.P(), np.zeros(5),
                         frame_id="zed_left_camera_optical_frame")
    drift = np.eye(4)
    drift[1, 3] = 0.3
    proc = spawn_node("osiris_ros.nodes.segmentation_node",
                      ["--ros-args", "-p", "backend:=ground_truth", "-p", f"farm_dir:={small_farm.farm_dir}",
                       "-p", f"reliable_truth:={reliable}"])
    h = TopicHarness(ros_context, "segmentation_truth_test")
    try:
        q = reliable_qos()
        pub_pose = h.node.create_publisher(PoseStamped, f"{KF}/pose", q)
        pub_info = h.node.create_publisher(CameraInfo, f"{KF}/left/camera_info", q)
        pub_true = h.node.create_publisher(Odometry, "/ground_truth/odom", sensor_qos(reliable=True))
        out = []
        h.node.create_subscription(Image, f"{KF}/semantics", out.append, q)
        pubs = (pub_pose, pub_info, pub_true)
        assert h.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 60.0), proc.log()
        readers = h.node.get_subscriptions_info_by_topic("/ground_truth/odom")
        wanted = ReliabilityPolicy.RELIABLE if reliable == "true" else ReliabilityPolicy.BEST_EFFORT
        assert [r.qos_profile.reliability for r in readers] == [wanted]
        stamps = [1_700_000_000_000_000_000 + k * 66_666_667 for k in (5, 35, 36)]
        pub_info.publish(model_to_camera_info(camera, make_header(stamps[0], camera.frame_id)))
        h.spin_until(lambda: False, 1.0)  # both ends matched (a best-effort reader misses earlier ones)
        for stamp, k in zip(stamps[:2], (5, 35), strict=True):
            pub_true.publish(matrix_to_odometry(traj.T[k], stamp))
        h.spin_until(lambda: False, 0.5)
        for stamp, k in zip(stamps, (5, 35, 36), strict=True):
            pub_pose.publish(matrix_to_pose_stamped(drift @ traj.T[k] @ truth.T_base_camera, stamp, "odom"))
        assert h.spin_until(lambda: len(out) >= 2 and "no true pose" in proc.log(), 60.0), proc.log()
        h.spin_until(lambda: False, 0.5)
        assert [stamp_to_ns(m.header.stamp) for m in out] == stamps[:2]  # the third had no true pose
        for msg, k in zip(out, (5, 35), strict=True):
            labels = image_to_numpy(msg)
            at_true = truth.render(traj.T[k] @ truth.T_base_camera, camera)[1]
            at_estimate = truth.render(drift @ traj.T[k] @ truth.T_base_camera, camera)[1]
            assert np.mean(labels == at_true) == 1.0
            assert np.mean(labels == at_estimate) < 0.97  # the check can tell the two poses apart
        assert "ground_truth/odom: no true pose at the keyframe stamp" in proc.log()
        assert proc.poll() is None
    finally:
        h.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["-p", "backend:=ground_truth", "-p", "farm_dir:=/nonexistent/farm"],
            "farm_dir='/nonexistent/farm'",
        ),
        (
            [
                "-p",
                "prompts:=[grapevine, spaceship]",
                "-p",
                "produce:=[grapevine]",
                "-p",
                "traversable:=[grapevine]",
            ],
            "prompt 'spaceship' matches no class",
        ),
        (["-p", "backend:=segformer"], "parameter backend='segformer'"),
    ],
)
def test_bad_parameters_exit_2_with_one_line(args, message):
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.segmentation_node", "--ros-args", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert sum(message in ln for ln in result.stderr.splitlines()) == 1
