"""What every Osiris node shares: parameter declaration, one input guard, a stop request, main().

Nodes stay thin: they subclass :class:`OsirisNode`, declare their parameters from the stages'
config dataclasses with :meth:`OsirisNode.declare_config` (meaning and limits come from
``osiris_ros/settings.py`` metadata), convert messages with ``msg_adapters`` and call a ROS-free
stage object. A parameter of the wrong type or out of range stops the node at start with one line
naming it and what was expected (exit status 2).

Every subscription, timer and service callback runs under one guard (:meth:`OsirisNode.guarded`):
an exception while handling a message is logged once per kind (topic, what was wrong, what was
expected), the message is skipped and the node keeps running; later ones of the same kind are
counted (:attr:`OsirisNode.skipped`). While the process shuts down (a signal invalidated the
context), a failed publish is not an error.
:func:`run_node` is the body of every node's ``main()``: it spins the node until SIGINT/SIGTERM
(rclpy's own signal handlers, installed by ``rclpy.init``), the end of the node's work
(:meth:`OsirisNode.request_stop`) or an error, then calls :meth:`OsirisNode.on_shutdown` exactly once
so that a node can save what it has built (e.g. the scene graph) before the process exits.
"""

from __future__ import annotations

import array
import os
import re
import sys
import threading
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import String

from osiris_ros import settings
from osiris_ros.nodes.executors import executor_kind, make_executor
from osiris_ros.nodes.qos import LATCHED_QOS
from osiris_ros.nodes.topics import DEFAULTS
from osiris_ros.settings import SettingError

C = TypeVar("C")
INT_MAX = 2**63 - 1
ROS_TYPES = {
    "bool": Parameter.Type.BOOL,
    "int": Parameter.Type.INTEGER,
    "float": Parameter.Type.DOUBLE,
    "str": Parameter.Type.STRING,
    "bool[]": Parameter.Type.BOOL_ARRAY,
    "int[]": Parameter.Type.INTEGER_ARRAY,
    "float[]": Parameter.Type.DOUBLE_ARRAY,
    "str[]": Parameter.Type.STRING_ARRAY,
}


SKIPPED_LINE = "inputs skipped after an error:"  # the shutdown line that counts them


class StartupError(ValueError):
    """A node cannot start (bad parameter, missing input file): one line, exit status 2."""


def descriptor_of(p: settings.Parameter) -> ParameterDescriptor:
    """The ROS ParameterDescriptor of one config parameter: description, range, read_only."""
    spec = p.setting
    d = ParameterDescriptor(
        name=p.name,
        type=ROS_TYPES[p.kind].value,
        description=spec.description,
        additional_constraints=f"expected {spec.expected(p.kind)}",
        read_only=spec.read_only,
    )
    if p.kind == "int" and (spec.lo is not None or spec.hi is not None):
        lo = -INT_MAX - 1 if spec.lo is None else int(spec.lo) + int(spec.lo_open)
        hi = INT_MAX if spec.hi is None else int(spec.hi) - int(spec.hi_open)
        d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
    elif p.kind == "float" and (spec.lo is not None or spec.hi is not None):
        lo = -float("inf") if spec.lo is None else float(spec.lo)
        hi = float("inf") if spec.hi is None else float(spec.hi)
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


