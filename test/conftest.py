"""Test session set-up: a private DDS domain on loopback, and fixtures for real rclpy over DDS.

Every test process and every node it spawns gets the same private ``ROS_DOMAIN_ID`` (derived from
the pytest process id, so concurrent sessions on one machine do not talk to each other),
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (no multicast on the network), the loopback Fast DDS
profile of ``config/`` and ``ROS_LOG_DIR`` inside ``build/``.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"

os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(1, 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(ROOT / "config" / "fastdds_localhost.xml")
os.environ["ROS_LOG_DIR"] = str(ROOT / "build" / "ros_log")
os.environ["PYTHONUNBUFFERED"] = "1"
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The read-only real data of ``../shared/data``."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"real test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def ros_context() -> Iterator[object]:
    """An initialised rclpy Context for the test process, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


class NodeProcess(subprocess.Popen):
    """A node running in its own process; ``log_path`` holds its stdout and stderr."""

    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@pytest.fixture
def spawn_node(tmp_path: Path) -> Iterator[object]:
    """Factory: ``spawn_node(module, args)`` runs ``python -m module args`` in its own process.

    Processes are stopped with SIGINT at teardown (then killed after 10 s).
    """
    procs: list[NodeProcess] = []

    def spawn(module: str, args: list[str] | None = None) -> NodeProcess:
        log_path = tmp_path / f"{module.rsplit('.', 1)[-1]}_{len(procs)}.log"
        log = log_path.open("w")
        proc = NodeProcess(
            [sys.executable, "-m", module, *(args or [])],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            env=os.environ.copy(),
        )
        log.close()
        proc.log_path = log_path
        procs.append(proc)
        return proc

    yield spawn
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
