"""A test-process rclpy node with its own executor: publishers/subscribers plus a bounded spin loop."""

from __future__ import annotations

import time


class TopicHarness:
    """Subclass and create publishers / subscriptions on ``self.node`` in ``__init__``."""

    def __init__(self, context, name: str) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            self.executor.spin_once(timeout_sec=0.05)
        return cond()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def ros_params(**params: object) -> list[str]:
    """``--ros-args -p name:=value ...`` for a node's command line (values as ROS parses them)."""
    args = ["--ros-args"]
    for name, value in params.items():
        args += ["-p", f"{name}:={value}"]
    return args
