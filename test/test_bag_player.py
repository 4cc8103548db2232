"""bag_player: the ROS-free schedule, then the node in its own process over real DDS."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from ros_harness import ros_params
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from msg_adapters import image_to_numpy, stamp_to_ns
from osiris_ros.playback.bag_source import BagSource
from osiris_ros.playback.scheduler import (
    GateState,
    LockstepGate,
    PlaybackConfig,
    Player,
    header_stamp_ns,
    parse_remaps,
)

JAZZY = get_typestore(Stores.ROS2_JAZZY)
SPOT_RAW = ("ros1_spot_multi_image_ctu", "raw.bag")
LEFT, RIGHT = "/zed/zed_node/left/image_rect_color", "/zed/zed_node/right/image_rect_color"
FRAME_NS = 66_666_667  # 15 Hz


def write_stereo_bag(real_data: Path, path: Path, frames: int) -> list[int]:
    """A ROS 2 bag of ``frames`` left/right bgra8 pairs cut from the real Spot colour image; stamps."""
    with AnyReader([real_data.joinpath(*SPOT_RAW)]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/spot/camera/hand_color/image")
        _, _, raw = next(reader.messages(connections=[conn]))
        rgb = image_to_numpy(reader.deserialize(raw, conn.msgtype))
    bgra = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    Img, Header, Time = (
        JAZZY.types[t]
        for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    stamps = [1_700_000_000_000_000_000 + i * FRAME_NS for i in range(frames)]
    with Writer(path, version=9) as writer:
        conns = {t: writer.add_connection(t, "sensor_msgs/msg/Image", typestore=JAZZY) for t in (LEFT, RIGHT)}
        for i, stamp in enumerate(stamps):
            for topic, shift in ((LEFT, 0), (RIGHT, 8)):
                crop = np.ascontiguousarray(bgra[100 + i : 196 + i, 200 + shift : 328 + shift])
                header = Header(
                    stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=topic.split("/")[3]
                )
                msg = Img(
                    header=header,
                    height=96,
                    width=128,
                    encoding="bgra8",
                    is_bigendian=0,
                    step=512,
                    data=crop.reshape(-1),
                )
                writer.write(
                    conns[topic], stamp + (topic == RIGHT) * 1000, JAZZY.serialize_cdr(msg, msg.__msgtype__)
                )
    return stamps


# -- ROS-free core ----------------------------------------------------------------------------
def test_parse_remaps():
    assert parse_remaps(["/a:=/b", " /c := /d "]) == {"/a": "/b", "/c": "/d"}
    with pytest.raises(ValueError, match="'/a=/b'"):
        parse_remaps(["/a=/b"])


def test_lockstep_gate_state_machine():
    gate = LockstepGate(timeout_s=1.0)
    assert gate.poll(0.0) is GateState.OPEN
    gate.on_trigger(10, now=0.0)
    assert gate.poll(0.5) is GateState.WAITING
    assert not gate.on_ack(9)  # stale or foreign stamps do not release
    with pytest.raises(RuntimeError, match="unacknowledged"):
        gate.on_trigger(11, now=0.6)
    assert gate.on_ack(10) and gate.poll(0.7) is GateState.OPEN and gate.acknowledged == 1
    gate.on_trigger(11, now=1.0)
    assert gate.poll(1.99) is GateState.WAITING
    assert gate.poll(2.0) is GateState.OPEN and gate.timeouts == [11]
    assert not gate.on_ack(11)  # a late ack after the timeout changes nothing


def test_player_window_remap_loop_and_rate(real_data):
    with BagSource(real_data / "rosbag2_tests" / "mcap_talker") as source:
        sent: list[tuple[str, str, bytes]] = []
        clock: list[int] = []
        config = PlaybackConfig(rate=0.0, start_offset_s=1.0, duration_s=2.0, remap={"/topic": "/chatter"})
        stats = Player(source, config, lambda *m: sent.append(m), clock.append, topics=["/topic"]).run()
        texts = [source.deserialize(cdr, t).data for _, t, cdr in sent]
        assert texts == [f"Hello, world! {i}" for i in (2, 3, 4, 5)]  # talker publishes every 0.5 s
        assert {topic for topic, _, _ in sent} == {"/chatter"} and stats.published == 4
        assert clock == sorted(clock) and len(clock) == 4
        looped = []
        player = Player(
            source,
            PlaybackConfig(rate=0.0, loop=True),
            lambda *m: looped.append(m) if len(looped) < 45 else player.stop(),
        )
        assert player.run().loops == 2 and len(looped) == 45
        began = time.monotonic()
        Player(source, PlaybackConfig(rate=20.0), lambda *m: None).run()
        assert time.monotonic() - began >= (source.end_ns - source.start_ns) / 1e9 / 20.0


def test_player_lockstep_in_process(real_data, tmp_path):
    stamps = write_stereo_bag(real_data, tmp_path / "stereo", frames=12)
    with BagSource(tmp_path / "stereo") as source:
        config = PlaybackConfig(rate=0.0, lockstep_trigger_topic=LEFT, lockstep_timeout_s=5.0)
        published: list[tuple[str, int]] = []
        acked: list[int] = []
        player: Player

        def publish(topic: str, msgtype: str, cdr: bytes) -> None:
            stamp = header_stamp_ns(cdr)
            if topic == LEFT:  # never more than one unacknowledged trigger
                assert acked == [s for t, s in published if t == LEFT]
            published.append((topic, stamp))
            if topic == LEFT:
                threading.Timer(0.01, lambda: (acked.append(stamp), player.acknowledge(stamp))).start()

        player = Player(source, config, publish)
        stats = player.run()
    assert [s for t, s in published if t == LEFT] == stamps == [s for t, s in published if t == RIGHT]
    assert stats.lockstep_timeouts == [] and player.gate.acknowledged == 12 and acked == stamps


def test_player_lockstep_times_out_without_pipeline(real_data, tmp_path):
    stamps = write_stereo_bag(real_data, tmp_path / "stereo", frames=3)
    timeouts: list[int] = []
    with BagSource(tmp_path / "stereo") as source:
        config = PlaybackConfig(rate=0.0, lockstep_trigger_topic=LEFT, lockstep_timeout_s=0.05)
        stats = Player(source, config, lambda *m: None, on_timeout=timeouts.append).run()
    assert stats.lockstep_timeouts == stamps == timeouts and stats.published == 6


def test_default_wait_topics_are_the_camera_topics():
    from osiris_ros.nodes.bag_player import default_wait_topics
    from osiris_ros.playback.bag_source import TopicInfo

    zed = [
        TopicInfo("/ground_truth/odom", "nav_msgs/msg/Odometry", 45),
        TopicInfo("/zed/zed_node/left/camera_info", "sensor_msgs/msg/CameraInfo", 45),
        TopicInfo(LEFT, "sensor_msgs/msg/Image", 45),
    ]
    remap = {LEFT: "/left"}
    assert default_wait_topics(zed, remap) == ["/zed/zed_node/left/camera_info", "/left"]
    assert default_wait_topics(zed[:1], remap) == ["/ground_truth/odom"]


# -- the node over DDS ------------------------------------------------------------------------
def spin_until(node, condition: Callable[[], bool], timeout: float, proc=None) -> None:
    import rclpy

    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not condition():
            if time.monotonic() > deadline:
                log = proc.log() if proc is not None else ""
                raise AssertionError(f"timed out after {timeout} s; bag_player log:\n{log}")
            executor.spin_once(timeout_sec=0.02)
    finally:
        executor.remove_node(node)


def same_cdr(received: bytes, recorded: bytes) -> bool:
    """Equal CDR payloads, up to the 4-byte alignment padding DDS adds (counted in the options bytes)."""
    return (
        received[:2] == recorded[:2]
        and received[4 : len(recorded)] == recorded[4:]
        and not any(received[len(recorded) :])
        and len(received) - len(recorded) < 4
    )


def player_args(bag: Path, *params: str) -> list[str]:
    """bag_player's command line: ``bag``, a 15 s wait for subscribers, then ``params`` (NAME:=VALUE)."""
    return ros_params(bag=bag, wait_for_subscribers="15.0", **dict(p.split(":=", 1) for p in params))


