"""Plant objects (layer 3, paper III-C) and the store that keeps them across keyframes.

A plant object is a set of labelled mesh vertices (ids + positions). Its centroid and axis-aligned
bounding box are always derived from its current vertices, as Hydra's ``updateObjectGeometry`` does
from the mesh connections of an object node (Hughes et al., RSS 2022). Vertex ids are those of the
mesh (``/osiris/mesh/updated_vertices`` field ``id``): a vertex seen again replaces its old position.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from osiris_ros.semantics import CLASSES


@dataclass
class VertexSet:
    """Labelled vertices: ``vertex_ids`` (n,) int64 sorted unique, ``points`` (n,3), ``labels`` (n,)."""

    vertex_ids: np.ndarray
    points: np.ndarray
    labels: np.ndarray

    def __post_init__(self) -> None:
        self.vertex_ids = np.asarray(self.vertex_ids, dtype=np.int64).reshape(-1)
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.labels = np.asarray(self.labels, dtype=np.int64).reshape(-1)
        n = len(self.vertex_ids)
        if len(self.points) != n or len(self.labels) != n:
            raise ValueError(
                f"VertexSet: vertex_ids ({n}), points ({len(self.points)}) and labels "
                f"({len(self.labels)}) must have the same length"
            )
        order = np.argsort(self.vertex_ids, kind="stable")
        if n and not np.all(np.diff(self.vertex_ids[order]) > 0):
            raise ValueError("VertexSet: vertex_ids must be unique")
        self.vertex_ids = self.vertex_ids[order]
        self.points, self.labels = self.points[order], self.labels[order]

    def __len__(self) -> int:
        return len(self.vertex_ids)

    @classmethod
    def empty(cls) -> VertexSet:
        return cls(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))

    def subset(self, mask: np.ndarray) -> VertexSet:
        return VertexSet(self.vertex_ids[mask], self.points[mask], self.labels[mask])

    @cached_property
    def position(self) -> np.ndarray:
        """Centre of the bounding box: the node position (paper III-C, as Hydra's object nodes)."""
        return 0.5 * (self.bbox_min + self.bbox_max)

    @cached_property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)

    @cached_property
    def bbox_min(self) -> np.ndarray:
        return self.points.min(axis=0)

    @cached_property
    def bbox_max(self) -> np.ndarray:
        return self.points.max(axis=0)

    @cached_property
    def label(self) -> int:
        """Majority semantic class of the vertices (e.g. 3 plant over 4 fruit)."""
        values, counts = np.unique(self.labels, return_counts=True)
        return int(values[np.argmax(counts)])

    @property
    def anchor_vertex(self) -> tuple[int, np.ndarray]:
        """The vertex nearest the node position: the mesh node (layer 1) the plant node links to."""
        i = int(np.argmin(np.linalg.norm(self.points - self.position, axis=1)))
        return int(self.vertex_ids[i]), self.points[i]

    def union(self, other: VertexSet) -> VertexSet:
        """Vertices of both sets; where an id is in both, ``other``'s position and label win."""
        keep = ~np.isin(self.vertex_ids, other.vertex_ids, assume_unique=True)
        return VertexSet(
            np.concatenate([self.vertex_ids[keep], other.vertex_ids]),
            np.concatenate([self.points[keep], other.points]),
            np.concatenate([self.labels[keep], other.labels]),
        )

    def without(self, vertex_ids: np.ndarray) -> VertexSet:
        return self.subset(~np.isin(self.vertex_ids, vertex_ids))


@dataclass
class PlantObject:
    """One plant node: a stable ``id`` and its vertices; stamps in ns of first and last observation.

    ``ground_z``: height of the ground below the plant when known. A plant stands on the ground, so
    its bounding box reaches down to it even where the camera saw only its top (a plant seen over
    a nearer planting line); the node position is the centre of that box."""

    id: int
    vertices: VertexSet
    first_seen_ns: int
    last_seen_ns: int
    ground_z: float | None = None

    @property
    def position(self) -> np.ndarray:
        return 0.5 * (self.bbox_min + self.bbox_max)

    @property
    def centroid(self) -> np.ndarray:
        return self.vertices.centroid

    @property
    def bbox_min(self) -> np.ndarray:
        lo = self.vertices.bbox_min
        if self.ground_z is None or self.ground_z >= lo[2]:
            return lo
        return np.array([lo[0], lo[1], self.ground_z])

    @property
    def bbox_max(self) -> np.ndarray:
        return self.vertices.bbox_max

    @property
    def label(self) -> int:
        return self.vertices.label


@dataclass
class ObjectUpdate:
    """What one keyframe changed: objects created or modified, ids that no longer exist (``removed``,
    including merged ones) and, for the merged subset, the surviving id each was merged into."""

    updated: list[PlantObject] = field(default_factory=list)
    removed: list[int] = field(default_factory=list)
    merged: dict[int, int] = field(default_factory=dict)


