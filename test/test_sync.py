"""The one stamp joiner (osiris_ros/sync.py): exact and tolerant joins, hold, bounded wait, order."""

from __future__ import annotations

import pytest

from osiris_ros.sync import StampJoiner

S = 1_000_000_000


def test_join_completes_on_the_last_part_of_a_stamp() -> None:
    j = StampJoiner(["depth", "semantics", "pose"])
    assert j.add("depth", 10, "d10", 0) is None
    assert j.add("semantics", 20, "s20", 0) is None
    assert j.add("semantics", 10, "s10", 0) is None
    assert j.pop(0).released == []
    assert j.add("pose", 10, "p10", 0) is None
    out = j.pop(0)
    assert [(r.stamp_ns, r.items, r.missing) for r in out.released] == [
        (10, {"depth": "d10", "semantics": "s10", "pose": "p10"}, ())
    ]
    assert j.pending_stamps == [20]
    with pytest.raises(KeyError, match="unknown part"):
        j.add("lidar", 1, None, 0)


def test_keyframe_before_its_camera_info_is_held_not_dropped() -> None:
    j = StampJoiner(["pose"], timeout_ns=30 * S)
    for stamp in (1, 2, 3):
        j.add("pose", stamp, stamp, now_ns=0)
    assert j.pop(now_ns=S, hold=True).released == [] and len(j) == 3  # no CameraInfo yet
    assert [r.stamp_ns for r in j.pop(now_ns=2 * S).released] == [1, 2, 3]  # it came: all three
    j.add("pose", 4, 4, now_ns=0)
    out = j.pop(now_ns=31 * S, hold=True)  # CameraInfo never came: bounded wait, reported
    assert out.released == [] and [(e.stamp_ns, e.missing) for e in out.expired] == [(4, ())]


def test_a_part_that_never_comes_expires_once_its_stream_moved_past_or_after_the_timeout() -> None:
    j = StampJoiner(["depth", "semantics"], timeout_ns=10 * S)
    j.add("depth", 1, "d1", 0)
    j.add("depth", 2, "d2", 0)
    j.add("semantics", 2, "s2", 0)  # semantics went past 1: stamp 1 will never complete
    out = j.pop(0)
    assert [(e.stamp_ns, e.missing) for e in out.expired] == [(1, ("semantics",))]
    assert [r.stamp_ns for r in out.released] == [2]
    j.add("depth", 3, "d3", 0)  # semantics stopped altogether: the timeout ends the wait
    assert j.pop(9 * S).expired == []
    assert [(e.stamp_ns, e.missing) for e in j.pop(10 * S).expired] == [(3, ("semantics",))]


def test_partial_joins_are_released_in_stamp_order() -> None:
    j = StampJoiner(["places", "objects"], timeout_ns=100, partial=True)
    j.add("objects", 10, "o10", 0)
    j.add("objects", 20, "o20", 5)
    j.add("places", 20, "p20", 6)
    out = j.pop(50)  # places moved past 10: 10 goes without places, then the complete 20
    assert [(r.stamp_ns, r.missing) for r in out.released] == [(10, ("places",)), (20, ())]
    j.add("objects", 30, "o30", 110)
    assert j.pop(150).released == []
    assert [(r.stamp_ns, r.missing) for r in j.pop(210).released] == [(30, ("places",))]
    immediate = StampJoiner(["places", "objects"], timeout_ns=0, partial=True)
    immediate.add("objects", 10, "o10", 0)
    assert [r.stamp_ns for r in immediate.pop(0).released] == [10]


def test_repeated_and_backward_stamps_are_refused() -> None:
    j = StampJoiner(["places", "objects"], partial=True, timeout_ns=0)
    assert j.add("objects", 20, "a", 0) is None
    assert "repeated" in j.add("objects", 20, "b", 0)
    j.pop(0)
    assert "not after the last released" in j.add("objects", 20, "c", 0)
    assert "going backwards" in j.add("places", 10, "p", 0)
    assert j.refused == 3 and len(j) == 0


def test_stereo_pairs_within_tolerance_keyed_by_the_left_stamp() -> None:
    j = StampJoiner(("left", "right"), tolerance_ns=2_000_000, timeout_ns=S)
    j.add("left", 100_000_000, "L1", 0)
    j.add("left", 166_000_000, "L2", 0)
    j.add("right", 166_500_000, "R2", 0)  # L1 can never pair any more
    out = j.pop(0)
    assert [e.stamp_ns for e in out.expired] == [100_000_000]
    assert [(r.stamp_ns, r.items) for r in out.released] == [(166_000_000, {"left": "L2", "right": "R2"})]
    j.add("right", 233_000_000, "R3", 0)
    j.add("left", 240_000_000, "L4", 0)  # 7 ms apart: not a pair
    j.add("right", 240_000_000, "R4", 0)
    out = j.pop(0)
    assert [(r.stamp_ns, r.items) for r in out.released] == [(240_000_000, {"left": "L4", "right": "R4"})]
    assert sorted(e.stamp_ns for e in out.expired) == [233_000_000]
