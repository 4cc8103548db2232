#!/usr/bin/env python3
"""Speed of the whole pipeline: real-time factor, per-stage latency, CPU and memory per node.

    scripts/bench_pipeline.py [--bag data/demo/bag] [--rates 1,1.5,2] [--modes separate,composed]
                              [--long data/pipeline-long | --no-long] [--two-hosts] [--budget 720]

One command, about 10 minutes on an idle 2-core machine (the long bag, made once on first use, adds
about 4). In order:

1. **Lock-step reference** (one process per node; each frame waits for its odometry, each keyframe
   for the graph): per-stage latency per keyframe (median, p95; the launcher's monitor: arrival of
   a stage's output minus the arrival of its inputs), CPU time and peak memory per node, and the
   graph's accuracy against the bag's ground truth (``<bag>/../ground_truth.json``; whole farm:
   plants found / correct at 0.5 m, lines and rows precision / recall).
2. **Real time**, separate processes and composed (one process, a thread per node): the bag played
   like a live camera (best-effort sensor QoS) at each rate in turn, lowest first. A rate *passes*
   when every frame got its odometry, no keyframe was lost or failed on the way to the graph, and
   the graph is as good as lock-step's (each accuracy figure within ``--tolerance`` of it, or
   better). The real-time factor is the highest rate that passed (0 if rate 1 did not).
3. **Memory on a long drive** (``--long``: a 120 s VGA drive of the ``long`` farm profile, made once
   with scripts/make_farm_bag.py): every process's resident memory sampled while the bag plays, in
   lock-step (so that no queue holds a backlog of keyframes, which a machine too slow for rate 1 would
   show as growth); flat means the growth over the second half stays small (MB per minute printed).
4. ``--two-hosts`` (root): the latency a keyframe gains crossing a veth link between two network
   namespaces (test/two_hosts.py) with config/fastdds_robot.xml: a keyframe bundle (two VGA bgr8
   images out; a 32FC1 depth and a mono8 semantics image back, what depth_node + segmentation_node
   on another host exchange per keyframe) sent at the keyframe rate, round trip measured on the
   robot side; the same on one host (shared memory) is the baseline.

CPU per node: psutil, sampled every 0.5 s; composed, per node thread (threads are named after their
node); the launcher's (this process: its monitor node) from the start of each run. Load average is
printed at the start and the end: figures on a loaded machine say little about an idle one. A
readable table first, then the JSON of every figure as the last line (also in OUT/bench.json). Run
under ``nice`` on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

from osiris_ros import pipeline  # noqa: E402
from osiris_ros.launching import PipelineError, run_pipeline  # noqa: E402
from osiris_ros.run_report import format_table  # noqa: E402

LONG_PROFILE = ROOT / "config" / "farms" / "long.yaml"
LONG_SECONDS = 120.0
# accuracy figures compared with lock-step: (metric group, key, scale to a fraction)
ACCURACY = (("objects", "found", 0.01), ("objects", "correct", 0.01), ("lines", "precision", 1.0),
            ("lines", "recall", 1.0), ("rows", "precision", 1.0), ("rows", "recall", 1.0))


# ------------------------------------------------------------------------------ sampling processes
LAUNCHER = "launcher (monitor)"


class Sampler:
    """CPU time and resident memory of the run's processes (and, composed, of each node's thread),
    sampled in a thread until stopped; the memory series is kept for the flatness figure."""

    def __init__(self, period: float = 0.5) -> None:
        self.period = period
        self.cpu: dict[str, float] = {}
        self.peak_rss: dict[str, int] = {}
        self.series: dict[str, list[tuple[float, float]]] = {}  # name -> [(s since start, MB)]
        self.play_end: float | None = None  # when the bag player ended (the end of the bag)
        self._threads: dict[int, tuple[str, float]] = {}  # composed: thread id -> (node, CPU s)
        self._launcher_before = 0.0
        self._procs: list[tuple[str, psutil.Process]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.monotonic()

    def start(self, group) -> None:
        self._procs = [(p.log_path.stem, psutil.Process(p.pid)) for p in group.processes]
        launcher = psutil.Process()
        self._procs.append((LAUNCHER, launcher))
        # the launcher is this benchmark's process: its CPU so far (imports, the runs before this
        # one, their evaluations and samplers) is not this run's
        t = launcher.cpu_times()
        self._launcher_before = t.user + t.system
        self.t0 = time.monotonic()
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic() - self.t0
            for name, proc in self._procs:
                try:
                    with proc.oneshot():
                        t = proc.cpu_times()
                        rss = proc.memory_info().rss
                    if name == LAUNCHER:
                        t = _main_thread_cpu(proc, t)
                    self.cpu[name] = t.user + t.system - (self._launcher_before if name == LAUNCHER else 0.0)
                    self.peak_rss[name] = max(self.peak_rss.get(name, 0), rss)
                    if rss and proc.status() != psutil.STATUS_ZOMBIE:  # not an ended process
                        self.series.setdefault(name, []).append((now, rss / 2**20))
                    if name == pipeline.COMPOSED_EXECUTABLE:  # per thread, kept after it ended
                        self._threads.update(_thread_cpu(proc))
                        for thread_name in {n for n, _ in self._threads.values()}:
                            self.cpu[f"  {thread_name}"] = round(
                                sum(c for n, c in self._threads.values() if n == thread_name), 1)
                except psutil.Error:
                    pass  # ended
                if name == pipeline.PLAYER.name and self.play_end is None and not _running(proc):
                    self.play_end = now
            self._stop.wait(self.period)

    def stop(self) -> dict:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        wall = time.monotonic() - self.t0
        names = [n for n, _ in self._procs] + sorted(k for k in self.cpu if k.startswith("  "))
        return {name: {"cpu_s": round(self.cpu.get(name, 0.0), 1),
                       "cpu_pct": round(100 * self.cpu.get(name, 0.0) / wall, 1) if wall else None,
                       "peak_rss_mb": (round(self.peak_rss[name] / 2**20, 1)
                                       if name in self.peak_rss else None)}
                for name in names}


def _running(proc: psutil.Process) -> bool:
    try:
        return proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def _main_thread_cpu(proc: psutil.Process, total):
    """The launcher's CPU without this sampler's own thread (it is the benchmark, not the run)."""
    mine = threading.get_native_id()
    own = next((t for t in proc.threads() if t.id == mine), None)
    if own is None:
        return total
    return total._replace(user=total.user - own.user_time, system=total.system - own.system_time)


def _thread_cpu(proc: psutil.Process) -> dict[int, tuple[str, float]]:
    """Thread id -> (node, CPU seconds) of a composed process: each node's thread is named after it,
    and threads started from it (OpenCV's, onnxruntime's) inherit the name; the rest are "other"."""
    out: dict[int, tuple[str, float]] = {}
    for t in proc.threads():
        try:
            name = Path(f"/proc/{proc.pid}/task/{t.id}/comm").read_text().strip()
        except OSError:
            continue
        node = next((n.name for n in pipeline.PIPELINE if n.name[:15] == name), "other threads")
        out[t.id] = (node, t.user_time + t.system_time)
    return out


def memory_growth(series: list[tuple[float, float]], until: float | None = None) -> dict:
    """Resident memory of one process while the bag played (samples up to ``until``): at a quarter,
    at the end, peak, and the slope of the second half (MB per minute, least squares)."""
    series = [(t, mb) for t, mb in series if until is None or t <= until]
    if len(series) < 8:
        return {}
    t, mb = np.array(series).T
    half = t >= t[-1] / 2
    slope = float(np.polyfit(t[half], mb[half], 1)[0]) * 60 if half.sum() >= 4 else None
    quarter = float(np.interp(t[-1] / 4, t, mb))
    return {"quarter_mb": round(quarter, 1), "end_mb": round(float(mb[-1]), 1),
            "peak_mb": round(float(mb.max()), 1),
            "second_half_mb_per_min": None if slope is None else round(slope, 1)}


# ------------------------------------------------------------------------------ one pipeline run
def accuracy(graph_path: Path, truth_path: Path | None) -> dict | None:
    """The graph against the whole farm's ground truth (the paper's metrics at 0.5 m)."""
    if truth_path is None or not graph_path.is_file():
        return None
    from osiris_ros.eval import metrics

    m = metrics.evaluate(json.loads(graph_path.read_text()), json.loads(truth_path.read_text()), 0.5)
    return {group: {k: round(float(v), 3) for k, v in m[group].items() if isinstance(v, (int, float))}
            for group in ("objects", "lines", "rows", "sections")}


def worse_than(acc: dict | None, ref: dict | None, tolerance: float) -> list[str]:
    """The accuracy figures of ``acc`` more than ``tolerance`` (a fraction) below ``ref``'s."""
    if acc is None or ref is None:
        return []
    return [f"{g} {k} {acc[g][k]:g} < {ref[g][k]:g}" for g, k, scale in ACCURACY
            if (ref[g][k] - acc[g][k]) * scale > tolerance]


