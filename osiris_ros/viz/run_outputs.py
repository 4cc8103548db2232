"""The pictures and recordings of a finished run, beside its scene graph in OUT.

``birdseye.png`` (:mod:`osiris_ros.viz.birdseye`), ``osiris.rrd`` (:mod:`osiris_ros.viz.rerun_export`,
from ``OUT/results_bag``), ``rerun.png`` (what the rerun viewer shows of it, :mod:`osiris_ros.viz.screenshot`;
headless, it needs the ``xvfb`` and ``mesa-vulkan-drivers`` packages) and ``osiris.rviz`` (the
package's RViz set-up, for a live run or ``ros2 bag play OUT/results_bag``).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from osiris_ros import paths
from osiris_ros.graph.reader import GraphReader
from osiris_ros.playback.bag_source import BagSource


def trajectory_from_bag(results_bag: str | Path, topic: str = "/osiris/odometry") -> np.ndarray:
    """(N, 3) positions of the odometry in a results bag, in stamp order."""
    rows = []
    with BagSource(results_bag) as bag:
        for m in bag.messages([topic]):
            msg = bag.deserialize(m.cdr, m.msgtype)
            p = msg.pose.pose.position
            rows.append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, p.x, p.y, p.z))
    rows.sort()
    return np.array([r[1:] for r in rows]).reshape(-1, 3)


def make_outputs(out: str | Path, title: str = "", rrd: bool = True, trajectory: np.ndarray | None = None,
                 truth_lines: list | None = None, screenshot: bool = False) -> dict[str, Path]:
    """Write what a person looks at into ``out`` (a launcher output folder); name -> path.
    ``truth_lines``: true planting lines to draw under the graph (a simulated or surveyed field);
    ``screenshot``: also ``rerun.png`` (skipped with a message on stderr where it cannot be made)."""
    from osiris_ros.viz.birdseye import render_birdseye

    out = Path(out)
    bag = out / "results_bag"
    made: dict[str, Path] = {}
    if trajectory is None and bag.is_dir():
        trajectory = trajectory_from_bag(bag)
    graph = out / "scene_graph.json"
    if graph.is_file():
        made["birdseye"] = render_birdseye(GraphReader.load(graph), out / "birdseye.png", trajectory, title,
                                           truth_lines=truth_lines)
    if rrd and bag.is_dir():
        from osiris_ros.viz.rerun_export import export_rrd

        made["rerun"] = export_rrd(bag, out / "osiris.rrd")
        if screenshot:
            from osiris_ros.viz.screenshot import rerun_screenshot

            try:
                made["rerun_screenshot"] = rerun_screenshot(made["rerun"], out / "rerun.png")
            except (RuntimeError, OSError, subprocess.TimeoutExpired) as err:
                print(f"outputs: no rerun screenshot: {err}", file=sys.stderr)
    rviz = paths.config_path("osiris.rviz")
    if rviz.is_file():
        made["rviz"] = Path(shutil.copy(rviz, out / "osiris.rviz"))
    return made