def subscribe_done(node, got: list) -> None:
    from std_msgs.msg import Empty

    from osiris_ros.nodes.qos import LATCHED_QOS

    node.create_subscription(Empty, "/bag_player/done", lambda m: got.append(m), LATCHED_QOS)


def test_plays_ros1_spot_images_exactly(real_data, ros_context, spawn_node):
    import rclpy
    from sensor_msgs.msg import Image

    from osiris_ros.nodes.qos import sensor_qos

    bag = real_data.joinpath(*SPOT_RAW)
    with AnyReader([bag]) as reader:
        expected = {
            c.topic: image_to_numpy(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()
        }
    node = rclpy.create_node("spot_listener", context=ros_context)
    received: dict[str, list[np.ndarray]] = {t: [] for t in expected}
    for topic in expected:
        node.create_subscription(
            Image,
            topic,
            lambda m, t=topic: received[t].append(image_to_numpy(m).copy()),
            sensor_qos(reliable=True, depth=10),
        )
    done: list = []
    subscribe_done(node, done)
    proc = spawn_node("osiris_ros.nodes.bag_player", player_args(bag, "rate:=2.0"))
    spin_until(node, lambda: bool(done), 60.0, proc)
    assert proc.wait(timeout=15) == 0
    for topic, arrays in received.items():
        assert len(arrays) == 1, topic
        np.testing.assert_array_equal(arrays[0], expected[topic])
    assert "end of bag: published 4 messages" in proc.log()
    node.destroy_node()


@pytest.mark.parametrize("name", ["sqlite3_talker", "mcap_talker"])
def test_plays_rosbag2_talker_with_remap(real_data, ros_context, spawn_node, name):
    import rclpy
    from rcl_interfaces.msg import Log
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from osiris_ros.nodes.qos import reliable_qos

    node = rclpy.create_node("talker_listener", context=ros_context)
    strings: list[str] = []
    logs: list[Log] = []
    node.create_subscription(String, "/topic", lambda m: strings.append(m.data), reliable_qos())
    node.create_subscription(Log, "/played/rosout", logs.append, reliable_qos())
    clock: list[int] = []
    node.create_subscription(Clock, "/clock", lambda m: clock.append(stamp_to_ns(m.clock)), reliable_qos(50))
    with BagSource(real_data / "rosbag2_tests" / name) as source:
        log_times = [m.log_time_ns for m in source.messages()]
    done: list = []
    subscribe_done(node, done)
    proc = spawn_node(
        "osiris_ros.nodes.bag_player",
        player_args(
            real_data / "rosbag2_tests" / name,
            "rate:=10.0",
            "remap:=['/rosout:=/played/rosout']",
            "publish_clock:=true",
        ),
    )
    spin_until(node, lambda: bool(done), 60.0, proc)
    assert strings == [f"Hello, world! {i}" for i in range(10)]
    assert [log.msg for log in logs] == [f"Publishing: 'Hello, world! {i}'" for i in range(10)]
    assert stamp_to_ns(logs[0].stamp) == 1585866235112130688
    assert clock == log_times  # /clock carries the bag time of every message, before it
    assert proc.wait(timeout=15) == 0
    node.destroy_node()


class LockstepPipeline:
    """The test process as the pipeline: acknowledges each trigger stamp on /osiris/odometry after
    ``delay_s`` and records every trigger that arrives while an earlier one is unacknowledged."""

    def __init__(self, node, delay_s: float) -> None:
        from nav_msgs.msg import Odometry

        from osiris_ros.nodes.qos import reliable_qos

        self.received: list[int] = []
        self.acked: list[int] = []
        self.violations: list[str] = []
        self._pending: list[tuple[float, int]] = []
        self._delay_s = delay_s
        self._odometry = Odometry
        self._pub = node.create_publisher(Odometry, "/osiris/odometry", reliable_qos())
        node.create_timer(0.005, self._ack_due)

    def on_trigger(self, stamp_ns: int) -> None:
        if self.acked != self.received:
            self.violations.append(
                f"{stamp_ns} arrived before {sorted(set(self.received) - set(self.acked))}"
            )
        self.received.append(stamp_ns)
        self._pending.append((time.monotonic() + self._delay_s, stamp_ns))

    def _ack_due(self) -> None:
        while self._pending and self._pending[0][0] <= time.monotonic():
            _, stamp_ns = self._pending.pop(0)
            odom = self._odometry(child_frame_id="base_link")
            odom.header.frame_id = "odom"
            odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(stamp_ns, 10**9)
            self.acked.append(stamp_ns)
            self._pub.publish(odom)


def test_lockstep_over_dds(real_data, tmp_path, ros_context, spawn_node):
    import rclpy
    from sensor_msgs.msg import Image

    from osiris_ros.nodes.qos import sensor_qos

    stamps = write_stereo_bag(real_data, tmp_path / "stereo", frames=20)
    with BagSource(tmp_path / "stereo") as source:
        expected = {
            (m.topic, header_stamp_ns(m.cdr)): image_to_numpy(source.deserialize(m.cdr, m.msgtype))
            for m in source.messages()
        }
    node = rclpy.create_node("pipeline", context=ros_context)
    pipeline = LockstepPipeline(node, delay_s=0.03)  # the pipeline takes 30 ms per frame
    right: list[int] = []
    mismatches: list[tuple[str, int]] = []

    def on_image(topic: str, msg: Image) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if not np.array_equal(image_to_numpy(msg), expected[(topic, stamp)]):
            mismatches.append((topic, stamp))
        if topic == LEFT:
            pipeline.on_trigger(stamp)
        else:
            right.append(stamp)

    for topic in (LEFT, RIGHT):
        node.create_subscription(
            Image, topic, lambda m, t=topic: on_image(t, m), sensor_qos(reliable=True, depth=10)
        )
    done: list = []
    subscribe_done(node, done)
    proc = spawn_node(
        "osiris_ros.nodes.bag_player",
        player_args(tmp_path / "stereo", "rate:=0.0", "lockstep:=true", "lockstep_timeout:=20.0"),
    )
    spin_until(node, lambda: bool(done), 90.0, proc)
    assert proc.wait(timeout=15) == 0
    assert pipeline.violations == [] and mismatches == []
    assert pipeline.received == stamps == right and pipeline.acked == stamps
    assert "0 timeouts" in proc.log()
    node.destroy_node()


def test_synthetic_zed_bag_in_lockstep_exact_bytes(small_farm, ros_context, spawn_node):  # noqa: F811
    """The sim's ZED run (jpeg stereo, camera_info, ground truth) replayed byte for byte in lock-step."""
    import rclpy

    from osiris_ros.nodes.bag_player import default_trigger_topic, import_msg_type
    from osiris_ros.nodes.qos import sensor_qos

    with BagSource(small_farm.bag) as source:
        topics = source.topics()
        recorded: dict[str, list[bytes]] = {t.topic: [] for t in topics}
        for m in source.messages():
            recorded[m.topic].append(m.cdr)
    trigger = default_trigger_topic(topics)
    assert trigger == "/zed/zed_node/left/image_rect_color/compressed"
    node = rclpy.create_node("zed_pipeline", context=ros_context)
    pipeline = LockstepPipeline(node, delay_s=0.02)
    received: dict[str, list[bytes]] = {}

    def on_message(topic: str, cdr: bytes) -> None:
        if topic == trigger:
            pipeline.on_trigger(header_stamp_ns(cdr))
        received[topic].append(cdr)

    for info in topics:
        try:
            msg_cls = import_msg_type(info.msgtype)
        except ImportError:  # tf2_msgs is not part of common_interfaces: the player skips it too
            continue
        received[info.topic] = []
        node.create_subscription(
            msg_cls,
            info.topic,
            lambda cdr, t=info.topic: on_message(t, cdr),
            sensor_qos(reliable=True, depth=50),
            raw=True,
        )
    done: list = []
    subscribe_done(node, done)
    proc = spawn_node(
        "osiris_ros.nodes.bag_player",
        player_args(
            small_farm.bag,
            "rate:=0.0",
            "lockstep:=true",
            "lockstep_timeout:=20.0",
            f"wait_topics:={list(received)}",  # not only the camera topics: all of them are compared
        ),
    )
    spin_until(node, lambda: bool(done), 120.0, proc)
    assert proc.wait(timeout=15) == 0
    assert pipeline.violations == []
    assert pipeline.received == pipeline.acked == [header_stamp_ns(c) for c in recorded[trigger]]
    for topic, payloads in received.items():
        assert len(payloads) == len(recorded[topic]), topic
        assert all(same_cdr(got, sent) for got, sent in zip(payloads, recorded[topic], strict=True)), topic
    log = proc.log()
    assert "0 timeouts" in log
    for topic in set(recorded) - set(received):
        assert log.count(f"skipping topic {topic!r}") == 1
    node.destroy_node()
