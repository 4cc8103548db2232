#!/usr/bin/env python3
"""Speed of the message adapters and of bag reading (median of a few runs, milliseconds).

Run from the project root: .venv/bin/python scripts/bench_adapters.py [--dds]
(--dds adds bag_player -> subscriber over loopback DDS with HD720 stereo images, ~30 s)
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from msg_adapters import (  # noqa: E402
    array_to_pointcloud2,
    compressed_to_numpy,
    image_to_numpy,
    numpy_to_compressed,
    numpy_to_image,
    pointcloud2_to_array,
)
from msg_adapters.markers import mesh_marker  # noqa: E402
from osiris_ros.playback.bag_source import BagSource  # noqa: E402

SPOT_RAW = Path(__file__).resolve().parents[1] / "test" / "data" / "ros1_spot_multi_image_ctu" / "raw.bag"


def ms(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return 1e3 * float(np.median(times))


def row(label: str, fn, repeats: int = 5) -> None:
    print(f"  {label:<36s}{ms(fn, repeats):9.2f}")


def main() -> int:
    rng = np.random.default_rng(0)
    bgra = rng.integers(0, 256, (720, 1280, 4), dtype=np.uint8)
    rgb = np.ascontiguousarray(bgra[:, :, :3])
    depth = rng.uniform(0.5, 9.5, (720, 1280)).astype(np.float32)
    msg = numpy_to_image(bgra, "bgra8")
    rgb_msg = numpy_to_image(rgb, "rgb8")
    cdr = serialize_message(msg)
    y, x = np.mgrid[0:720, 0:1280]
    smooth = np.stack([x % 256, y % 256, (x + y) % 256], axis=2).astype(np.uint8)
    jpeg = numpy_to_compressed(smooth, "jpeg", "bgr8")
    cdepth = numpy_to_compressed(depth, "compressedDepth", "32FC1")

    def naive() -> None:
        Image().data = bgra.reshape(-1)  # what not to do: element-wise sequence conversion

    print("HD720 (1280x720) images, median ms:")
    row("numpy_to_image bgra8", lambda: numpy_to_image(bgra, "bgra8"))
    row("(Image.data = numpy array, naive)", naive, 1)
    row("image_to_numpy bgra8 (view)", lambda: image_to_numpy(msg))
    row("image_to_numpy rgb8 (swap to BGR)", lambda: image_to_numpy(rgb_msg))
    row("serialize_message bgra8", lambda: serialize_message(msg))
    row("deserialize_message bgra8", lambda: deserialize_message(cdr, Image))
    row("numpy_to_compressed jpeg q95", lambda: numpy_to_compressed(smooth, "jpeg", "bgr8"))
    row("compressed_to_numpy jpeg", lambda: compressed_to_numpy(jpeg))
    row("numpy_to_compressed 32FC1 cDepth", lambda: numpy_to_compressed(depth, "compressedDepth", "32FC1"))
    row("compressed_to_numpy 32FC1 cDepth", lambda: compressed_to_numpy(cdepth))

    cloud = np.zeros(100_000, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1"), ("id", "<u4")])
    cloud["x"] = rng.normal(size=cloud.size)
    pc = array_to_pointcloud2(cloud)
    print("100k-point PointCloud2 (x,y,z,label,id), median ms:")
    row("array_to_pointcloud2", lambda: array_to_pointcloud2(cloud))
    row("pointcloud2_to_array", lambda: pointcloud2_to_array(pc))
    vertices = rng.normal(size=(10_000, 3))
    triangles = rng.integers(0, 10_000, (20_000, 3))
    colors = rng.integers(0, 256, (10_000, 3), dtype=np.uint8)
    print("mesh Marker, 10k vertices / 20k triangles, per-vertex colours, median ms:")
    row("mesh_marker (TRIANGLE_LIST)", lambda: mesh_marker(vertices, triangles, colors, 0), 3)

    if SPOT_RAW.is_file():

        def read_all() -> int:
            with BagSource(SPOT_RAW) as source:
                return sum(len(m.cdr) for m in source.messages())

        size = read_all()
        t = ms(read_all, 3)
        print(
            f"BagSource ROS 1 raw.bag -> CDR: {size / 1e6:.2f} MB in {t:.1f} ms ({size / 1e3 / t:.0f} MB/s)"
        )
    bench_playback(rng)
    if "--dds" in sys.argv:
        bench_dds(rng)
    return 0


def write_stereo_bag(bag: Path, rng: np.random.Generator, frames: int, shape: tuple[int, int]) -> None:
    """A 15 Hz stereo bgra8 bag on /zed/left, /zed/right (header stamps = log times)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    image = numpy_to_image(rng.integers(0, 256, (*shape, 4), dtype=np.uint8), "bgra8")
    with Writer(bag, version=9) as writer:
        conns = [
            writer.add_connection(f"/zed/{side}", "sensor_msgs/msg/Image", typestore=store)
            for side in ("left", "right")
        ]
        for i in range(frames):
            stamp = 10**9 + i * 66_666_667
            image.header.stamp.sec, image.header.stamp.nanosec = divmod(stamp, 10**9)
            cdr = serialize_message(image)
            for conn in conns:
                writer.write(conn, stamp, cdr)


