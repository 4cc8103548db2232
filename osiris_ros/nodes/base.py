"""What every Osiris node shares: parameter declaration, a stop request, a shutdown hook, main().

Nodes stay thin (DESIGN.md): they subclass :class:`OsirisNode`, declare their parameters with
:meth:`OsirisNode.param`, convert messages with ``msg_adapters`` and call a ROS-free stage object.
:func:`run_node` is the body of every node's ``main()``: it spins the node until SIGINT/SIGTERM
(rclpy's own signal handlers, installed by ``rclpy.init``), the end of the node's work
(:meth:`OsirisNode.request_stop`) or an error, then calls :meth:`OsirisNode.on_shutdown` exactly once
so that a node can save what it has built (e.g. the scene graph) before the process exits.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter


class OsirisNode(Node):
    """An rclpy node with Osiris conventions (parameters from ``config/osiris.yaml``)."""

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self._stop_requested = False
        self.exit_code = 0

    def param(self, name: str, default: Any, description: str = "") -> Any:
        """Declare ``name`` with ``default`` and return its value (params file or ``-p`` override).

        An empty list cannot tell rclpy its element type, so it is declared as a string array.
        """
        descriptor = ParameterDescriptor(description=description)
        if isinstance(default, list | tuple) and not default:
            declared = self.declare_parameter(name, Parameter.Type.STRING_ARRAY, descriptor)
            return list(declared.value) if declared.type_ != Parameter.Type.NOT_SET else []
        value = self.declare_parameter(name, default, descriptor).value
        return list(value) if isinstance(value, list | tuple) else value

    def request_stop(self, exit_code: int = 0) -> None:
        """Ask :func:`run_node` to leave its spin loop (e.g. at the end of a bag)."""
        self._stop_requested = True
        self.exit_code = exit_code

    @property
    def stop_requested(self) -> bool:
        return self._stop_requested

    def on_shutdown(self) -> None:
        """Called once when the node stops, before it is destroyed; override to save state."""


def _help_requested(argv: Sequence[str]) -> bool:
    user_args = list(argv[1:])
    if "--ros-args" in user_args:
        user_args = user_args[: user_args.index("--ros-args")]
    return "-h" in user_args or "--help" in user_args


def run_node(node_cls: type[OsirisNode], args: Sequence[str] | None = None) -> None:
    """Create ``node_cls``, spin it until it is told to stop, shut it down cleanly, exit.

    ``--help`` prints the node module's docstring (its topics and parameters) and exits.
    """
    run_nodes([node_cls], args)


def run_nodes(node_classes: Sequence[type[OsirisNode]], args: Sequence[str] | None = None) -> None:
    """Run several nodes composed in one process on one executor (see ``composed.py``).

    Spins until SIGINT/SIGTERM or until any node requests a stop; every node's
    :meth:`OsirisNode.on_shutdown` is called once, even if another one fails.
    """
    argv = list(sys.argv if args is None else args)
    if _help_requested(argv):
        for cls in node_classes:
            module = sys.modules.get(cls.__module__)
            print((module.__doc__ if module else None) or cls.__doc__ or cls.__name__)
        return
    rclpy.init(args=argv)
    nodes: list[OsirisNode] = []
    executor = SingleThreadedExecutor()
    exit_code = 0
    try:
        for cls in node_classes:
            nodes.append(cls())
            executor.add_node(nodes[-1])
            nodes[-1].get_logger().info("ready")
        while rclpy.ok() and not any(n.stop_requested for n in nodes):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # a bad parameter or input file at start: say which, no traceback
        print(f"cannot start: {exc}", file=sys.stderr)
        exit_code = 2
    finally:
        for node in nodes:
            _shutdown(node, executor)
        executor.shutdown()
        rclpy.try_shutdown()
    exit_code = max([exit_code, *(n.exit_code for n in nodes)])
    if exit_code:
        sys.exit(exit_code)


def _shutdown(node: OsirisNode, executor: SingleThreadedExecutor) -> None:
    if rclpy.ok():
        node.get_logger().info("shutting down")
    else:  # a signal shut the context down: rosout is gone, stderr is not
        print(f"[{node.get_name()}] shutting down on signal", file=sys.stderr)
    try:
        node.on_shutdown()
    finally:
        executor.remove_node(node)
        node.destroy_node()
