"""Labelled 3D points of a keyframe from a depth and a class image (the simulator's exact ones in
the ground-truth backend, ``perception/sim_truth.py``), standing in for the mesh vertices of the
mapping stage (paper III-A) until it lands (``mapping/voxel_vertices.py`` builds on this).

``backproject`` lifts a depth image (z-depth, metres) and its class-id image through the pinhole
model into the world frame; ``voxel_downsample`` reduces the points to one per voxel, with the
voxel's integer key as a stable vertex id, so that a surface seen from several keyframes yields the
same ids, as the vertices of a TSDF mesh do.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)


def backproject(
    depth: np.ndarray,
    labels: np.ndarray,
    camera: Any,
    T_odom_cam: np.ndarray,  # noqa: N803 (T_a_b: pose of frame b in frame a)
    stride: int = 1,
    max_depth: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N,3) in odom and their labels (N,) of every ``stride``-th pixel with a valid depth.

    ``depth`` (H,W) z-depth in metres along the optical axis (NaN/inf/<=0 = no return), ``labels``
    (H,W) class ids, ``camera`` anything with a 3x3 ``K`` (``CameraModel``, ``StereoCamera``),
    ``T_odom_cam`` the 4x4 pose of the optical frame in odom."""
    depth = np.asarray(depth)
    labels = np.asarray(labels)
    if depth.ndim != 2 or labels.shape != depth.shape:
        raise ValueError(
            f"backproject: depth must be (H, W) and labels the same shape, "
            f"got {depth.shape} and {labels.shape}"
        )
    T = np.asarray(T_odom_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"backproject: T_odom_cam must be 4x4, got {T.shape}")
    if stride < 1:
        raise ValueError(f"backproject: stride must be >= 1, got {stride}")
    K = np.asarray(camera.K, dtype=np.float64)
    d = depth[::stride, ::stride].astype(np.float64)
    lab = labels[::stride, ::stride]
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    ok = np.isfinite(d) & (d > 0) & (d <= max_depth)
    z = d[ok]
    x = (u[ok] - K[0, 2]) / K[0, 0] * z
    y = (v[ok] - K[1, 2]) / K[1, 1] * z
    points = np.stack([x, y, z], axis=1) @ T[:3, :3].T + T[:3, 3]
    return points, lab[ok].astype(np.int64)


def voxel_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Integer key (int64) of the voxel of each point: the three cell indices packed in 21 bits each."""
    cells = np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64) + _KEY_OFFSET
    if cells.size and (cells.min() < 0 or cells.max() >= 1 << _KEY_BITS):
        raise ValueError(
            f"voxel_keys: points beyond +-{_KEY_OFFSET * voxel_size:.0f} m of the origin cannot be keyed"
        )
    return (cells[:, 0] << (2 * _KEY_BITS)) | (cells[:, 1] << _KEY_BITS) | cells[:, 2]


def voxel_downsample(
    points: np.ndarray, labels: np.ndarray, voxel_size: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One point per occupied voxel: the mean of its points, its majority label and its key as id.

    Returns (points (M,3), labels (M,), vertex_ids (M,) int64 ascending)."""
    if not voxel_size > 0:
        raise ValueError(f"voxel_downsample: voxel_size must be > 0 m, got {voxel_size}")
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(labels) != len(points):
        raise ValueError(f"voxel_downsample: {len(points)} points but {len(labels)} labels")
    if not len(points):
        return points, labels, np.zeros(0, dtype=np.int64)
    keys, inv = np.unique(voxel_keys(points, voxel_size), return_inverse=True)
    inv = inv.reshape(-1)
    counts = np.bincount(inv, minlength=len(keys))
    centres = (
        np.stack([np.bincount(inv, points[:, k], len(keys)) for k in range(3)], axis=1) / counts[:, None]
    )
    votes = np.zeros((len(keys), int(labels.max()) + 1), dtype=np.int64)
    np.add.at(votes, (inv, labels), 1)
    return centres, votes.argmax(axis=1), keys