class OsirisNode(Node):
    """An rclpy node with Osiris conventions (parameters from ``config/osiris.yaml``).

    ``CONFIGS``: the ``(config dataclass, prefix)`` pairs the node passes to :meth:`declare_config`,
    from which ``config/osiris.yaml`` is generated (``osiris_ros/nodes/params_file.py``).
    """

    CONFIGS: tuple[tuple[type, str], ...] = ()
    ANNOUNCE_READY = True  # publish the node's name on osiris/ready once loaded and connected

    def __init__(self, name: str, **kwargs: Any) -> None:
        self._stop_requested = False
        self.exit_code = 0
        self.skipped: Counter[tuple[str, str, str]] = Counter()  # (where, exception, what) -> skipped
        self.dropped: Counter[tuple[str, str, str]] = Counter()  # the same, for inputs never complete
        self._starving: dict[str, int] = {}  # watched input topic -> keyframes since its last message
        self._starved: set[str] = set()
        self._starve_after = 0
        super().__init__(name, **kwargs)  # (rclpy may create subscriptions already, e.g. /clock)

    # ---------------------------------------------------------------- parameters
    def declare_config(self, config_cls: type[C], prefix: str = "") -> C:
        """Declare every field of the config dataclass as a parameter ``<prefix><field>``; return it.

        Each parameter gets a ParameterDescriptor from its :func:`osiris_ros.settings.setting`
        (description, IntegerRange/FloatingPointRange, read_only), its value from the params file
        or ``-p`` (else the dataclass default), and is type-checked and range-checked; a bad one
        raises :class:`StartupError` naming the parameter and what was expected.
        """
        values: dict[str, Any] = {}
        for p in settings.parameters(config_cls, prefix):
            override = self._parameter_overrides.get(p.name)
            unset = override is None or override.type_ == Parameter.Type.NOT_SET  # e.g. `[]` in a params file
            raw = p.default if unset else override.value
            if isinstance(raw, array.array | tuple):
                raw = list(raw)
            try:
                value = settings.convert(p.name, raw, p.kind, p.hint, p.setting)
            except SettingError as exc:
                raise StartupError(f"{self.get_name()}: {exc}") from None
            plain = settings.to_plain(value, p.kind)
            descriptor = descriptor_of(p)
            if p.kind.endswith("[]") and not plain:  # rclpy cannot infer an empty list's type
                writable = ParameterDescriptor(description=descriptor.description, read_only=False)
                self.declare_parameter(p.name, ROS_TYPES[p.kind], writable, ignore_override=True)
                self.set_parameters([Parameter(p.name, ROS_TYPES[p.kind], [])])
                self.set_descriptor(p.name, descriptor)
            else:
                self.declare_parameter(p.name, plain, descriptor, ignore_override=True)
            values[p.name] = value
        try:
            return settings.build(config_cls, values, prefix)
        except SettingError as exc:
            raise StartupError(f"{self.get_name()}: {exc}") from None

    # ---------------------------------------------------------------- the input guard
    def guarded(
        self, where: str, callback: Callable, expected: str, fallback: Callable | None = None
    ) -> Callable:
        """``callback`` under the guard: an exception is logged once per kind and the input skipped.

        ``fallback(*args)`` gives the return value of a skipped call (a service's response).
        """

        def run(*args: Any) -> Any:
            try:
                return callback(*args)
            except ExternalShutdownException:
                raise
            except Exception as exc:  # noqa: BLE001 - the guard: one bad input never stops the node
                self.report_skipped(where, exc, expected)
                return fallback(*args) if fallback is not None else None

        return run

    def report_skipped(self, where: str, exc: BaseException, expected: str, dropped: bool = False) -> None:
        """Count one skipped input; log it the first time this kind of failure happens here.
        ``dropped``: not an error of this stage's work on it, a keyframe it never got whole (a part
        lost upstream or in a queue): counted apart, so a run's summary calls it lost, not failed."""
        if not self.context.ok():
            return  # shutting down on a signal: publishers are gone, nothing was wrong with the input
        kind = (where, type(exc).__name__, re.sub(r"\d{4,}", "#", str(exc))[:120])  # stamps, ids differ
        (self.dropped if dropped else self.skipped)[kind] += 1
        if dropped:
            if self.dropped[kind] == 1:
                self.get_logger().warning(f"{where}: {exc}; expected {expected}. Later ones are counted")
            return
        if self.skipped[kind] == 1:
            frames = traceback.extract_tb(exc.__traceback__)
            at = f" at {Path(frames[-1].filename).name}:{frames[-1].lineno}" if frames else ""
            self.get_logger().error(
                f"{where}: skipped ({type(exc).__name__}{at}: {exc}); expected {expected}. "
                "Later errors of this kind here are counted, not logged"
            )

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):  # noqa: ANN001, ANN201
        """``Node.create_subscription`` with ``callback`` under the input guard (and input watch)."""
        expected = f"a valid {getattr(msg_type, '__name__', msg_type)} message"
        guarded = self.guarded(topic, callback, expected)
        resolved = self.resolve_topic_name(topic)

        def on_message(msg: Any) -> None:
            if resolved in self._starving:
                self._starving[resolved] = 0
            guarded(msg)

        return super().create_subscription(msg_type, topic, on_message, qos_profile, **kwargs)

    # ---------------------------------------------------------------- starving stages
    def watch_inputs(self, inputs: Sequence[str], keyframe_topic: str, after: int) -> None:
        """Warn once per input topic that stays silent while ``after`` keyframes go by.

        Keyframes are counted on ``keyframe_topic`` (keyframe_node's keyframe pose), so a run with
        no semantics at all says which stage starved instead of ending silently with an empty graph.
        The warning starts with ``starved:``.
        """
        if after <= 0:
            return
        self._starve_after = after
        for topic in inputs:
            self._starving[self.resolve_topic_name(topic)] = 0
        from geometry_msgs.msg import PoseStamped

        from osiris_ros.nodes.qos import reliable_qos

        super().create_subscription(PoseStamped, keyframe_topic, self._on_keyframe_heartbeat, reliable_qos())

    def _on_keyframe_heartbeat(self, _msg: Any) -> None:
        for topic in self._starving:
            self._starving[topic] += 1
            if self._starving[topic] == self._starve_after and topic not in self._starved:
                self._starved.add(topic)
                self.get_logger().warning(
                    f"starved: no message on {topic} for {self._starve_after} keyframes "
                    "(is the stage that publishes it running, and are its own inputs arriving?)"
                )

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):  # noqa: ANN001, ANN201
        """``Node.create_timer`` with ``callback`` under the guard."""
        name = getattr(callback, "__name__", "timer")
        return super().create_timer(
            timer_period_sec, self.guarded(f"timer {name}", callback, "no error"), *args, **kwargs
        )

    def create_service(self, srv_type, srv_name, callback, **kwargs):  # noqa: ANN001, ANN201
        """``Node.create_service`` with ``callback`` under the guard (a failed call answers empty)."""
        guarded = self.guarded(f"service {srv_name}", callback, "no error", fallback=lambda _req, resp: resp)
        return super().create_service(srv_type, srv_name, guarded, **kwargs)

    # ---------------------------------------------------------------- readiness handshake
    def start_ready_announcement(self) -> None:
        """Publish this node's name on the latched ``osiris/ready`` once every input is connected.

        Called by :func:`run_nodes` after the node is constructed (its stage loaded); the name is
        published when each of its subscriptions has matched a publisher, so that a lock-step
        bag player waiting for it (``wait_for_nodes``) knows the node will receive the first frame.
        """
        self._ready_pub = self.create_publisher(String, DEFAULTS["ready"], LATCHED_QOS)
        self._ready_since = self.get_clock().now()
        self._ready_timer = self.create_timer(0.05, self._announce_when_connected)
        self._ready_waiting_logged = False

    def unconnected_inputs(self) -> list[str]:
        """Topics this node subscribes to that no publisher serves yet."""
        ignore = {"/clock", "/parameter_events"}
        subs = [s for s in self.subscriptions if s.topic_name not in ignore]
        return sorted({s.topic_name for s in subs if not s.get_publisher_count()})

    def _announce_when_connected(self) -> None:
        missing = self.unconnected_inputs()
        if missing:
            waited = (self.get_clock().now() - self._ready_since).nanoseconds * 1e-9
            if waited > 5.0 and not self._ready_waiting_logged:
                self.get_logger().info(f"not ready yet: no publisher on {missing}")
                self._ready_waiting_logged = True
            return
        self._ready_timer.cancel()
        # logged first, so that whoever hears the announcement can already read why it was made
        self.get_logger().info("ready: stage loaded, every input connected (announced on osiris/ready)")
        self._ready_pub.publish(String(data=self.get_name()))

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
    """Run several nodes composed in one process (see ``composed.py``).

    One node spins in the main thread; several spin each on an executor of its own in a thread
    of its own (named after the node), so that a node busy with one keyframe does not hold up the
    others (OpenCV, numpy, onnxruntime and open3d release the GIL while they compute) and each node's
    callbacks stay serialised, as in a process of its own. Spins until SIGINT/SIGTERM or until any
    node requests a stop;
    every node's :meth:`OsirisNode.on_shutdown` is called once, even if another one fails; then the
    process ends with the exit status (:func:`_exit`).
    """
    argv = list(sys.argv if args is None else args)
    if _help_requested(argv):
        for cls in node_classes:
            module = sys.modules.get(cls.__module__)
            print((module.__doc__ if module else None) or cls.__doc__ or cls.__name__)
        return
    try:
        executor_kind()
    except ValueError as exc:
        print(exc, file=sys.stderr, flush=True)
        sys.exit(2)
    rclpy.init(args=argv)
    nodes: list[OsirisNode] = []
    executors: list[Executor] = []
    exit_code = 0
    try:
        for cls in node_classes:
            try:
                nodes.append(cls())
            except (ValueError, OSError) as exc:  # a bad parameter or input file: say which, no traceback
                name = cls.__module__.rpartition(".")[2]
                text = str(exc) if isinstance(exc, StartupError) else f"{name}: cannot start: {exc}"
                print(text, file=sys.stderr, flush=True)
                exit_code = 2
                break
            executors.append(make_executor())
            executors[-1].add_node(nodes[-1])
            nodes[-1].get_logger().info("ready")
            if nodes[-1].ANNOUNCE_READY:
                nodes[-1].start_ready_announcement()
        if not exit_code and len(nodes) == 1:
            while rclpy.ok() and not nodes[0].stop_requested:
                executors[0].spin_once(timeout_sec=0.1)
        elif not exit_code:
            exit_code = _spin_threads(nodes, executors)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # a run-time error outside every guard (a bug): say so, with its traceback
        if not rclpy.ok():  # a signal shut the context down mid-spin (e.g. "wait set: context not valid")
            pass
        else:
            names = [n.get_name() for n in nodes]
            print(f"run-time error in {names}:\n{traceback.format_exc()}", file=sys.stderr)
            exit_code = 1
    finally:
        for node, executor in zip(nodes, executors, strict=False):
            _shutdown(node, executor)
        rclpy.try_shutdown()
    _exit(max([exit_code, *(n.exit_code for n in nodes)]))


