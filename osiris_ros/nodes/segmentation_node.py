"""segmentation_node: per-pixel semantic class of every keyframe (paper III-A).

Subscribes
  ``osiris/keyframe/pose`` (PoseStamped) and ``osiris/keyframe/left/camera_info``.
Publishes
  ``osiris/keyframe/semantics`` (Image mono8 class ids of ``osiris_ros/semantics.py``), keyframe stamp.
Parameters
  ``backend``: ``ground_truth`` (exact classes rendered from a simulated farm, ``farm_dir``).
  The paper's prompt-guided backend (Grounding DINO boxes + Segment Anything masks) needs model
  weights that are not shipped yet; asking for it fails at start with that message.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from sensor_msgs.msg import Image

from msg_adapters.images import numpy_to_image
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer, KeyframeInputConfig
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.perception.sim_truth import SimulatorTruth
from osiris_ros.settings import setting

BACKENDS = ("ground_truth",)


@dataclass(frozen=True)
class SegmentationTopics:
    keyframe_pose: str = topic("keyframe_pose", "keyframe pose")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "left keyframe CameraInfo")
    keyframe_semantics: str = topic("keyframe_semantics", "output: class ids, mono8")


@dataclass(frozen=True)
class SegmentationNodeConfig:
    backend: str = setting("ground_truth", "segmentation backend (the prompt-guided one needs Grounding "
                           "DINO + SAM weights, not shipped yet)", choices=BACKENDS)
    farm_dir: str = setting("", "simulated farm directory (farm model), ground_truth backend")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: SegmentationTopics = field(default_factory=SegmentationTopics)


class SegmentationNode(KeyframeConsumer):
    CONFIGS = ((SegmentationNodeConfig, ""),)

    def __init__(self, **kwargs) -> None:
        super().__init__("segmentation_node", **kwargs)
        node = self.declare_config(SegmentationNodeConfig)
        self.truth = SimulatorTruth(node.farm_dir)
        self.pub = self.create_publisher(Image, node.topics.keyframe_semantics, reliable_qos())
        self.subscribe_keyframes(("pose",), node.topics, node.keyframes)

    def on_keyframe(self, keyframe: Keyframe) -> None:
        _, labels = self.truth.render(keyframe.data["pose"], keyframe.left_camera)
        self.pub.publish(numpy_to_image(labels.astype(np.uint8), "mono8", keyframe.header))


def main(args=None) -> None:
    run_node(SegmentationNode, args)


if __name__ == "__main__":
    main()
