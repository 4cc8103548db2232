"""Faults of issue 12 met by the keyframe consumers (mapping_node, depth_node), real nodes over DDS.

Before: semantics 32SC1 with id 2^31-1 (MemoryError) or 16SC1 -1 (IndexError) killed mapping_node;
mono16, 32FC1 or 1x1 stereo images killed depth_node (cv2.error); 16UC1 depth (millimetres) was read
as metres; a keyframe before its CameraInfo was dropped; a stage without one of its inputs said
nothing.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_graph_nodes import make_executor, spin_until, wait_for_log

from msg_adapters.camera_info import CameraModel, model_to_camera_info
from msg_adapters.images import numpy_to_image
from msg_adapters.poses import matrix_to_pose_stamped
from msg_adapters.stamps import make_header

pytestmark = pytest.mark.timeout(180)
W, H, F, BASELINE = 64, 48, 50.0, 0.12
S = 1_000_000_000


def camera(right: bool = False) -> CameraModel:
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    P = np.hstack([K, [[-F * BASELINE if right else 0.0], [0], [0]]])
    return CameraModel(W, H, K, P)


class Feeder:
    """The test process as keyframe_node + perception: publishes keyframe streams by stamp."""

    def __init__(self, ros_context, streams: dict[str, tuple[type, str]]) -> None:
        import rclpy

        from osiris_ros.nodes.qos import reliable_qos

        self.node = rclpy.create_node("test_keyframe_feeder", context=ros_context)
        self.ex = make_executor(ros_context, self.node)
        self.pubs = {
            k: self.node.create_publisher(t, topic, reliable_qos(50)) for k, (t, topic) in streams.items()
        }
        self.got: list = []

    def wait_connected(self, proc) -> None:
        """Until both sides matched: our publishers see the node's subscriptions, and the node logs that
        its subscriptions see our publishers (a message sent before the node's side matched is lost)."""
        spin_until(
            self.ex, lambda: all(p.get_subscription_count() for p in self.pubs.values()), 30, "the node"
        )
        wait_for_log(proc, "every input connected", 30)

    def image(self, name: str, arr: np.ndarray, encoding: str, stamp: int) -> None:
        self.pubs[name].publish(numpy_to_image(arr, encoding, make_header(stamp, "cam")))

    def info(self, name: str, model: CameraModel, stamp: int) -> None:
        self.pubs[name].publish(model_to_camera_info(model, make_header(stamp, "cam")))

    def pose(self, stamp: int) -> None:
        self.pubs["pose"].publish(matrix_to_pose_stamped(np.eye(4), stamp, "odom"))


def mapping_feeder(ros_context) -> Feeder:
    """The streams mapping_node consumes."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image

    return Feeder(
        ros_context,
        {
            "depth": (Image, "/osiris/keyframe/depth"),
            "semantics": (Image, "/osiris/keyframe/semantics"),
            "pose": (PoseStamped, "/osiris/keyframe/pose"),
            "info": (CameraInfo, "/osiris/keyframe/left/camera_info"),
        },
    )


def test_mapping_node_skips_bad_semantics_reads_millimetres_and_holds_for_camera_info(
    ros_context, spawn_node
):
    from sensor_msgs.msg import PointCloud2

    from osiris_ros.nodes.qos import reliable_qos

    proc = spawn_node("osiris_ros.nodes.mapping_node")
    f = mapping_feeder(ros_context)
    f.node.create_subscription(PointCloud2, "/osiris/mesh/updated_vertices", f.got.append, reliable_qos(50))
    f.wait_connected(proc)
    depth_mm = np.full((H, W), 2000, np.uint16)  # 16UC1: 2 m
    plant = np.full((H, W), 3, np.uint8)
    # keyframe 1 before any CameraInfo: held, then processed when the CameraInfo comes
    f.pose(1 * S)
    f.image("depth", depth_mm, "16UC1", 1 * S)
    f.image("semantics", plant, "mono8", 1 * S)
    wait_for_log(proc, "keyframes held: no CameraInfo", 30)
    f.info("info", camera(), 1 * S)
    spin_until(f.ex, lambda: f.got, 30, "the held keyframe's vertices")
    # keyframes 2, 3: class-id images of wider types, out of range: skipped, the node goes on
    for stamp, arr, enc in (
        (2 * S, np.full((H, W), 2**31 - 1, np.int32), "32SC1"),
        (3 * S, np.full((H, W), -1, np.int16), "16SC1"),
    ):
        f.pose(stamp)
        f.image("depth", depth_mm, "16UC1", stamp)
        f.image("semantics", arr, enc, stamp)
    f.pose(4 * S)
    f.image("depth", depth_mm.astype(np.float32) / 1000.0, "32FC1", 4 * S)
    f.image("semantics", plant, "mono8", 4 * S)
    spin_until(f.ex, lambda: len(f.got) >= 2, 30, "the fourth keyframe's vertices")
    assert [m.header.stamp.sec for m in f.got] == [1, 4]  # 2 and 3 skipped, the node went on
    log = proc.log()
    assert "encoding '32SC1', expected mono8 or 8UC1 class ids (0...255)" in log
    assert "encoding '16SC1', expected mono8 or 8UC1" in log
    # keyframe 5: no depth ever comes -> dropped with the part named once semantics moved past
    f.pose(5 * S)
    f.image("semantics", plant, "mono8", 5 * S)
    f.pose(6 * S)
    f.image("depth", depth_mm, "16UC1", 6 * S)
    f.image("semantics", plant, "mono8", 6 * S)
    spin_until(f.ex, lambda: len(f.got) >= 3, 30, "the sixth keyframe's vertices")
    wait_for_log(proc, "keyframe 5000000000 dropped: nothing came on ['osiris/keyframe/depth']", 10)
    assert proc.poll() is None
    f.node.destroy_node()


def test_depth_in_millimetres_becomes_metres_at_the_boundary() -> None:
    from osiris_ros.validation import depth_metres

    mm = numpy_to_image(np.full((H, W), 2000, np.uint16), "16UC1")
    m = numpy_to_image(np.full((H, W), 2.0, np.float32), "32FC1")
    assert np.allclose(depth_metres(mm, "d"), 2.0) and np.allclose(depth_metres(m, "d"), 2.0)
    zero = numpy_to_image(np.zeros((H, W), np.uint16), "16UC1")
    assert np.isnan(depth_metres(zero, "d")).all()  # 0 mm = no reading
    with pytest.raises(ValueError, match="expected 32FC1 \\(metres\\) or 16UC1 \\(millimetres\\)"):
        depth_metres(numpy_to_image(np.zeros((H, W), np.float64), "64FC1"), "d")


def test_a_stage_without_an_input_says_it_starved(ros_context, spawn_node):

    proc = spawn_node("osiris_ros.nodes.mapping_node", ["--ros-args", "-p", "keyframes.starve_after:=3"])
    f = mapping_feeder(ros_context)
    f.wait_connected(proc)
    for k in range(1, 5):  # depth and poses, never any semantics
        f.info("info", camera(), k * S)
        f.pose(k * S)
        f.image("depth", np.full((H, W), 2.0, np.float32), "32FC1", k * S)
    wait_for_log(proc, "starved: no message on /osiris/keyframe/semantics for 3 keyframes", 30)
    assert "starved: no message on /osiris/keyframe/depth" not in proc.log()
    f.node.destroy_node()


def stereo_feeder(ros_context, proc) -> Feeder:
    """A connected feeder of depth_node's stereo keyframes and poses (the node subscribes to the poses
    whatever its backend, to tell a starved input), collecting its depth images."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image

    from osiris_ros.nodes.qos import reliable_qos

    streams = {
        "left": (Image, "/osiris/keyframe/left/image_rect"),
        "right": (Image, "/osiris/keyframe/right/image_rect"),
        "info_l": (CameraInfo, "/osiris/keyframe/left/camera_info"),
        "info_r": (CameraInfo, "/osiris/keyframe/right/camera_info"),
        "pose": (PoseStamped, "/osiris/keyframe/pose"),
    }
    f = Feeder(ros_context, streams)
    f.node.create_subscription(Image, "/osiris/keyframe/depth", f.got.append, reliable_qos(50))
    f.wait_connected(proc)
    return f


