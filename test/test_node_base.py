"""The node base on real rclpy: params-file layout, parameter typing, QoS profiles, --help."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import rclpy
import yaml
from rclpy.context import Context
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from osiris_ros.nodes.base import OsirisNode
from osiris_ros.nodes.qos import LATCHED_QOS, reliable_qos, sensor_qos
from osiris_ros.settings import setting

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def params_context(tmp_path: Path):
    params = tmp_path / "params.yaml"
    params.write_text(
        yaml.safe_dump(
            {"/**/probe_node": {"ros__parameters": {"cluster_tolerance": 0.3, "classes": ["plant", "fruit"]}}}
        )
    )
    context = Context()
    rclpy.init(args=["probe", "--ros-args", "--params-file", str(params)], context=context)
    yield context
    context.try_shutdown()


@dataclass(frozen=True)
class ProbeConfig:
    cluster_tolerance: float = setting(0.22, "m", lo=0, lo_open=True)
    classes: tuple[str, ...] = setting((), "class names")
    unset_list: tuple[str, ...] = setting((), "left at its default")
    unset_float: float = setting(1.5, "left at its default")


def test_params_file_reaches_a_namespaced_node(params_context: Context) -> None:
    node = OsirisNode("probe_node", namespace="/husky1", context=params_context)
    try:
        cfg = node.declare_config(ProbeConfig)
        assert cfg.cluster_tolerance == pytest.approx(0.3)
        assert cfg.classes == ("plant", "fruit")
        assert cfg.unset_list == ()
        assert cfg.unset_float == pytest.approx(1.5)
        assert not node.stop_requested
        node.request_stop(3)
        assert node.stop_requested and node.exit_code == 3
    finally:
        node.destroy_node()


def test_qos_profiles() -> None:
    assert LATCHED_QOS.depth == 1
    assert LATCHED_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert LATCHED_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert sensor_qos().reliability == ReliabilityPolicy.BEST_EFFORT
    assert sensor_qos(reliable=True, depth=2).reliability == ReliabilityPolicy.RELIABLE
    assert reliable_qos().durability == DurabilityPolicy.VOLATILE


def test_shipped_params_file_uses_wildcard_node_keys() -> None:
    config = yaml.safe_load((ROOT / "config" / "osiris.yaml").read_text())
    assert config, "config/osiris.yaml is empty"
    for key, section in config.items():
        assert key.startswith("/**/"), f"{key}: use /**/<node_name> so namespaced nodes get their parameters"
        assert "ros__parameters" in section, key


def test_composed_without_nodes_prints_usage() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.composed"], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 2
    assert "composed in one process" in result.stdout


@pytest.mark.parametrize(("given", "expected"), [(None, "1"), ("3", "3")])
def test_nodes_package_makes_blas_single_threaded_unless_told(given: str | None, expected: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if given is not None:
        env["OPENBLAS_NUM_THREADS"] = given
    result = subprocess.run(
        [sys.executable, "-c", "import osiris_ros.nodes, os; print(os.environ['OPENBLAS_NUM_THREADS'])"],
        capture_output=True, text=True, cwd=ROOT, env=env, check=True,
    )
    assert result.stdout.strip() == expected


@pytest.mark.parametrize(("given", "expected"), [(None, "EventsExecutor"), ("events", "EventsExecutor"),
                                                 ("single", "SingleThreadedExecutor")])
def test_osiris_executor_chooses_the_executor(given: str | None, expected: str,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    from osiris_ros.nodes.executors import ENV, make_executor

    if given is None:
        monkeypatch.delenv(ENV, raising=False)
    else:
        monkeypatch.setenv(ENV, given)
    context = Context()
    rclpy.init(context=context)
    try:
        executor = make_executor(context)
        assert type(executor).__name__ == expected
        executor.shutdown()
    finally:
        context.try_shutdown()


def test_a_bad_osiris_executor_is_one_line_and_exit_2() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.clustering_node"], capture_output=True, text=True,
        cwd=ROOT, env={**os.environ, "OSIRIS_EXECUTOR": "multi"}, timeout=60,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip() == "OSIRIS_EXECUTOR='multi': expected one of events, single"
