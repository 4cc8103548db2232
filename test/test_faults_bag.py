"""A damaged MCAP: a corrupted chunk is skipped with its byte offset named and the player still
signals done; a truncated file is refused at start saying "truncated" (bag_player over DDS).

Before: a corrupted chunk ended playback with "Python int too large to convert to C ssize_t" and
no done signal.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_harness import ros_params
from test_graph_nodes import make_executor, spin_until

from osiris_ros.playback.bag_source import BagSource

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]


def write_bag(out: Path, frames: int = 12) -> None:
    """An MCAP bag of 640x480 mono8 images, about 1 MiB a chunk (rosbags' writer): 3 chunks."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    Image, Header, Time = (
        ts.types[t] for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/cam/image", Image.__msgtype__, typestore=ts)
        for k in range(frames):
            msg = Image(
                header=Header(stamp=Time(sec=k + 1, nanosec=0), frame_id="cam"),
                height=480,
                width=640,
                encoding="mono8",
                is_bigendian=0,
                step=640,
                data=np.full(640 * 480, k, np.uint8),
            )
            w.write(conn, (k + 1) * 10**9, ts.serialize_cdr(msg, Image.__msgtype__))


def test_corrupted_chunk_is_skipped_and_done_is_signalled(tmp_path, ros_context, spawn_node):
    import rclpy
    from sensor_msgs.msg import Image
    from std_msgs.msg import Empty

    from osiris_ros.nodes.qos import LATCHED_QOS, reliable_qos

    bag = tmp_path / "bag"
    write_bag(bag)
    with BagSource(bag) as source:
        chunks = list(source.reader.readers[0].storage.storages[0].chunks)
    assert len(chunks) == 3
    middle = chunks[1]
    data = bytearray((bag / "bag.mcap").read_bytes())
    first_record = middle.chunk_start_offset + 9 + 40  # chunk header (no compression), then records
    data[first_record + 1 : first_record + 9] = b"\xff" * 8  # its length: far beyond the file
    (bag / "bag.mcap").write_bytes(bytes(data))

    node = rclpy.create_node("test_bag_client", context=ros_context)
    ex = make_executor(ros_context, node)
    got: list[int] = []
    done: list[Empty] = []
    node.create_subscription(Image, "/cam/image", lambda m: got.append(m.header.stamp.sec), reliable_qos(50))
    node.create_subscription(Empty, "/bag_player/done", done.append, LATCHED_QOS)
    proc = spawn_node(
        "osiris_ros.nodes.bag_player",
        ros_params(bag=bag, rate="0.0", wait_for_subscribers="30.0", wait_for_nodes="['']"),
    )
    spin_until(ex, lambda: done, 90, "the done signal")
    spin_until(ex, lambda: len(got) >= 8, 10, "the images of the good chunks")
    assert got == [1, 2, 3, 4, 9, 10, 11, 12]  # the middle chunk (frames 5-8) skipped, the rest played
    assert proc.wait(timeout=30) == 0, proc.log()
    assert f"skipped a corrupted chunk at byte offset {middle.chunk_start_offset}" in proc.log()
    node.destroy_node()


def test_truncated_mcap_says_truncated(tmp_path):
    bag = tmp_path / "bag"
    write_bag(bag)
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    (cut / "bag.mcap").write_bytes((bag / "bag.mcap").read_bytes()[:1_800_000])
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.bag_player", *ros_params(bag=cut)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "truncated" in result.stderr and str(cut) in result.stderr
