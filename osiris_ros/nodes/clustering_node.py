"""clustering_node: plant objects (layer 3, paper III-C) from the mesh vertices of each keyframe.

Subscribes
  ``osiris/mesh/updated_vertices`` (sensor_msgs/PointCloud2, fields x, y, z, label, id): the mesh
  vertices updated by one keyframe, in the world frame, header stamp = keyframe stamp.
Publishes
  ``osiris/objects`` (std_msgs/String): JSON of the plant objects this update created or changed,
  removed and merged ids (format: ``osiris_ros/objects/messages.py``), same stamp.
Parameters (``topics.*`` and the stage's ``ClusteringConfig``)
  ``topics.mesh_vertices``, ``topics.objects``; ``cluster_tolerance`` [m] (0.22); ``vertex_spacing`` [m]
  (the mesh's voxel size, 0.1), ``min_plant_area`` [m²] (0.1), ``min_segment_area`` [m²] (0.25),
  ``max_plant_area`` [m², 0 = no limit]; ``produce_labels`` (class ids clustered, default plant, fruit);
  ``plant_separation`` [m] (0.35), ``min_plant_spacing`` [m] (0.5), ``height_map_resolution`` [m] (0.1):
  splitting touching canopies;
  ``ground_labels`` (soil, path, grass), ``ground_cell`` [m] (0.5), ``ground_search_radius`` [m] (5):
  plant boxes reach down to the ground (see ``osiris_ros/objects/clustering.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from msg_adapters.clouds import pointcloud2_to_array
from msg_adapters.stamps import stamp_to_ns
from osiris_ros import validation
from osiris_ros.nodes.base import OsirisNode, run_node
from osiris_ros.nodes.qos import history_qos, reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.objects import messages
from osiris_ros.objects.clustering import ClusteringConfig, ObjectSegmenter
from osiris_ros.settings import setting

REQUIRED_FIELDS = ("x", "y", "z", "label", "id")


@dataclass(frozen=True)
class ClusteringTopics:
    mesh_vertices: str = topic("mesh_vertices", "mesh vertices updated by each keyframe")
    keyframe_pose: str = topic("keyframe_pose", "keyframes, counted to say when mesh_vertices starve")
    objects: str = topic("objects", "output: plant objects (osiris_objects/1 JSON)")


@dataclass(frozen=True)
class ClusteringNodeConfig:
    starve_after: int = setting(
        10, "keyframes without mesh vertices before one 'starved' warning (0 = off)", lo=0
    )
    topics: ClusteringTopics = field(default_factory=ClusteringTopics)


class ClusteringNode(OsirisNode):
    CONFIGS = ((ClusteringNodeConfig, ""), (ClusteringConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("clustering_node", **kwargs)
        node = self.declare_config(ClusteringNodeConfig)
        topics = node.topics
        self.segmenter = ObjectSegmenter(self.declare_config(ClusteringConfig))
        self.input_topic = topics.mesh_vertices
        self.pub = self.create_publisher(String, topics.objects, history_qos())  # restart catch-up
        self.create_subscription(PointCloud2, self.input_topic, self.on_vertices, reliable_qos())
        self.watch_inputs([self.input_topic], topics.keyframe_pose, node.starve_after)

    def on_vertices(self, msg: PointCloud2) -> None:
        cloud = pointcloud2_to_array(msg)
        missing = [f for f in REQUIRED_FIELDS if f not in (cloud.dtype.names or ())]
        if missing:
            raise ValueError(f"PointCloud2 lacks fields {missing} (expected {list(REQUIRED_FIELDS)})")
        what = self.input_topic
        xyz = np.stack([cloud["x"], cloud["y"], cloud["z"]], axis=1, dtype=np.float64)  # one copy
        points = validation.check_points(xyz, what)
        labels = validation.check_labels(cloud["label"], f"{what} label")
        ids = validation.check_ids(cloud["id"], f"{what} id")
        stamp_ns = stamp_to_ns(msg.header.stamp)
        t0 = time.perf_counter()
        update = self.segmenter.process(points, labels, ids, stamp_ns)
        dt = (time.perf_counter() - t0) * 1e3
        out = messages.from_update(update, stamp_ns, msg.header.frame_id or "odom")
        self.pub.publish(String(data=messages.to_json(out)))
        self.get_logger().debug(
            f"{len(points)} vertices -> {len(update.updated)} objects updated, "
            f"{len(update.removed)} removed, {len(self.segmenter.objects)} total ({dt:.1f} ms)"
        )


def main(args=None) -> None:
    run_node(ClusteringNode, args)


if __name__ == "__main__":
    main()