def one_run(args, bag: str, out: Path, lockstep: bool, rate: float, composed: bool,
            truth: Path | None) -> dict:
    opts = pipeline.RunOptions(bag=bag, out=str(out), lockstep=lockstep, rate=rate, depth=args.depth,
                               semantics=args.semantics, imu=not args.no_imu,
                               extra=pipeline.parse_params(args.param))
    sampler = Sampler()
    t0 = time.monotonic()
    result = run_pipeline(opts, composed=composed, record=False, progress=False, on_started=sampler.start,
                          timeout=args.run_timeout)
    usage = sampler.stop()
    not_passed = sum(s.lost for s in result.stages if s.stage != "keyframe_node")
    failed = sum(s.failed for s in result.stages)
    frames_lost = result.frames_in_bag - result.odometry_frames
    cpu_total = sum(u["cpu_s"] for name, u in usage.items() if not name.startswith("  "))
    bag_s = result.frames_in_bag / args.camera_hz
    return {"lockstep": lockstep, "rate": rate, "composed": composed, "frames": result.frames_in_bag,
            "odometry_frames": result.odometry_frames, "frames_lost": frames_lost,
            "keyframes": next((s.n_out for s in result.stages if s.stage == "keyframe_node"), 0),
            "keyframes_not_passed_on": not_passed, "keyframes_failed": failed,
            "stages": [s.as_dict() for s in result.stages], "usage": usage, "verdict": result.verdict,
            "end_to_end_ms": result.end_to_end_ms, "play_s": round(result.play_s, 1),
            "wall_s": round(time.monotonic() - t0, 1), "layers": result.layers,
            "cpu_s_total": round(cpu_total, 1),
            "cpu_s_per_bag_s": round(cpu_total / bag_s, 2) if bag_s else None,
            "accuracy": accuracy(result.graph_path, truth), "memory": {
                name: memory_growth(s, sampler.play_end) for name, s in sampler.series.items()},
            "table": format_table(result.stages)}


