"""mapping_node: the mesh vertices each keyframe updates (paper III-A), in a reduced form.

Subscribes
  ``osiris/keyframe/depth`` (Image 32FC1 m), ``osiris/keyframe/semantics`` (Image mono8),
  ``osiris/keyframe/pose`` (PoseStamped, left optical frame in odom), left CameraInfo.
Publishes
  ``osiris/mesh/updated_vertices`` (PointCloud2: x, y, z float32, label uint8, id uint32) and
  ``osiris/places`` (String, ``osiris_places/1`` JSON), both with the keyframe stamp.
Parameters
  ``voxel_size`` [m], ``max_depth`` [m], ``stride`` [px] (``VoxelVerticesConfig``), ``frame_id``
  (odom), ``topics.*`` (:class:`MappingNodeConfig`).

Today this node integrates labelled voxel vertices with stable ids (``mapping/voxel_vertices.py``):
the semantic TSDF, marching-cubes mesh, ESDF and GVD path graph are not implemented yet, so the
places it publishes are empty and no mesh marker is published. It says so when it starts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.clouds import array_to_pointcloud2
from msg_adapters.stamps import make_header, ns_to_stamp
from osiris_ros.mapping.voxel_vertices import VoxelVertexMap, VoxelVerticesConfig
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer, KeyframeInputConfig
from osiris_ros.nodes.qos import history_qos, reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.settings import setting

VERTEX_DTYPE = np.dtype([("x", np.float32), ("y", np.float32), ("z", np.float32),
                         ("label", np.uint8), ("id", np.uint32)])


@dataclass(frozen=True)
class MappingTopics:
    keyframe_depth: str = topic("keyframe_depth", "keyframe depth image")
    keyframe_semantics: str = topic("keyframe_semantics", "keyframe class-id image")
    keyframe_pose: str = topic("keyframe_pose", "keyframe pose")
    keyframe_left_camera_info: str = topic("keyframe_left_camera_info", "left keyframe CameraInfo")
    mesh_vertices: str = topic("mesh_vertices", "output: mesh vertices updated by each keyframe")
    places: str = topic("places", "output: places (osiris_places/1 JSON)")


@dataclass(frozen=True)
class MappingNodeConfig:
    frame_id: str = setting("odom", "world frame of the published vertices and places")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: MappingTopics = field(default_factory=MappingTopics)


class MappingNode(KeyframeConsumer):
    CONFIGS = ((MappingNodeConfig, ""), (VoxelVerticesConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("mapping_node", **kwargs)
        node = self.declare_config(MappingNodeConfig)
        self.vertex_map = VoxelVertexMap(self.declare_config(VoxelVerticesConfig))
        self.frame_id = node.frame_id
        qos = reliable_qos()
        self.vertices_pub = self.create_publisher(PointCloud2, node.topics.mesh_vertices, qos)
        self.places_pub = self.create_publisher(String, node.topics.places, history_qos())  # restart catch-up
        self.subscribe_keyframes(("depth", "semantics", "pose"), node.topics, node.keyframes)
        self.get_logger().warning(
            "reduced mapping: labelled voxel vertices only; semantic TSDF, mesh, ESDF and GVD places "
            "are not implemented yet (places are published empty)"
        )

    def on_keyframe(self, keyframe: Keyframe) -> None:
        depth, labels = keyframe.data["depth"], keyframe.data["semantics"]
        if depth.shape != labels.shape[:2]:
            raise ValueError(f"depth {depth.shape} and semantics {labels.shape} images differ in size")
        update = self.vertex_map.integrate(depth, labels, keyframe.left_camera, keyframe.data["pose"])
        cloud = np.zeros(len(update.ids), VERTEX_DTYPE)
        for axis, name in enumerate("xyz"):
            cloud[name] = update.points[:, axis]
        cloud["label"], cloud["id"] = update.labels, update.ids
        header = make_header(keyframe.header.stamp, self.frame_id)
        self.vertices_pub.publish(array_to_pointcloud2(cloud, header))
        stamp = ns_to_stamp(keyframe.stamp_ns)
        places = {"schema": "osiris_places/1", "stamp": {"sec": stamp.sec, "nanosec": stamp.nanosec},
                  "frame_id": self.frame_id, "nodes": [], "edges": [], "removed": []}
        self.places_pub.publish(String(data=json.dumps(places)))


def main(args=None) -> None:
    run_node(MappingNode, args)


if __name__ == "__main__":
    main()
