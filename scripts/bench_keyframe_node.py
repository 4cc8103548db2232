#!/usr/bin/env python3
"""CPU time per camera frame of keyframe_node as the pipeline runs it: its own process, the bag played
by bag_player (the camera), the frames over DDS as the ZED driver sends them.

    scripts/bench_keyframe_node.py [--bag data/demo/bag] [--rate 1 | --lock-step] [--py-spy OUT.txt]

Only the camera path runs (bag_player + keyframe_node, the real-time-critical stage): the figure is
the node's CPU time over the bag divided by the frames (message conversion, decoding, VO, keyframe
publishing, executor), which is what one uncontended core needs per frame; frames that got their
odometry are counted too. ``--py-spy OUT`` also samples the node with py-spy (if installed; a
separate tool, ``pip install py-spy``) and writes its top functions (``--py-spy-native``: with
C frames). The machine may be shared: the load average is printed with the figures.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import psutil  # noqa: E402
import yaml  # noqa: E402

from osiris_ros import pipeline  # noqa: E402
from osiris_ros.launching import NodeGroup, bag_camera  # noqa: E402


def odometry_counter(lockstep: bool):
    """A subscriber counting osiris/odometry messages (its own context); returns (spin, count, close)."""
    import rclpy
    from nav_msgs.msg import Odometry

    from osiris_ros.nodes.qos import reliable_qos

    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_keyframe_counter", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stamps: set[int] = set()
    node.create_subscription(
        Odometry, "osiris/odometry",
        lambda m: stamps.add(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), reliable_qos())

    def close() -> None:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()

    return (lambda t: executor.spin_once(timeout_sec=t)), (lambda: len(stamps)), close


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", type=Path, default=ROOT / "data" / "demo" / "bag")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--rate", type=float, default=1.0)
    mode.add_argument("--lock-step", action="store_true", help="each frame waits for its odometry")
    ap.add_argument("--py-spy", type=Path, help="write py-spy's top functions of the node here")
    ap.add_argument("--py-spy-native", action="store_true", help="py-spy with native (C) frames")
    ap.add_argument("--py-spy-rate", type=int, default=50, help="samples per second")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="one more keyframe_node parameter")
    args = ap.parse_args()
    trigger, trigger_type, n_frames = bag_camera(args.bag)
    compressed = trigger_type.endswith("CompressedImage")
    work = Path(tempfile.mkdtemp(prefix="bench_keyframe_node_"))
    kf_params = {"compressed": compressed, "reliable_sensors": args.lock_step}
    for p in args.param:
        name, _, value = p.partition(":=")
        kf_params[name] = yaml.safe_load(value)
    overrides = {
        "/**/keyframe_node": {"ros__parameters": kf_params},
        "/**/bag_player": {"ros__parameters": {
            "bag": str(args.bag.resolve()), "lockstep": args.lock_step, "rate": args.rate,
            "reliable": args.lock_step, "wait_for_subscribers": 60.0, "wait_for_nodes": [""],
            "lockstep_pipeline_topic": ""}},
    }
    (work / "params.yaml").write_text(yaml.safe_dump(overrides))
    files = [pipeline.default_params_file(), work / "params.yaml"]
    for key, value in pipeline.environment().items():
        if key == "PYTHONPATH":
            os.environ[key] = value
        else:
            os.environ.setdefault(key, value)
    spin, count, close = odometry_counter(args.lock_step)
    spy = None
    load0 = os.getloadavg()
    try:
        with NodeGroup(work / "logs") as group:
            kf = group.start("osiris_ros.nodes.keyframe_node", pipeline.ros_args(files), "keyframe_node")
            node = psutil.Process(kf.pid)
            end = time.monotonic() + 60
            while "ready" not in kf.log() and time.monotonic() < end:
                spin(0.1)
            cpu0 = sum(node.cpu_times()[:2])
            player = group.start("osiris_ros.nodes.bag_player", pipeline.ros_args(files), "bag_player")
            if args.py_spy:
                exe = shutil.which("py-spy")
                if exe is None:
                    print("py-spy not found (pip install py-spy)", file=sys.stderr)
                else:
                    cmd = [exe, "record", "--pid", str(kf.pid), "--rate", str(args.py_spy_rate),
                           "--format", "raw", "--output", str(work / "spy.txt"), "--nonblocking"]
                    if args.py_spy_native:
                        cmd.append("--native")
                    spy = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            t0 = time.monotonic()
            while player.poll() is None:
                spin(0.1)
            wall = time.monotonic() - t0
            end = time.monotonic() + 5.0
            while time.monotonic() < end and count() < n_frames:  # the last frames' odometry
                spin(0.1)
            cpu = sum(node.cpu_times()[:2]) - cpu0
            threads = thread_cpu(node)
            if spy is not None:
                spy.send_signal(2)
                spy.wait(timeout=30)
    finally:
        close()
    frames = count()
    how = "lock-step" if args.lock_step else f"rate {args.rate:g}"
    print(f"keyframe_node, {args.bag} ({n_frames} frames, {how}):")
    print(f"  CPU {cpu:.1f} s over {wall:.1f} s of play = {1e3 * cpu / n_frames:.1f} ms per frame; "
          f"{frames} of {n_frames} frames got odometry ({n_frames - frames} without)")
    print("  CPU per thread (whole process life, s): " + ", ".join(
        f"{name} {t:.1f}" for name, t in sorted(threads.items(), key=lambda x: -x[1]) if t >= 0.05))
    print(f"  load average {load0[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end "
          f"({psutil.cpu_count()} cores)")
    if spy is not None and (work / "spy.txt").is_file():
        top = py_spy_top(work / "spy.txt")
        args.py_spy.write_text(top)
        print(f"  py-spy top functions in {args.py_spy} (raw stacks: {work / 'spy.txt'})")
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def thread_cpu(proc: psutil.Process) -> dict[str, float]:
    """CPU seconds per thread name (threads of one name summed), over the process's life."""
    out: dict[str, float] = {}
    for t in proc.threads():
        try:
            name = Path(f"/proc/{proc.pid}/task/{t.id}/comm").read_text().strip()
        except OSError:
            name = str(t.id)
        name = "main" if t.id == proc.pid else name
        out[name] = out.get(name, 0.0) + t.user_time + t.system_time
    return out


def py_spy_top(raw: Path, n: int = 40) -> str:
    """Self and inclusive sample counts per function from py-spy's raw (collapsed-stack) output."""
    own: dict[str, int] = {}
    incl: dict[str, int] = {}
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, k = line.rpartition(" ")
        if not stack:
            continue
        k = int(k)
        total += k
        frames = stack.split(";")
        own[frames[-1]] = own.get(frames[-1], 0) + k
        for f in set(frames):
            incl[f] = incl.get(f, 0) + k
    lines = [f"{total} samples", "", "self %  function"]
    lines += [f"{100 * v / total:6.1f}  {f}" for f, v in sorted(own.items(), key=lambda x: -x[1])[:n]]
    lines += ["", "inclusive %  function"]
    lines += [f"{100 * v / total:6.1f}  {f}" for f, v in sorted(incl.items(), key=lambda x: -x[1])[:n]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
