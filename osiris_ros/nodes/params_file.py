"""``config/osiris.yaml`` generated from the nodes' parameter declarations (their config dataclasses).

Every node class lists the config dataclasses it declares in ``CONFIGS`` (``(dataclass, prefix)``
pairs, the arguments of its ``declare_config`` calls); this module writes them as one ROS 2
params file, each parameter commented with its description and what is expected::

    python -m osiris_ros.nodes.params_file > config/osiris.yaml     # regenerate
    python -m osiris_ros.nodes.params_file --check config/osiris.yaml

``test/test_params.py`` checks that the shipped file is the generated one and that each running
node declares exactly these parameters.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import yaml

from osiris_ros import settings

NODES = (
    "keyframe_node",
    "depth_node",
    "segmentation_node",
    "mapping_node",
    "clustering_node",
    "scene_graph_node",
    "bag_player",
)

HEADER = """\
# Parameters of every Osiris node (ROS 2 params-file layout), GENERATED from the nodes' declarations
# (the stages' config dataclasses): regenerate with `python -m osiris_ros.nodes.params_file >
# config/osiris.yaml` instead of editing by hand. `<node> --help` describes each node.
#   ros2 run osiris_ros <node> --ros-args --params-file config/osiris.yaml
# `/**/<node>:` keys match the node under any namespace; topic names are relative (`-r __ns:=/husky1`
# moves the whole pipeline), and a stream has the same `topics.<stream>` name in every node.
# Frames and mounting: world `odom`, z up; `base_link` on the ground below the camera; the left
# optical frame is mount.camera_height above base_link, pitched down by mount.camera_pitch_deg.
# The farm profile (row spacing bounds, parallel tolerance, CORAL lambda/beta/neighbours, ...) is
# scene_graph_node's `farm` block; the plant cluster tolerance is clustering_node's.
"""


def node_parameters(node: str) -> list[settings.Parameter]:
    """The parameters ``osiris_ros.nodes.<node>`` declares, in declaration order."""
    from osiris_ros.nodes.composed import node_class

    cls = node_class(node)
    out: list[settings.Parameter] = []
    for config_cls, prefix in cls.CONFIGS:
        out.extend(settings.parameters(config_cls, prefix))
    return out


def _scalar(value: object) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10_000).strip().removesuffix("\n...").strip()


def _comment(p: settings.Parameter) -> str:
    text = p.setting.description
    expected = p.setting.expected(p.kind)
    if p.setting.lo is not None or p.setting.hi is not None or p.setting.choices is not None:
        text = f"{text} ({expected})" if text else expected
    return f"  # {text}" if text else ""


def render(nodes: tuple[str, ...] = NODES) -> str:
    lines = [HEADER]
    for node in nodes:
        lines.append(f"/**/{node}:")
        lines.append("  ros__parameters:")
        opened: list[str] = []
        for p in node_parameters(node):
            *groups, leaf = p.name.split(".")
            common = 0
            while common < min(len(groups), len(opened)) and groups[common] == opened[common]:
                common += 1
            opened = opened[:common]
            for g in groups[common:]:
                lines.append("    " + "  " * len(opened) + f"{g}:")
                opened.append(g)
            indent = "    " + "  " * len(opened)
            lines.append(f"{indent}{leaf}: {_scalar(p.default)}{_comment(p)}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--check", type=Path, help="exit 1 if this file differs from the generated one")
    args = parser.parse_args(argv)
    text = render()
    if args.check is not None:
        if args.check.read_text() != text:
            print(f"{args.check} is not the generated params file; regenerate it: "
                  f"python -m osiris_ros.nodes.params_file > {args.check}", file=sys.stderr)
            return 1
        return 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    importlib.invalidate_caches()
    sys.exit(main())
