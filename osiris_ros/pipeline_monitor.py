"""Watching a running pipeline from outside: what arrived when, a results bag, the end of the bag.

:class:`PipelineMonitor` is an rclpy node of the launcher's own process. It subscribes to every
``/osiris/*`` topic as serialized messages (no per-message Python conversion), notes when each
keyframe stamp first arrived on each topic (:class:`Arrivals`, for the per-stage report of
:mod:`osiris_ros.run_report`), writes every message unchanged into a results bag (MCAP, rosbags'
writer, with the message definitions Foxglove and ``ros2 bag play`` need), and follows
``/bag_player/done``. Topics that appear later (e.g. a mesh marker) are found by discovery.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Empty
from std_srvs.srv import Trigger

from osiris_ros.nodes.bag_player import import_msg_type
from osiris_ros.nodes.executors import make_executor
from osiris_ros.nodes.qos import LATCHED_QOS, reliable_qos, sensor_qos
from osiris_ros.pipeline import LATCHED_TOPICS, STAGE_INPUTS, STAGE_OUTPUTS, TOPICS
from osiris_ros.playback.scheduler import header_stamp_ns
from osiris_ros.run_report import ODOMETRY

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
DONE_TOPIC = "/bag_player/done"
FRAMES = "frames"  # the arrivals key of the camera input
_ZERO = QosTime(0, 0)
# what the per-stage report needs (osiris_ros/run_report.py): every stage's inputs and outputs, odometry
REPORT_TOPICS = frozenset({ODOMETRY, *STAGE_OUTPUTS.values(),
                           *(t for ts in STAGE_INPUTS.values() for t in ts if t.startswith("/"))})
# The monitor's subscriptions carry no QoS event handlers (rclpy's default one per subscription logs
# incompatible QoS): each one is an entity of the wait set the Python executor rebuilds on every
# wake-up, and with ~25 subscriptions that tripled the cost of a spin (2.1 -> 0.7 CPU-ms measured),
# paid for every message the launcher sees. The nodes keep theirs.
NO_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)


def _bag_qos(latched: bool) -> Qos:
    """The offered QoS stored with a topic in the results bag (latched topics replay latched)."""
    return Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False)


def document_stamp_ns(text: str) -> int | None:
    """The keyframe stamp of an Osiris JSON document (``metadata.stamp_ns`` or ``stamp``), if any."""
    try:
        doc = json.loads(text)
    except ValueError:
        return None
    if "stamp_ns" in doc.get("metadata", {}):
        return int(doc["metadata"]["stamp_ns"])
    stamp = doc.get("stamp")
    return int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"]) if isinstance(stamp, dict) else None


def message_stamp_ns(topic: str, msgtype: str, cdr: bytes) -> int | None:
    """The keyframe stamp a message carries: its header stamp, or the stamp of an Osiris JSON document."""
    if msgtype == "std_msgs/msg/String":
        return document_stamp_ns(TYPESTORE.deserialize_cdr(cdr, msgtype).data)
    if msgtype == "visualization_msgs/msg/MarkerArray":
        return None
    try:
        return header_stamp_ns(cdr)
    except ValueError:
        return None


class Arrivals:
    """First arrival time (monotonic s) of each stamp on each topic, and message counts."""

    def __init__(self) -> None:
        self.times: dict[str, dict[int, float]] = {}
        self.counts: dict[str, int] = {}
        self.last_change = time.monotonic()

    def add(self, topic: str, stamp_ns: int | None, now: float) -> None:
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.last_change = now
        if stamp_ns is not None:
            self.times.setdefault(topic, {}).setdefault(stamp_ns, now)

    def stamps(self, topic: str) -> set[int]:
        return set(self.times.get(topic, {}))

    def last_stamp(self, topic: str) -> int | None:
        stamps = self.times.get(topic)
        return max(stamps) if stamps else None


class ResultsBag:
    """Serialized messages into a ROS 2 bag (MCAP by default), one connection per topic."""

    def __init__(self, path: str | Path, storage: StoragePlugin = StoragePlugin.MCAP) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"results bag {self.path} exists; remove it or choose another --out")
        self.writer = Writer(self.path, version=9, storage_plugin=storage)
        self.writer.open()
        self.connections: dict[str, object] = {}

    def write(self, topic: str, msgtype: str, cdr: bytes, time_ns: int) -> None:
        conn = self.connections.get(topic)
        if conn is None:
            conn = self.writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[_bag_qos(topic in LATCHED_TOPICS)])
            self.connections[topic] = conn
        self.writer.write(conn, time_ns, cdr)

    def close(self) -> None:
        self.writer.close()


class PipelineMonitor:
    """The launcher's node: arrivals of every /osiris/* topic, the results bag, the end of the bag."""

    def __init__(self, context, frames_topic: str = "", frames_type: str = "",
                 frames_reliable: bool = False, record: str | Path | None = None) -> None:
        self.node = rclpy.create_node("osiris_launcher_monitor", context=context)
        self.executor = make_executor(context=context)
        self.executor.add_node(self.node)
        self.arrivals = Arrivals()
        self.bag = ResultsBag(record) if record else None
        self.done = False
        self.graph_text: str | None = None
        self._subscribed: dict[str, object] = {}
        self.node.create_subscription(Empty, DONE_TOPIC, self._on_done, LATCHED_QOS,
                                      event_callbacks=NO_EVENTS)
        # recording: every /osiris/* topic; else only what the per-stage report reads (no images the
        # report does not need: less copying and fewer wake-ups in the launcher's own process)
        wanted = TOPICS if record else {t: m for t, m in TOPICS.items() if t in REPORT_TOPICS}
        for topic, msgtype in wanted.items():
            self._subscribe(topic, msgtype, latched=topic in LATCHED_TOPICS)
        if frames_topic:  # the camera input: only counted (not recorded), to see what keyframe_node got
            self.node.create_subscription(
                import_msg_type(frames_type), frames_topic, self._frame_callback(),
                sensor_qos(reliable=frames_reliable, depth=50), raw=True, event_callbacks=NO_EVENTS)
        if record:
            self.node.create_timer(1.0, self._discover)

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self, topic: str, msgtype: str, latched: bool) -> None:
        try:
            cls = import_msg_type(msgtype)
        except ImportError:
            return
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL) if latched else reliable_qos(200)
        self._subscribed[topic] = self.node.create_subscription(
            cls, topic, self._callback(topic, msgtype), qos, raw=True, event_callbacks=NO_EVENTS)

    def _callback(self, topic: str, msgtype: str) -> Callable[[bytes], None]:
        def on_message(cdr: bytes) -> None:
            if topic == "/osiris/scene_graph":  # deserialised once: its text is kept as well
                self.graph_text = TYPESTORE.deserialize_cdr(cdr, msgtype).data
                stamp = document_stamp_ns(self.graph_text)
            else:
                stamp = message_stamp_ns(topic, msgtype, cdr)
            self.arrivals.add(topic, stamp, time.monotonic())
            if self.bag is not None:
                self.bag.write(topic, msgtype, cdr, time.time_ns())
        return on_message

    def _frame_callback(self) -> Callable[[bytes], None]:
        def on_frame(cdr: bytes) -> None:
            self.arrivals.add(FRAMES, header_stamp_ns(cdr), time.monotonic())
        return on_frame

    def _discover(self) -> None:
        """Subscribe to /osiris/* topics not known in advance (reliable publishers only)."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._subscribed or not topic.startswith("/osiris/") or len(types) != 1:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos or any(i.qos_profile.reliability != ReliabilityPolicy.RELIABLE for i in infos):
                continue
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            self._subscribe(topic, types[0], latched)

    def _on_done(self, _msg: Empty) -> None:
        self.done = True

    # ------------------------------------------------------------------ helpers for the launcher
    def spin_once(self, timeout: float = 0.1) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def unmatched(self, topics: list[str]) -> list[str]:
        """The topics of ``topics`` whose publisher the monitor's subscription has not matched yet."""
        subs = self._subscribed
        return [t for t in topics if t not in subs or subs[t].get_publisher_count() == 0]

    def call_trigger(self, service: str, timeout: float = 10.0) -> tuple[bool, str]:
        """Call a ``std_srvs/Trigger`` service; (success, message)."""
        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return False, f"service {service} not available"
            future = client.call_async(Trigger.Request())
            end = time.monotonic() + timeout
            while not future.done() and time.monotonic() < end:
                self.spin_once(0.1)
            if not future.done():
                return False, f"service {service} did not answer in {timeout} s"
            result = future.result()
            return bool(result.success), str(result.message)
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        if self.bag is not None:
            self.bag.close()
            self.bag = None
        self.executor.shutdown()
        self.node.destroy_node()
