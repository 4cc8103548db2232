#!/usr/bin/env python3
"""Run the Osiris pipeline over a bag and leave its scene graph in OUT (no ROS `launch` needed).

    scripts/launch.py --bag DIR --out DIR [--lock-step | --rate R] [--composed] [--params FILE]
                      [--depth BACKEND] [--semantics BACKEND] [-p NODE:NAME:=VALUE ...]

Every node runs as its own process (or, with --composed, all in one process on one executor) with
the params file (default config/osiris.yaml) and the Fast DDS profile of the environment
(scripts/setup.sh sets config/fastdds_localhost.xml); the bag is played by bag_player, in lock-step
(every frame waits for its odometry: no frame lost) or at a rate (like a live camera, best effort).
The launcher waits for the end of the bag and for the last keyframe to reach the graph, asks
scene_graph_node to save OUT/scene_graph.json, stops every process and prints what each stage did.
OUT/results_bag (MCAP) holds every /osiris/* message of the run, OUT/logs each node's log,
OUT/run.json the summary. Exit status: 0 if a scene graph with plants (or paths) was produced,
1 if not, 2 for bad arguments.

The same pipeline is ``ros2 launch osiris_ros osiris.launch.py bag:=DIR`` on a full ROS install
(launch/osiris.launch.py, built from the same description, osiris_ros/pipeline.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from osiris_ros import pipeline  # noqa: E402
from osiris_ros.launching import PipelineError, RunResult, run_pipeline  # noqa: E402
from osiris_ros.run_report import format_table  # noqa: E402


def add_arguments(p: argparse.ArgumentParser, out_default: str | None = None) -> None:
    """The launcher's options (scripts/run_demo.py and bench_pipeline.py reuse them)."""
    p.add_argument("--out", required=out_default is None, default=out_default,
                   help=pipeline.LAUNCH_ARGUMENTS["out"])
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lock-step", dest="lockstep", action="store_true",
                      help=pipeline.LAUNCH_ARGUMENTS["lockstep"])
    mode.add_argument("--rate", type=float, default=1.0, help="playback rate, like a live camera (default 1)")
    p.add_argument("--composed", action="store_true", help="all nodes in one process (one executor)")
    p.add_argument("--params", default=None, help=pipeline.LAUNCH_ARGUMENTS["params"])
    p.add_argument("--depth", choices=pipeline.DEPTH_BACKENDS, default=pipeline.DEFAULT_DEPTH,
                   help=f"depth backend (default {pipeline.DEFAULT_DEPTH})")
    p.add_argument("--semantics", choices=pipeline.SEMANTICS_BACKENDS, default=pipeline.DEFAULT_SEMANTICS,
                   help=f"segmentation backend (default {pipeline.DEFAULT_SEMANTICS})")
    p.add_argument("--farm", default="", help=pipeline.LAUNCH_ARGUMENTS["farm_dir"])
    p.add_argument("--remote", default="", metavar="NODE,NODE",
                   help="pipeline nodes another host runs (not started here; their outputs are awaited)")
    p.add_argument("-p", "--param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="one more parameter of one node, e.g. -p clustering_node:cluster_tolerance:=0.3")
    p.add_argument("--no-imu", dest="imu", action="store_false",
                   help="keyframe_node ignores the IMU (else its gravity keeps the VO's roll and pitch)")
    p.add_argument("--no-record", action="store_true", help="do not write OUT/results_bag")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--viz", action="store_true",
                   help="also write OUT/birdseye.png, OUT/osiris.rrd (rerun), OUT/rerun.png, OUT/osiris.rviz")
    p.add_argument("--timeout", type=float, default=1800.0, help="s before the run is abandoned")


def options_from(args: argparse.Namespace, bag: str) -> pipeline.RunOptions:
    extra = pipeline.parse_params(args.param)
    return pipeline.RunOptions(bag=bag, out=args.out, lockstep=args.lockstep, rate=args.rate,
                               depth=args.depth, semantics=args.semantics, farm_dir=args.farm, extra=extra,
                               imu=args.imu, remote=pipeline.node_list(args.remote))


def launch(args: argparse.Namespace, bag: str) -> RunResult:
    """Run the pipeline as the arguments say; print and save its summary (OUT/run.json)."""
    opts = options_from(args, bag)
    mode = "lock-step" if opts.lockstep else f"rate {opts.rate:g}"
    print(f"launch: {bag} ({mode}, {'composed' if args.composed else 'one process per node'}, "
          f"depth {opts.depth}, semantics {opts.semantics}) -> {args.out}", flush=True)
    result = run_pipeline(opts, args.params, composed=args.composed, record=not args.no_record,
                          progress=not args.quiet, timeout=args.timeout)
    print(summary_text(result), flush=True)
    summary = {"bag": str(bag), "mode": mode, "composed": args.composed, "depth": opts.depth,
               "semantics": opts.semantics, **result.as_dict()}
    (Path(args.out) / "run.json").write_text(json.dumps(summary, indent=2))
    return result


def summary_text(result: RunResult) -> str:
    layers = ", ".join(f"{v} {k}" for k, v in result.layers.items()) or "no graph"
    med, p95 = result.end_to_end_ms
    e2e = f"; camera frame to graph {med:.0f} ms median, {p95:.0f} ms p95" if med is not None else ""
    return "\n".join([
        format_table(result.stages),
        f"frames: {result.odometry_frames} of {result.frames_in_bag} with odometry; {result.verdict}",
        f"graph: {layers} -> {result.graph_path if result.produced else 'NOT produced'}",
        f"time: {result.wall_s:.1f} s in all, bag played in {result.play_s:.1f} s{e2e}",
    ])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", required=True, help=pipeline.LAUNCH_ARGUMENTS["bag"])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        result = launch(args, args.bag)
        if args.viz and result.produced:
            from osiris_ros.viz.run_outputs import make_outputs

            for name, path in make_outputs(args.out, f"Osiris: {args.bag}", screenshot=True).items():
                print(f"{name}: {path}")
    except ValueError as err:  # bad options or bag: say which, no traceback
        print(f"launch: {err}", file=sys.stderr)
        return 2
    except PipelineError as err:
        print(f"launch: {err}", file=sys.stderr)
        return 1
    return 0 if result.produced else 1


if __name__ == "__main__":
    sys.exit(main())
