"""The metric-semantic mesh (layer 1): stable vertex ids, class labels, archive, PLY.

Marching cubes (Lorensen & Cline 1987; scikit-image's, classic tables, in :class:`BlockMesher`)
puts every vertex on an edge of the voxel grid, between two neighbouring voxel samples. That edge,
in global voxel coordinates (lower voxel index + axis), is the vertex's identity: the same place of
the surface, re-extracted at a later keyframe, lies on the same edge and gets the same id, as the
incremental meshes of voxblox and Hydra do. Edge keys are mapped to serial ``uint32`` ids
(:class:`SerialIds`, the ``id`` field of ``/osiris/mesh/updated_vertices``).

A vertex's label is the majority class of the votes of its edge's two voxels, each weighted by
its nearness to the vertex (the interpolation weight of marching cubes).

:class:`MeshArchive` keeps the mesh of blocks that left the active window and :func:`save_ply` writes
the whole run's mesh. So that memory follows the active window, not the run, the archive and the id
table of archived blocks live in temporary on-disk SQLite databases (:func:`spool`), not in RAM.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from skimage.measure import marching_cubes

from osiris_ros.mapping.tsdf import SemanticTsdf, majority, pack_block_keys, unpack_block_keys
from osiris_ros.semantics import class_palette

EDGE_KEY_BITS = 20  # per axis, signed voxel index: +-52 km at 0.1 m

def class_colors(labels: np.ndarray) -> np.ndarray:
    """(N,3) RGB in [0, 1] of class ids (``semantics.CLASS_COLOURS``; grey beyond the table)."""
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    out = np.full((len(lab), 3), 0.5)
    ok = (lab >= 0) & (lab < 256)
    out[ok] = class_palette()[lab[ok]] / 255.0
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


def spool(schema: str) -> sqlite3.Connection:
    """A private temporary SQLite database with the table ``schema``: on disk (SQLite keeps a 2 MB page
    cache), deleted when the connection closes; autocommit, usable from any thread."""
    db = sqlite3.connect("", isolation_level=None, check_same_thread=False)
    db.execute(f"CREATE TABLE {schema}")
    return db


def edge_keys(lower: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """int64 key of grid edges (lower voxel index, axis): 20 signed bits per axis + 2 bits of axis."""
    b = np.asarray(lower, dtype=np.int64).reshape(-1, 3) + (1 << (EDGE_KEY_BITS - 1))
    if b.size and (b.min() < 0 or b.max() >= 1 << EDGE_KEY_BITS):
        raise ValueError(f"mesh: a vertex lies beyond +-2^{EDGE_KEY_BITS - 1} voxels of the origin")
    return (((b[:, 0] << (2 * EDGE_KEY_BITS)) | (b[:, 1] << EDGE_KEY_BITS) | b[:, 2]) << 2) | np.asarray(axis)


def edge_blocks(keys: np.ndarray, block_resolution: int) -> np.ndarray:
    """Packed block keys (``tsdf.pack_block_keys``) of the lower voxels of edge keys (:func:`edge_keys`)."""
    k = np.asarray(keys, dtype=np.int64).reshape(-1) >> 2
    mask = (1 << EDGE_KEY_BITS) - 1
    lower = np.stack([(k >> (2 * EDGE_KEY_BITS)) & mask, (k >> EDGE_KEY_BITS) & mask, k & mask], axis=1)
    return pack_block_keys(np.floor_divide(lower - (1 << (EDGE_KEY_BITS - 1)), block_resolution))


class SerialIds:
    """Stable serial ``uint32`` ids of int64 keys: a key keeps its id for the whole run.

    New keys are kept in a small sorted table merged into the main one when it grows, so that
    each call costs O(n log N) lookups plus an occasional merge, not a full re-sort.

    With ``group`` (int64 keys -> int64 group keys, e.g. the block of a vertex's edge),
    :meth:`spill` moves the keys of groups out of use to a :func:`spool`; looking up one of them
    brings its whole group back, with its ids. RAM then holds the groups in use, not the run."""

    def __init__(self, merge_every: int = 200_000,
                 group: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self._keys = [np.zeros(0, np.int64), np.zeros(0, np.int64)]  # main, recent (both sorted)
        self._ids = [np.zeros(0, np.uint32), np.zeros(0, np.uint32)]
        self._next = 0
        self._merge_every = merge_every
        self._group = group
        self._spool: sqlite3.Connection | None = None  # made at the first spill
        self._spill_at = 0  # resident entries that make the next spill due

    def __len__(self) -> int:
        return self._next

    @property
    def resident(self) -> int:
        """Keys held in RAM."""
        return sum(len(k) for k in self._keys)

    def spill(self, keep: np.ndarray) -> int:
        """Move the keys whose group is not in ``keep`` (int64 group keys) to the spool, when RAM holds
        twice the keys it kept at the last spill (so the cost is amortised); returns how many moved."""
        if self._group is None or self.resident <= self._spill_at:
            return 0
        keys, ids = np.concatenate(self._keys), np.concatenate(self._ids)
        groups = self._group(keys)
        out = ~np.isin(groups, keep)
        if out.any():
            if self._spool is None:
                self._spool = spool("spilled (grp INTEGER PRIMARY KEY, keys BLOB, ids BLOB)")
            order = np.argsort(groups[out], kind="stable")
            g, k, i = groups[out][order], keys[out][order], ids[out][order]
            first, start = np.unique(g, return_index=True)
            end = np.append(start[1:], len(g))
            self._spool.executemany("INSERT INTO spilled VALUES (?, ?, ?)", (
                (int(grp), k[a:b].tobytes(), i[a:b].tobytes())
                for grp, a, b in zip(first.tolist(), start.tolist(), end.tolist(), strict=True)))
        order = np.argsort(keys[~out], kind="stable")
        self._keys = [keys[~out][order], np.zeros(0, np.int64)]
        self._ids = [ids[~out][order], np.zeros(0, np.uint32)]
        self._spill_at = 2 * self.resident
        return int(out.sum())

    def _restore(self, keys: np.ndarray) -> bool:
        """Bring back from the spool the groups of ``keys``; whether there were any."""
        groups = np.unique(self._group(keys)).tolist()
        rows = []
        for a in range(0, len(groups), 500):  # SQLite's limit of bound parameters
            part = groups[a:a + 500]
            where = f"FROM spilled WHERE grp IN ({','.join('?' * len(part))})"
            rows += self._spool.execute(f"SELECT keys, ids {where}", part).fetchall()
            self._spool.execute(f"DELETE {where}", part)
        if rows:
            self._insert(np.concatenate([np.frombuffer(k, np.int64) for k, _ in rows]),
                         np.concatenate([np.frombuffer(i, np.uint32) for _, i in rows]))
        return bool(rows)

    def _insert(self, keys: np.ndarray, ids: np.ndarray) -> None:
        """Add entries (keys not in the tables) to the recent table, merging it when it grew."""
        k = np.concatenate([self._keys[1], keys])
        s = np.concatenate([self._ids[1], ids])
        order = np.argsort(k, kind="stable")
        self._keys[1], self._ids[1] = k[order], s[order]
        if len(self._keys[1]) > self._merge_every:
            k = np.concatenate(self._keys)
            s = np.concatenate(self._ids)
            order = np.argsort(k, kind="stable")
            self._keys = [k[order], np.zeros(0, np.int64)]
            self._ids = [s[order], np.zeros(0, np.uint32)]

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
        if not found.all() and self._spool is not None and self._restore(keys[~found]):
            ids, found = self._lookup(keys)
        if not found.all():
            new = np.unique(keys[~found])
            if self._next + len(new) >= 2**32:
                raise OverflowError("mesh: more than 2^32 vertex ids; lower the map extent or voxel size")
            self._insert(new, np.arange(self._next, self._next + len(new), dtype=np.uint32))
            self._next += len(new)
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


# a Mesh's arrays as the archive stores them: (field, dtype, columns)
_MESH_FIELDS = (("vertices", np.float64, 3), ("triangles", np.int64, 3), ("labels", np.uint8, 0),
                ("ids", np.uint32, 0), ("blocks", np.int32, 3))


class MeshArchive:
    """The mesh of blocks that left the active window, written to a :func:`spool` piece by piece (RAM
    holds none of it). Pieces are joined by vertex id when the whole mesh is asked for, ``merge_every``
    at a time; a place archived twice (the robot came back) keeps one copy of each triangle."""

    def __init__(self, merge_every: int = 50) -> None:
        self._db = spool("piece (" + ", ".join(f"{name} BLOB" for name, _, _ in _MESH_FIELDS) + ")")
        self._triangles = 0
        self._merge_every = merge_every

    def __len__(self) -> int:
        """Triangles archived (twice for a place archived twice)."""
        return self._triangles

    def add(self, piece: Mesh) -> None:
        if len(piece.triangles):
            blobs = tuple(np.ascontiguousarray(getattr(piece, name), dtype).tobytes()
                          for name, dtype, _ in _MESH_FIELDS)
            self._db.execute(f"INSERT INTO piece VALUES ({', '.join('?' * len(blobs))})", blobs)
            self._triangles += len(piece.triangles)

    def mesh(self) -> Mesh:
        merged, batch = Mesh.empty(), []
        for row in self._db.execute("SELECT * FROM piece ORDER BY rowid"):
            batch.append(Mesh(*(np.frombuffer(blob, dtype).reshape((-1, cols) if cols else -1)
                                for blob, (_, dtype, cols) in zip(row, _MESH_FIELDS, strict=True))))
            if len(batch) == self._merge_every:
                merged, batch = merge_meshes([merged, *batch]), []
        return merge_meshes([merged, *batch])


_NEIGHBOURS_BELOW = np.array([[-i, -j, -k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.int64)


class BlockMesher:
    """Incremental marching cubes of a :class:`~osiris_ros.mapping.tsdf.SemanticTsdf`, by block.

    As voxblox's mesh integrator, only the blocks a keyframe updated are re-meshed: a block owns the
    cubes whose lower corner lies in it; its cubes are re-extracted (scikit-image's marching cubes,
    classic Lorensen tables, so every vertex lies on a grid edge) where all eight corners have
    ``min_weight``, and its triangles are replaced. Vertex ids come from the grid edges.

    The active mesh is kept flat: triangles as vertex-id triples with their owner block, and a
    vertex table sorted by id (positions, labels, blocks) holding the vertices triangles use."""

    def __init__(self, tsdf: SemanticTsdf, ids: SerialIds | None = None) -> None:
        self.tsdf = tsdf
        self.ids = ids if ids is not None else SerialIds()
        self.tri_ids = np.zeros((0, 3), np.uint32)
        self.tri_owner = np.zeros(0, np.int64)  # packed block key of each triangle's cube
        self.v_ids = np.zeros(0, np.uint32)
        self.v_pos = np.zeros((0, 3), np.float64)
        self.v_lab = np.zeros(0, np.uint8)
        self.v_blk = np.zeros((0, 3), np.int32)

    def update(self, blocks: np.ndarray) -> None:
        """Re-mesh the cubes touched by the updated ``blocks`` (N,3)."""
        if not len(blocks):
            return
        # the cubes of a block's lower neighbours use its voxels too
        cand = (np.asarray(blocks, np.int64)[:, None, :] + _NEIGHBOURS_BELOW[None]).reshape(-1, 3)
        active, _ = self.tsdf.active_blocks()
        keys = np.unique(pack_block_keys(cand))
        keys = keys[np.isin(keys, pack_block_keys(active))]
        if not len(keys):
            return
        tri_ids, owner, ids, pos, lab, blk = self._march(unpack_block_keys(keys), keys)
        keep = ~isin_sorted(self.tri_owner, keys)
        self.tri_ids = np.concatenate([self.tri_ids[keep], tri_ids])
        self.tri_owner = np.concatenate([self.tri_owner[keep], owner])
        self._set_vertices(ids, pos, lab, blk)

    def _set_vertices(self, ids, pos, lab, blk) -> None:
        """Insert or overwrite vertex records (the first record of an id wins), then keep only the
        vertices triangles use."""
        new_ids, first = np.unique(ids, return_index=True)
        old = ~isin_ids(self.v_ids, new_ids)
        # two sorted runs: a stable sort merges them
        order = np.argsort(np.concatenate([new_ids, self.v_ids[old]]), kind="stable")
        uniq = np.concatenate([new_ids, self.v_ids[old]])[order]
        pos = np.concatenate([pos[first], self.v_pos[old]])[order]
        lab = np.concatenate([lab[first], self.v_lab[old]])[order]
        blk = np.concatenate([blk[first], self.v_blk[old]])[order]
        used = isin_ids(uniq, self.tri_ids.reshape(-1))
        self.v_ids, self.v_pos, self.v_lab, self.v_blk = uniq[used], pos[used], lab[used], blk[used]

    def _march(self, blocks: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, ...]:
        """Triangles (id triples, owner keys) and vertex records of the cubes ``blocks`` (N,3) own
        (``keys``: their packed keys)."""
        c = self.tsdf.config
        r = c.block_resolution
        empty = (np.zeros((0, 3), np.uint32), np.zeros(0, np.int64), np.zeros(0, np.uint32),
                 np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros((0, 3), np.int32))
        origin, tsdf, valid = self.tsdf.dense_surface(blocks.min(axis=0), blocks.max(axis=0) + 1)
        # a cube is meshed only when all eight corners are observed enough (lower corner (i, j, k))
        ok = valid[:-1] & valid[1:]
        ok = ok[:, :-1] & ok[:, 1:]
        ok = ok[:, :, :-1] & ok[:, :, 1:]
        # ... and owned by one of ``blocks`` (the region is their bounding box plus one block)
        lo = blocks.min(axis=0)
        owned = np.zeros(tuple(blocks.max(axis=0) - lo + 2), bool)
        owned[tuple((blocks - lo).T)] = True
        nx, ny, nz = ok.shape
        ok &= owned.repeat(r, axis=0)[:nx].repeat(r, axis=1)[:, :ny].repeat(r, axis=2)[:, :, :nz]
        seen = tsdf[valid]
        if not ok.any() or not (seen.min() < 0 < seen.max()):
            return empty
        # scikit-image marches the cube of lower corner (i, j, k) where mask[i + 1, j + 1, k + 1]:
        # only those cubes, so no time goes into triangles that would be dropped below
        mask = np.zeros(valid.shape, bool)
        mask[1:, 1:, 1:] = ok
        try:
            verts, faces, _, _ = marching_cubes(tsdf, 0.0, mask=mask, method="lorensen",
                                                gradient_direction="ascent", allow_degenerate=False)
        except (ValueError, RuntimeError):  # no surface crossing inside the mask
            return empty
        if not len(faces):
            return empty
        faces = faces.astype(np.int64)
        centre = verts[faces[:, 0]] + verts[faces[:, 1]]  # = verts[faces].mean(axis=1), half the time
        centre += verts[faces[:, 2]]
        centre /= 3
        cube = np.floor(centre).astype(np.int64)
        cube = np.minimum(cube, np.array(ok.shape) - 1)
        cube_ok = ok[tuple(cube.T)]
        owner = pack_block_keys(np.floor_divide(cube + origin, r))
        keep = cube_ok & isin_sorted(owner, keys)
        faces, owner = faces[keep], owner[keep]
        if not len(faces):
            return empty
        used, faces = compact_indices(faces, len(verts))
        world = (verts[used].astype(np.float64) + origin) * c.voxel_size
        lower, axis, t = edge_of_vertices(world, c.voxel_size)
        upper = lower.copy()
        upper[np.arange(len(lower)), axis] += 1
        # label: the class votes of the edge's two voxels, each weighted by its nearness
        both = self.tsdf.region_votes(origin, np.concatenate([lower, upper]) - origin)  # one lookup
        votes = both[: len(lower)] * (1.0 - t)[:, None] + both[len(lower):] * t[:, None]
        labels = majority(votes)
        ids = self.ids.ids_of(edge_keys(lower, axis))
        return ids[faces], owner, ids, world, labels, np.floor_divide(lower, r).astype(np.int32)

    def pop(self, blocks: np.ndarray) -> Mesh:
        """Remove the triangles ``blocks`` (N,3) own and return them as a mesh (for the archive)."""
        gone = isin_sorted(self.tri_owner, np.unique(pack_block_keys(blocks)))
        out = self._as_mesh(self.tri_ids[gone])
        self.tri_ids, self.tri_owner = self.tri_ids[~gone], self.tri_owner[~gone]
        used = isin_ids(self.v_ids, self.tri_ids.reshape(-1))
        self.v_ids, self.v_pos, self.v_lab, self.v_blk = (
            self.v_ids[used], self.v_pos[used], self.v_lab[used], self.v_blk[used])
        return out

    def _as_mesh(self, tri_ids: np.ndarray) -> Mesh:
        used, tris = np.unique(tri_ids, return_inverse=True)
        k = np.searchsorted(self.v_ids, used)
        tris = tris.reshape(-1, 3).astype(np.int64)
        return Mesh(self.v_pos[k], tris, self.v_lab[k], used.astype(np.uint32), self.v_blk[k])

    def mesh(self) -> Mesh:
        """The active mesh (vertices sorted by id)."""
        tris = index_in_sorted(self.v_ids, self.tri_ids)
        return Mesh(self.v_pos, tris.reshape(-1, 3), self.v_lab, self.v_ids, self.v_blk)


def isin_ids(ids: np.ndarray, among: np.ndarray) -> np.ndarray:
    """``np.isin(ids, among)`` for non-negative integer ids (vertex ids), by a dense table over their
    span when that is small, else by ``np.isin``."""
    if not len(ids) or not len(among):
        return np.zeros(len(ids), bool)
    lo = min(int(ids.min()), int(among.min()))
    span = max(int(ids.max()), int(among.max())) - lo + 1
    if span >= 4 * (len(ids) + len(among)) + 1024:
        return np.isin(ids, among)
    member = np.zeros(span, bool)
    member[among.astype(np.int64) - lo] = True
    return member[ids.astype(np.int64) - lo]


def compact_indices(index: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(index, return_inverse=True)`` of indices into ``n`` items (the vertices triangles
    use, and the triangles renumbered onto them), by a used-mask over the items instead of a sort."""
    used = np.zeros(n, bool)
    used[index.reshape(-1)] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[index]


def isin_sorted(values: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``np.isin(values, table)`` for a sorted, unique ``table`` (block keys): a binary search per value,
    O(n log m), where ``np.isin`` sorts both arrays together (the active triangles' owners are ~100x
    more than a keyframe's blocks)."""
    if not len(table):
        return np.zeros(np.shape(values), bool)
    pos = np.minimum(np.searchsorted(table, values), len(table) - 1)
    return table[pos] == values


def index_in_sorted(table: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Positions (int64, shape of ``ids``) of ``ids`` in ``table``, sorted unique integers holding every
    one of them: by a dense table over the span of ``table`` when that is small (serial ids of an
    active region are nearly contiguous), else by binary search."""
    if len(table) and int(table[-1]) - int(table[0]) < 4 * len(table) + 1024:
        lo = int(table[0])
        where = np.empty(int(table[-1]) - lo + 1, np.int64)
        where[table.astype(np.int64) - lo] = np.arange(len(table))
        return where[ids.astype(np.int64) - lo]
    return np.searchsorted(table, ids).astype(np.int64)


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
