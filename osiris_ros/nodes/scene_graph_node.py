"""scene_graph_node: the scene-graph updater (paper III-D) and scene-level reasoning (III-E ... III-G).

Subscribes
  ``osiris/places`` (std_msgs/String, ``osiris_places/1`` JSON, see ``osiris_ros/graph/updater.py``)
  ``osiris/objects`` (std_msgs/String, ``osiris_objects/1`` JSON, see ``osiris_ros/objects/messages.py``)
  both with RELIABLE + TRANSIENT_LOCAL history (``qos.history_qos``): a restarted node receives the
  updates it missed. They are joined by keyframe stamp (``osiris_ros/sync.py``): a half waits for
  its partner until the partner's stream has moved past it or ``join_timeout`` s.
Publishes
  ``osiris/scene_graph`` (std_msgs/String, latched: RELIABLE + TRANSIENT_LOCAL, depth 1): the whole
  graph as ``osiris_scene_graph/1`` JSON (``osiris_ros/graph/json_io.py``) after every keyframe;
  ``osiris/scene_graph/markers`` (visualization_msgs/MarkerArray, ``osiris_ros/graph/markers.py``).
Services
  ``~/save`` (std_srvs/Trigger): write the graph to ``save_path`` now.
Persistence
  With ``save_path`` set (its folder must exist: checked at start), the graph saved there is
  reloaded at start (ids and all) and the node carries on from its stamp: updates at or before it
  are already in the graph and are skipped. The graph is written every ``save_every`` keyframes
  and at shutdown (fsync + rename, never half-written), and an empty graph never replaces a
  non-empty saved one. Graph stamps never move backwards: an update older than the graph is refused.
Parameters (:class:`SceneGraphNodeConfig`, the updater's ``UpdaterConfig``)
  ``topics.*``, ``frame_id`` (odom); ``join_timeout`` [s]; ``save_path``; ``save_every``;
  ``reason_every`` [keyframes] (1); ``farm.*``: the farm profile of the reasoning
  (``osiris_ros.reasoning.scene.SceneConfig``: row_spacing_min/max, parallel_tolerance_deg,
  line_tolerance, line_gap, coral_lambda, coral_beta, ...).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_adapters.stamps import ns_to_stamp
from osiris_ros.graph import json_io
from osiris_ros.graph.markers import graph_markers
from osiris_ros.graph.scene_graph import Layer
from osiris_ros.graph.updater import SceneGraphUpdater, UpdaterConfig, places_from_json
from osiris_ros.nodes.base import OsirisNode, StartupError, run_node
from osiris_ros.nodes.qos import LATCHED_QOS, history_qos, reliable_qos
from osiris_ros.nodes.topics import topic
from osiris_ros.objects import messages
from osiris_ros.reasoning.scene import SceneConfig
from osiris_ros.settings import setting
from osiris_ros.sync import NS_PER_S, StampJoiner


@dataclass(frozen=True)
class SceneGraphTopics:
    places: str = topic("places", "places of each keyframe (osiris_places/1 JSON)")
    objects: str = topic("objects", "plant objects of each keyframe (osiris_objects/1 JSON)")
    keyframe_pose: str = topic("keyframe_pose", "keyframes, counted to say when places/objects starve")
    scene_graph: str = topic("scene_graph", "output, latched: the whole graph (osiris_scene_graph/1 JSON)")
    scene_graph_markers: str = topic("scene_graph_markers", "output, latched: RViz markers of the graph")
    scene_graph_updated: str = topic(
        "scene_graph_updated", "output: std_msgs/Header with the stamp of each keyframe folded in (lock-step)"
    )


@dataclass(frozen=True)
class SceneGraphNodeConfig:
    frame_id: str = setting("odom", "world frame of the graph")
    save_path: str = setting(
        "", "file the graph is reloaded from at start and saved to ('' = none); its folder must exist"
    )
    save_every: int = setting(1, "keyframes between two saves of the graph (0 = only at shutdown)", lo=0)
    join_timeout: float = setting(
        10.0, "s a places/objects half waits for its partner (0 = never wait)", lo=0
    )
    starve_after: int = setting(
        10, "keyframes without places or objects before one 'starved' warning (0 = off)", lo=0
    )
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
        self.frame_id, self.save_path, self.save_every = cfg.frame_id, cfg.save_path, cfg.save_every
        self.joiner = StampJoiner(("places", "objects"), timeout_ns=int(cfg.join_timeout * NS_PER_S),
                                  partial=True)
        self._reloaded_stamp: int | None = None
        self.updater = SceneGraphUpdater(updater_cfg, graph=self._reload())
        self.updater.last_stamp_ns = self.joiner.released_ns = self._reloaded_stamp
        self.writer = json_io.DocumentWriter(self.updater.graph)
        self._updates = 0
        self._replayed = 0
        self.topics = cfg.topics
        self.graph_pub = self.create_publisher(String, cfg.topics.scene_graph, LATCHED_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, cfg.topics.scene_graph_markers, LATCHED_QOS)
        self.updated_pub = self.create_publisher(Header, cfg.topics.scene_graph_updated, reliable_qos(100))
        self.create_subscription(String, cfg.topics.places, self.on_places, history_qos())
        self.create_subscription(String, cfg.topics.objects, self.on_objects, history_qos())
        self.watch_inputs([cfg.topics.places, cfg.topics.objects], cfg.topics.keyframe_pose, cfg.starve_after)
        self.create_service(Trigger, "~/save", self.on_save)
        self.create_timer(0.1, self.flush)
        if self.updater.graph.num_nodes():
            self.publish(self.updater.last_stamp_ns)  # a late planner gets the reloaded graph at once

    # ---------------------------------------------------------------- persistence
    def _reload(self):
        """The graph saved at ``save_path`` (None if none); a missing folder is a start-up error."""
        if not self.save_path:
            return None
        path = Path(self.save_path)
        if not path.parent.is_dir():
            raise StartupError(
                f"scene_graph_node: parameter save_path={self.save_path!r}: folder {str(path.parent)!r} "
                "does not exist (expected a file in an existing folder)"
            )
        if not path.is_file():
            return None
        try:
            graph, stamp_ns = json_io.load_with_stamp(path)
        except (OSError, ValueError) as exc:
            raise StartupError(
                f"scene_graph_node: cannot reload save_path={self.save_path!r}: {exc} "
                "(expected a scene graph this node saved; move it away to start empty)"
            ) from None
        self._reloaded_stamp = stamp_ns
        self.get_logger().info(
            f"reloaded {graph.num_nodes()} nodes ({len(graph.nodes(Layer.PLANTS))} plants) from {path}, "
            f"stamp {stamp_ns}; carrying on from there"
        )
        return graph

    def _saved_is_nonempty(self) -> bool:
        try:
            return json_io.load(self.save_path).num_nodes() > 0
        except (OSError, ValueError):
            return False

    def save(self, text: str | None = None) -> str:
        """Write the graph to ``save_path`` (fsync + rename); an empty graph never replaces a saved one."""
        empty = not self.updater.graph.num_nodes()
        if empty and Path(self.save_path).is_file() and self._saved_is_nonempty():
            return f"kept {self.save_path}: the graph is empty and the saved one is not"
        if text is None:
            text = self.writer.dumps(stamp_ns=self.updater.last_stamp_ns, frame=self.frame_id)
        json_io.write_atomic(self.save_path, text)
        return f"saved scene graph {self.updater.graph!r} to {self.save_path}"

    # ---------------------------------------------------------------- input
    def _now_ns(self) -> int:
        return time.monotonic_ns()

    def on_places(self, msg: String) -> None:
        self._receive("places", places_from_json(msg.data))

    def on_objects(self, msg: String) -> None:
        self._receive("objects", messages.from_json(msg.data))

    def _receive(self, part: str, doc) -> None:
        refused = self.joiner.add(part, doc.stamp_ns, doc, self._now_ns())
        if refused:
            saved = self._reloaded_stamp
            if saved is not None and doc.stamp_ns <= saved:
                self._replayed += 1  # history replayed to a restarted node: already in the saved graph
                return
            raise ValueError(f"{getattr(self.topics, part)}: update refused: {refused}")
        self.flush()

    # ---------------------------------------------------------------- update + output
    def flush(self) -> None:
        for joined in self.joiner.pop(self._now_ns()).released:
            stamp_ns, items = joined.stamp_ns, joined.items
            places, objects = items.get("places"), items.get("objects")
            t0 = time.perf_counter()
            try:
                delta = self.updater.update(stamp_ns, places, objects)
            except Exception as exc:  # noqa: BLE001 - the guard's report; the graph is then rebuilt
                self.report_skipped("graph update", exc, "places and objects in range")
                self.writer.rebuild()  # the failed update may have applied part of its changes
                self._acknowledge(stamp_ns)
                continue
            self.writer.apply(delta)
            for why in self.updater.stats.skipped:
                self.get_logger().warning(f"keyframe {stamp_ns}: {why}")
            text = self.publish(stamp_ns)
            self._updates += 1
            if self.save_path and self.save_every and self._updates % self.save_every == 0:
                self.save(text)
            self._acknowledge(stamp_ns)
            s = self.updater.stats
            self.get_logger().info(
                f"keyframe {stamp_ns}: {s.plants} plants, {s.lines} lines, {s.rows} rows, {s.sections} "
                f"sections, {s.places} places ({(time.perf_counter() - t0) * 1e3:.0f} ms)"
            )

    def _acknowledge(self, stamp_ns: int) -> None:
        """Tell the lock-step player this keyframe is done (``topics.scene_graph_updated``)."""
        self.updated_pub.publish(Header(stamp=ns_to_stamp(stamp_ns), frame_id=self.frame_id))

    def publish(self, stamp_ns: int | None) -> str:
        text = self.writer.dumps(stamp_ns=stamp_ns, frame=self.frame_id)
        self.graph_pub.publish(String(data=text))
        self.marker_pub.publish(graph_markers(self.updater.graph, stamp_ns or 0, self.frame_id))
        return text

    def on_save(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if not self.save_path:
            response.success, response.message = False, "parameter save_path is empty"
            return response
        try:
            response.message = self.save()
        except OSError as exc:
            response.success, response.message = False, f"cannot write {self.save_path}: {exc}"
            return response
        response.success = True
        return response

    def on_shutdown(self) -> None:
        if self._replayed:
            print(f"[scene_graph_node] skipped {self._replayed} replayed updates (in the reloaded graph)",
                  flush=True)
        if self.save_path:
            try:
                print(f"[scene_graph_node] {self.save()}", flush=True)
            except OSError as exc:
                print(f"[scene_graph_node] cannot save scene graph to {self.save_path}: {exc}", flush=True)


def main(args=None) -> None:
    run_node(SceneGraphNode, args)


if __name__ == "__main__":
    main()