def bench_playback(rng: np.random.Generator, frames: int = 60) -> None:
    """Player core speed (bag read + schedule, rate 0) on a stereo VGA bgra8 bag like the ZED's."""
    import tempfile

    from osiris_ros.playback.scheduler import PlaybackConfig, Player

    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        write_stereo_bag(bag, rng, frames, (376, 672))
        sent = []
        with BagSource(bag) as source:
            began = time.perf_counter()
            Player(source, PlaybackConfig(rate=0.0), lambda *m: sent.append(len(m[2]))).run()
            elapsed = time.perf_counter() - began
    print(
        f"Player core, {frames} stereo VGA bgra8 frames (mcap), rate 0: {len(sent) / elapsed:.0f} msg/s, "
        f"{sum(sent) / 1e6 / elapsed:.0f} MB/s"
    )


def bench_dds(rng: np.random.Generator, frames: int = 30) -> None:
    """bag_player in its own process -> a subscriber here, HD720 stereo bgra8, reliable QoS, loopback."""
    import os
    import random
    import tempfile

    import rclpy

    from osiris_ros.launching import NodeGroup
    from osiris_ros.nodes.qos import sensor_qos

    root = Path(__file__).resolve().parents[1]
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(101, 200)))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(root / "config" / "fastdds_localhost.xml"))
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_listener", context=context)
    arrivals: list[float] = []
    for side in ("left", "right"):
        node.create_subscription(
            Image, f"/zed/{side}", lambda _m: arrivals.append(time.perf_counter()), sensor_qos(True, 10)
        )
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        write_stereo_bag(bag, rng, frames, (720, 1280))
        for rate in (1.0, 0.0):
            arrivals.clear()
            args = [
                "--ros-args",
                "-p",
                f"bag:={bag}",
                "-p",
                f"rate:={rate}",
                "-p",
                "wait_for_subscribers:=20.0",
            ]
            with NodeGroup(Path(tmp) / "logs", cwd=root) as group:
                proc = group.start("osiris_ros.nodes.bag_player", args)
                while proc.poll() is None:
                    executor.spin_once(timeout_sec=0.01)
                for _ in range(50):
                    executor.spin_once(timeout_sec=0.01)
            per_s = (len(arrivals) - 1) / (arrivals[-1] - arrivals[0]) if len(arrivals) > 1 else 0.0
            print(
                f"bag_player over DDS, HD720 bgra8 stereo, rate {rate}: {len(arrivals)}/{2 * frames} images "
                f"received, {per_s:.1f} images/s ({per_s * 1280 * 720 * 4 / 1e6:.0f} MB/s)"
            )
    node.destroy_node()
    context.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
