#!/usr/bin/env python3
"""CPU per received message and round-trip latency of rclpy's executors (osiris_ros/nodes/executors.py).

    scripts/bench_executor.py [--seconds 15] [--topics 12]

A publisher process sends, at 15 Hz like the camera, a VGA bgra8 image and ``--topics`` small
String messages; a subscriber process per executor kind (SingleThreadedExecutor, EventsExecutor)
receives them for ``--seconds`` and reports its CPU time per message. Then a ping-pong between two
processes on the same executor kind gives the round-trip time. Each kind is measured twice,
interleaved (single, events, events, single), since this machine's speed drifts.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("single", "events")


def _node(name: str, kind: str):
    import rclpy

    os.environ["OSIRIS_EXECUTOR"] = kind
    from osiris_ros.nodes.executors import make_executor

    rclpy.init()
    node = rclpy.create_node(name)
    executor = make_executor()
    executor.add_node(node)
    return node, executor


def _qos():
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=30, reliability=ReliabilityPolicy.RELIABLE)


def publisher(topics: int, seconds: float) -> None:
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    node, executor = _node("bench_executor_pub", "single")
    pubs = [node.create_publisher(String, f"bench_executor/t{i}", _qos()) for i in range(topics)]
    image_pub = node.create_publisher(Image, "bench_executor/image", _qos())
    image = Image(height=376, width=672, encoding="bgra8", step=672 * 4, data=bytes(672 * 376 * 4))

    def tick() -> None:
        for p in pubs:
            p.publish(String(data="x" * 200))
        image_pub.publish(image)

    node.create_timer(1 / 15, tick)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)


def subscriber(kind: str, topics: int, seconds: float) -> dict:
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    node, executor = _node("bench_executor_sub", kind)
    count = [0]

    def cb(_msg) -> None:
        count[0] += 1

    for i in range(topics):
        node.create_subscription(String, f"bench_executor/t{i}", cb, _qos())
    node.create_subscription(Image, "bench_executor/image", cb, _qos())
    end = time.monotonic() + 2.0  # discovery
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    cpu0, n0, t0 = time.process_time(), count[0], time.monotonic()
    while time.monotonic() < t0 + seconds:
        executor.spin_once(timeout_sec=0.1)
    cpu, n = time.process_time() - cpu0, count[0] - n0
    return {"messages": n, "cpu_ms_per_s": 1e3 * cpu / seconds, "cpu_us_per_message": 1e6 * cpu / max(n, 1)}


def echo(kind: str, seconds: float) -> None:
    from std_msgs.msg import Int64

    node, executor = _node("bench_executor_echo", kind)
    pub = node.create_publisher(Int64, "bench_executor/pong", _qos())
    node.create_subscription(Int64, "bench_executor/ping", pub.publish, _qos())
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)


def ping(kind: str, n: int = 200) -> dict:
    from std_msgs.msg import Int64

    node, executor = _node("bench_executor_ping", kind)
    pub = node.create_publisher(Int64, "bench_executor/ping", _qos())
    got: dict[int, float] = {}
    node.create_subscription(Int64, "bench_executor/pong",
                             lambda m: got.setdefault(m.data, time.perf_counter()), _qos())
    while pub.get_subscription_count() == 0 or node.count_publishers("bench_executor/pong") == 0:
        executor.spin_once(timeout_sec=0.1)
    rtts = []
    for i in range(n):
        t0 = time.perf_counter()
        pub.publish(Int64(data=i))
        deadline = t0 + 2.0
        while i not in got and time.perf_counter() < deadline:
            executor.spin_once(timeout_sec=0.1)
        if i in got:
            rtts.append(got[i] - t0)
        time.sleep(0.01)
    rtts.sort()
    return {"rtt_ms_median": 1e3 * rtts[len(rtts) // 2], "rtt_ms_p90": 1e3 * rtts[int(0.9 * len(rtts))],
            "answered": len(rtts)}


def _child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--role", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            text=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--topics", type=int, default=12)
    ap.add_argument("--role", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        role, *rest = args.role
        result = {"publisher": lambda: publisher(args.topics, float(rest[0])),
                  "subscriber": lambda: subscriber(rest[0], args.topics, args.seconds),
                  "echo": lambda: echo(rest[0], float(rest[1])),
                  "ping": lambda: ping(rest[0])}[role]()
        if result is not None:
            print(json.dumps(result), flush=True)
        return 0
    os.environ.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 31))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"bench_executor: load average {[round(x, 2) for x in os.getloadavg()]} on {os.cpu_count()} cores")
    figures: dict[str, list] = {k: [] for k in KINDS}
    for kind in (*KINDS, *reversed(KINDS)):
        pub = _child("publisher", str(args.seconds + 6))
        sub = subprocess.run([sys.executable, __file__, "--role", "subscriber", kind, "--seconds",
                              str(args.seconds), "--topics", str(args.topics)],
                             cwd=ROOT, capture_output=True, text=True, check=True)
        pub.kill()
        pub.wait()
        rx = json.loads(sub.stdout.strip().splitlines()[-1])
        echoer = _child("echo", kind, "30")
        pinger = subprocess.run([sys.executable, __file__, "--role", "ping", kind], cwd=ROOT,
                                capture_output=True, text=True, check=True)
        rt = json.loads(pinger.stdout.strip().splitlines()[-1])
        echoer.kill()
        echoer.wait()
        figures[kind].append({**rx, **rt})
        print(f"{kind:7s} {rx['messages']:5d} messages, {rx['cpu_us_per_message']:6.0f} CPU-us per message "
              f"({rx['cpu_ms_per_s']:5.1f} CPU-ms/s); round trip median {rt['rtt_ms_median']:.2f} ms, "
              f"p90 {rt['rtt_ms_p90']:.2f} ms", flush=True)
    print(f"load average {[round(x, 2) for x in os.getloadavg()]} at the end")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
