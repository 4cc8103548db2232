"""Parameters declared from the stages' config dataclasses: descriptors, type and range checks, the
generated params file, and a bad parameter stopping a real node process with exit 2 and one line."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context

from osiris_ros import settings
from osiris_ros.mapping.voxel_vertices import VoxelVerticesConfig
from osiris_ros.nodes import params_file
from osiris_ros.nodes.base import OsirisNode, StartupError
from osiris_ros.nodes.composed import node_class
from osiris_ros.settings import SettingError, setting

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Inner:
    ids: frozenset[int] = setting(frozenset({3, 4}), "class ids", lo=0, hi=255)
    names: tuple[str, ...] = setting((), "names")


@dataclass(frozen=True)
class Probe:
    size: float = setting(0.05, "m; voxel", lo=0, lo_open=True)
    count: int = setting(2, "px", lo=1, hi=8)
    mode: str = setting("a", "mode", choices=("a", "b"))
    on: bool = setting(False, "switch")
    inner: Inner = field(default_factory=Inner)


def test_settings_flatten_convert_and_validate() -> None:
    params = {p.name: p for p in settings.parameters(Probe)}
    assert list(params) == ["size", "count", "mode", "on", "inner.ids", "inner.names"]
    assert params["inner.ids"].kind == "int[]" and params["inner.ids"].default == [3, 4]
    assert params["size"].setting.expected("float") == "a number > 0"
    assert params["count"].setting.expected("int") == "an integer >= 1 and <= 8"
    built = settings.build(Probe, {"size": 1, "inner.ids": [1, 2], "inner.names": ["x"]})
    assert built.size == 1.0 and isinstance(built.size, float)
    assert built.inner.ids == frozenset({1, 2}) and built.inner.names == ("x",)
    settings.validate(built)
    bad = [
        ({"size": 0.0}, "parameter size=0.0: expected a number > 0"),
        ({"size": "abc"}, "parameter size='abc': expected a number > 0"),
        ({"size": True}, "parameter size=True: expected a number > 0"),
        ({"size": float("nan")}, "expected a finite number"),
        ({"count": 0}, "parameter count=0: expected an integer >= 1 and <= 8"),
        ({"count": 2.0}, "parameter count=2.0: expected an integer"),
        ({"mode": "c"}, "parameter mode='c': expected one of ['a', 'b']"),
        ({"inner.ids": [1, 256]}, "inner.ids=[1, 256]: expected a list, each an integer >= 0 and <= 255"),
    ]
    for values, message in bad:
        with pytest.raises(SettingError) as err:
            settings.build(Probe, values)
        assert message in str(err.value), values
    with pytest.raises(SettingError, match="voxel_size=-1.0"):
        settings.validate(VoxelVerticesConfig(voxel_size=-1.0))


@pytest.fixture
def params_context(request) -> Context:
    context = Context()
    overrides = [a for p in getattr(request, "param", []) for a in ("-p", p)]
    rclpy.init(args=["probe", "--ros-args", *overrides], context=context)
    yield context
    context.try_shutdown()


@pytest.mark.parametrize("params_context", [["size:=1", "inner.ids:=[7]"]], indirect=True)
def test_declare_config_gives_descriptors_and_reads_overrides(params_context: Context) -> None:
    node = OsirisNode("probe_node", context=params_context)
    try:
        cfg = node.declare_config(Probe)
        assert cfg == Probe(size=1.0, inner=Inner(ids=frozenset({7})))
        d = node.describe_parameter("size")
        assert d.type == ParameterType.PARAMETER_DOUBLE and d.read_only
        assert d.description == "m; voxel"
        assert d.floating_point_range[0].from_value == 0.0
        assert d.additional_constraints == "expected a number > 0"
        c = node.describe_parameter("count")
        assert (c.integer_range[0].from_value, c.integer_range[0].to_value) == (1, 8)
        assert node.describe_parameter("inner.names").type == ParameterType.PARAMETER_STRING_ARRAY
        assert node.get_parameter("inner.ids").value == [7] and node.get_parameter("inner.names").value == []
    finally:
        node.destroy_node()


@pytest.mark.parametrize("params_context", [["count:=0"]], indirect=True)
def test_declare_config_rejects_out_of_range(params_context: Context) -> None:
    node = OsirisNode("probe_node", context=params_context)
    try:
        with pytest.raises(StartupError, match=r"^probe_node: parameter count=0: expected an integer >= 1"):
            node.declare_config(Probe)
    finally:
        node.destroy_node()


def test_shipped_params_file_is_generated_from_the_declarations() -> None:
    rc = params_file.main(["--check", str(ROOT / "config" / "osiris.yaml")])
    assert rc == 0, "config/osiris.yaml differs: python -m osiris_ros.nodes.params_file > config/osiris.yaml"


@pytest.mark.parametrize(
    ("node", "overrides"),
    [
        ("keyframe_node", []),
        ("depth_node", []),
        ("segmentation_node", []),
        ("mapping_node", []),
        ("clustering_node", []),
        ("scene_graph_node", []),
        ("bag_player", ["bag:=test/data/rosbag2_tests/mcap_talker"]),
    ],
)
def test_running_node_declares_exactly_the_generated_parameters(node: str, overrides: list[str]) -> None:
    """Each node started with the shipped params file declares what the generator lists."""
    context = Context()
    args = ["--params-file", str(ROOT / "config" / "osiris.yaml"), *(a for p in overrides for a in ("-p", p))]
    rclpy.init(args=["probe", "--ros-args", *args], context=context)
    try:
        instance = node_class(node)(context=context)
        try:
            declared = set(instance._parameters) - {"use_sim_time", "start_type_description_service"}
            assert declared == {p.name for p in params_file.node_parameters(node)}
            assert all(instance.describe_parameter(n).description for n in declared), "undescribed"
        finally:
            instance.destroy_node()
    finally:
        context.try_shutdown()


@pytest.mark.parametrize(
    ("node", "param", "message"),
    [
        ("mapping_node", "tsdf.voxel_size:=abc", "parameter tsdf.voxel_size='abc': expected a number > 0"),
        ("mapping_node", "tsdf.voxel_size:=0.0",
         "mapping_node: parameter tsdf.voxel_size=0.0: expected a number > 0"),
        ("mapping_node", "tsdf.block_resolution:=1",
         "mapping_node: parameter tsdf.block_resolution=1: expected an integer >= 2 and <= 16"),
        ("keyframe_node", "mount.camera_height:=true", "mount.camera_height=True: expected a number"),
        ("keyframe_node", "sync_tolerance_ms:=-1.0", "sync_tolerance_ms=-1.0: expected a number >= 0"),
        ("depth_node", "backend:=pydnet", "backend='pydnet': expected one of ['sgbm', 'onnx', 'ground_tr"),
    ],
)
def test_bad_parameter_stops_a_node_with_exit_2_and_one_line(node: str, param: str, message: str) -> None:
    result = subprocess.run(
        [sys.executable, "-m", f"osiris_ros.nodes.{node}", "--ros-args", "-p", param],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_wrong_farm_dir_is_a_startup_error(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "osiris_ros.nodes.segmentation_node", "--ros-args",
         "-p", "backend:=ground_truth", "-p", f"farm_dir:={tmp_path / 'nowhere'}"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "farm_dir=" in result.stderr and "expected the farm model directory" in result.stderr