def _exit(code: int) -> None:
    """End the process with ``code`` (stdout and stderr flushed) without running the destructors
    left: every node has been saved and destroyed and rclpy shut down, and what remains is the
    executors' teardown, where rclpy's EventsExecutor can abort ("Destroying callback manager with
    callbacks remaining": its callback manager still holds an rcl callback, the class of
    ros2/rclpy#1644). That turned a clean stop, its graph saved, into exit status -6 (scene_graph_node
    on SIGINT, twice in the clean-clone CI runs of sessions 13-16), although the executor is shut
    down before its node is destroyed."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _name_thread(name: str) -> None:
    """Give the calling thread ``name`` (its first 15 characters) as its OS name (Linux ``comm``:
    ``top -H``, ``ps -L`` and the benchmark's per-node CPU see it; threads it starts inherit it)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass


_PR_SET_NAME = 15


def _spin_threads(nodes: Sequence[OsirisNode], executors: Sequence[Executor]) -> int:
    """Spin each node on its executor in a thread of its own until a signal, a stop request or an
    error in one of them (then stop all); the exit code (1 after an error)."""
    stop, errors = threading.Event(), []

    def spin(node: OsirisNode, executor: Executor) -> None:
        _name_thread(node.get_name())
        try:
            while rclpy.ok() and not stop.is_set() and not node.stop_requested:
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        except Exception:  # noqa: BLE001 - a bug outside every guard: reported by the main thread
            if rclpy.ok():
                errors.append(f"run-time error in {node.get_name()}:\n{traceback.format_exc()}")
        finally:
            stop.set()

    threads = [threading.Thread(target=spin, args=(n, e), name=n.get_name(), daemon=True)
               for n, e in zip(nodes, executors, strict=True)]
    for t in threads:
        t.start()
    try:
        while not stop.wait(0.1) and rclpy.ok():
            pass
    finally:
        stop.set()
        for t in threads:
            t.join()
    for text in errors:
        print(text, file=sys.stderr)
    return 1 if errors else 0


def _shutdown(node: OsirisNode, executor: Executor) -> None:
    """Stop ``executor`` first, then save (``on_shutdown``) and destroy ``node``: the EventsExecutor
    sets an rcl callback on each of the node's subscriptions, timers and events, and clears them only in
    ``shutdown`` (``remove_node`` posts the update to its queue, which runs only while it spins), so
    destroying the node before the executor leaves them set on entities being destroyed. The usual
    order is spin, ``executor.shutdown()``, ``node.destroy_node()``."""
    executor.shutdown()
    if rclpy.ok():
        node.get_logger().info("shutting down")
    else:  # a signal shut the context down: rosout is gone, stderr is not
        print(f"[{node.get_name()}] shutting down on signal", file=sys.stderr)
    if node.skipped:  # one line the launcher counts (launching.skipped_inputs): failed, not lost
        kinds = "; ".join(f"{where}: {exc} x{n}" for (where, exc, _), n in node.skipped.most_common(3))
        print(f"[{node.get_name()}] {SKIPPED_LINE} {sum(node.skipped.values())} ({kinds})", flush=True)
    if node.dropped:
        print(f"[{node.get_name()}] keyframes dropped incomplete: {sum(node.dropped.values())}", flush=True)
    try:
        node.on_shutdown()
    except Exception:  # noqa: BLE001 - one node's failed save must not keep the others from theirs
        print(f"[{node.get_name()}] shutdown failed:\n{traceback.format_exc()}", file=sys.stderr)
        node.exit_code = max(node.exit_code, 1)
    finally:
        node.destroy_node()
