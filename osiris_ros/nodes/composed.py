"""Run several Osiris nodes composed in one process (one executor thread per node).

    ros2 run osiris_ros composed keyframe_node clustering_node scene_graph_node \\
        --ros-args --params-file config/osiris.yaml

Each name is a node module of ``osiris_ros.nodes``; its parameters come from the same params file
as when it runs alone, under its own node name. Each node spins in a thread of its own
(``base.run_nodes``; OpenCV, numpy, onnxruntime and open3d release Python's GIL while they compute, so
the nodes' heavy parts overlap). The threads share one priority: a lowered one for the keyframe stages,
as the launcher gives their processes, would invert under the GIL (a preempted low-priority thread
holding it stalls keyframe_node), so a composed process has no per-stage niceness.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from osiris_ros.nodes.base import OsirisNode, run_nodes


def node_class(name: str) -> type[OsirisNode]:
    """The one :class:`OsirisNode` subclass defined in ``osiris_ros.nodes.<name>``."""
    try:
        module = importlib.import_module(f"osiris_ros.nodes.{name}")
    except ModuleNotFoundError as err:
        raise SystemExit(f"composed: no node module osiris_ros.nodes.{name} ({err})") from err
    classes = [
        v for v in vars(module).values()
        if isinstance(v, type) and issubclass(v, OsirisNode) and v.__module__ == module.__name__
    ]
    if len(classes) != 1:
        raise SystemExit(f"composed: osiris_ros.nodes.{name} defines {len(classes)} node classes, expected 1")
    return classes[0]


def main(args: Sequence[str] | None = None) -> None:
    argv = list(sys.argv if args is None else args)
    ros_at = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    names = [a for a in argv[1:ros_at] if not a.startswith("-")]
    if not names:
        print(__doc__)
        raise SystemExit(2)
    run_nodes([node_class(n) for n in names], [argv[0], *argv[ros_at:]])


if __name__ == "__main__":
    main()
