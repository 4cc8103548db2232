"""The launcher (osiris_ros/launching.py, scripts/launch.py) on a short synthetic farm run, for real.

Seven node processes over DDS (or one composed process), the bag in lock-step: every frame gets its
odometry, every keyframe reaches the graph, the graph is saved, the results bag holds exactly what
the pipeline published, and no process outlives the launcher, even a launcher killed with SIGKILL.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)

from osiris_ros.launching import run_pipeline
from osiris_ros.pipeline import PIPELINE, RunOptions
from osiris_ros.playback.bag_source import BagSource
from osiris_ros.viz.run_outputs import make_outputs

ROOT = Path(__file__).resolve().parents[1]
N_FRAMES = 45


def _running(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _gone(pids: list[int], timeout: float = 15.0) -> list[int]:
    end = time.monotonic() + timeout
    alive = pids
    while alive and time.monotonic() < end:
        alive = [p for p in pids if _running(p)]
        time.sleep(0.2)
    return alive


def test_launcher_runs_every_node_and_every_keyframe_reaches_the_saved_graph(small_farm, tmp_path):  # noqa: F811
    opts = RunOptions(bag=str(small_farm.bag), out=str(tmp_path / "out"), lockstep=True,
                      depth="ground_truth", semantics="ground_truth")
    pids: list[int] = []
    result = run_pipeline(opts, progress=False, on_started=lambda g: pids.extend(p.pid for p in g.processes))
    assert len(pids) == len(PIPELINE) + 1  # six nodes and the bag player
    assert not _gone(pids, 1.0), "every node process has ended when the launcher returns"
    assert result.produced and result.graph_path.is_file()
    assert result.frames_in_bag == N_FRAMES and result.odometry_frames == N_FRAMES
    stages = {s.stage: s for s in result.stages}
    # a loss says whether the stage logged an error on it (failed) or a queue dropped it
    report = [f"{s.stage}: {s.n_in} in, {s.n_out} out, {s.lost} lost ({s.failed} on an error it logged)"
              for s in result.stages]
    assert all(s.lost == 0 for s in result.stages), (report, result.verdict)
    keyframes = stages["depth_node"].n_in
    assert keyframes >= 3 and stages["scene_graph_node"].n_out == keyframes
    assert "no stage lost a keyframe" in result.verdict
    doc = json.loads(result.graph_path.read_text())
    assert sum(n["layer"] == 3 for n in doc["nodes"]) == result.layers["plants"] > 0
    assert doc["metadata"]["stamp_ns"] == max(s for s in _stamps(result.results_bag, "/osiris/keyframe/pose"))
    with BagSource(result.results_bag) as bag:  # opens as an ordinary ROS 2 bag
        counts = {t.topic: t.count for t in bag.topics()}
    assert counts["/osiris/odometry"] == N_FRAMES
    for topic in ("/osiris/keyframe/pose", "/osiris/keyframe/depth", "/osiris/keyframe/semantics",
                  "/osiris/mesh/updated_vertices", "/osiris/objects", "/osiris/places"):
        assert counts[topic] == keyframes, topic
    _check_pictures(tmp_path / "out", result)


def _check_pictures(out: Path, result) -> None:
    """The bird's-eye PNG, the rerun recording (it verifies, every layer is in it), the RViz set-up."""
    import cv2

    made = make_outputs(out, "test")
    png = cv2.imread(str(made["birdseye"]))
    assert png is not None and png.shape[0] > 500 and png.shape[1] > 500
    assert len(np.unique(png.reshape(-1, 3), axis=0)) > 50  # a picture, not a blank page
    rerun = Path(sys.executable).parent / "rerun"
    assert subprocess.run([str(rerun), "rrd", "verify", str(made["rerun"])], capture_output=True,
                          timeout=120).returncode == 0
    printed = subprocess.run([str(rerun), "rrd", "print", str(made["rerun"])], capture_output=True,
                             text=True, timeout=120).stdout
    for entity in ("/world/camera/image/rgb", "/world/camera/image/depth", "/world/camera/image/semantics",
                   "/world/map/vertices", "/world/graph/plants", "/world/graph/lines", "/world/trajectory"):
        assert entity in printed, entity
    if result.layers.get("rows"):
        assert "/world/graph/rows" in printed
    assert made["rviz"].read_text().count("/osiris/") >= 6


def _stamps(bag_path: Path, topic: str) -> list[int]:
    with BagSource(bag_path) as bag:
        return [bag.deserialize(m.cdr, m.msgtype).header.stamp.sec * 10**9
                + bag.deserialize(m.cdr, m.msgtype).header.stamp.nanosec for m in bag.messages([topic])]


def test_launch_script_composed_exits_zero_with_a_graph(small_farm, tmp_path):  # noqa: F811
    out = tmp_path / "composed"
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "launch.py"), "--bag", str(small_farm.bag), "--out", str(out),
         "--lock-step", "--composed", "--depth", "ground_truth", "--no-record", "--quiet"],
        capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    summary = json.loads((out / "run.json").read_text())
    assert summary["composed"] and summary["produced"] and summary["odometry_frames"] == N_FRAMES
    # composed, the first keyframe's pose can reach depth/segmentation before its CameraInfo, and
    # they skip it ("no CameraInfo received yet"; nodes/keyframe_inputs.py): at most that one is lost
    assert sum(s["lost"] for s in summary["stages"]) <= 2, summary["stages"]
    assert summary["stages"][-1]["n_out"] >= summary["stages"][1]["n_in"] - 1
    assert "clustering_node" in run.stdout and "frames: 45 of 45 with odometry" in run.stdout


def test_launch_script_says_which_argument_is_wrong(tmp_path):
    script = str(ROOT / "scripts" / "launch.py")
    args = ["--bag", str(tmp_path / "none"), "--out", str(tmp_path / "o")]
    run = subprocess.run([sys.executable, script, *args],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert run.returncode == 2 and "none" in run.stderr


def test_a_killed_launcher_leaves_no_node_running(small_farm, tmp_path):  # noqa: F811
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "scripts" / "launch.py"), "--bag", str(small_farm.bag),
         "--out", str(tmp_path / "killed"), "--lock-step", "--depth", "ground_truth", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=os.environ.copy())
    launcher = psutil.Process(proc.pid)
    end = time.monotonic() + 120
    children: list[int] = []
    while time.monotonic() < end and len(children) < len(PIPELINE):
        children = [c.pid for c in launcher.children()]
        time.sleep(0.2)
    assert len(children) >= len(PIPELINE), "the launcher started its nodes"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not _gone(children), "node processes outlived a killed launcher"