def test_depth_node_skips_images_sgbm_cannot_match(ros_context, spawn_node):
    proc = spawn_node("osiris_ros.nodes.depth_node", ["--ros-args", "-p", "backend:=sgbm"])
    f = stereo_feeder(ros_context, proc)
    f.info("info_l", camera(), S)
    f.info("info_r", camera(right=True), S)
    rng = np.random.default_rng(0)
    texture = (rng.random((H, W + 8)) * 255).astype(np.uint8)
    left, right = texture[:, 8:].copy(), texture[:, :-8].copy()  # 8 px disparity: 50*0.12/8 = 0.75 m
    bad = [
        (np.zeros((H, W), np.uint16), "mono16"),
        (np.zeros((H, W), np.float32), "32FC1"),
        (np.zeros((1, 1), np.uint8), "mono8"),
    ]
    for k, (arr, enc) in enumerate(bad, start=1):
        f.image("left", arr, enc, k * S)
        f.image("right", arr, enc, k * S)
    f.image("left", left, "mono8", 9 * S)
    f.image("right", right, "mono8", 9 * S)
    spin_until(f.ex, lambda: f.got, 60, "a depth image")
    assert len(f.got) == 1 and f.got[0].header.stamp.sec == 9 and f.got[0].encoding == "32FC1"
    log = proc.log()
    assert "encoding 'mono16', expected one of" in log and "encoding '32FC1', expected one of" in log
    assert "image 1x1 px, expected at least 16x16" in log
    assert proc.poll() is None
    f.node.destroy_node()