def print_run(label: str, run: dict) -> None:
    print(f"\n== {label}: {run['odometry_frames']}/{run['frames']} frames with odometry, "
          f"{run['keyframes']} keyframes; {run['verdict']}; bag played in {run['play_s']} s "
          f"(run {run['wall_s']} s)", flush=True)
    print(run["table"])
    med, p95 = run["end_to_end_ms"]
    if med is not None:
        print(f"camera frame to graph: {med:.0f} ms median, {p95:.0f} ms p95")
    acc = run["accuracy"]
    if acc:
        o, ln, r = acc["objects"], acc["lines"], acc["rows"]
        print(f"graph vs the whole farm's truth: plants {o['found']:.1f} % found / "
              f"{o['correct']:.1f} % correct, "
              f"lines P {ln['precision']:.2f} R {ln['recall']:.2f}, rows P {r['precision']:.2f} "
              f"R {r['recall']:.2f}, sections {'exact' if acc['sections'].get('exact') else 'not exact'}")
    print(f"{'process':<20} {'CPU s':>7} {'CPU %':>6} {'peak RSS MB':>12}")
    for name, u in run["usage"].items():
        rss = "" if u["peak_rss_mb"] is None else u["peak_rss_mb"]
        print(f"{name:<20} {u['cpu_s']:>7} {u['cpu_pct']:>6} {rss:>12}")
    print(f"all processes: {run['cpu_s_total']} CPU-s = {run['cpu_s_per_bag_s']} CPU-s per second of bag")


