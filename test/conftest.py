"""Test session set-up: a private DDS domain on loopback, and fixtures for real rclpy over DDS.

Every test process and every node it spawns gets the same private ``ROS_DOMAIN_ID`` (derived from
the pytest process id, so concurrent sessions on one machine do not talk to each other),
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (no multicast on the network), the loopback Fast DDS
profile of ``config/`` and ``ROS_LOG_DIR`` inside ``build/``.
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEST_DATA = ROOT / "test" / "data"

os.environ["ROS_DOMAIN_ID"] = str(random.Random(os.getpid()).randint(1, 200))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(ROOT / "config" / "fastdds_localhost.xml")
os.environ["ROS_LOG_DIR"] = str(ROOT / "build" / "ros_log")
os.environ["PYTHONUNBUFFERED"] = "1"
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
)


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The small real data the tests read: ``test/data/<source>/`` (each with SOURCE.txt, licence)."""
    if not TEST_DATA.is_dir():
        pytest.fail(f"real test data not found at {TEST_DATA}")
    return TEST_DATA


@pytest.fixture
def ros_context() -> Iterator[object]:
    """An initialised rclpy Context for the test process, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


@pytest.fixture
def spawn_node(tmp_path: Path) -> Iterator[object]:
    """Factory: ``spawn_node(module, args)`` runs ``python -m module args`` in its own process.

    Returns an ``osiris_ros.launching.NodeProcess`` (a Popen with ``log_path`` and ``log()``).
    Processes are stopped with SIGINT at teardown (then killed after 10 s).
    """
    from osiris_ros.launching import NodeGroup

    with NodeGroup(tmp_path, cwd=ROOT) as group:
        yield group.start
