"""depth_node: metric depth of every keyframe (paper III-A).

Subscribes
  ``/osiris/keyframe/{left,right}/image_rect`` (Image) and ``.../camera_info`` (backend ``sgbm``), or
  ``/osiris/keyframe/pose`` (PoseStamped) and the left CameraInfo (backend ``ground_truth``).
Publishes
  ``/osiris/keyframe/depth`` (Image 32FC1, z-depth in metres, NaN = unknown), keyframe stamp.
Parameters
  ``backend``: ``sgbm`` (semi-global stereo matching, any rectified stereo camera) or
  ``ground_truth`` (exact depth rendered from a simulated farm, ``farm_dir``); ``min_depth``,
  ``max_depth`` [m], ``block_size`` [px], ``uniqueness`` [%] of SGBM; ``topic_*`` to remap inputs.
  The paper's learned depth network is not available: no weights can be shipped yet.
"""

from __future__ import annotations

from sensor_msgs.msg import Image

from msg_adapters.images import numpy_to_image
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.perception.sim_truth import SimulatorTruth
from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig

BACKENDS = ("sgbm", "ground_truth")


class DepthNode(KeyframeConsumer):
    def __init__(self, **kwargs) -> None:
        super().__init__("depth_node", **kwargs)
        self.backend = self.param("backend", "sgbm", f"one of {BACKENDS}")
        self.config = StereoDepthConfig(
            min_depth=float(self.param("min_depth", 0.5, "m; sets the disparity search range")),
            max_depth=float(self.param("max_depth", 10.0, "m; farther depth is unknown (NaN)")),
            block_size=int(self.param("block_size", 5, "px; SGBM matching window")),
            uniqueness=int(self.param("uniqueness", 10, "%; SGBM uniqueness ratio")),
        )
        topic = self.param("topic_out", "/osiris/keyframe/depth")
        self.pub = self.create_publisher(Image, topic, reliable_qos())
        self._stereo: StereoDepth | None = None
        if self.backend == "sgbm":
            self.subscribe_keyframes(("left", "right"), need_right_camera=True)
        elif self.backend == "ground_truth":
            self.truth = SimulatorTruth(self.param("farm_dir", "", "simulated farm directory (farm model)"))
            self.subscribe_keyframes(("pose",))
        else:
            raise ValueError(f"depth_node: parameter backend={self.backend!r}: expected one of {BACKENDS}")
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
