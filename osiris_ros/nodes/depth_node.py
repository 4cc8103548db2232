"""depth_node: metric depth of every keyframe (paper III-A).

Subscribes
  ``osiris/keyframe/{left,right}/image_rect`` (Image) and ``.../camera_info`` (backend ``sgbm``; with
  ``multiview.enabled`` also ``osiris/keyframe/pose``), or ``osiris/keyframe/pose`` (PoseStamped), the
  left CameraInfo and the simulator's ``ground_truth/odom`` (backend ``ground_truth``: the depth where
  the camera really was at the keyframe's stamp).
Publishes
  ``osiris/keyframe/depth`` (Image 32FC1, z-depth in metres, NaN = unknown), keyframe stamp;
  ``osiris/keyframe/depth/confidence`` (Image 32FC1 in [0, 1], backend ``sgbm``; empty topic = off).
Parameters (:class:`DepthNodeConfig`, ``StereoDepthConfig`` and ``onnx.*`` = ``OnnxDepthConfig``)
  ``backend``: ``sgbm`` (semi-global matching with left-right, discontinuity, speckle and range checks
  and a per-pixel confidence, any rectified stereo camera; ``perception/stereo_depth.py``), ``onnx``
  (a monocular depth network in onnxruntime: ``onnx.model``, empty = our ``models/depth_pydnet.onnx``,
  or a user's own under the contract of ``perception/depth_onnx.py``, with ``onnx.output``,
  ``onnx.fit`` = per-keyframe scale/shift fit to sparse stereo matches, ``onnx.threads``) or
  ``ground_truth`` (exact depth rendered from a simulated farm, ``farm_dir``; ``reliable_truth``: RELIABLE
  QoS on ``ground_truth/odom``, for a lock-step replay, which publishes it reliably); ``topics.*``.
  ``multiview.*`` (:class:`MultiViewDepthConfig`, backend ``sgbm``): ``enabled`` fills the far pixels
  where stereo is unknown or coarser by a plane sweep of the left image against the previous
  keyframes' at their poses (``perception/multiview_depth.py``); the confidence stays the stereo one
  (0 on swept pixels).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from sensor_msgs.msg import Image

from msg_adapters.images import numpy_to_image
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer, KeyframeInputConfig
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.paths import share_dir
from osiris_ros.perception.depth_onnx import OnnxDepth, OnnxDepthConfig
from osiris_ros.perception.multiview_depth import MultiViewDepth, MultiViewDepthConfig
from osiris_ros.perception.stereo_depth import StereoDepth, StereoDepthConfig
from osiris_ros.settings import setting

BACKENDS = ("sgbm", "onnx", "ground_truth")
DEFAULT_MODEL = "models/depth_pydnet.onnx"  # in the package share (colcon) or the source tree


@dataclass(frozen=True)
class DepthTopics:
    keyframe_left_image: str = topic("keyframe_left_image", "left keyframe image (sgbm, onnx)")
    keyframe_right_image: str = topic("keyframe_right_image", "right keyframe image (sgbm, onnx)")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "left keyframe CameraInfo")
    keyframe_right_camera_info: str = topic("keyframe_right_camera_info", "right keyframe CameraInfo (sgbm)")
    keyframe_pose: str = topic("keyframe_pose", "keyframe pose (ground_truth; sgbm with multiview)")
    ground_truth_odometry: str = topic("ground_truth_odometry",
                                       "the simulator's true odometry, odom -> base (ground_truth)")
    keyframe_depth: str = topic("keyframe_depth", "output: depth image, 32FC1 metres")
    keyframe_depth_confidence: str = topic("keyframe_depth_confidence",
                                           "output: sgbm confidence, 32FC1 in [0, 1] (empty = off)")


@dataclass(frozen=True)
class DepthNodeConfig:
    backend: str = setting("sgbm", "depth backend", choices=BACKENDS)
    farm_dir: str = setting("", "simulated farm directory (farm model), ground_truth backend")
    reliable_truth: bool = setting(False, "RELIABLE QoS on ground_truth/odom (lock-step bag replay; "
                                   "the ground_truth backend)")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: DepthTopics = field(default_factory=DepthTopics)


class DepthNode(KeyframeConsumer):
    CONFIGS = ((DepthNodeConfig, ""), (StereoDepthConfig, ""), (OnnxDepthConfig, "onnx."),
               (MultiViewDepthConfig, "multiview."))

    def __init__(self, **kwargs) -> None:
        super().__init__("depth_node", **kwargs)
        node = self.declare_config(DepthNodeConfig)
        self.backend = node.backend
        self.config = self.declare_config(StereoDepthConfig)
        onnx = self.declare_config(OnnxDepthConfig, "onnx.")
        self.onnx_config = replace(onnx, model=onnx.model or str(share_dir() / DEFAULT_MODEL))
        self.multiview_config = self.declare_config(MultiViewDepthConfig, "multiview.")
        self._multiview: MultiViewDepth | None = None
        sweep = self.backend == "sgbm" and self.multiview_config.enabled
        self.pub = self.create_publisher(Image, node.topics.keyframe_depth, reliable_qos())
        confidence = node.topics.keyframe_depth_confidence
        self.confidence_pub = (self.create_publisher(Image, confidence, reliable_qos())
                               if confidence and self.backend == "sgbm" else None)
        self._stereo: StereoDepth | None = None
        # the model is loaded (file, sha256 of its card, contract) at start: a bad one stops the node
        self._onnx = OnnxDepth(None, self.onnx_config) if self.backend == "onnx" else None
        if self.backend in ("sgbm", "onnx"):
            streams = ("left", "right", "pose") if sweep else ("left", "right")
            self.subscribe_keyframes(streams, node.topics, node.keyframes, need_right_camera=True)
        else:  # (imported here: the simulator's renderer loads open3d, ~2 CPU-s the other backends never use)
            from osiris_ros.perception.sim_truth import SimulatorTruth

            self.truth = SimulatorTruth(node.farm_dir)
            self.true_poses = self.subscribe_true_poses(node.topics.ground_truth_odometry,
                                                        self.truth.T_base_camera, node.reliable_truth)
            self.subscribe_keyframes(("pose",), node.topics, node.keyframes)
        self.get_logger().info(f"depth backend: {self.backend}" + (" + multi-view sweep" if sweep else ""))

    def on_keyframe(self, keyframe: Keyframe) -> None:
        if self.backend == "ground_truth":
            depth, _ = self.truth.render(self.true_poses.camera_at(keyframe.stamp_ns), keyframe.left_camera)
        elif self.backend == "onnx":
            depth = self._network(keyframe).depth(keyframe.data["left"], keyframe.data["right"])
        else:
            stereo = self._sgbm(keyframe)
            result = stereo.compute(keyframe.data["left"], keyframe.data["right"])
            depth = result.depth
            if "pose" in keyframe.data:
                depth = self._sweep(keyframe, stereo).fill_sgbm(stereo, depth, keyframe.data["left"],
                                                                keyframe.data["pose"], keyframe.data["right"])
            if self.confidence_pub is not None:
                self.confidence_pub.publish(numpy_to_image(result.confidence, "32FC1", keyframe.header))
        self.pub.publish(numpy_to_image(depth, "32FC1", keyframe.header))

    def _sgbm(self, keyframe: Keyframe) -> StereoDepth:
        if self._stereo is None:
            cam = _stereo_camera(keyframe)
            self._stereo = StereoDepth(cam.fx, cam.baseline, self.config, doffs=cam.doffs)
        return self._stereo

    def _sweep(self, keyframe: Keyframe, stereo: StereoDepth) -> MultiViewDepth:
        if self._multiview is None:
            cam = keyframe.left_camera
            self._multiview = MultiViewDepth(cam.P[:, :3], cam.width, cam.height, self.multiview_config,
                                             baseline=stereo.baseline)
        return self._multiview

    def _network(self, keyframe: Keyframe) -> OnnxDepth:
        if self._onnx.camera is None:
            self._onnx.set_camera(_stereo_camera(keyframe))
        return self._onnx


def _stereo_camera(keyframe: Keyframe) -> StereoCamera:
    left, right = keyframe.left_camera, keyframe.right_camera
    return StereoCamera.from_projections(left.P, right.P, left.width, left.height)


def main(args=None) -> None:
    run_node(DepthNode, args)


if __name__ == "__main__":
    main()