class ObjectMap:
    """The plant objects of the whole map, with a vectorised bounding-box query (box arrays kept
    up to date row by row, so a query costs one numpy comparison over all objects)."""

    def __init__(self) -> None:
        self._objects: dict[int, PlantObject] = {}
        self._next_id = 0
        self._row: dict[int, int] = {}
        self._ids = np.zeros(0, dtype=np.int64)
        self._mins = np.zeros((0, 3))
        self._maxs = np.zeros((0, 3))

    def __len__(self) -> int:
        return len(self._objects)

    def __contains__(self, object_id: int) -> bool:
        return object_id in self._objects

    def __getitem__(self, object_id: int) -> PlantObject:
        return self._objects[object_id]

    def __iter__(self):
        return iter(self._objects.values())

    def add(self, vertices: VertexSet, stamp_ns: int) -> PlantObject:
        obj = PlantObject(self._next_id, vertices, stamp_ns, stamp_ns)
        self._objects[obj.id] = obj
        self._next_id += 1
        n = len(self._row)
        if n == len(self._ids):  # grow the box arrays geometrically
            cap = max(16, 2 * n)
            self._ids = np.resize(self._ids, cap)
            self._mins = np.resize(self._mins, (cap, 3))
            self._maxs = np.resize(self._maxs, (cap, 3))
        self._row[obj.id] = n
        self._ids[n] = obj.id
        self._mins[n], self._maxs[n] = vertices.bbox_min, vertices.bbox_max
        return obj

    def set_vertices(self, object_id: int, vertices: VertexSet, stamp_ns: int) -> PlantObject:
        obj = self._objects[object_id]
        obj.vertices = vertices
        obj.last_seen_ns = max(obj.last_seen_ns, stamp_ns)
        self._update_box(obj)
        return obj

    def set_ground(self, object_id: int, ground_z: float | None) -> None:
        obj = self._objects[object_id]
        obj.ground_z = ground_z
        self._update_box(obj)

    def _update_box(self, obj: PlantObject) -> None:
        r = self._row[obj.id]
        self._mins[r], self._maxs[r] = obj.bbox_min, obj.bbox_max

    def remove(self, object_id: int) -> None:
        del self._objects[object_id]
        r, last = self._row.pop(object_id), len(self._row)
        if r != last:  # move the last row into the hole
            moved = int(self._ids[last])
            self._ids[r], self._mins[r], self._maxs[r] = moved, self._mins[last], self._maxs[last]
            self._row[moved] = r

    def overlapping(self, lo: np.ndarray, hi: np.ndarray, margin: float = 0.0) -> list[int]:
        """Ids (ascending) of objects whose bounding box, grown by ``margin``, intersects [lo, hi]."""
        n = len(self._row)
        hit = np.all((self._mins[:n] - margin <= hi) & (self._maxs[:n] + margin >= lo), axis=1)
        return sorted(int(i) for i in self._ids[:n][hit])


class GroundHeights:
    """Mean height of the ground-labelled vertices per bird's-eye ``cell`` [m], accumulated over
    keyframes; ``at(xy, radius)`` gives the height of the nearest such cell within ``radius`` (the
    ground right below a plant is often hidden by the plant itself)."""

    def __init__(self, cell: float) -> None:
        if not cell > 0:
            raise ValueError(f"GroundHeights: cell must be > 0 m, got {cell}")
        self.cell = cell
        self._sum: dict[tuple[int, int], float] = {}
        self._count: dict[tuple[int, int], int] = {}
        self._tree: tuple[cKDTree, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self._count)

    def add(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        points = points[np.all(np.isfinite(points), axis=1)]
        if not len(points):
            return
        cells, inv = np.unique(
            np.floor(points[:, :2] / self.cell).astype(np.int64), axis=0, return_inverse=True
        )
        inv = inv.reshape(-1)
        sums = np.bincount(inv, points[:, 2], len(cells))
        counts = np.bincount(inv, minlength=len(cells))
        for (i, j), sz, n in zip(cells.tolist(), sums.tolist(), counts.tolist(), strict=True):
            self._sum[(i, j)] = self._sum.get((i, j), 0.0) + sz
            self._count[(i, j)] = self._count.get((i, j), 0) + n
        self._tree = None

    def at(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Ground height (NaN where no ground cell lies within ``radius``) for each (x, y) of ``xy``."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if not self._count:
            return np.full(len(xy), np.nan)
        if self._tree is None:
            keys = list(self._count)
            centres = (np.array(keys, dtype=np.float64) + 0.5) * self.cell
            heights = np.array([self._sum[k] / self._count[k] for k in keys])
            self._tree = (cKDTree(centres), heights)
        tree, heights = self._tree
        d, i = tree.query(xy, k=1, distance_upper_bound=radius)
        return np.where(np.isfinite(d), heights[np.minimum(i, len(heights) - 1)], np.nan)


LABEL_NAMES: dict[int, str] = {c.id: c.name for c in CLASSES}
