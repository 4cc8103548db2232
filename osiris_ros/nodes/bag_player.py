"""bag_player: play a ROS 2 (.db3/.mcap) or ROS 1 (.bag) bag through rclpy publishers.

Every recorded topic is published with its recorded name (after ``remap``) and type, as the
recorded CDR bytes (no per-message Python conversion; ROS 1 payloads are converted to CDR by
rosbags). Types not importable from the installed message packages are skipped with one warning.

Lock-step (``lockstep: true``): the next message of ``lockstep_trigger_topic`` is published only
when the previous one was acknowledged by a message on ``lockstep_topic`` carrying its header
stamp (e.g. ``/osiris/odometry`` from keyframe_node), or after ``lockstep_timeout`` seconds.

Every recorded topic is published relative to the node's namespace (``/zed/zed_node/left/...`` as
``zed/zed_node/left/...``), so ``-r __ns:=/husky1`` replays into ``/husky1``; a remap target is used
as written. Published: every bag topic; ``/clock`` (rosgraph_msgs/Clock, if ``publish_clock``);
``bag_player/done`` (std_msgs/Empty, latched) at the end of the bag.
Subscribed: ``lockstep_topic`` (``lockstep_type``, header-stamped) in lock-step mode.

Parameters: :class:`BagPlayerConfig` (``bag_player --help`` and config/osiris.yaml describe each).
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Header, String

from msg_adapters.stamps import ns_to_stamp
from osiris_ros.nodes.base import OsirisNode, run_node
from osiris_ros.nodes.qos import LATCHED_QOS, history_qos, reliable_qos, sensor_qos
from osiris_ros.nodes.topics import DEFAULTS
from osiris_ros.playback.bag_source import BagSource, TopicInfo
from osiris_ros.playback.scheduler import NS_PER_S, PlaybackConfig, Player, header_stamp_ns, parse_remaps
from osiris_ros.settings import setting

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_TYPES = (*IMAGE_TYPES, "sensor_msgs/msg/CameraInfo")
ACK_TIMEOUT = Duration(seconds=5.0)  # how long the end of the bag waits for reliable delivery


def import_msg_type(msgtype: str) -> Any:
    """``"sensor_msgs/msg/Image"`` -> the rclpy class ``sensor_msgs.msg.Image`` (ImportError if absent)."""
    package, _, name = msgtype.rpartition("/")
    module_name = package.replace("/", ".")
    try:
        return getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError, ValueError) as err:
        raise ImportError(f"message type {msgtype!r} is not importable ({err})") from None


def default_trigger_topic(topics: list[TopicInfo]) -> str:
    """The first image topic by name (``.../left/...`` sorts before ``.../right/...``), or ""."""
    images = sorted(t.topic for t in topics if t.msgtype in IMAGE_TYPES and t.count)
    return images[0] if images else ""


def default_wait_topics(played: list[TopicInfo], remap: dict[str, str]) -> list[str]:
    """Output topics whose subscribers mean "the pipeline is up": the camera topics, else all played."""
    camera = [t for t in played if t.msgtype in CAMERA_TYPES]
    return [remap.get(t.topic, t.topic) for t in camera or played]


@dataclass(frozen=True)
class BagPlayerConfig:
    bag: str = setting("", "path of the bag: directory, .db3, .mcap or ROS 1 .bag")
    rate: float = setting(1.0, "playback speed factor; 0 = as fast as possible", lo=0)
    start_offset: float = setting(0.0, "s; skip the first seconds of the bag", lo=0)
    duration: float = setting(0.0, "s; play only this long (0 = to the end)", lo=0)
    loop: bool = setting(False, "restart at the end (never signals done)")
    remap: tuple[str, ...] = setting((), '"from:=to" topic renames (from = as recorded)')
    publish_clock: bool = setting(False, "publish /clock with the bag time (for use_sim_time)")
    lockstep: bool = setting(False, "wait for the pipeline's acknowledgement of each trigger message")
    lockstep_topic: str = setting(DEFAULTS["odometry"], "acknowledgement topic")
    lockstep_type: str = setting("nav_msgs/msg/Odometry", "its type (first field must be std_msgs/Header)")
    lockstep_trigger_topic: str = setting("", "trigger topic as recorded; '' = first image topic by name")
    lockstep_timeout: float = setting(30.0, "s; release an unacknowledged trigger after this long", lo=0)
    lockstep_keyframe_topic: str = setting(
        DEFAULTS["keyframe_pose"], "keyframes (header-stamped): their trigger also waits for the pipeline")
    lockstep_pipeline_topic: str = setting(
        DEFAULTS["scene_graph_updated"], "std_msgs/Header with the stamp of each keyframe the whole pipeline "
        "has finished ('' = acknowledge keyframes like other frames)")
    reliable: bool = setting(True, "RELIABLE QoS on sensor topics (lock-step needs it); else BEST_EFFORT")
    queue_depth: int = setting(10, "publisher history depth", lo=1)
    wait_for_subscribers: float = setting(
        0.0, "s; before playing, wait up to this long until every topic of wait_topics has a subscriber "
        "(and, in lock-step, lockstep_topic a publisher)", lo=0)
    wait_topics: tuple[str, ...] = setting(
        (), "topics (as published) to wait for; [] = the bag's camera topics, else all played; + /clock")
    wait_for_nodes: tuple[str, ...] = setting(
        (), "with wait_for_subscribers > 0: also wait until these nodes announced themselves "
        "ready on osiris/ready (stage loaded, inputs connected); [''] = none")
    exit_on_end: bool = setting(True, "exit after the done signal")
    done_topic: str = setting(DEFAULTS["bag_done"], "output, latched: std_msgs/Empty at the end of the bag")


def published_name(recorded: str, remap: dict[str, str]) -> str:
    """The name a recorded topic is published under: its remap target, else relative to the node."""
    return remap[recorded] if recorded in remap else recorded.lstrip("/")


class BagPlayerNode(OsirisNode):
    """Thin wiring of :class:`~osiris_ros.playback.scheduler.Player` to rclpy publishers."""

    CONFIGS = ((BagPlayerConfig, ""),)
    ANNOUNCE_READY = False  # it waits for the others

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("bag_player", **kwargs)
        cfg = self.declare_config(BagPlayerConfig)
        bag, lockstep = cfg.bag, cfg.lockstep
        self.exit_on_end = cfg.exit_on_end
        self.wait_for_subscribers = cfg.wait_for_subscribers
        reliable, depth = cfg.reliable, cfg.queue_depth
        if not bag:
            raise ValueError("bag_player: parameter 'bag' (path of the bag to play) is required")
        self.source = BagSource(bag)
        self.source.open()
        for warning in self.source.warnings:
            self.get_logger().warning(warning)
        self._reported_warnings = len(self.source.warnings)
        topics = self.source.topics()
        trigger = cfg.lockstep_trigger_topic or default_trigger_topic(topics)
        remap = parse_remaps(list(cfg.remap))
        remap = {t.topic: published_name(t.topic, remap) for t in topics}
        config = PlaybackConfig(
            rate=cfg.rate,
            start_offset_s=cfg.start_offset,
            duration_s=cfg.duration,
            loop=cfg.loop,
            remap=remap,
            lockstep_trigger_topic=trigger if lockstep else "",
            lockstep_timeout_s=cfg.lockstep_timeout,
        )
        self.publishers_by_topic: dict[str, Any] = {}
        for info in topics:
            if not info.count:
                continue  # nothing to play (e.g. /parameter_events recorded empty)
            try:
                msg_cls = import_msg_type(info.msgtype)
            except ImportError as err:
                self.get_logger().warning(f"skipping topic {info.topic!r}: {err}")
                continue
            out = config.remap.get(info.topic, info.topic)
            qos = LATCHED_QOS if info.latched else sensor_qos(reliable=reliable, depth=depth)
            self.publishers_by_topic[out] = self.create_publisher(msg_cls, out, qos)
        played = [t for t in topics if config.remap.get(t.topic, t.topic) in self.publishers_by_topic]
        wait_topics = list(cfg.wait_topics) or default_wait_topics(played, config.remap)
        by_resolved = {self.resolve_topic_name(t): (t, pub) for t, pub in self.publishers_by_topic.items()}
        resolved = map(self.resolve_topic_name, wait_topics)
        self._awaited = [by_resolved[r] for r in resolved if r in by_resolved]
        self.clock_pub = None
        if cfg.publish_clock:  # bag time on /clock for use_sim_time nodes
            self.clock_pub = self.create_publisher(Clock, "/clock", reliable_qos(depth=depth))
            self._awaited.append(("/clock", self.clock_pub))
        self._ack_topic = ""
        self._keyframes: set[int] = set()  # keyframe stamps seen (lock-step waits for the pipeline)
        self._pipeline_done: set[int] = set()
        self._deferred: set[int] = set()  # odometry-acknowledged keyframes the pipeline has not finished
        # [''] (a params file or -p cannot give an empty list) waits for no node
        self._wait_for_nodes = {n for n in cfg.wait_for_nodes if n} if cfg.wait_for_subscribers > 0 else set()
        self.ready_nodes: set[str] = set()
        if self._wait_for_nodes:
            # one latched sample per node: a deep reader history, or the announcements overwrite each other
            self.create_subscription(String, DEFAULTS["ready"], self._on_ready, history_qos(100))
        self.done_pub = self.create_publisher(Empty, cfg.done_topic, LATCHED_QOS)
        self.player = Player(
            self.source,
            config,
            self._publish,
            publish_clock=self._publish_clock if self.clock_pub is not None else None,
            topics=[t.topic for t in played],
            on_timeout=self._on_timeout,
        )
        if lockstep:
            if not trigger:
                raise ValueError(
                    f"bag_player: lockstep needs an image topic or lockstep_trigger_topic in {bag}"
                )
            self._ack_topic = cfg.lockstep_topic
            ack_type = import_msg_type(cfg.lockstep_type)
            if cfg.lockstep_pipeline_topic:  # created first: a keyframe is seen before its odometry ack
                self.create_subscription(
                    PoseStamped, cfg.lockstep_keyframe_topic, self._on_keyframe, reliable_qos(100), raw=True
                )
                self.create_subscription(
                    Header, cfg.lockstep_pipeline_topic, self._on_pipeline_done, reliable_qos(100), raw=True
                )
            self.create_subscription(ack_type, self._ack_topic, self._on_ack, reliable_qos(), raw=True)
            self.get_logger().info(f"lock-step: trigger {trigger!r}, acknowledgement on {self._ack_topic!r}")
        self.get_logger().info(
            f"playing {bag}: {len(played)} of {len(topics)} topics, "
            f"{(self.source.end_ns - self.source.start_ns) / NS_PER_S:.2f} s, rate {config.rate}"
        )
        self._thread = threading.Thread(target=self._play, name="bag_player", daemon=True)
        self._start_timer = self.create_timer(0.0, self._start)  # play once the executor spins

    def _start(self) -> None:
        self._start_timer.cancel()
        self._thread.start()

    def _publish(self, topic: str, msgtype: str, cdr: bytes) -> None:
        self.publishers_by_topic[topic].publish(cdr)

    def _publish_clock(self, ns: int) -> None:
        self.clock_pub.publish(Clock(clock=ns_to_stamp(ns)))

    def _on_ack(self, cdr: bytes) -> None:
        """The frame's odometry: acknowledged now, or (a keyframe) once the pipeline finished it."""
        try:
            stamp = header_stamp_ns(cdr)
        except ValueError as err:
            self.get_logger().warning(f"ignoring malformed acknowledgement: {err}")
            return
        if stamp in self._keyframes and stamp not in self._pipeline_done:
            self._deferred.add(stamp)
            return
        self.player.acknowledge(stamp)

    def _on_keyframe(self, cdr: bytes) -> None:
        self._keyframes.add(header_stamp_ns(cdr))

    def _on_pipeline_done(self, cdr: bytes) -> None:
        done = header_stamp_ns(cdr)
        self._pipeline_done.add(done)
        for stamp in sorted(s for s in self._deferred if s <= done):  # an earlier one the graph skipped
            self._deferred.discard(stamp)
            self.player.acknowledge(stamp)

    def _on_timeout(self, stamp_ns: int) -> None:
        self.get_logger().warning(f"lock-step: no acknowledgement of stamp {stamp_ns} in time; going on")

    def _on_ready(self, msg: String) -> None:
        self.ready_nodes.add(msg.data)

    def _await_subscribers(self) -> None:
        """Wait (at most wait_for_subscribers s) until the pipeline listens, so no frame is lost:
        every awaited topic has a subscriber and every node of wait_for_nodes announced itself ready."""
        if self.wait_for_subscribers <= 0:
            return
        began = time.monotonic()
        missing: list[str] = []
        while time.monotonic() < began + self.wait_for_subscribers and not self.player.stopped:
            missing = [topic for topic, pub in self._awaited if pub.get_subscription_count() == 0]
            if self._ack_topic and self.count_publishers(self._ack_topic) == 0:
                missing.append(f"{self._ack_topic} (publisher)")
            missing += [f"{name} (not ready)" for name in sorted(self._wait_for_nodes - self.ready_nodes)]
            if not missing:
                break
            time.sleep(0.02)
        waited = time.monotonic() - began
        if missing:
            self.get_logger().warning(f"nobody on {missing} after {waited:.1f} s; playing anyway")
        else:
            ready = f", {sorted(self.ready_nodes)} ready" if self._wait_for_nodes else ""
            self.get_logger().info(f"pipeline listening after {waited:.2f} s{ready}; playing")

    def _play(self) -> None:
        try:
            self._await_subscribers()
            stats = self.player.run()
        except Exception as err:  # a broken bag must end the node with a clear message
            if not self.context.ok():
                return  # SIGINT while publishing: the context went away, not the bag
            self.get_logger().error(f"playback failed: {err}")
            self.request_stop(1)
            return
        if self.player.stopped:
            return
        for warning in self.source.warnings[self._reported_warnings :]:
            self.get_logger().warning(warning)
        for pub in self.publishers_by_topic.values():
            pub.wait_for_all_acked(ACK_TIMEOUT)
        self.get_logger().info(
            f"end of bag: published {stats.published} messages, lock-step waits "
            f"{stats.lockstep_waits_s:.2f} s, {len(stats.lockstep_timeouts)} timeouts; signalling done"
        )
        self.done_pub.publish(Empty())
        if self.exit_on_end:
            self.done_pub.wait_for_all_acked(ACK_TIMEOUT)
            self.request_stop()

    def on_shutdown(self) -> None:
        self.player.stop()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.source.close()


def main(args: list[str] | None = None) -> None:
    run_node(BagPlayerNode, args)


if __name__ == "__main__":
    main()