def verdict_of(run: dict, ref: dict | None, tolerance: float) -> list[str]:
    """Why a real-time run does not pass ([] = it passes)."""
    why = []
    if run["frames_lost"]:
        why.append(f"{run['frames_lost']} frames without odometry")
    if run["keyframes_not_passed_on"]:
        why.append(f"{run['keyframes_not_passed_on']} keyframes not passed on "
                   f"({run['keyframes_failed']} failed on an error, the rest lost)")
    why += worse_than(run["accuracy"], ref["accuracy"] if ref else None, tolerance)
    return why


# ------------------------------------------------------------------------------ the long drive
def long_bag(path: Path) -> Path:
    """The long-profile drive (made once: scripts/make_farm_bag.py returns at once when it exists)."""
    cmd = [sys.executable, str(ROOT / "scripts" / "make_farm_bag.py"), "--profile", str(LONG_PROFILE),
           "--out", str(path), "--compressed", "--resolution", "vga", "--duration", f"{LONG_SECONDS:g}"]
    print(f"\nlong drive: {' '.join(cmd[1:])}", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return path / "bag"


# ------------------------------------------------------------------------------ two hosts: the link
LINK_TOPICS = ("osiris/probe/left", "osiris/probe/right", "osiris/probe/depth", "osiris/probe/semantics")


def link_side(role: str, count: int, period: float) -> None:
    """One end of the link probe (run inside a namespace). ``echo``: answer each keyframe bundle
    (left + right) with a depth and a semantics image of its stamp; ``send``: send ``count`` bundles
    every ``period`` s and print the round trips (JSON)."""
    import rclpy
    from sensor_msgs.msg import Image

    from osiris_ros.nodes.qos import reliable_qos

    rclpy.init()
    node = rclpy.create_node(f"osiris_link_{role}")
    qos = reliable_qos()
    h, w = 376, 672
    left, right, depth_t, sem_t = LINK_TOPICS

    def image(encoding: str, step: int, fill: int) -> Image:
        return Image(height=h, width=w, encoding=encoding, step=step, data=bytes([fill]) * (step * h))

    if role == "echo":
        pub_d, pub_s = node.create_publisher(Image, depth_t, qos), node.create_publisher(Image, sem_t, qos)
        depth, sem = image("32FC1", 4 * w, 1), image("mono8", w, 2)
        seen: dict[int, int] = {}  # stamp -> images of its bundle received

        def on_image(msg: Image) -> None:
            key = msg.header.stamp.sec
            seen[key] = seen.get(key, 0) + 1
            if seen[key] == 2:  # the bundle is complete: answer it
                del seen[key]
                depth.header = sem.header = msg.header
                pub_d.publish(depth)
                pub_s.publish(sem)

        subs = [node.create_subscription(Image, t, on_image, qos) for t in (left, right)]  # noqa: F841
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        return
    pubs = [node.create_publisher(Image, t, qos) for t in (left, right)]
    back: dict[int, list[float]] = {}
    sent: dict[int, float] = {}

    def on_back(msg: Image) -> None:
        back.setdefault(msg.header.stamp.sec, []).append(time.perf_counter())

    for t in (depth_t, sem_t):
        node.create_subscription(Image, t, on_back, qos)
    end = time.monotonic() + 60.0  # discovery: both directions matched
    def matched() -> bool:
        return all(p.get_subscription_count() for p in pubs) and all(
            node.count_publishers(t) for t in (depth_t, sem_t))

    while time.monotonic() < end and not matched():
        rclpy.spin_once(node, timeout_sec=0.1)
    bundle = [image("bgr8", 3 * w, 3), image("bgr8", 3 * w, 4)]
    for k in range(1, count + 1):
        for img, pub in zip(bundle, pubs, strict=True):
            img.header.stamp.sec = k
            pub.publish(img)
        sent[k] = time.perf_counter()
        wake = time.monotonic() + period
        while time.monotonic() < wake:
            rclpy.spin_once(node, timeout_sec=max(wake - time.monotonic(), 0.0))
    wake = time.monotonic() + 5.0
    while time.monotonic() < wake and sum(len(v) == 2 for v in back.values()) < count:
        rclpy.spin_once(node, timeout_sec=0.1)
    rtt = {k: (max(back[k]) - sent[k]) * 1e3 for k in sent if len(back.get(k, [])) == 2}
    print(json.dumps({"sent": count, "returned": len(rtt), "rtt_ms": [rtt[k] for k in sorted(rtt)]}))
    node.destroy_node()
    rclpy.try_shutdown()


def link_latency(count: int, period: float, warmup: int = 5) -> dict:
    """Round trip of a keyframe bundle on one host (shared memory) and across the veth link."""
    from two_hosts import dds_env, two_hosts

    env = dds_env()
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
    me = [sys.executable, str(Path(__file__).resolve()), "--link-side"]
    figures = {}
    with two_hosts() as (robot, box):
        for label, echo_host in (("one host", robot), ("two hosts", box)):
            rx0 = (robot.bytes_received(), box.bytes_received())
            echo = subprocess.Popen(echo_host.command([*me, "echo"]), env=env, cwd=ROOT,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
            try:
                run = subprocess.run(robot.command([*me, "send", "--link-count", str(count + warmup),
                                                    "--link-period", str(period)]),
                                     env=env, cwd=ROOT, capture_output=True, text=True, timeout=180)
            finally:
                echo.send_signal(signal.SIGINT)
                try:
                    echo.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    echo.kill()
                    echo.wait()
            if run.returncode:
                raise PipelineError(f"link probe ({label}) failed:\n{run.stdout[-1500:]}{run.stderr[-1500:]}")
            got = json.loads(run.stdout.strip().splitlines()[-1])
            rtt = np.array(got["rtt_ms"][warmup:])
            figures[label] = {"link_mb_to_box": round((box.bytes_received() - rx0[1]) / 1e6, 1),
                              "link_mb_to_robot": round((robot.bytes_received() - rx0[0]) / 1e6, 1),
                              "sent": got["sent"] - warmup, "returned": len(rtt),
                              "rtt_median_ms": round(float(np.median(rtt)), 2) if len(rtt) else None,
                              "rtt_p95_ms": round(float(np.percentile(rtt, 95)), 2) if len(rtt) else None}
    one, two = figures["one host"], figures["two hosts"]
    if one["rtt_median_ms"] is not None and two["rtt_median_ms"] is not None:
        figures["added_ms_per_keyframe"] = round(two["rtt_median_ms"] - one["rtt_median_ms"], 2)
    figures["bytes_per_keyframe"] = {"out": 2 * 376 * 672 * 3, "back": 376 * 672 * (4 + 1)}
    return figures


# ------------------------------------------------------------------------------ main
def summary_table(figures: dict) -> str:
    rows = [f"{'run':<22} {'frames':>9} {'kf':>4} {'not passed':>10} {'plants f/c %':>13} "
            f"{'lines P/R':>10} {'rows P/R':>10} {'CPU-s/bag-s':>11} {'verdict':<}"]
    for label, run in figures["runs"].items():
        if not isinstance(run, dict) or "frames" not in run:
            continue
        acc = run.get("accuracy") or {}
        o, ln, r = acc.get("objects"), acc.get("lines"), acc.get("rows")
        pf = f"{o['found']:.0f}/{o['correct']:.0f}" if o else "-"
        lpr = f"{ln['precision']:.2f}/{ln['recall']:.2f}" if ln else "-"
        rpr = f"{r['precision']:.2f}/{r['recall']:.2f}" if r else "-"
        why = run.get("fails") or []
        verdict = "reference" if run["lockstep"] else ("pass" if not why else "FAIL: " + "; ".join(why))
        if label.startswith("long"):
            grow = [m.get("second_half_mb_per_min") or 0.0 for m in run.get("memory", {}).values() if m]
            verdict = (f"memory: at most {max(grow, default=0):+.1f} MB/min over the 2nd half"
                       + ("" if not why else "; " + "; ".join(why)))
        rows.append(f"{label:<22} {run['odometry_frames']:>4}/{run['frames']:<4} {run['keyframes']:>4} "
                    f"{run['keyframes_not_passed_on']:>10} {pf:>13} {lpr:>10} {rpr:>10} "
                    f"{run['cpu_s_per_bag_s']!s:>11} {verdict}")
    return "\n".join(rows)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", default=str(ROOT / "data" / "demo" / "bag"))
    p.add_argument("--out", default=str(ROOT / "data" / "pipeline-bench"))
    p.add_argument("--rates", default="1,1.5,2", help="playback rates to try, comma-separated")
    p.add_argument("--modes", default="separate,composed")
    p.add_argument("--depth", choices=pipeline.DEPTH_BACKENDS, default=pipeline.DEFAULT_DEPTH)
    p.add_argument("--semantics", choices=pipeline.SEMANTICS_BACKENDS, default=pipeline.DEFAULT_SEMANTICS)
    p.add_argument("--tolerance", type=float, default=0.05,
                   help="accuracy a real-time run may lose against lock-step (fraction; 0.05 = 5 points)")
    p.add_argument("--camera-hz", type=float, default=15.0,
                   help="frame rate of the bag (for CPU per second of bag)")
    p.add_argument("--long", default=str(ROOT / "data" / "pipeline-long"),
                   help="run directory of the long drive (made if missing)")
    p.add_argument("--no-long", action="store_true", help="skip the long drive")
    p.add_argument("--no-imu", action="store_true", help="keyframe_node ignores the bag's IMU (vision only)")
    p.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="one more parameter of one node in every run "
                        "(e.g. keyframe_node:flow.track_frames:=true)")
    p.add_argument("--no-lockstep", action="store_true", help="skip the lock-step reference run")
    p.add_argument("--two-hosts", action="store_true", help="also the latency across a veth link (root)")
    p.add_argument("--budget", type=float, default=720.0,
                   help="s; no new real-time run starts after this (the long drive still runs)")
    p.add_argument("--run-timeout", type=float, default=600.0, help="s; one run is abandoned after this")
    p.add_argument("--link-side", choices=("echo", "send"), help=argparse.SUPPRESS)
    p.add_argument("--link-count", type=int, default=40, help=argparse.SUPPRESS)
    p.add_argument("--link-period", type=float, default=0.35, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.link_side:
        link_side(args.link_side, args.link_count, args.link_period)
        return 0
    os.environ.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 31))  # a domain of its own; tests: 1-200
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    rates = sorted(float(r) for r in args.rates.split(","))
    truth = Path(args.bag).resolve().parent / "ground_truth.json"
    truth = truth if truth.is_file() else None
    figures: dict = {"bag": args.bag, "depth": args.depth, "semantics": args.semantics,
                     "cores": psutil.cpu_count(),
                     "load_average_start": [round(x, 2) for x in psutil.getloadavg()], "runs": {},
                     "real_time_factor": {}}
    print(f"bench_pipeline: {args.bag}, depth {args.depth}, semantics {args.semantics}; load average "
          f"{figures['load_average_start']} on {psutil.cpu_count()} cores"
          f"{'' if truth else '; no ground truth beside the bag: accuracy not compared'}", flush=True)
    ref = None
    try:
        if not args.no_lockstep:
            ref = one_run(args, args.bag, out / "lockstep", True, 1.0, False, truth)
            figures["runs"]["lock-step"] = ref
            print_run("lock-step, one process per node (the reference)", ref)
        for mode in filter(None, args.modes.split(",")):
            composed = mode == "composed"
            figures["real_time_factor"][mode] = 0.0
            for rate in rates:
                label = f"{mode}, rate {rate:g}"
                if time.monotonic() - t_start > args.budget:
                    print(f"\n== {label}: not run (past the --budget of {args.budget:.0f} s)")
                    figures["runs"][label] = "not run: past the budget"
                    break
                run = one_run(args, args.bag, out / f"{mode}_{rate:g}", False, rate, composed, truth)
                run["fails"] = verdict_of(run, ref, args.tolerance)
                figures["runs"][label] = run
                print_run(label, run)
                print("passes" if not run["fails"] else "does not pass: " + "; ".join(run["fails"]))
                if run["fails"]:
                    break
                figures["real_time_factor"][mode] = rate
        if not args.no_long:
            bag = long_bag(Path(args.long))
            run = one_run(args, str(bag), out / "long", True, 1.0, False, None)
            run["fails"] = verdict_of(run, None, args.tolerance)
            figures["runs"]["long drive, lock-step"] = run
            print_run(f"long drive ({LONG_SECONDS:g} s, VGA, farm profile long), lock-step, "
                      "one process per node", run)
            print(f"{'memory MB':<20} {'at 1/4':>7} {'end':>7} {'peak':>7} {'2nd half MB/min':>16}")
            for name, m in run["memory"].items():
                if m:
                    print(f"{name:<20} {m['quarter_mb']:>7} {m['end_mb']:>7} {m['peak_mb']:>7} "
                          f"{m['second_half_mb_per_min']!s:>16}")
        if args.two_hosts:
            link = link_latency(args.link_count, args.link_period)
            figures["two_hosts_link"] = link
            one, two = link["one host"], link["two hosts"]
            print(f"\n== keyframe bundle round trip (2 x VGA bgr8 out, 32FC1 + mono8 back; "
                  f"{two['sent']} keyframes every {args.link_period} s): one host (shared memory) "
                  f"{one['rtt_median_ms']} ms median, {one['rtt_p95_ms']} p95 "
                  f"({one['returned']}/{one['sent']}); "
                  f"across the veth link {two['rtt_median_ms']} ms median, {two['rtt_p95_ms']} p95 "
                  f"({two['returned']}/{two['sent']}; {two['link_mb_to_box']} MB to the box and "
                  f"{two['link_mb_to_robot']} MB back over the link); added per keyframe: "
                  f"{link.get('added_ms_per_keyframe')} ms")
    except PipelineError as err:
        print(f"bench_pipeline: {err}", file=sys.stderr)
        figures["error"] = str(err)
    figures["load_average_end"] = [round(x, 2) for x in psutil.getloadavg()]
    figures["wall_s"] = round(time.monotonic() - t_start, 1)
    for run in figures["runs"].values():
        if isinstance(run, dict):
            run.pop("table", None)
    print("\n== summary (real time: every frame with odometry, every keyframe in the graph, accuracy "
          f"within {args.tolerance:g} of lock-step)")
    print(summary_table(figures))
    print("real-time factor (highest rate that passed, of "
          f"{[f'{r:g}' for r in rates]}): "
          + ", ".join(f"{m} {f:g}" for m, f in figures["real_time_factor"].items())
          + f"; load average {figures['load_average_start']} at the start, {figures['load_average_end']} "
          f"at the end; {figures['wall_s']:.0f} s")
    text = json.dumps(figures)
    (out / "bench.json").write_text(json.dumps(figures, indent=2))
    print(text)
    return 1 if "error" in figures else 0


if __name__ == "__main__":
    sys.exit(main())
