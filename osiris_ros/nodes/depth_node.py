"""depth_node: metric depth of every keyframe (paper III-A).

Subscribes
  ``osiris/keyframe/{left,right}/image_rect`` (Image) and ``.../camera_info`` (backend ``sgbm``), or
  ``osiris/keyframe/pose`` (PoseStamped) and the left CameraInfo (backend ``ground_truth``).
Publishes
  ``osiris/keyframe/depth`` (Image 32FC1, z-depth in metres, NaN = unknown), keyframe stamp.
Parameters (:class:`DepthNodeConfig` and ``StereoDepthConfig``; ``--help`` lists no more)
  ``backend``: ``sgbm`` (semi-global stereo matching, any rectified stereo camera) or
  ``ground_truth`` (exact depth rendered from a simulated farm, ``farm_dir``); ``min_depth``,
  ``max_depth`` [m], ``block_size`` [px], ``uniqueness`` [%] of SGBM; ``topics.*``.
  The paper's learned depth network is not available: no weights can be shipped yet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sensor_msgs.msg import Image

from msg_adapters.images import numpy_to_image
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer, KeyframeInputConfig
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.perception.sim_truth import SimulatorTruth
from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig
from osiris_ros.settings import setting

BACKENDS = ("sgbm", "ground_truth")


@dataclass(frozen=True)
class DepthTopics:
    keyframe_left_image: str = topic("keyframe_left_image", "left keyframe image (sgbm)")
    keyframe_right_image: str = topic("keyframe_right_image", "right keyframe image (sgbm)")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "left keyframe CameraInfo")
    keyframe_right_camera_info: str = topic("keyframe_right_camera_info", "right keyframe CameraInfo (sgbm)")
    keyframe_pose: str = topic("keyframe_pose", "keyframe pose (ground_truth)")
    keyframe_depth: str = topic("keyframe_depth", "output: depth image, 32FC1 metres")


@dataclass(frozen=True)
class DepthNodeConfig:
    backend: str = setting("sgbm", "depth backend", choices=BACKENDS)
    farm_dir: str = setting("", "simulated farm directory (farm model), ground_truth backend")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: DepthTopics = field(default_factory=DepthTopics)


class DepthNode(KeyframeConsumer):
    CONFIGS = ((DepthNodeConfig, ""), (StereoDepthConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("depth_node", **kwargs)
        node = self.declare_config(DepthNodeConfig)
        self.backend = node.backend
        self.config = self.declare_config(StereoDepthConfig)
        self.pub = self.create_publisher(Image, node.topics.keyframe_depth, reliable_qos())
        self._stereo: StereoDepth | None = None
        if self.backend == "sgbm":
            self.subscribe_keyframes(("left", "right"), node.topics, node.keyframes, need_right_camera=True)
        else:
            self.truth = SimulatorTruth(node.farm_dir)
            self.subscribe_keyframes(("pose",), node.topics, node.keyframes)
        self.get_logger().info(f"depth backend: {self.backend}")

    def on_keyframe(self, keyframe: Keyframe) -> None:
        if self.backend == "ground_truth":
            depth, _ = self.truth.render(keyframe.data["pose"], keyframe.left_camera)
        else:
            depth = self._sgbm(keyframe).depth(keyframe.data["left"], keyframe.data["right"])
        self.pub.publish(numpy_to_image(depth, "32FC1", keyframe.header))

    def _sgbm(self, keyframe: Keyframe) -> StereoDepth:
        if self._stereo is None:
            right = keyframe.right_camera
            baseline = -(right.P[0, 3] - keyframe.left_camera.P[0, 3]) / right.P[0, 0]
            self._stereo = StereoDepth(keyframe.left_camera.fx, baseline, self.config)
        return self._stereo


def main(args=None) -> None:
    run_node(DepthNode, args)


if __name__ == "__main__":
    main()
