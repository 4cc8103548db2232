"""Labelled occupancy accumulated from exact depth + semantics: the surface voxels a perfect TSDF
would hold, to evaluate layer 2 (ESDF, GVD, path graph) on a simulated run apart from layer 1.

Each keyframe's depth and class images are back-projected (``perception/ground_truth.py``) into a
hashed voxel map with per-class votes (the majority class is a voxel's label). ``window`` cuts the
robot-centred active window out of it as an :class:`~osiris_ros.mapping.esdf.OccupancyWindow`;
a column counts as observed where any of its voxels was hit (the ground of a lane is).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from osiris_ros.mapping.esdf import OccupancyWindow
from osiris_ros.mapping.places import PlacesConfig, PlacesPipeline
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


def keyframe_indices(T_odom_base: np.ndarray, distance: float) -> list[int]:  # noqa: N803
    """Indices of the trajectory samples every ``distance`` metres travelled."""
    p = np.asarray(T_odom_base)[:, :3, 3]
    out, travelled = [0], 0.0
    for k in range(1, len(p)):
        travelled += float(np.linalg.norm(p[k] - p[k - 1]))
        if travelled >= distance:
            out.append(k)
            travelled = 0.0
    return out


@dataclass
class OracleRun:
    """Layer 2 mapped along a simulated drive: the pipeline (its ``graph``), the trajectory's (x, y)
    up to the last keyframe, per-keyframe wall and CPU timings [ms] and places removed over the run."""

    places: PlacesPipeline
    trajectory_xy: np.ndarray
    keyframes: int
    times: dict[str, list[float]] = field(default_factory=dict)
    removed: int = 0
    window_shape: tuple[int, int, int] = (0, 0, 0)


def run_on_truth(farm_dir: str | Path, duration: float | None = None, keyframe_distance: float = 0.5,
                 voxel_size: float = 0.1, radius: float = 8.0,
                 config: PlacesConfig | None = None) -> OracleRun:
    """Render the farm's exact depth + semantics at keyframes along its planned drive (the first
    ``duration`` seconds), accumulate them into oracle occupancy and run layer 2 on each keyframe's
    window (what the mapping stage does on its TSDF)."""
    from osiris_ros.perception.sim_truth import SimulatorTruth
    from osiris_ros.sim.farm import load_trajectory

    sim = SimulatorTruth(farm_dir)
    farm = sim.farm
    traj = load_trajectory(farm_dir)
    n = len(traj.T) if duration is None else int(np.searchsorted(traj.times, duration, side="right"))
    occupancy = OracleOccupancy(voxel_size)
    places = PlacesPipeline(config)
    names = ("esdf", "gvd", "sparsify", "esdf_cpu", "gvd_cpu", "sparsify_cpu")
    run = OracleRun(places, traj.T[:n, :2, 3], 0, {k: [] for k in names})
    for k in keyframe_indices(traj.T[:n], keyframe_distance):
        T_odom_cam = traj.T[k] @ farm.T_base_camera  # noqa: N806
        depth, labels = sim.render(T_odom_cam, farm.camera)
        occupancy.integrate(depth, labels, farm.camera, T_odom_cam)
        window = occupancy.window(T_odom_cam[:3, 3], radius)
        run.window_shape = window.shape
        run.removed += len(places.update(window).removed)
        t = places.timings
        values = (t.esdf_ms, t.gvd_ms, t.sparsify_ms, t.esdf_cpu_ms, t.gvd_cpu_ms, t.sparsify_cpu_ms)
        for name, v in zip(run.times, values, strict=True):
            run.times[name].append(v)
        run.keyframes += 1
    return run
