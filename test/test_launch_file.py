"""launch/osiris.launch.py and scripts/launch.py start the same processes with the same parameters.

`launch` / `launch_ros` are not installable here, so the launch file is checked by reading it (ast):
its nodes must come from ``osiris_ros.pipeline.processes`` with the package, executables, arguments
and params files given there, and its launch arguments must be ``pipeline.LAUNCH_ARGUMENTS``. The
launcher's command line must map to the same run options as the launch arguments, and every
parameter the pipeline sets must be one the node declares (``config/osiris.yaml``).
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
from pathlib import Path

import pytest
import yaml

from osiris_ros import pipeline

ROOT = Path(__file__).resolve().parents[1]

LAUNCH_FILE = ROOT / "launch" / "osiris.launch.py"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == name]


def _source(node: ast.AST) -> str:
    return ast.unparse(node)


def test_launch_file_builds_its_nodes_from_the_pipeline_description():
    tree = ast.parse(LAUNCH_FILE.read_text())
    nodes = _calls(tree, "Node")
    assert len(nodes) == 1, "one Node(...) per process spec, made in a loop over pipeline.processes()"
    kw = {k.arg: _source(k.value) for k in nodes[0].keywords}
    assert kw["package"] == "pipeline.PACKAGE"
    assert kw["executable"] == "spec.executable" and kw["name"] == "spec.name"
    assert kw["arguments"] == "list(spec.arguments)"
    assert kw["parameters"] == "files"
    assert kw["prefix"] == "spec.prefix"  # the keyframe stages' niceness
    loops = [n for n in ast.walk(tree) if isinstance(n, ast.For) and nodes[0] in ast.walk(n)]
    assert loops and _source(loops[0].iter) == "specs"
    assigns = {_source(a.targets[0]): _source(a.value) for a in ast.walk(tree) if isinstance(a, ast.Assign)}
    assert assigns["specs"] == "pipeline.processes(opts.composed, with_player=not live, remote=opts.remote)"
    assert assigns["opts"] == "pipeline.options_from_arguments(arguments)"
    assert assigns["files"].startswith("[str(f) for f in pipeline.params_files(opts,")
    declared = _calls(tree, "DeclareLaunchArgument")
    assert len(declared) == 1
    comp = [n for n in ast.walk(tree) if isinstance(n, ast.GeneratorExp) and declared[0] in ast.walk(n)]
    assert comp and _source(comp[0].generators[0].iter) == "pipeline.LAUNCH_ARGUMENTS.items()"
    kw = {k.arg: _source(k.value) for k in declared[0].keywords}
    assert kw["default_value"] == "pipeline.LAUNCH_DEFAULTS[name]"


def test_every_process_is_an_installed_executable_and_a_node_module():
    tree = ast.parse((ROOT / "setup.py").read_text())
    table = next(ast.literal_eval(n.value) for n in ast.walk(tree)
                 if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "NODES")
    for composed in (False, True):
        for spec in pipeline.processes(composed):
            assert table[spec.executable] == f"{spec.module}:main"
            assert callable(importlib.import_module(spec.module).main)
    composed = pipeline.processes(True)
    assert len(composed) == 2 and set(composed[0].arguments) == {n.name for n in pipeline.PIPELINE}
    separate = {s.name: s for s in pipeline.processes(False)}  # the camera path first, keyframe stages after
    assert separate["keyframe_node"].nice == separate["bag_player"].nice == 0
    assert {separate[n.name].nice for n in pipeline.PIPELINE[1:]} == {pipeline.STAGE_NICE}
    assert separate["depth_node"].prefix == f"nice -n {pipeline.STAGE_NICE}"
    for composed in (False, True):  # the bag plays last, in its own process (the camera driver)
        assert pipeline.processes(composed)[-1].name == "bag_player"
        assert pipeline.processes(composed, with_player=False)[-1].name != "bag_player"


def test_every_parameter_the_pipeline_sets_is_declared_by_its_node(tmp_path):
    def names(params: dict, prefix: str = "") -> set[str]:  # a params file's nested keys, as ROS names them
        return set().union(*(names(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k}
                             for k, v in params.items()))

    shipped = {k.split("/")[-1]: names(v["ros__parameters"])
               for k, v in yaml.safe_load((ROOT / "config" / "osiris.yaml").read_text()).items()}
    farm = tmp_path / "farm"
    farm.mkdir()
    for depth in pipeline.DEPTH_BACKENDS:
        for semantics in pipeline.SEMANTICS_BACKENDS:
            opts = pipeline.RunOptions(bag=str(tmp_path / "bag"), out=str(tmp_path / "out"), depth=depth,
                                       semantics=semantics, lockstep=True)
            for node, params in pipeline.overrides(opts).items():
                assert set(params) <= pipeline.declared(node), node
                assert set(params) <= shipped[node], f"{node}: config/osiris.yaml is not regenerated"


def test_lock_step_never_drops_a_slow_keyframe_and_real_time_keeps_the_nodes_default(tmp_path):
    bag, out = str(tmp_path / "bag"), str(tmp_path / "out")
    lock = pipeline.overrides(pipeline.RunOptions(bag=bag, out=out, lockstep=True))
    live = pipeline.overrides(pipeline.RunOptions(bag=bag, out=out, rate=1.0))
    waits = {node: p["keyframes.max_wait"] for node, p in lock.items() if "keyframes.max_wait" in p}
    joins = ("depth_node", "segmentation_node", "mapping_node")
    assert waits == dict.fromkeys(joins, pipeline.LOCKSTEP_MAX_WAIT_S)
    assert lock["scene_graph_node"]["join_timeout"] == pipeline.LOCKSTEP_MAX_WAIT_S
    assert not any("keyframes.max_wait" in p or "join_timeout" in p for p in live.values())


def test_launcher_command_line_and_launch_arguments_give_the_same_run(tmp_path):
    spec = importlib.util.spec_from_file_location("osiris_launch_script", ROOT / "scripts" / "launch.py")
    launcher = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launcher)
    (tmp_path / "farm").mkdir()
    bag, out = str(tmp_path / "bag"), str(tmp_path / "out")
    cases = [
        (["--lock-step"], {"lockstep": "true"}),
        (["--rate", "2", "--composed"], {"rate": "2", "composed": "true"}),
        (["--remote", "depth_node,segmentation_node"], {"remote": "depth_node, segmentation_node"}),
        (["--depth", "ground_truth", "--farm", str(tmp_path / "farm")],
         {"depth": "ground_truth", "farm_dir": str(tmp_path / "farm")}),
        (["--no-imu"], {"imu": "false"}),
    ]
    for cli, launch_args in cases:
        parser = argparse.ArgumentParser()
        launcher.add_arguments(parser)
        args = parser.parse_args(["--out", out, *cli])
        from_cli = launcher.options_from(args, bag)
        from_cli.composed = args.composed
        from_launch = pipeline.options_from_arguments({"bag": bag, "out": out, **launch_args})
        assert from_cli == from_launch, cli
        assert pipeline.params_document(from_cli) == pipeline.params_document(from_launch)
        imu = pipeline.overrides(from_cli)["keyframe_node"]["imu.enabled"]
        assert imu is ("--no-imu" not in cli), cli  # the IMU is read unless turned off
    assert set(pipeline.LAUNCH_ARGUMENTS) == set(pipeline.LAUNCH_DEFAULTS)


def test_bad_launch_arguments_say_which():
    with pytest.raises(ValueError, match="bag:=PATH"):
        pipeline.options_from_arguments({})
    with pytest.raises(ValueError, match="lockstep:='maybe'"):
        pipeline.options_from_arguments({"bag": "b", "lockstep": "maybe"})
    with pytest.raises(ValueError, match="depth backend 'x'"):
        pipeline.options_from_arguments({"bag": "b", "depth": "x"})
    with pytest.raises(ValueError, match="unknown launch arguments"):
        pipeline.options_from_arguments({"bag": "b", "speed": "2"})


def test_node_parameters_from_the_command_line_parse_as_yaml_and_bad_ones_say_which():
    extra = pipeline.parse_params(["keyframe_node:flow.track_frames:=true", "clustering_node:min_vertices:=9",
                                   "keyframe_node:topics.imu:=/imu/data"])
    assert extra == {"keyframe_node": {"flow.track_frames": True, "topics.imu": "/imu/data"},
                     "clustering_node": {"min_vertices": 9}}
    with pytest.raises(ValueError, match="'keyframe_node:flow.track_frames=true': expected NODE:NAME:=VALUE"):
        pipeline.parse_params(["keyframe_node:flow.track_frames=true"])
