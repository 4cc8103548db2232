"""BagSource: real ROS 1 and rosbag2 (sqlite3 / mcap, metadata v4-v7) bags read as CDR."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.serialization import deserialize_message
from rosbags.convert import convert
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Image

from msg_adapters import image_to_numpy, stamp_to_ns
from osiris_ros.playback.bag_source import BagError, BagSource, TopicInfo

ROSBAG2 = "rosbag2_tests"
TALKER_TOPICS = [
    TopicInfo("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 0, latched=False),
    TopicInfo("/rosout", "rcl_interfaces/msg/Log", 10, latched=True),
    TopicInfo("/topic", "std_msgs/msg/String", 10, latched=False),
]
CDR_TEST_TOPICS = [
    TopicInfo("/array_topic", "test_msgs/msg/Arrays", 4, latched=True),
    TopicInfo("/test_topic", "test_msgs/msg/BasicTypes", 3, latched=True),
]


def metadata_version(bag: Path) -> int:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["version"]


@pytest.mark.parametrize("name", ["sqlite3_talker", "mcap_talker"])
def test_talker_bags(real_data, name):
    bag = real_data / ROSBAG2 / name
    assert metadata_version(bag) == 4
    # rosbags alone yields nothing: metadata.yaml QoS differ from the storage's (upstream test data)
    with AnyReader([bag]) as reader:
        assert reader.message_count == 20 and not list(reader.messages())
    with BagSource(bag) as source:
        assert not source.is_ros1
        assert source.topics() == TALKER_TOPICS
        assert len(source.warnings) == 1 and "QoS" in source.warnings[0]
        messages = list(source.messages())
        assert [m.log_time_ns for m in messages] == sorted(m.log_time_ns for m in messages)
        assert (source.start_ns, source.end_ns) == (1585866235112411371, 1585866239643508139)
        strings = [source.deserialize(m.cdr, m.msgtype).data for m in messages if m.topic == "/topic"]
        logs = [source.deserialize(m.cdr, m.msgtype) for m in messages if m.topic == "/rosout"]
    assert strings == [f"Hello, world! {i}" for i in range(10)]
    assert [log.msg for log in logs] == [f"Publishing: 'Hello, world! {i}'" for i in range(10)]
    assert {(log.name, log.level) for log in logs} == {("minimal_publisher", 20)}


@pytest.mark.parametrize("name", ["sqlite3_cdr_test", "mcap_cdr_test"])
def test_cdr_test_bags_with_embedded_test_msgs_definitions(real_data, name):
    bag = real_data / ROSBAG2 / name
    assert metadata_version(bag) == 7
    with BagSource(bag) as source:
        assert source.topics() == CDR_TEST_TOPICS and not source.warnings
        msgs = [(m.topic, source.deserialize(m.cdr, m.msgtype)) for m in source.messages()]
        window = list(source.messages(topics={"/test_topic"}, start_ns=source.start_ns + 1))
    basic = [m for t, m in msgs if t == "/test_topic"]
    arrays = [m for t, m in msgs if t == "/array_topic"]
    assert len(basic) == 3 and len(arrays) == 4
    assert [b.int32_value for b in basic] == [123, 123, 123]
    assert arrays[0].bool_values.tolist() == [True, False, True]
    assert len(window) == 2  # the first BasicTypes is at start_ns exactly


def test_ros1_bag_converted_to_cdr_for_rclpy(real_data):
    bag = real_data / "ros1_spot_multi_image_ctu" / "raw.bag"
    with AnyReader([bag]) as reader:
        expected = {
            c.topic: image_to_numpy(reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()
        }
    with BagSource(bag) as source:
        assert source.is_ros1
        assert [(t.topic, t.msgtype, t.count) for t in source.topics()] == [
            ("/spot/camera/frontleft/image", "sensor_msgs/msg/Image", 1),
            ("/spot/camera/hand_color/image", "sensor_msgs/msg/Image", 1),
            ("/spot/camera/hand_mono/image", "sensor_msgs/msg/Image", 1),
            ("/spot/depth/frontleft/image", "sensor_msgs/msg/Image", 1),
        ]
        messages = list(source.messages())
    assert len(messages) == 4
    for msg in messages:
        image = deserialize_message(msg.cdr, Image)  # real rclpy CDR: no ROS 1 header seq left
        assert stamp_to_ns(image.header.stamp) > 1_648_000_000 * 10**9
        np.testing.assert_array_equal(image_to_numpy(image), expected[msg.topic])


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_converted_ros2_bag_yields_the_same_cdr(real_data, tmp_path, storage):
    src = real_data / "ros1_spot_multi_image_ctu" / "raw.bag"
    dst = tmp_path / "raw_ros2"
    convert([src], dst, storage, 9, None, "file", None, None, [], [], [], [])
    with BagSource(src) as ros1, BagSource(dst) as ros2:
        assert [(t.topic, t.msgtype, t.count) for t in ros1.topics()] == [
            (t.topic, t.msgtype, t.count) for t in ros2.topics()
        ]
        pairs = list(zip(ros1.messages(), ros2.messages(), strict=True))
    for a, b in pairs:
        assert (a.topic, a.log_time_ns) == (b.topic, b.log_time_ns)
        assert a.cdr == b.cdr


def test_missing_or_broken_bag_raises_clear_error(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagSource(tmp_path / "nope.bag").open()
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(BagError, match="broken.bag"):
        BagSource(broken).open()


def test_corrupt_ros1_message_is_skipped_with_a_warning(real_data, tmp_path):
    from rosbags.rosbag1 import Writer

    src = real_data / "ros1_spot_multi_image_ctu" / "raw.bag"
    with AnyReader([src]) as reader:
        conn = next(c for c in reader.connections if c.topic == "/spot/camera/hand_mono/image")
        _, log_time, raw = next(reader.messages(connections=[conn]))
        typestore = reader.typestore
    bag = tmp_path / "corrupt.bag"
    with Writer(bag) as writer:
        out = writer.add_connection(conn.topic, conn.msgtype, typestore=typestore)
        writer.write(out, log_time, raw)
        writer.write(out, log_time + 1, raw[:-10])  # truncated on disk
        writer.write(out, log_time + 2, raw)
    with BagSource(bag) as source:
        messages = list(source.messages())
        assert [m.log_time_ns for m in messages] == [log_time, log_time + 2]
        assert len(source.warnings) == 1 and f"at {log_time + 1} ns" in source.warnings[0]
