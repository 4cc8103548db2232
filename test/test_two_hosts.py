"""Two hosts: depth_node + segmentation_node on an off-board "perception box", the rest on the "robot".

Each side is a network namespace of its own (test/two_hosts.py), joined only by a veth pair with
private addresses on that link; both use config/fastdds_robot.xml (shared memory + UDP on every
interface) with discovery on the subnet, and the box has a /dev/shm of its own, so DDS must carry
every keyframe over the link. The robot runs the launcher with ``--remote depth_node,segmentation_node``.
Every keyframe must cross (out and back) and reach the graph; the bytes on the link must at least
hold the images that crossed. The latency the stages show is printed (bench_pipeline.py --two-hosts
compares it with one host).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from sim_fixtures import small_farm  # noqa: F401  (session fixture of the synthetic farm)
from two_hosts import dds_env, two_hosts

from osiris_ros import pipeline

ROOT = Path(__file__).resolve().parents[1]
REMOTE = ("depth_node", "segmentation_node")

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or not Path("/usr/sbin/ip").exists() and not Path(
    "/sbin/ip").exists(), reason="network namespaces need root and iproute2")


def run_two_hosts(bag: Path, out: Path, depth: str = "ground_truth", semantics: str = "ground_truth",
                  timeout: float = 400.0) -> dict:
    """The launcher on the robot, the perception nodes on the box; the launcher's run.json + link bytes."""
    opts = pipeline.RunOptions(bag=str(bag), out=str(out), lockstep=True, depth=depth, semantics=semantics,
                               remote=REMOTE)
    files = pipeline.params_files(opts)  # the box gets the same parameters as the robot
    env = dds_env()
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
    with two_hosts() as (robot, box):
        boxed = []
        for name in REMOTE:
            log = (out / f"box_{name}.log").open("w")
            boxed.append(subprocess.Popen(
                box.command([sys.executable, "-m", f"osiris_ros.nodes.{name}", *pipeline.ros_args(files)]),
                stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT))
        try:
            run = subprocess.run(robot.command(
                [sys.executable, str(ROOT / "scripts" / "launch.py"), "--bag", str(bag), "--out", str(out),
                 "--lock-step", "--depth", depth, "--semantics", semantics, "--remote", ",".join(REMOTE),
                 "--no-record", "--quiet"]),
                capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)
            link = {"robot_rx_bytes": robot.bytes_received(), "box_rx_bytes": box.bytes_received()}
        finally:
            for proc in boxed:
                proc.send_signal(signal.SIGINT)
            for proc in boxed:
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
    assert run.returncode == 0, run.stdout + run.stderr + "".join(
        (out / f"box_{n}.log").read_text()[-2000:] for n in REMOTE)
    summary = json.loads((out / "run.json").read_text())
    return {**summary, **link, "stdout": run.stdout}


def test_perception_on_another_host_every_keyframe_crosses_the_link(small_farm, tmp_path):  # noqa: F811
    out = tmp_path / "two_hosts"
    out.mkdir()
    got = run_two_hosts(small_farm.bag, out)
    print(got["stdout"])
    stages = {s["stage"]: s for s in got["stages"]}
    keyframes = stages["keyframe_node"]["n_out"]
    assert keyframes >= 3 and got["odometry_frames"] == 45
    for name in REMOTE:  # every keyframe went to the box and its result came back
        assert stages[name]["n_in"] == keyframes and stages[name]["n_out"] == keyframes, stages[name]
    assert stages["scene_graph_node"]["n_out"] == keyframes and got["produced"]
    # what crossed: to the box, each keyframe's pose + camera info (and for sgbm the images); back, one
    # 32FC1 depth and one mono8 image each, VGA (672 x 376)
    per_keyframe_back = 672 * 376 * (4 + 1)
    assert got["robot_rx_bytes"] >= keyframes * per_keyframe_back
    assert got["box_rx_bytes"] > 0
    print(f"two hosts: {keyframes} keyframes crossed; link bytes robot<-box {got['robot_rx_bytes']}, "
          f"box<-robot {got['box_rx_bytes']}; depth_node {stages['depth_node']['latency_median_ms']} ms, "
          f"segmentation_node {stages['segmentation_node']['latency_median_ms']} ms median (compute + link)")
