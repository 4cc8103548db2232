"""mapping_node: layers 1-2 (paper III-A, III-B): semantic TSDF, mesh, ESDF, GVD, places.

Subscribes
  ``osiris/keyframe/depth`` (Image 32FC1 m), ``osiris/keyframe/semantics`` (Image mono8),
  ``osiris/keyframe/pose`` (PoseStamped, left optical frame in odom), left CameraInfo.
Publishes (all with the keyframe stamp)
  ``osiris/mesh/updated_vertices`` (PointCloud2: x, y, z float32, label uint8, id uint32): the mesh
  vertices this keyframe created or changed; vertices that left the surface come once more with label
  0 (unknown) so that consumers drop them;
  ``osiris/mesh`` (visualization_msgs/Marker TRIANGLE_LIST, coloured by class): the active mesh;
  ``osiris/places`` (String, ``osiris_places/1`` JSON, ``mapping/places_msg.py``): path nodes and edges.
Services
  ``~/save_mesh`` (std_srvs/Trigger): writes the whole run's mesh (archived parts too) to
  ``mesh_save_path`` as PLY; it is also written at shutdown when ``mesh_save_path`` is set.
Parameters
  ``tsdf.*`` (voxel size, truncation, depth range, weights, class-vote edges, active radius:
  ``mapping/tsdf.py``), ``window_radius``, ``vertex_move_threshold``, ``build_paths``
  (``mapping/mapper.py``), ``esdf.*``, ``paths.*`` (layer 2, ``mapping/places.py``), ``frame_id``,
  ``mesh_every``,
  ``mesh_save_path``, ``topics.*`` (:class:`MappingNodeConfig`).

The node only converts messages; the stage is ``osiris_ros.mapping.mapper.Mapper``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from msg_adapters.clouds import array_to_pointcloud2
from msg_adapters.markers import mesh_marker_cdr
from msg_adapters.stamps import make_header
from osiris_ros.mapping.mapper import Mapper, MapperConfig, VertexBatch
from osiris_ros.mapping.mesh import class_colors
from osiris_ros.mapping.places import PlacesConfig
from osiris_ros.mapping.places_msg import places_to_json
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
    mesh: str = topic("mesh", "output: the active mesh (Marker TRIANGLE_LIST)")
    places: str = topic("places", "output: places (osiris_places/1 JSON)")


@dataclass(frozen=True)
class MappingNodeConfig:
    frame_id: str = setting("odom", "world frame of the published vertices, mesh and places")
    mesh_every: int = setting(5, "publish the active mesh Marker every n-th keyframe, when subscribed "
                                 "(0 = never; a Marker of 10^5 corners costs ~15 ms to serialise)", lo=0)
    mesh_save_path: str = setting("", "PLY of the whole run's mesh, written on ~/save_mesh and at shutdown "
                                      "('' = none)")
    keyframes: KeyframeInputConfig = field(default_factory=KeyframeInputConfig)
    topics: MappingTopics = field(default_factory=MappingTopics)


def vertex_cloud(batch: VertexBatch) -> np.ndarray:
    """Structured array (x, y, z, label, id) of a vertex batch (the PointCloud2 layout)."""
    cloud = np.zeros(len(batch), VERTEX_DTYPE)
    for axis, name in enumerate("xyz"):
        cloud[name] = batch.points[:, axis]
    cloud["label"], cloud["id"] = batch.labels, batch.ids
    return cloud


class MappingNode(KeyframeConsumer):
    CONFIGS = ((MappingNodeConfig, ""), (MapperConfig, ""), (PlacesConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("mapping_node", **kwargs)
        node = self.declare_config(MappingNodeConfig)
        self.mapper = Mapper(self.declare_config(MapperConfig), self.declare_config(PlacesConfig))
        self.frame_id = node.frame_id
        self.mesh_every = node.mesh_every
        self.mesh_save_path = node.mesh_save_path
        qos = reliable_qos()
        self.vertices_pub = self.create_publisher(PointCloud2, node.topics.mesh_vertices, qos)
        self.mesh_pub = self.create_publisher(Marker, node.topics.mesh, qos)
        self.places_pub = self.create_publisher(String, node.topics.places, history_qos())  # restart catch-up
        self.create_service(Trigger, "~/save_mesh", self._on_save)
        self.subscribe_keyframes(("depth", "semantics", "pose"), node.topics, node.keyframes)

    def on_keyframe(self, keyframe: Keyframe) -> None:
        depth, labels = keyframe.data["depth"], keyframe.data["semantics"]
        if labels.ndim != 2:
            raise ValueError(f"semantics must be a one-channel class image, got shape {labels.shape}")
        if depth.shape != labels.shape:
            raise ValueError(f"depth {depth.shape} and semantics {labels.shape} images differ in size")
        update = self.mapper.process(depth, labels, keyframe.left_camera.K, keyframe.data["pose"],
                                     keyframe.stamp_ns, self.frame_id)
        header = make_header(keyframe.header.stamp, self.frame_id)
        self.vertices_pub.publish(array_to_pointcloud2(vertex_cloud(update.vertices), header))
        self.places_pub.publish(String(data=places_to_json(update.places)))
        due = self.mesh_every > 0 and (self.mapper.keyframes - 1) % self.mesh_every == 0
        if due and len(update.mesh.triangles) and self.mesh_pub.get_subscription_count() > 0:
            mesh = update.mesh
            self.mesh_pub.publish(mesh_marker_cdr(mesh.vertices, mesh.triangles, class_colors(mesh.labels),
                                                  keyframe.header.stamp, self.frame_id, "mesh"))
        t = " ".join(f"{k} {v:.0f}" for k, v in update.timings_ms.items())
        self.get_logger().debug(f"keyframe {keyframe.stamp_ns}: {len(update.vertices)} vertices updated, "
                                f"{len(update.mesh)} active, {len(update.places.nodes)} places; ms: {t}")

    def _save(self) -> Path:
        if not self.mesh_save_path:
            raise ValueError("mesh_save_path is not set")
        return self.mapper.save_mesh(self.mesh_save_path)

    def _on_save(self, _request, response):
        try:
            path = self._save()
            response.success, response.message = True, f"mesh saved to {path}"
        except (ValueError, OSError) as exc:
            response.success, response.message = False, str(exc)
        return response

    def on_shutdown(self) -> None:
        if self.mesh_save_path:
            try:
                path = self._save()
                print(f"[mapping_node] mesh saved to {path}", flush=True)
            except OSError as exc:
                print(f"[mapping_node] cannot save the mesh: {exc}", flush=True)


def main(args=None) -> None:
    run_node(MappingNode, args)


if __name__ == "__main__":
    main()
