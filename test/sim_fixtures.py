"""Pytest fixtures for the synthetic farm (import into conftest.py: `from sim_fixtures import small_farm`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from osiris_ros.sim.dataset import FarmRun, make_farm_bag

DEMO_PROFILE = Path(__file__).resolve().parents[1] / "config" / "farms" / "demo.yaml"
SMALL_FARM_SECONDS = 3.0


@pytest.fixture(scope="session")
def small_farm(tmp_path_factory) -> FarmRun:
    """A short (3 s, 45 frames) demo-profile run: VGA, CompressedImage jpeg, mcap.

    Returns a FarmRun with .root, .bag (rosbag2 dir), .ground_truth (json path), .farm_dir, .manifest.
    """
    # a fixed directory of the session: test modules that import this fixture each get their own
    # session fixture instance, and make_farm_bag reuses the complete run instead of regenerating
    out = tmp_path_factory.getbasetemp() / "small_farm"
    return make_farm_bag(
        DEMO_PROFILE,
        out,
        compressed=True,
        storage="mcap",
        resolution="vga",
        duration=SMALL_FARM_SECONDS,
        log=lambda *_: None,
    )
