"""The metric-semantic mesh (layer 1): stable vertex ids, class labels, archive, PLY.

Marching cubes (Lorensen & Cline 1987, open3d's implementation in ``SemanticTsdf.extract_mesh``)
puts every vertex on an edge of the voxel grid, between two neighbouring voxel samples. That edge,
in global voxel coordinates (lower voxel index + axis), is the vertex's identity: the same place of
the surface, re-extracted at a later keyframe, lies on the same edge and gets the same id, as the
incremental meshes of voxblox and Hydra do. Edge keys are mapped to serial ``uint32`` ids
(:class:`SerialIds`, the ``id`` field of ``/osiris/mesh/updated_vertices``).

A vertex's label is the majority class of the votes of its edge's two voxels, each weighted by
its nearness to the vertex (the interpolation weight of marching cubes).

:class:`MeshArchive` keeps the mesh of blocks that left the active window (per block, so that
re-archiving a block merges pieces), and :func:`save_ply` writes the whole run's mesh.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from osiris_ros.mapping.tsdf import pack_block_keys

EDGE_KEY_BITS = 20  # per axis, signed voxel index: +-52 km at 0.1 m

# RGB per class id (osiris_ros.semantics): unknown, soil, path, plant, fruit, post, sky, grass
CLASS_COLORS = np.array(
    [[0.5, 0.5, 0.5], [0.55, 0.4, 0.25], [0.85, 0.8, 0.6], [0.1, 0.65, 0.15], [0.85, 0.1, 0.45],
     [0.45, 0.3, 0.2], [0.5, 0.75, 1.0], [0.45, 0.8, 0.3]])


def class_colors(labels: np.ndarray) -> np.ndarray:
    """(N,3) RGB in [0, 1] of class ids (grey beyond the table)."""
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    out = np.full((len(lab), 3), 0.5)
    ok = (lab >= 0) & (lab < len(CLASS_COLORS))
    out[ok] = CLASS_COLORS[lab[ok]]
    return out


def edge_of_vertices(vertices: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid edge of marching-cubes vertices: (lower voxel index (N,3) int64, axis (N,), t (N,)).

    ``t`` in [0, 1] is the vertex's position along the edge from the lower voxel. Voxel samples sit
    at ``index * voxel_size`` (open3d's convention)."""
    g = np.asarray(vertices, dtype=np.float64).reshape(-1, 3) / voxel_size
    frac = np.abs(g - np.rint(g))
    axis = frac.argmax(axis=1)
    lower = np.rint(g).astype(np.int64)
    rows = np.arange(len(g))
    along = np.floor(g[rows, axis]).astype(np.int64)
    lower[rows, axis] = along
    t = g[rows, axis] - along
    return lower, axis, t


