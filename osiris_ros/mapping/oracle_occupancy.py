"""Labelled occupancy accumulated from exact depth + semantics: the surface voxels a perfect TSDF
would hold, to evaluate layer 2 (ESDF, GVD, path graph) on a simulated run apart from layer 1.

Each keyframe's depth and class images are back-projected (``perception/ground_truth.py``) into a
hashed voxel map with per-class votes (the majority class is a voxel's label). ``window`` cuts the
robot-centred active window out of it as an :class:`~osiris_ros.mapping.esdf.OccupancyWindow`;
a column counts as observed where any of its voxels was hit (the ground of a lane is).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from osiris_ros.mapping.esdf import OccupancyWindow
from osiris_ros.perception.ground_truth import backproject, voxel_keys

_BITS = 21  # voxel_keys packs the three cell indices (offset by 2^20) in 21 bits each
_OFFSET = 1 << (_BITS - 1)
_CLASSES = 16  # class ids above are counted as unknown (0)


def _cells(keys: np.ndarray) -> np.ndarray:
    """Cell indices (N, 3) of ``voxel_keys`` keys; cell i spans [i, i + 1) voxels."""
    mask = (1 << _BITS) - 1
    return np.column_stack([(keys >> 2 * _BITS) & mask, (keys >> _BITS) & mask, keys & mask]) - _OFFSET


class OracleOccupancy:
    """Hashed voxels with class votes, from back-projected exact depth."""

    def __init__(self, voxel_size: float = 0.1, max_depth: float = 10.0, stride: int = 2) -> None:
        self.voxel_size = float(voxel_size)
        self.max_depth = float(max_depth)
        self.stride = int(stride)
        self.keys = np.zeros(0, dtype=np.int64)
        self.votes = np.zeros((0, _CLASSES), dtype=np.uint32)

    def integrate(self, depth: np.ndarray, labels: np.ndarray, camera: Any, T_odom_cam: np.ndarray) -> None:  # noqa: N803
        points, point_labels = backproject(depth, labels, camera, T_odom_cam, self.stride, self.max_depth)
        if not len(points):
            return
        keys = voxel_keys(points, self.voxel_size)
        all_keys = np.concatenate([self.keys, keys])
        uniq, inv = np.unique(all_keys, return_inverse=True)
        votes = np.zeros((len(uniq), _CLASSES), dtype=np.uint32)
        votes[inv[: len(self.keys)]] = self.votes
        lab = point_labels.astype(np.int64)
        np.add.at(votes, (inv[len(self.keys):], np.where(lab < _CLASSES, lab, 0)), 1)
        self.keys, self.votes = uniq, votes

    def window(self, robot_position: np.ndarray, radius: float, below: float = 2.0,
               above: float = 2.5) -> OccupancyWindow:
        """The square window of half-size ``radius`` [m] around the robot, from ``below`` under to
        ``above`` over the camera."""
        vs = self.voxel_size
        p = np.asarray(robot_position, dtype=np.float64)
        lo = np.floor((p - [radius, radius, below]) / vs).astype(np.int64)
        hi = np.floor((p + [radius, radius, above]) / vs).astype(np.int64)
        shape = tuple(int(v) for v in hi - lo + 1)
        occ = np.zeros(shape, dtype=bool)
        lab = np.zeros(shape, dtype=np.uint8)
        if len(self.keys):
            ijk = _cells(self.keys)
            sel = np.all((ijk >= lo) & (ijk <= hi), axis=1)
            idx = ijk[sel] - lo
            occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
            lab[idx[:, 0], idx[:, 1], idx[:, 2]] = np.argmax(self.votes[sel], axis=1).astype(np.uint8)
        observed = np.broadcast_to(occ.any(axis=2, keepdims=True), shape)
        return OccupancyWindow((lo + 0.5) * vs, vs, occ, np.ascontiguousarray(observed), lab, p)
