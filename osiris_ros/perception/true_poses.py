"""The simulator's true camera poses by stamp, for the ``ground_truth`` perception backends.

A perfect depth network or segmenter describes the scene of its own image, so the truth is rendered
where the camera really was (``perception/sim_truth.py``); depth_node and segmentation_node keep the
simulator's ``/ground_truth/odom`` here (numpy only: the renderer, which loads open3d, is imported
by the backends that use it).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np


class TruePoses:
    """The simulator's true base poses by stamp, as the camera pose of each stamp.

    ``T_base_camera``: the left optical frame in the base frame; ``source``: where the poses come
    from (the topic), named by the error of a missing one. Holds the ``keep`` latest stamps (a
    minute of a 15 Hz camera by default: keyframes reach a stage well within that)."""

    def __init__(self, T_base_camera: np.ndarray, source: str, keep: int = 900) -> None:  # noqa: N803
        if keep < 1:
            raise ValueError(f"keep must be >= 1 stamp, got {keep}")
        self._T_base_camera = np.asarray(T_base_camera, dtype=np.float64)
        self.source = source
        self._keep = keep
        self._poses: OrderedDict[int, np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> None:  # noqa: N803
        self._poses[int(stamp_ns)] = np.asarray(T_odom_base, dtype=np.float64)
        self._poses.move_to_end(int(stamp_ns))
        while len(self._poses) > self._keep:
            self._poses.popitem(last=False)

    def camera_at(self, stamp_ns: int) -> np.ndarray:
        """4x4 true left optical frame in odom at ``stamp_ns`` (ValueError naming the source when it
        gave none at that stamp)."""
        pose = self._poses.get(int(stamp_ns))
        if pose is None:
            span = (f"it holds {min(self._poses)}..{max(self._poses)}" if self._poses
                    else "nothing came on it yet")
            raise ValueError(f"{self.source}: no true pose at the keyframe stamp {stamp_ns} ns ({span}); the "
                             "ground_truth backend renders where the camera really was")
        return pose @ self._T_base_camera
