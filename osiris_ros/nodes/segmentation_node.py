"""segmentation_node: per-pixel semantic class of every keyframe (paper III-A).

Subscribes
  ``/osiris/keyframe/pose`` (PoseStamped) and ``/osiris/keyframe/left/camera_info``.
Publishes
  ``/osiris/keyframe/semantics`` (Image mono8 class ids of ``osiris_ros/semantics.py``), keyframe stamp.
Parameters
  ``backend``: ``ground_truth`` (exact classes rendered from a simulated farm, ``farm_dir``).
  The paper's prompt-guided backend (Grounding DINO boxes + Segment Anything masks) needs model
  weights that are not shipped yet; asking for it fails at start with that message.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import Image

from msg_adapters.images import numpy_to_image
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.perception.sim_truth import SimulatorTruth

BACKENDS = ("ground_truth",)


class SegmentationNode(KeyframeConsumer):
    def __init__(self, **kwargs) -> None:
        super().__init__("segmentation_node", **kwargs)
        backend = self.param("backend", "ground_truth", f"one of {BACKENDS}")
        if backend not in BACKENDS:
            raise ValueError(
                f"segmentation_node: parameter backend={backend!r}: expected one of {BACKENDS} "
                "(the prompt-guided backend needs Grounding DINO + SAM weights, not shipped yet)"
            )
        self.truth = SimulatorTruth(self.param("farm_dir", "", "simulated farm directory (farm model)"))
        topic = self.param("topic_out", "/osiris/keyframe/semantics")
        self.pub = self.create_publisher(Image, topic, reliable_qos())
        self.subscribe_keyframes(("pose",))

    def on_keyframe(self, keyframe: Keyframe) -> None:
        _, labels = self.truth.render(keyframe.data["pose"], keyframe.left_camera)
        self.pub.publish(numpy_to_image(labels.astype(np.uint8), "mono8", keyframe.header))


def main(args=None) -> None:
    run_node(SegmentationNode, args)


if __name__ == "__main__":
    main()
