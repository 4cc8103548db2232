#!/usr/bin/env python3
"""Speed of the whole pipeline: real-time factor, per-stage latency, CPU and memory per node.

    scripts/bench_pipeline.py [--bag data/demo/bag] [--rates 1,1.5,2] [--modes separate,composed]
                              [--depth sgbm] [--semantics ground_truth] [--two-hosts]

For each mode (one process per node, or the six composed in one process), the bag is played like a
live camera (best-effort sensor QoS) at each rate in turn, lowest first; the real-time factor is the
highest rate at which no frame lost its odometry and no keyframe was lost on the way to the graph.
Each run's per-stage latency per keyframe (median, p95; from the launcher's monitor: the arrival of
a stage's output minus the arrival of its inputs) is printed, with each process's CPU time and peak
resident memory (psutil, sampled every 0.5 s). A lock-step run gives the reference table.
``--two-hosts`` (root) adds a lock-step run with depth_node + segmentation_node in a network namespace
of their own (test/two_hosts.py) and prints the latency that crossing the link adds to those stages.
Figures go to OUT/bench.json. Run under ``nice`` on a shared machine; figures taken on a loaded
machine say little about an idle one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

import psutil  # noqa: E402

from osiris_ros import pipeline  # noqa: E402
from osiris_ros.launching import PipelineError, run_pipeline  # noqa: E402
from osiris_ros.run_report import format_table  # noqa: E402


class Sampler:
    """CPU time and peak RSS of the run's processes, sampled in a thread until stopped."""

    def __init__(self, period: float = 0.5) -> None:
        self.period = period
        self.cpu: dict[str, float] = {}
        self.peak_rss: dict[str, int] = {}
        self._procs: list[tuple[str, psutil.Process]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.monotonic()

    def start(self, group) -> None:
        self._procs = [(p.log_path.stem, psutil.Process(p.pid)) for p in group.processes]
        self.t0 = time.monotonic()
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            for name, proc in self._procs:
                try:
                    with proc.oneshot():
                        t = proc.cpu_times()
                        self.cpu[name] = t.user + t.system
                        self.peak_rss[name] = max(self.peak_rss.get(name, 0), proc.memory_info().rss)
                except psutil.Error:
                    pass  # ended
            self._stop.wait(self.period)

    def stop(self) -> dict:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        wall = time.monotonic() - self.t0
        return {name: {"cpu_s": round(self.cpu.get(name, 0.0), 1),
                       "cpu_pct": round(100 * self.cpu.get(name, 0.0) / wall, 1) if wall else None,
                       "peak_rss_mb": round(self.peak_rss.get(name, 0) / 2**20, 1)}
                for name, _ in self._procs}


def one_run(args, out: Path, lockstep: bool, rate: float, composed: bool) -> dict:
    opts = pipeline.RunOptions(bag=args.bag, out=str(out), lockstep=lockstep, rate=rate, depth=args.depth,
                               semantics=args.semantics)
    sampler = Sampler()
    result = run_pipeline(opts, composed=composed, record=False, progress=False, on_started=sampler.start)
    usage = sampler.stop()
    lost = sum(s.lost for s in result.stages)
    return {"lockstep": lockstep, "rate": rate, "composed": composed, "lost": lost,
            "odometry_frames": result.odometry_frames, "frames": result.frames_in_bag,
            "stages": [s.as_dict() for s in result.stages], "usage": usage, "verdict": result.verdict,
            "end_to_end_ms": result.end_to_end_ms, "play_s": round(result.play_s, 1),
            "table": format_table(result.stages)}


def print_run(label: str, run: dict) -> None:
    print(f"\n== {label}: {run['odometry_frames']}/{run['frames']} frames with odometry, {run['lost']} lost; "
          f"{run['verdict']}; bag played in {run['play_s']} s", flush=True)
    print(run["table"])
    med, p95 = run["end_to_end_ms"]
    if med is not None:
        print(f"camera frame to graph: {med:.0f} ms median, {p95:.0f} ms p95")
    print(f"{'process':<18} {'CPU s':>7} {'CPU %':>6} {'peak RSS MB':>12}")
    for name, u in run["usage"].items():
        print(f"{name:<18} {u['cpu_s']:>7} {u['cpu_pct']:>6} {u['peak_rss_mb']:>12}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", default=str(ROOT / "data" / "demo" / "bag"))
    p.add_argument("--out", default=str(ROOT / "data" / "launcher-bench"))
    p.add_argument("--rates", default="1,2", help="playback rates to try, comma-separated")
    p.add_argument("--modes", default="separate,composed")
    p.add_argument("--depth", choices=pipeline.DEPTH_BACKENDS, default=pipeline.DEFAULT_DEPTH)
    p.add_argument("--semantics", choices=pipeline.SEMANTICS_BACKENDS, default=pipeline.DEFAULT_SEMANTICS)
    p.add_argument("--no-lockstep", action="store_true", help="skip the lock-step reference run")
    p.add_argument("--two-hosts", action="store_true", help="also perception on another 'host' (root)")
    args = p.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 31))  # a domain of its own; tests: 1-200
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rates = sorted(float(r) for r in args.rates.split(","))
    figures: dict = {"bag": args.bag, "depth": args.depth, "semantics": args.semantics,
                     "load_average": list(psutil.getloadavg()), "runs": {}, "real_time_factor": {}}
    print(f"bench_pipeline: {args.bag}, depth {args.depth}, semantics {args.semantics}; machine load "
          f"{figures['load_average'][0]:.1f} on {psutil.cpu_count()} cores", flush=True)
    try:
        if not args.no_lockstep:
            run = one_run(args, out / "lockstep", True, 1.0, False)
            figures["runs"]["lockstep"] = run
            print_run("lock-step, one process per node", run)
        for mode in args.modes.split(","):
            composed = mode == "composed"
            figures["real_time_factor"][mode] = 0.0
            for rate in rates:
                label = f"{mode}, rate {rate:g}"
                run = one_run(args, out / f"{mode}_{rate:g}", False, rate, composed)
                figures["runs"][label] = run
                print_run(label, run)
                if run["lost"]:
                    break
                figures["real_time_factor"][mode] = rate
        if args.two_hosts:
            from test_two_hosts import run_two_hosts

            (out / "two_hosts").mkdir(exist_ok=True)
            two = run_two_hosts(Path(args.bag), out / "two_hosts", args.depth, args.semantics, timeout=1800.0)
            figures["runs"]["two_hosts"] = {k: v for k, v in two.items() if k != "stdout"}
            print("\n== two hosts (depth_node + segmentation_node across a veth link), lock-step")
            print(two["stdout"])
            local = {s["stage"]: s for s in figures["runs"].get("lockstep", {}).get("stages", [])}
            for s in two["stages"]:
                if s["stage"] in ("depth_node", "segmentation_node") and s["stage"] in local:
                    added = s["latency_median_ms"] - local[s["stage"]]["latency_median_ms"]
                    figures.setdefault("two_hosts_added_ms", {})[s["stage"]] = round(added, 1)
                    print(f"{s['stage']}: {s['latency_median_ms']} ms across the link vs "
                          f"{local[s['stage']]['latency_median_ms']} ms on one host: {added:+.0f} ms")
    except PipelineError as err:
        print(f"bench_pipeline: {err}", file=sys.stderr)
        return 1
    for run in figures["runs"].values():
        run.pop("table", None)
    (out / "bench.json").write_text(json.dumps(figures, indent=2))
    print(f"\nreal-time factor (highest rate with no frame lost, of {rates}): "
          + ", ".join(f"{m} {f:g}" for m, f in figures["real_time_factor"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
