"""Starting and stopping node processes without ROS's `launch` package (not on PyPI).

Used by the launcher (``scripts/launch.py``, :func:`run_pipeline`), the demo and the tests: each node
runs as ``python -m osiris_ros.nodes.<node>`` in its own process with its output in a log file, and is
stopped with SIGINT (the signal `ros2 launch` sends first), then killed if it does not exit in time.
A node process also gets SIGTERM from the kernel when the process that started it dies (Linux
``PR_SET_PDEATHSIG``), so even a killed launcher leaves no orphans.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the launcher's own stop() still applies
        pass


def _child_setup(nice: int):
    """What runs in a node's child process before exec: die with the parent, take its niceness."""
    def setup() -> None:
        _die_with_parent()
        if nice:
            os.nice(nice)
    return setup


class NodeProcess(subprocess.Popen):
    """A node's process; ``log_path`` holds its stdout and stderr."""

    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


class NodeGroup:
    """Processes started together and stopped together (a context manager)."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.cwd = cwd
        self.processes: list[NodeProcess] = []

    def start(self, module: str, args: list[str] | None = None, name: str | None = None,
              nice: int = 0, env: dict[str, str] | None = None) -> NodeProcess:
        """Run ``python -m module args``, ``nice`` added to its niceness, ``env`` added to the group's
        environment; log in ``log_dir/<name>.log``."""
        name = name or f"{module.rsplit('.', 1)[-1]}_{len(self.processes)}"
        log_path = self.log_dir / f"{name}.log"
        with log_path.open("w") as log:
            proc = NodeProcess(
                [sys.executable, "-m", module, *(args or [])],
                stdout=log, stderr=subprocess.STDOUT, cwd=self.cwd, env={**self.env, **(env or {})},
                preexec_fn=_child_setup(nice),
            )
        proc.log_path = log_path
        self.processes.append(proc)
        return proc

    def stop(self, timeout: float = 10.0) -> None:
        """SIGINT every running process, wait up to ``timeout`` s each, kill what is left."""
        for proc in self.processes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.processes:
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def __enter__(self) -> NodeGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


# ---------------------------------------------------------------------- a whole pipeline run
@dataclass
class RunResult:
    """What a pipeline run produced: the graph file (if any), the per-stage report, timings."""

    graph_path: Path
    produced: bool
    frames_in_bag: int
    odometry_frames: int
    stages: list = field(default_factory=list)  # run_report.StageReport
    end_to_end_ms: tuple[float | None, float | None] = (None, None)
    wall_s: float = 0.0
    play_s: float = 0.0
    layers: dict[str, int] = field(default_factory=dict)
    results_bag: Path | None = None
    verdict: str = ""

    def as_dict(self) -> dict:
        return {
            "graph": str(self.graph_path), "produced": self.produced, "frames_in_bag": self.frames_in_bag,
            "odometry_frames": self.odometry_frames, "layers": self.layers,
            "stages": [s.as_dict() for s in self.stages], "verdict": self.verdict,
            "end_to_end_ms": {"median": self.end_to_end_ms[0], "p95": self.end_to_end_ms[1]},
            "wall_s": round(self.wall_s, 1), "play_s": round(self.play_s, 1),
            "results_bag": str(self.results_bag) if self.results_bag else None,
        }


class Progress:
    """A one-line progress bar on stderr (redrawn in a terminal, every 10 % otherwise)."""

    def __init__(self, total: int, enabled: bool = True, width: int = 30) -> None:
        self.total, self.enabled, self.width = max(total, 1), enabled, width
        self.tty = sys.stderr.isatty()
        self._last_decile = -1
        self._last_draw = 0.0

    def update(self, done: int, text, force: bool = False) -> None:
        """Redraw with ``done`` of the total; ``text`` (a string, or a callable made only when drawn)."""
        if not self.enabled:
            return
        frac = min(done / self.total, 1.0)
        now = time.monotonic()
        if self.tty:
            if not force and now - self._last_draw < 0.25:
                return
            bar = "#" * int(frac * self.width)
            text = text() if callable(text) else text
            sys.stderr.write(f"\r[{bar:<{self.width}}] {frac * 100:3.0f}% {text}\033[K")
            sys.stderr.flush()
            self._last_draw = now
        elif int(frac * 10) > self._last_decile or force:
            self._last_decile = int(frac * 10)
            text = text() if callable(text) else text
            print(f"  {frac * 100:3.0f}% {text}", file=sys.stderr, flush=True)

    def finish(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")


def _layer_counts(graph_text: str | None) -> dict[str, int]:
    if not graph_text:
        return {}
    doc = json.loads(graph_text)
    names = {int(v["layer"]): k for k, v in doc.get("layer_names", {}).items()}
    counts = {name: 0 for name in names.values()}
    for n in doc.get("nodes", []):
        name = names.get(int(n["layer"]))
        if name:
            counts[name] += 1
    return counts


def bag_camera(bag: str | Path) -> tuple[str, str, int]:
    """(trigger topic, its type, frame count) of a bag: its first image topic by name."""
    from osiris_ros.nodes.bag_player import default_trigger_topic
    from osiris_ros.playback.bag_source import BagSource

    with BagSource(bag) as source:
        topics = source.topics()
    trigger = default_trigger_topic(topics)
    if not trigger:
        raise ValueError(f"bag {bag}: no image topic to play (expected the ZED's image_rect_color)")
    info = next(t for t in topics if t.topic == trigger)
    return trigger, info.msgtype, info.count


def run_pipeline(opts, params_file: str | Path | None = None, composed: bool = False,
                 record: bool = True, progress: bool = True, timeout: float = 1800.0,
                 drain_s: float = 300.0, quiet_s: float = 30.0,
                 on_started=None, stage_nice: int | None = None) -> RunResult:
    """Run the whole pipeline over ``opts.bag`` (``osiris_ros.pipeline.RunOptions``) and stop it.

    Starts the pipeline nodes (one process each, or one composed process), then the bag player, shows
    progress while the bag plays, waits until every keyframe has reached the scene graph (or
    nothing has moved for ``quiet_s``; at most ``drain_s``), asks scene_graph_node to save
    (``~/save``), stops every process with SIGINT and reports each stage. ``OUT/logs`` holds each
    node's log, ``OUT/results_bag`` every ``/osiris/*`` message (if ``record``).
    ``on_started(group)`` is called once every process is up (the benchmark samples them).
    ``stage_nice``: niceness of the keyframe stages (default ``pipeline.STAGE_NICE``).
    """
    import rclpy

    from osiris_ros import pipeline, run_report
    from osiris_ros.pipeline_monitor import FRAMES, PipelineMonitor

    t0 = time.monotonic()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    trigger, trigger_type, n_frames = bag_camera(opts.bag)
    opts.compressed = trigger_type.endswith("CompressedImage")
    opts.composed = composed
    files = pipeline.params_files(opts, params_file)
    graph_path = pipeline.scene_graph_path(out)
    graph_path.unlink(missing_ok=True)
    bag_path = out / "results_bag" if record else None
    if bag_path is not None and bag_path.exists():
        shutil.rmtree(bag_path)
    for key, value in pipeline.environment().items():  # the nodes and the monitor: same DDS set-up
        if key == "PYTHONPATH":
            os.environ[key] = value  # the node processes import this checkout's package
        else:
            os.environ.setdefault(key, value)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    monitor = PipelineMonitor(context, trigger, trigger_type, frames_reliable=opts.lockstep, record=bag_path)
    bar = Progress(n_frames, progress)
    t_play = None
    try:
        with NodeGroup(out / "logs") as group:
            nice = pipeline.STAGE_NICE if stage_nice is None else stage_nice
            *nodes, player = pipeline.processes(composed, remote=opts.remote, stage_nice=nice)
            for spec in nodes:
                group.start(spec.module, [*spec.arguments, *pipeline.ros_args(files)], spec.label, spec.nice)
            # the bag plays once every node publishes and the monitor hears every output topic
            _wait(monitor, group, lambda: not monitor.unmatched(list(pipeline.STAGE_OUTPUTS.values())),
                  120.0, "the pipeline nodes to start")
            group.start(player.module, [*player.arguments, *pipeline.ros_args(files)], player.label)
            if on_started is not None:
                on_started(group)

            def status() -> str:
                a = monitor.arrivals
                plants = _layer_counts(monitor.graph_text).get("plants", 0)
                return (f"frames {a.counts.get(run_report.ODOMETRY, 0)}/{n_frames}  keyframes "
                        f"{a.counts.get('/osiris/keyframe/pose', 0)}  plants {plants}  "
                        f"{time.monotonic() - t0:.0f} s")

            def played() -> bool:
                nonlocal t_play
                bar.update(monitor.arrivals.counts.get(run_report.ODOMETRY, 0), status)  # made when drawn
                if t_play is None and monitor.arrivals.counts.get(FRAMES):
                    t_play = time.monotonic()
                return monitor.done

            _wait(monitor, group, played, timeout, "the end of the bag", allow_exit=(pipeline.PLAYER.name,))
            play_s = time.monotonic() - (t_play or t0)

            def drained() -> bool:
                # every keyframe in the graph and the last camera frame's odometry out (a frame may
                # wait a moment for the IMU samples past it), or nothing moving any more
                a = monitor.arrivals
                kf, graph = a.stamps("/osiris/keyframe/pose"), a.stamps("/osiris/scene_graph")
                frame, odom = a.last_stamp(FRAMES), a.last_stamp(run_report.ODOMETRY)
                odometry_out = frame is None or (odom is not None and odom >= frame)
                return (bool(kf) and bool(graph) and max(kf) <= max(graph) and odometry_out) \
                    or time.monotonic() - a.last_change > quiet_s

            _wait(monitor, group, drained, drain_s, "the last keyframe to reach the graph",
                  allow_exit=(pipeline.PLAYER.name,), fail=False)
            bar.update(monitor.arrivals.counts.get(run_report.ODOMETRY, 0), status, force=True)
            bar.finish()
            saves = [("/scene_graph_node/save", "scene_graph_node")]
            if "mapping_node" not in opts.remote:
                saves.append(("/mapping_node/save_mesh", "mapping_node"))
            for service, node in saves:
                ok, message = monitor.call_trigger(service, timeout=60.0)
                if not ok:
                    print(f"launch: {node} did not save on request ({message}); it saves on shutdown",
                          file=sys.stderr)
    finally:
        monitor.close()
        context.try_shutdown()
    arrivals = monitor.arrivals
    reports = run_report.stage_reports(arrivals.times, frames_total=n_frames,
                                       errors=skipped_inputs(out / "logs"))
    layers = _layer_counts(graph_path.read_text()) if graph_path.is_file() else {}
    produced = layers.get("plants", 0) > 0 or layers.get("paths", 0) > 0
    return RunResult(
        graph_path=graph_path, produced=produced, frames_in_bag=n_frames,
        odometry_frames=arrivals.counts.get(run_report.ODOMETRY, 0), stages=reports,
        end_to_end_ms=run_report.end_to_end_ms(arrivals.times, FRAMES),
        wall_s=time.monotonic() - t0, play_s=play_s, layers=layers, results_bag=bag_path,
        verdict=run_report.starved(reports),
    )


def skipped_inputs(log_dir: str | Path) -> dict[str, int]:
    """Inputs each node skipped after an error, from the line it prints at shutdown (nodes/base.py)."""
    from osiris_ros.nodes.base import SKIPPED_LINE

    pattern = re.compile(rf"^\[(\w+)\] {re.escape(SKIPPED_LINE)} (\d+)", re.MULTILINE)
    counts: dict[str, int] = {}
    for log in sorted(Path(log_dir).glob("*.log")):
        for node, n in pattern.findall(log.read_text(errors="replace")):
            counts[node] = counts.get(node, 0) + int(n)
    return counts


def _wait(monitor, group: NodeGroup, predicate, timeout: float, what: str,
          allow_exit: tuple[str, ...] = (), fail: bool = True) -> bool:
    """Spin ``monitor`` until ``predicate()``; a node process that dies (other than a clean exit of
    one of ``allow_exit``) ends the run with its log's tail."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        monitor.spin_once(0.1)
        if predicate():
            return True
        for proc in group.processes:
            code = proc.poll()
            if code is None or (code == 0 and proc.log_path.stem in allow_exit):
                continue
            tail = "\n".join(proc.log().splitlines()[-15:])
            raise PipelineError(
                f"{proc.log_path.stem} exited with status {code} while waiting for {what}:\n{tail}")
    if fail:
        raise PipelineError(f"timed out after {timeout:.0f} s waiting for {what}")
    return False


class PipelineError(RuntimeError):
    """A pipeline run could not go on (a node died, or nothing happened in time)."""
