"""The reduced mapping stage: back-projected labelled voxels with stable serial vertex ids."""

from __future__ import annotations

import numpy as np

from msg_adapters.camera_info import CameraModel
from osiris_ros.mapping.voxel_vertices import VoxelVertexMap, VoxelVerticesConfig

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
CAMERA = CameraModel(64, 48, K, np.hstack([K, np.zeros((3, 1))]))


def _wall(depth_m: float, label: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full((48, 64), depth_m, np.float32), np.full((48, 64), label, np.uint8)


def test_a_surface_seen_twice_keeps_its_vertex_ids() -> None:
    vmap = VoxelVertexMap(VoxelVerticesConfig(voxel_size=0.05, stride=1))
    depth, labels = _wall(2.0, 3)
    first = vmap.integrate(depth, labels, CAMERA, np.eye(4))
    assert first.ids.dtype == np.uint32 and len(np.unique(first.ids)) == len(first.ids)
    assert set(np.unique(first.labels)) == {3}
    np.testing.assert_allclose(first.points[:, 2], 2.0, atol=0.03)
    # The same wall from 0.2 m to the side: most voxels are the same ones, with the same ids.
    moved = np.eye(4)
    moved[0, 3] = 0.2
    second = vmap.integrate(depth, labels, CAMERA, moved)
    shared = np.intersect1d(first.ids, second.ids)
    assert len(shared) > 0.6 * len(first.ids)
    new = np.setdiff1d(second.ids, first.ids)
    assert new.min() >= len(np.unique(first.ids)), "new voxels take new serials"
    assert len(vmap) == len(np.union1d(first.ids, second.ids))


def test_unknown_depth_and_far_points_are_not_vertices() -> None:
    vmap = VoxelVertexMap(VoxelVerticesConfig(max_depth=10.0, stride=1))
    depth, labels = _wall(2.0, 1)
    depth[:24] = np.nan
    depth[24:30] = 50.0
    update = vmap.integrate(depth, labels, CAMERA, np.eye(4))
    assert np.all(update.points[:, 2] < 2.1)
    assert len(vmap) == len(update.ids) > 0
