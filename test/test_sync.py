"""Exact-time join by header stamp."""

from __future__ import annotations

import pytest

from osiris_ros.sync import ExactTimeJoin


def test_join_completes_on_the_last_stream_of_a_stamp() -> None:
    join = ExactTimeJoin(["depth", "semantics", "pose"])
    assert join.add("depth", 10, "d10") is None
    assert join.add("semantics", 20, "s20") is None
    assert join.add("semantics", 10, "s10") is None
    assert join.add("pose", 10, "p10") == {"depth": "d10", "semantics": "s10", "pose": "p10"}
    assert join.pending == 1


def test_stale_stamps_are_dropped_oldest_first() -> None:
    join = ExactTimeJoin(["image", "depth"], max_pending=2)
    for stamp in (1, 2, 3):
        assert join.add("image", stamp, stamp) is None
    assert join.dropped == 1 and join.pending == 2
    assert join.add("depth", 1, "late") is None  # stamp 1 was dropped: it starts a new group
    assert join.add("depth", 3, "d3") == {"image": 3, "depth": "d3"}
    with pytest.raises(KeyError, match="unknown stream"):
        join.add("lidar", 1, None)