def edge_keys(lower: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """int64 key of grid edges (lower voxel index, axis): 20 signed bits per axis + 2 bits of axis."""
    b = np.asarray(lower, dtype=np.int64).reshape(-1, 3) + (1 << (EDGE_KEY_BITS - 1))
    if b.size and (b.min() < 0 or b.max() >= 1 << EDGE_KEY_BITS):
        raise ValueError(f"mesh: a vertex lies beyond +-2^{EDGE_KEY_BITS - 1} voxels of the origin")
    return (((b[:, 0] << (2 * EDGE_KEY_BITS)) | (b[:, 1] << EDGE_KEY_BITS) | b[:, 2]) << 2) | np.asarray(axis)


class SerialIds:
    """Stable serial ``uint32`` ids of int64 keys: a key keeps its id for the whole run.

    New keys are kept in a small sorted table merged into the main one when it grows, so that
    each call costs O(n log N) lookups plus an occasional merge, not a full re-sort."""

    def __init__(self, merge_every: int = 200_000) -> None:
        self._keys = [np.zeros(0, np.int64), np.zeros(0, np.int64)]  # main, recent (both sorted)
        self._ids = [np.zeros(0, np.uint32), np.zeros(0, np.uint32)]
        self._next = 0
        self._merge_every = merge_every

    def __len__(self) -> int:
        return self._next

    def _lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ids = np.zeros(len(keys), np.uint32)
        found = np.zeros(len(keys), bool)
        for table, serial in zip(self._keys, self._ids, strict=True):
            if not len(table):
                continue
            pos = np.minimum(np.searchsorted(table, keys), len(table) - 1)
            hit = (table[pos] == keys) & ~found
            ids[hit] = serial[pos[hit]]
            found |= hit
        return ids, found

    def ids_of(self, keys: np.ndarray) -> np.ndarray:
        """Ids of ``keys`` (any order, duplicates allowed); unseen keys get the next serials."""
        keys = np.asarray(keys, dtype=np.int64).reshape(-1)
        ids, found = self._lookup(keys)
        if not found.all():
            new = np.unique(keys[~found])
            if self._next + len(new) >= 2**32:
                raise OverflowError("mesh: more than 2^32 vertex ids; lower the map extent or voxel size")
            serial = np.arange(self._next, self._next + len(new), dtype=np.uint32)
            self._next += len(new)
            k = np.concatenate([self._keys[1], new])
            s = np.concatenate([self._ids[1], serial])
            order = np.argsort(k, kind="stable")
            self._keys[1], self._ids[1] = k[order], s[order]
            if len(self._keys[1]) > self._merge_every:
                k = np.concatenate(self._keys)
                s = np.concatenate(self._ids)
                order = np.argsort(k, kind="stable")
                self._keys = [k[order], np.zeros(0, np.int64)]
                self._ids = [s[order], np.zeros(0, np.uint32)]
            ids, _ = self._lookup(keys)
        return ids


@dataclass(frozen=True)
class Mesh:
    """A labelled triangle mesh: vertices (V,3) float64, triangles (T,3) int64 into vertices,
    labels (V,) uint8, ids (V,) uint32 stable vertex ids, block (V,3) int32 block of each vertex."""

    vertices: np.ndarray
    triangles: np.ndarray
    labels: np.ndarray
    ids: np.ndarray
    blocks: np.ndarray

    @staticmethod
    def empty() -> Mesh:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.uint8),
                    np.zeros(0, np.uint32), np.zeros((0, 3), np.int32))

    def __len__(self) -> int:
        return len(self.vertices)

    def select_triangles(self, keep: np.ndarray) -> Mesh:
        """The sub-mesh of triangles ``keep`` (bool (T,)) with only the vertices they use."""
        tris = self.triangles[keep]
        used = np.unique(tris)
        remap = np.full(len(self.vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        return Mesh(self.vertices[used], remap[tris], self.labels[used], self.ids[used], self.blocks[used])


def merge_meshes(meshes: list[Mesh]) -> Mesh:
    """One mesh of several, vertices joined by id (the newest position and label win) and duplicate
    triangles (same three ids) dropped."""
    meshes = [m for m in meshes if len(m)]
    if not meshes:
        return Mesh.empty()
    ids = np.concatenate([m.ids for m in meshes])
    tri_ids = np.concatenate([m.ids[m.triangles] for m in meshes])
    # the last occurrence of each id wins: reverse, unique takes the first
    rev = np.arange(len(ids))[::-1]
    uniq, first = np.unique(ids[rev], return_index=True)
    src = rev[first]
    verts = np.concatenate([m.vertices for m in meshes])[src]
    labels = np.concatenate([m.labels for m in meshes])[src]
    blocks = np.concatenate([m.blocks for m in meshes])[src]
    tris = np.searchsorted(uniq, tri_ids).astype(np.int64)
    _, keep = np.unique(np.sort(tris, axis=1), axis=0, return_index=True)
    return Mesh(verts, tris[np.sort(keep)], labels, uniq.astype(np.uint32), blocks)


class MeshArchive:
    """Mesh pieces of blocks that left the active window, by block (memory grows with the mesh only)."""

    def __init__(self) -> None:
        self._pieces: dict[int, Mesh] = {}

    def __len__(self) -> int:
        return len(self._pieces)

    def add(self, mesh: Mesh, blocks: np.ndarray) -> None:
        """Archive the triangles of ``mesh`` whose first vertex lies in one of ``blocks`` (N,3); a block
        archived again (the robot came back) merges its new piece with the old one."""
        if not len(blocks) or not len(mesh.triangles):
            return
        owner = pack_block_keys(mesh.blocks[mesh.triangles[:, 0]])
        wanted = np.isin(owner, pack_block_keys(blocks))
        if not wanted.any():
            return
        tri_idx = np.flatnonzero(wanted)
        keys, inv = np.unique(owner[tri_idx], return_inverse=True)
        order = np.argsort(inv.reshape(-1), kind="stable")
        bounds = np.searchsorted(inv.reshape(-1)[order], np.arange(len(keys) + 1))
        for k, key in enumerate(keys.tolist()):
            keep = np.zeros(len(mesh.triangles), bool)
            keep[tri_idx[order[bounds[k]:bounds[k + 1]]]] = True
            piece = mesh.select_triangles(keep)
            old = self._pieces.get(key)
            self._pieces[key] = piece if old is None else merge_meshes([old, piece])

    def mesh(self) -> Mesh:
        return merge_meshes(list(self._pieces.values()))

    @property
    def num_triangles(self) -> int:
        return sum(len(p.triangles) for p in self._pieces.values())


def save_ply(mesh: Mesh, path: str | Path) -> Path:
    """Write ``mesh`` as a binary PLY: positions, class colours, and the triangles."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = o3d.geometry.TriangleMesh()
    m.vertices = o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=np.float64))
    m.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles, dtype=np.int32))
    m.vertex_colors = o3d.utility.Vector3dVector(class_colors(mesh.labels))
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False):
        raise OSError(f"cannot write the mesh to {path}")
    return path
