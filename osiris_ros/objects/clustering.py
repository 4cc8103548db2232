"""3D object detection on the semantic mesh (paper III-C): Euclidean clustering + merging.

Euclidean clustering (Rusu, "Semantic 3D Object Maps for Everyday Manipulation in Human Living
Environments", 2009, sec. 6.2; PCL ``EuclideanClusterExtraction``) joins two vertices when they lie
less than ``cluster_tolerance`` apart; the clusters are the connected components of that
neighbourhood graph, built here at once with a k-d tree pair query and sparse connected components
(no per-point region growing). Only produce-labelled vertices (``semantics.PRODUCE_IDS``) are
clustered, so only plants enter the graph.

Merging follows Hydra's mesh segmenter (Hughes et al., RSS 2022, ``MeshSegmenter::updateGraph`` and
``mergeActiveNodes``): a new cluster is folded into an existing object it matches, and objects that
come to match each other are merged, the oldest id surviving, so a bush seen from many keyframes is
one object with a stable id. Match = shared mesh vertex, or one's bounding box contains the other's
centroid (Hydra's test, both ways), or some pair of their vertices is within ``cluster_tolerance``
(the clustering would have joined them had they been seen in the same keyframe).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from osiris_ros.objects.objects import ObjectMap, ObjectUpdate, PlantObject, VertexSet
from osiris_ros.semantics import PRODUCE_IDS


@dataclass(frozen=True)
class ClusteringConfig:
    """``cluster_tolerance`` [m]: max gap between vertices of one plant (the paper's best: 0.22 m).
    Clusters with fewer than ``min_cluster_size`` or more than ``max_cluster_size`` vertices are
    dropped (noise / not an object), as in PCL and Hydra. An object whose vertices are relabelled
    away below ``min_cluster_size`` is removed."""

    cluster_tolerance: float = 0.22
    min_cluster_size: int = 20
    max_cluster_size: int = 1_000_000
    produce_labels: frozenset[int] = field(default=PRODUCE_IDS)

    def __post_init__(self) -> None:
        if not self.cluster_tolerance > 0:
            raise ValueError(f"cluster_tolerance must be > 0 m, got {self.cluster_tolerance}")
        if not 1 <= self.min_cluster_size <= self.max_cluster_size:
            raise ValueError(
                f"need 1 <= min_cluster_size ({self.min_cluster_size}) <= max_cluster_size "
                f"({self.max_cluster_size})"
            )
        if not self.produce_labels:
            raise ValueError("produce_labels must name at least one semantic class")


def euclidean_cluster_labels(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Cluster index per point (0..k-1, in order of first appearance): connected components of the
    graph joining points closer than ``tolerance``."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    # renumber by first appearance so the output does not depend on scipy's internal order
    _, first = np.unique(comp, return_index=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(np.argsort(first))] = np.arange(len(first))
    return rank[comp]


def extract_clusters(
    points: np.ndarray, labels: np.ndarray, vertex_ids: np.ndarray, config: ClusteringConfig
) -> list[VertexSet]:
    """Euclidean clusters of the produce-labelled vertices within the size bounds, largest first."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels).reshape(-1)
    vertex_ids = np.asarray(vertex_ids).reshape(-1)
    if not len(points) == len(labels) == len(vertex_ids):
        raise ValueError(
            f"extract_clusters: points ({len(points)}), labels ({len(labels)}) and vertex_ids "
            f"({len(vertex_ids)}) must have the same length"
        )
    produce = np.isin(labels, list(config.produce_labels)) & np.all(np.isfinite(points), axis=1)
    p, lab, ids = points[produce], labels[produce], vertex_ids[produce]
    comp = euclidean_cluster_labels(p, config.cluster_tolerance)
    sizes = np.bincount(comp) if len(comp) else np.zeros(0, dtype=np.int64)
    keep = np.flatnonzero((sizes >= config.min_cluster_size) & (sizes <= config.max_cluster_size))
    keep = keep[np.argsort(-sizes[keep], kind="stable")]
    order = np.argsort(comp, kind="stable")
    starts = np.concatenate([[0], np.cumsum(sizes)])
    clusters = []
    for k in keep:
        members = order[starts[k] : starts[k + 1]]
        clusters.append(VertexSet(ids[members], p[members], lab[members]))
    return clusters


class ObjectSegmenter:
    """Turns each keyframe's updated mesh vertices into plant-object updates of an ``ObjectMap``."""

    def __init__(self, config: ClusteringConfig | None = None, objects: ObjectMap | None = None) -> None:
        self.config = config or ClusteringConfig()
        self.objects = objects if objects is not None else ObjectMap()

    def process(
        self, points: np.ndarray, labels: np.ndarray, vertex_ids: np.ndarray, stamp_ns: int
    ) -> ObjectUpdate:
        """Cluster this update's vertices and merge the clusters into the map.

        ``points`` (n,3) in the world frame, ``labels`` (n,) semantic class ids, ``vertex_ids`` (n,)
        mesh vertex ids (unique). Vertices of existing objects that now carry a non-produce label
        leave their object first (Hydra's ``updateOldNodes`` pruning)."""
        clusters = extract_clusters(points, labels, vertex_ids, self.config)
        update = ObjectUpdate()
        touched: set[int] = set()
        self._prune_relabelled(points, labels, vertex_ids, stamp_ns, update, touched)
        for cluster in clusters:
            targets = self._matches(cluster, exclude=None)
            if not targets:
                touched.add(self.objects.add(cluster, stamp_ns).id)
                continue
            keep = targets[0]
            self.objects.set_vertices(keep, self.objects[keep].vertices.union(cluster), stamp_ns)
            self._absorb(keep, targets[1:], stamp_ns, update)
            # Hydra's mergeActiveNodes: the grown object may now match others; merge to a fixpoint
            while more := self._matches(self.objects[keep].vertices, exclude=keep):
                survivor = min([keep, *more])
                self._absorb(survivor, sorted({keep, *more} - {survivor}), stamp_ns, update)
                keep = survivor
            touched.add(keep)
        update.updated = [self.objects[i] for i in sorted(touched) if i in self.objects]
        return update

    def _matches(self, vs: VertexSet, exclude: int | None) -> list[int]:
        """Ids (ascending) of objects that ``vs`` matches (see module docstring)."""
        tol = self.config.cluster_tolerance
        lo, hi, c = vs.bbox_min, vs.bbox_max, vs.centroid
        tree = None
        hits = []
        for oid in self.objects.overlapping(lo, hi, margin=tol):
            if oid == exclude:
                continue
            obj = self.objects[oid]
            o_lo, o_hi = obj.bbox_min, obj.bbox_max
            if (
                np.all((o_lo <= c) & (c <= o_hi))
                or np.all((lo <= obj.centroid) & (obj.centroid <= hi))
                or np.isin(vs.vertex_ids, obj.vertices.vertex_ids, assume_unique=True).any()
            ):
                hits.append(oid)
                continue
            if tree is None:
                tree = cKDTree(vs.points)
            d, _ = tree.query(obj.vertices.points, k=1, distance_upper_bound=tol)
            if np.any(d <= tol):
                hits.append(oid)
        return hits

    def _absorb(self, keep: int, others: list[int], stamp_ns: int, update: ObjectUpdate) -> None:
        """Merge objects ``others`` into ``keep`` and record them as merged."""
        for oid in others:
            merged = self.objects[keep].vertices.union(self.objects[oid].vertices)
            first = min(self.objects[keep].first_seen_ns, self.objects[oid].first_seen_ns)
            self.objects.set_vertices(keep, merged, stamp_ns)
            self.objects[keep].first_seen_ns = first
            self.objects.remove(oid)
            update.removed.append(oid)
            update.merged[oid] = keep
        # an id merged earlier into one now absorbed points at the final survivor
        for src, dst in update.merged.items():
            if dst in others:
                update.merged[src] = keep

    def _prune_relabelled(
        self,
        points: np.ndarray,
        labels: np.ndarray,
        vertex_ids: np.ndarray,
        stamp_ns: int,
        update: ObjectUpdate,
        touched: set[int],
    ) -> None:
        other = ~np.isin(np.asarray(labels).reshape(-1), list(self.config.produce_labels))
        if not other.any() or not len(self.objects):
            return
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)[other]
        ids = np.sort(np.asarray(vertex_ids, dtype=np.int64).reshape(-1)[other])
        finite = np.all(np.isfinite(pts), axis=1)
        if not finite.any():
            return
        lo, hi = pts[finite].min(axis=0), pts[finite].max(axis=0)
        for oid in self.objects.overlapping(lo, hi, margin=self.config.cluster_tolerance):
            obj: PlantObject = self.objects[oid]
            if not np.isin(obj.vertices.vertex_ids, ids, assume_unique=True).any():
                continue
            rest = obj.vertices.without(ids)
            if len(rest) < self.config.min_cluster_size:
                self.objects.remove(oid)
                update.removed.append(oid)
            else:
                self.objects.set_vertices(oid, rest, stamp_ns)
                touched.add(oid)
