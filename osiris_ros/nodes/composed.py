"""Run several Osiris nodes composed in one process (one executor thread per node).

    ros2 run osiris_ros composed keyframe_node clustering_node scene_graph_node [--stage-nice=N] \\
        --ros-args --params-file config/osiris.yaml

Each name is a node module of ``osiris_ros.nodes``; its parameters come from the same params file
as when it runs alone, under its own node name. Each node spins in a thread of its own
(``base.run_nodes``); ``--stage-nice=N`` lowers the CPU priority of the keyframe stages' threads by N
(every node but the per-frame ones of ``osiris_ros.pipeline``), as the launcher does for processes.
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
    stage_nice = 0
    for a in argv[1:ros_at]:
        if a.startswith("--stage-nice="):
            try:
                stage_nice = int(a.partition("=")[2])
            except ValueError:
                raise SystemExit(f"composed: {a}: expected --stage-nice=N with an integer N") from None
    from osiris_ros.pipeline import PIPELINE

    per_frame = {n.name for n in PIPELINE if n.per_frame}
    nice = [0 if n in per_frame else stage_nice for n in names]
    run_nodes([node_class(n) for n in names], [argv[0], *argv[ros_at:]], nice=nice)


if __name__ == "__main__":
    main()
