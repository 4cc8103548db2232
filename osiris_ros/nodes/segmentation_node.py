"""segmentation_node: per-pixel semantic class of every keyframe, driven by prompts (paper III-A).

Subscribes
  ``osiris/keyframe/left/image_rect`` (learned, grounded, vegetation), ``osiris/keyframe/depth``
  (vegetation), ``osiris/keyframe/pose`` and ``ground_truth/odom`` (ground_truth: the simulator's
  classes where the camera really was), ``osiris/keyframe/left/camera_info``.
Publishes
  ``osiris/keyframe/semantics`` (Image mono8 class ids of ``osiris_ros/semantics.py``), keyframe stamp.
Parameters (``perception/segmentation/base.py``: SegmentationConfig; ``topics.*``)
  ``backend``: ``learned`` (default: our U-Net, ONNX, ``models/segmentation_unet.onnx``), ``grounded``
  (Grounding DINO + SAM ONNX exports: ``grounding_model``, ``sam_encoder``, ``sam_decoder``),
  ``vegetation`` (no model: excess green + Otsu + RANSAC ground plane from the depth), ``ground_truth``
  (the simulator's classes, ``farm_dir``; ``reliable_truth``: RELIABLE QoS on ``ground_truth/odom``, for
  a lock-step replay).
  ``prompts``: the user's words for what to label ("blueberry bush", "dirt track", ...); each is matched
  to a class by sentence embeddings, one that matches none stops the node at start (exit 2).
  ``produce`` / ``traversable``: which prompts are produce (clustered into plants) / drivable ground.
  ``threads``: onnxruntime intra-op threads (1).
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
from osiris_ros.perception.segmentation import (
    GroundTruthSegmenter,
    SegmentationConfig,
    SegmentationInput,
    make_segmenter,
)
from osiris_ros.settings import setting


@dataclass(frozen=True)
class SegmentationTopics:
    keyframe_left_image: str = topic("keyframe_left_image", "left keyframe image (all but ground_truth)")
    keyframe_depth: str = topic("keyframe_depth", "keyframe depth (vegetation)")
    keyframe_pose: str = topic("keyframe_pose", "keyframe pose (ground_truth)")
    ground_truth_odometry: str = topic("ground_truth_odometry",
                                       "the simulator's true odometry, odom -> base (ground_truth)")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "left keyframe CameraInfo")
    keyframe_semantics: str = topic("keyframe_semantics", "output: class ids, mono8")


@dataclass(frozen=True)
class SegmentationNodeConfig:
    reliable_truth: bool = setting(False, "RELIABLE QoS on ground_truth/odom (lock-step bag replay; "
                                   "the ground_truth backend)")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: SegmentationTopics = field(default_factory=SegmentationTopics)


class SegmentationNode(KeyframeConsumer):
    CONFIGS = ((SegmentationConfig, ""), (SegmentationNodeConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("segmentation_node", **kwargs)
        config = self.declare_config(SegmentationConfig)
        node = self.declare_config(SegmentationNodeConfig)
        self.segmenter, table = make_segmenter(config)
        produce = table.ids_of(config.produce, "parameter produce")
        traversable = table.ids_of(config.traversable, "parameter traversable")
        self.get_logger().info(
            f"backend {config.backend}; prompts {table.describe()}; produce class ids {sorted(produce)}, "
            f"traversable {sorted(traversable)}"
        )
        self.pub = self.create_publisher(Image, node.topics.keyframe_semantics, reliable_qos())
        self.true_poses = (self.subscribe_true_poses(node.topics.ground_truth_odometry,
                                                     self.segmenter.truth.T_base_camera, node.reliable_truth)
                           if isinstance(self.segmenter, GroundTruthSegmenter) else None)
        self.subscribe_keyframes(self.segmenter.streams, node.topics, node.keyframes)

    def on_keyframe(self, keyframe: Keyframe) -> None:
        d = keyframe.data
        pose = d.get("pose") if self.true_poses is None else self.true_poses.camera_at(keyframe.stamp_ns)
        frame = SegmentationInput(keyframe.left_camera, d.get("left"), d.get("depth"), pose)
        labels = self.segmenter.segment(frame)
        self.pub.publish(numpy_to_image(np.ascontiguousarray(labels, np.uint8), "mono8", keyframe.header))


def main(args=None) -> None:
    run_node(SegmentationNode, args)


if __name__ == "__main__":
    main()
