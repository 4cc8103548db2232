"""The simulator's true camera poses by stamp (the ground_truth backends render there)."""

from __future__ import annotations

import numpy as np
import pytest

from osiris_ros.perception.true_poses import TruePoses


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_camera_at_a_stamp_is_the_base_pose_times_the_rig():
    rig = np.eye(4)
    rig[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical frame: z forward
    rig[2, 3] = 0.8
    poses = TruePoses(rig, "gt")
    poses.add(100, _pose(1.0))
    poses.add(200, _pose(2.0))
    np.testing.assert_allclose(poses.camera_at(200), _pose(2.0) @ rig)
    np.testing.assert_allclose(poses.camera_at(100)[:3, 3], [1.0, 0.0, 0.8])


def test_only_the_latest_stamps_are_kept_and_a_missing_one_names_the_topic():
    poses = TruePoses(np.eye(4), "gt/odom", keep=2)
    with pytest.raises(ValueError, match="gt/odom: no true pose at the keyframe stamp 5 ns .nothing came"):
        poses.camera_at(5)
    for stamp in (10, 20, 30):
        poses.add(stamp, _pose(stamp))
    assert len(poses) == 2
    with pytest.raises(ValueError, match=r"stamp 10 ns \(it holds 20\.\.30\)"):
        poses.camera_at(10)
    poses.add(20, _pose(-1.0))  # a repeated stamp replaces its pose and counts as the newest
    poses.add(40, _pose(40))
    np.testing.assert_allclose(poses.camera_at(20), _pose(-1.0))
    with pytest.raises(ValueError):
        poses.camera_at(30)
    with pytest.raises(ValueError, match="keep must be >= 1"):
        TruePoses(np.eye(4), "gt/odom", keep=0)
