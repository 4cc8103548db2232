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
  ``voxel_size`` [m] (0.1), ``truncation_voxels``, ``min_depth``/``max_depth`` [m], ``full_weight_depth``
  [m], ``min_weight``, ``max_weight``, ``edge_margin_px``, ``edge_vote_weight``, ``depth_edge_ratio``,
  ``active_radius`` [m], ``window_radius`` [m], ``vertex_move_threshold`` [m], ``paths`` (build layer
  2), ``publish_mesh``, ``mesh_save_path``, ``frame_id`` (odom). See ``mapping/tsdf.py`` and
  ``mapping/mapper.py`` for what each means.

The node only converts messages; the stage is ``osiris_ros.mapping.mapper.Mapper``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from msg_adapters.clouds import array_to_pointcloud2
from msg_adapters.markers import mesh_marker
from msg_adapters.stamps import make_header
from osiris_ros.mapping.mapper import Mapper, MapperConfig, VertexBatch
from osiris_ros.mapping.mesh import class_colors
from osiris_ros.mapping.places_msg import places_to_json
from osiris_ros.mapping.tsdf import TsdfConfig
from osiris_ros.nodes.base import run_node
from osiris_ros.nodes.keyframe_inputs import Keyframe, KeyframeConsumer
from osiris_ros.nodes.qos import reliable_qos
from osiris_ros.semantics import CLASSES

VERTEX_DTYPE = np.dtype([("x", np.float32), ("y", np.float32), ("z", np.float32),
                         ("label", np.uint8), ("id", np.uint32)])


def vertex_cloud(batch: VertexBatch) -> np.ndarray:
    """Structured array (x, y, z, label, id) of a vertex batch (the PointCloud2 layout)."""
    cloud = np.zeros(len(batch), VERTEX_DTYPE)
    for axis, name in enumerate("xyz"):
        cloud[name] = batch.points[:, axis]
    cloud["label"], cloud["id"] = batch.labels, batch.ids
    return cloud


class MappingNode(KeyframeConsumer):
    def __init__(self, **kwargs) -> None:
        super().__init__("mapping_node", **kwargs)
        d, m = TsdfConfig(), MapperConfig()
        p = self.param
        tsdf = TsdfConfig(
            voxel_size=float(p("voxel_size", d.voxel_size, "m; TSDF voxel")),
            truncation_voxels=float(p("truncation_voxels", d.truncation_voxels, "voxels; TSDF truncation")),
            min_depth=float(p("min_depth", d.min_depth, "m; nearer depth is not integrated")),
            max_depth=float(p("max_depth", d.max_depth, "m; farther depth is not integrated")),
            full_weight_depth=float(p("full_weight_depth", d.full_weight_depth,
                                      "m; observation weight falls as (this/z)^2 beyond")),
            min_weight=float(p("min_weight", d.min_weight, "accumulated weight a surface voxel needs")),
            max_weight=float(p("max_weight", d.max_weight, "cap of the accumulated weight")),
            edge_margin_px=int(p("edge_margin_px", d.edge_margin_px,
                                 "px; class votes near depth/class edges are down-weighted")),
            edge_vote_weight=float(p("edge_vote_weight", d.edge_vote_weight, "vote weight near edges")),
            depth_edge_ratio=float(p("depth_edge_ratio", d.depth_edge_ratio,
                                     "relative depth jump that is a discontinuity")),
            active_radius=float(p("active_radius", d.active_radius, "m; TSDF blocks kept around the robot")),
            num_classes=len(CLASSES),
        )
        config = MapperConfig(
            tsdf=tsdf,
            window_radius=float(p("window_radius", m.window_radius, "m; ESDF window around the robot")),
            vertex_move_threshold=float(p("vertex_move_threshold", m.vertex_move_threshold,
                                          "m; smaller moves are not republished")),
            paths=bool(p("paths", m.paths, "build layer 2 (ESDF, GVD, path graph)")),
        )
        self.mapper = Mapper(config)
        self.frame_id = str(p("frame_id", "odom"))
        self.publish_mesh = bool(p("publish_mesh", True, "publish the active mesh as a Marker"))
        self.mesh_save_path = str(p("mesh_save_path", "", "PLY written on ~/save_mesh and at shutdown"))
        qos = reliable_qos()
        self.vertices_pub = self.create_publisher(
            PointCloud2, p("topic_vertices", "osiris/mesh/updated_vertices"), qos)
        self.mesh_pub = self.create_publisher(Marker, p("topic_mesh", "osiris/mesh"), qos)
        self.places_pub = self.create_publisher(String, p("topic_places", "osiris/places"), qos)
        self.create_service(Trigger, "~/save_mesh", self._on_save)
        self.subscribe_keyframes(("depth", "semantics", "pose"))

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
        if self.publish_mesh and len(update.mesh.triangles):
            mesh = update.mesh
            self.mesh_pub.publish(mesh_marker(mesh.vertices, mesh.triangles, class_colors(mesh.labels),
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
