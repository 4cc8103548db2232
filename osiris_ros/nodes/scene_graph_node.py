"""scene_graph_node: the scene-graph updater (paper III-D) and scene-level reasoning (III-E ... III-G).

Subscribes
  ``osiris/places`` (std_msgs/String, ``osiris_places/1`` JSON, see ``osiris_ros/graph/updater.py``)
  ``osiris/objects`` (std_msgs/String, ``osiris_objects/1`` JSON, see ``osiris_ros/objects/messages.py``)
  joined by keyframe stamp (exact time; a half waits ``join_timeout`` s for its partner).
Publishes
  ``osiris/scene_graph`` (std_msgs/String, latched: RELIABLE + TRANSIENT_LOCAL, depth 1): the whole
  graph as ``osiris_scene_graph/1`` JSON (``osiris_ros/graph/json_io.py``) after every keyframe;
  ``osiris/scene_graph/markers`` (visualization_msgs/MarkerArray) for RViz.
Services
  ``~/save`` (std_srvs/Trigger): write the graph to ``save_path`` now.
Parameters (:class:`SceneGraphNodeConfig`, the updater's ``UpdaterConfig``)
  ``topics.places``, ``topics.objects``, ``topics.scene_graph``, ``topics.scene_graph_markers``,
  ``frame_id`` (odom);
  ``join_timeout`` [s] (1.0; 0 = never wait); ``save_path`` ('' = none; also saved on shutdown);
  ``reason_every`` [keyframes] (1); ``farm.*``: the farm profile of the reasoning
  (``osiris_ros.reasoning.scene.SceneConfig``: row_spacing_min/max, parallel_tolerance_deg,
  line_tolerance, line_gap, coral_lambda, coral_beta, ...).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_adapters import markers as mk
from osiris_ros.graph import json_io
from osiris_ros.graph.scene_graph import Layer, SceneGraph
from osiris_ros.graph.updater import SceneGraphUpdater, StampJoiner, UpdaterConfig, places_from_json
from osiris_ros.nodes.base import OsirisNode, StartupError, run_node
from osiris_ros.nodes.qos import LATCHED_QOS, reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.objects import messages
from osiris_ros.reasoning.scene import SceneConfig
from osiris_ros.settings import setting

LAYER_COLORS = {
    Layer.PATHS: (0.2, 0.5, 1.0),
    Layer.PLANTS: (0.1, 0.8, 0.1),
    Layer.LINES: (1.0, 0.6, 0.0),
    Layer.ROWS: (0.9, 0.1, 0.9),
    Layer.SECTIONS: (1.0, 1.0, 1.0),
}


@dataclass(frozen=True)
class SceneGraphTopics:
    places: str = topic("places", "places of each keyframe (osiris_places/1 JSON)")
    objects: str = topic("objects", "plant objects of each keyframe (osiris_objects/1 JSON)")
    scene_graph: str = topic("scene_graph", "output, latched: the whole graph (osiris_scene_graph/1 JSON)")
    scene_graph_markers: str = topic("scene_graph_markers", "output, latched: RViz markers of the graph")


@dataclass(frozen=True)
class SceneGraphNodeConfig:
    frame_id: str = setting("odom", "world frame of the graph")
    save_path: str = setting("", "file the graph is saved to on shutdown and on ~/save ('' = none)")
    join_timeout: float = setting(1.0, "s a places/objects half waits for its partner (0 = never)", lo=0)
    topics: SceneGraphTopics = field(default_factory=SceneGraphTopics)


class SceneGraphNode(OsirisNode):
    CONFIGS = ((SceneGraphNodeConfig, ""), (UpdaterConfig, ""))

    def __init__(self, **kwargs) -> None:
        super().__init__("scene_graph_node", **kwargs)
        cfg = self.declare_config(SceneGraphNodeConfig)
        updater_cfg = self.declare_config(UpdaterConfig)
        try:  # the farm profile's own cross-checks (row spacing bounds)
            SceneConfig.from_mapping(asdict(updater_cfg.farm))
        except ValueError as exc:
            raise StartupError(f"scene_graph_node: {exc}") from None
        self.frame_id, self.save_path = cfg.frame_id, cfg.save_path
        self.updater = SceneGraphUpdater(updater_cfg)
        self.joiner = StampJoiner(int(cfg.join_timeout * 1e9))
        self.writer = json_io.DocumentWriter(self.updater.graph)
        self.places_topic, self.objects_topic = cfg.topics.places, cfg.topics.objects
        self.graph_pub = self.create_publisher(String, cfg.topics.scene_graph, LATCHED_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, cfg.topics.scene_graph_markers, LATCHED_QOS)
        self.create_subscription(String, self.places_topic, self.on_places, reliable_qos())
        self.create_subscription(String, self.objects_topic, self.on_objects, reliable_qos())
        self.create_service(Trigger, "~/save", self.on_save)
        self.create_timer(0.1, self.flush)

    # ---------------------------------------------------------------- input
    def _now_ns(self) -> int:
        return time.monotonic_ns()

    def on_places(self, msg: String) -> None:
        self._receive(msg, self.places_topic, places_from_json)

    def on_objects(self, msg: String) -> None:
        self._receive(msg, self.objects_topic, messages.from_json)

    def _receive(self, msg: String, topic: str, parse) -> None:
        self.joiner.add(parse(msg.data), self._now_ns())
        self.flush()

    # ---------------------------------------------------------------- update + output
    def flush(self) -> None:
        for stamp_ns, places, objects in self.joiner.ready(self._now_ns()):
            t0 = time.perf_counter()
            try:
                delta = self.updater.update(stamp_ns, places, objects)
            except Exception as exc:  # noqa: BLE001 - the guard's report; the graph is then rebuilt
                self.report_skipped("graph update", exc, "places and objects in range")
                self.writer.rebuild()  # the failed update may have applied part of its changes
                continue
            self.writer.apply(delta)
            for why in self.updater.stats.skipped:
                self.get_logger().warning(f"keyframe {stamp_ns}: {why}")
            self.publish(stamp_ns)
            s = self.updater.stats
            self.get_logger().info(
                f"keyframe {stamp_ns}: {s.plants} plants, {s.lines} lines, {s.rows} rows, {s.sections} "
                f"sections, {s.places} places ({(time.perf_counter() - t0) * 1e3:.0f} ms)"
            )

    def publish(self, stamp_ns: int) -> None:
        graph = self.updater.graph
        self.graph_pub.publish(String(data=self.writer.dumps(stamp_ns=stamp_ns, frame=self.frame_id)))
        self.marker_pub.publish(graph_markers(graph, stamp_ns, self.frame_id))

    def on_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.save_path:
            response.success, response.message = False, "parameter save_path is empty"
            return response
        try:
            self._save()
        except OSError as exc:
            response.success, response.message = False, f"cannot write {self.save_path}: {exc}"
            return response
        response.success, response.message = True, f"saved {self.updater.graph!r} to {self.save_path}"
        return response

    def _save(self) -> None:
        json_io.save(
            self.updater.graph, self.save_path, stamp_ns=self.updater.last_stamp_ns, frame=self.frame_id
        )

    def on_shutdown(self) -> None:
        if self.save_path:
            try:
                self._save()
                print(f"[scene_graph_node] saved scene graph to {self.save_path}", flush=True)
            except OSError as exc:
                print(f"[scene_graph_node] cannot save scene graph to {self.save_path}: {exc}", flush=True)


def graph_markers(graph: SceneGraph, stamp_ns: int, frame_id: str) -> MarkerArray:
    """RViz markers: nodes as spheres per layer, lines and rows as segments, edges between layers."""
    out = [mk.delete_all_marker(stamp_ns, frame_id)]
    for layer, diameter in ((Layer.PATHS, 0.15), (Layer.PLANTS, 0.3), (Layer.SECTIONS, 1.0)):
        nodes = graph.nodes(layer)
        if nodes:
            centers = np.array([n.position for n in nodes])
            out.append(
                mk.sphere_list_marker(
                    centers, diameter, LAYER_COLORS[layer], stamp_ns, frame_id, ns=layer.name.lower()
                )
            )
    segments = {
        Layer.LINES: [[(*p, n.position[2]) for p in n.attrs.endpoints()] for n in graph.nodes(Layer.LINES)],
        Layer.ROWS: [
            [(*n.attrs.start, n.position[2]), (*n.attrs.end, n.position[2])] for n in graph.nodes(Layer.ROWS)
        ],
    }
    for layer, segs in segments.items():
        if segs:
            out.append(
                mk.line_list_marker(
                    np.array(segs), 0.1, LAYER_COLORS[layer], stamp_ns, frame_id, ns=layer.name.lower()
                )
            )
    edges = [
        (graph.node(a).position, graph.node(b).position)
        for a, b in graph.edges()
        if graph.node(a).layer != Layer.MESH and graph.node(b).layer != Layer.MESH
    ]
    if edges:
        out.append(
            mk.line_list_marker(np.array(edges), 0.02, (0.7, 0.7, 0.7, 0.6), stamp_ns, frame_id, ns="edges")
        )
    return mk.marker_array(out)


def main(args=None) -> None:
    run_node(SceneGraphNode, args)


if __name__ == "__main__":
    main()
