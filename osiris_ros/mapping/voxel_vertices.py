"""Labelled voxel vertices: the reduced mapping stage that runs until the semantic TSDF lands.

Each keyframe's depth and semantics are back-projected into the world frame and reduced to one
vertex per occupied voxel (``voxel_size``, the TSDF voxel it stands in for), with the voxel's
majority label. A voxel keeps one serial ``uint32`` id for the whole run, as the vertices of an
incrementally extracted mesh do (Hydra, voxblox), so that the plant clustering can merge objects
seen from several keyframes by shared vertices. There is no fusion, no TSDF, no mesh and no
ESDF/GVD here: those are the mapping issue's work.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from osiris_ros.perception.ground_truth import backproject, voxel_downsample
from osiris_ros.settings import setting


@dataclass(frozen=True)
class VoxelVerticesConfig:
    """``voxel_size`` [m]; ``max_depth`` [m] beyond which depth is not integrated; ``stride`` [px]."""

    voxel_size: float = setting(0.05, "m; one vertex per voxel", lo=0, lo_open=True)
    max_depth: float = setting(10.0, "m; farther depth is not integrated", lo=0, lo_open=True)
    stride: int = setting(2, "px between back-projected pixels", lo=1)


@dataclass(frozen=True)
class VertexUpdate:
    """Vertices touched by one keyframe: positions (N,3) float32, labels (N,) uint8, ids (N,) uint32."""

    points: np.ndarray
    labels: np.ndarray
    ids: np.ndarray


class VoxelVertexMap:
    """Assigns each voxel a stable serial vertex id and returns the vertices each keyframe updates."""

    def __init__(self, config: VoxelVerticesConfig | None = None) -> None:
        self.config = config or VoxelVerticesConfig()
        self._keys = np.zeros(0, dtype=np.int64)  # sorted voxel keys seen so far
        self._serials = np.zeros(0, dtype=np.uint32)  # serial id of each key in _keys

    def __len__(self) -> int:
        return len(self._keys)

    def integrate(self, depth: np.ndarray, labels: np.ndarray, camera: Any,
                  T_odom_cam: np.ndarray) -> VertexUpdate:  # noqa: N803
        """Back-project one keyframe: z-depth [m], class ids, a camera with ``K``, optical-frame pose."""
        c = self.config
        points, point_labels = backproject(depth, labels, camera, T_odom_cam, c.stride, c.max_depth)
        centres, vox_labels, keys = voxel_downsample(points, point_labels, c.voxel_size)
        return VertexUpdate(centres.astype(np.float32), vox_labels.astype(np.uint8), self._ids_of(keys))

    def _ids_of(self, keys: np.ndarray) -> np.ndarray:
        """Serial ids of sorted unique ``keys``; unseen keys get the next serials."""
        if len(self._keys):
            known = self._keys[np.minimum(np.searchsorted(self._keys, keys), len(self._keys) - 1)] == keys
        else:
            known = np.zeros(len(keys), dtype=bool)
        new_keys = keys[~known]
        if len(self._keys) + len(new_keys) >= 2**32:
            raise OverflowError("VoxelVertexMap: more than 2^32 vertices; lower the map extent or voxel size")
        new_serials = np.arange(len(self._keys), len(self._keys) + len(new_keys), dtype=np.uint32)
        all_keys = np.concatenate([self._keys, new_keys])
        all_serials = np.concatenate([self._serials, new_serials])
        order = np.argsort(all_keys, kind="stable")
        self._keys, self._serials = all_keys[order], all_serials[order]
        return self._serials[np.searchsorted(self._keys, keys)]

