"""3D object detection on the semantic mesh (paper III-C): Euclidean clustering + merging.

Euclidean clustering (Rusu, "Semantic 3D Object Maps for Everyday Manipulation in Human Living
Environments", 2009, sec. 6.2; PCL ``EuclideanClusterExtraction``) joins two vertices when they lie
less than ``cluster_tolerance`` apart; the clusters are the connected components of that
neighbourhood graph, built here at once with a k-d tree pair query and sparse connected components
(no per-point region growing). Only produce-labelled vertices (``semantics.PRODUCE_IDS``) are
clustered, so only plants enter the graph.

Merging follows Hydra's mesh segmenter (Hughes et al., RSS 2022, ``MeshSegmenter::updateGraph`` and
``mergeActiveNodes``) so that a bush seen from many keyframes is one object with a stable id. A new
cluster matches an existing object when they share a mesh vertex, when one's bounding box contains
the other's position (Hydra's test, both ways), or when some pair of their vertices is within
``cluster_tolerance`` (the clustering would have joined them had they been seen together).

Canopies of neighbouring plants in a planting line often touch, so one Euclidean cluster can hold
several plants. Each new cluster and the objects it matches are therefore re-split into plants
together (``split_plants``: crown delineation on a canopy height model), and each resulting segment
keeps the id of the old object it shares most vertices with (the oldest surviving a merge) or gets a
new one; old ids left without a segment are reported as merged into the segment that took their
vertices. Objects count (are reported) once they hold ``min_cluster_size`` vertices, summed over
keyframes, so a plant seen a little at a time from far away still becomes an object. A plant stands
on the ground: its box reaches down to the ground height measured nearby (soil, path and grass
vertices), and its node position is the centre of that box, as Hydra's object nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from skimage.segmentation import watershed

from osiris_ros.objects.objects import GroundHeights, ObjectMap, ObjectUpdate, PlantObject, VertexSet
from osiris_ros.semantics import PRODUCE_IDS
from osiris_ros.settings import setting


@dataclass(frozen=True)
class ClusteringConfig:
    """Parameters of plant-object detection (lengths in metres).

    ``cluster_tolerance``: max gap between vertices of one plant (the paper's best: 0.22 m).
    ``min_cluster_size`` [vertices] (Hydra's 40): an object is reported once it holds that many
    vertices, and a split never leaves a smaller plant; clusters of more than
    ``max_cluster_size`` vertices are dropped (not an object), as in PCL and Hydra. An object
    whose vertices are relabelled away below ``min_cluster_size`` is removed.
    ``plant_separation``: least distance between the tops of two neighbouring plants (about half
    the closest plant spacing of the crop), used to split touching canopies (0 disables);
    ``height_map_resolution``: cell of the canopy height model.
    ``ground_labels`` (soil, path, grass): classes whose vertices give the ground height, averaged
    per ``ground_cell``; a plant's box reaches down to the ground found within
    ``ground_search_radius`` of it (0 disables)."""

    cluster_tolerance: float = setting(0.22, "m; closer vertices join one object", lo=0, lo_open=True)
    min_cluster_size: int = setting(40, "vertices of a reported object", lo=1)
    max_cluster_size: int = setting(1_000_000, "vertices; larger clusters are dropped", lo=1)
    produce_labels: frozenset[int] = setting(PRODUCE_IDS, "class ids clustered into plants", lo=0, hi=255)
    plant_separation: float = setting(0.35, "m; least distance between plant tops (0 = no split)", lo=0)
    height_map_resolution: float = setting(0.1, "m; canopy height model cell", lo=0, lo_open=True)
    ground_labels: frozenset[int] = setting(frozenset({1, 2, 7}), "class ids of the ground", lo=0, hi=255)
    ground_cell: float = setting(0.5, "m; ground height cell", lo=0, lo_open=True)
    ground_search_radius: float = setting(5.0, "m; 0 = boxes not ground-anchored", lo=0)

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
        if self.ground_search_radius < 0 or not self.ground_cell > 0:
            raise ValueError(
                f"need ground_search_radius >= 0 m (got {self.ground_search_radius}) and ground_cell > 0 m "
                f"(got {self.ground_cell})"
            )
        if self.plant_separation < 0 or not self.height_map_resolution > 0:
            raise ValueError(
                f"need plant_separation >= 0 m (got {self.plant_separation}) and height_map_resolution "
                f"> 0 m (got {self.height_map_resolution})"
            )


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


def split_plants(points: np.ndarray, config: ClusteringConfig) -> np.ndarray:
    """Segment index per point (0..k-1) splitting one cluster into plants whose canopies touch.

    Individual-crown delineation on a canopy height model, as for trees in orchards and forests
    (Koch, Heyder and Weinacker, "Detection of individual tree crowns in airborne lidar data", 2006;
    local-maximum markers of Popescu and Wynne, 2004): the highest vertex per bird's-eye cell forms the
    height model, its local maxima at least ``plant_separation`` apart (greedy non-maximum
    suppression, highest first) mark the plant tops, a marker-controlled watershed of the inverted
    model assigns cells to tops, and each vertex takes its cell's segment. Basins of fewer than
    ``min_cluster_size`` vertices, and cells that no flood reaches (a gap in the model), join the
    nearest big basin."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0 or config.plant_separation == 0:
        return np.zeros(len(points), dtype=np.int64)
    res = config.height_map_resolution
    lo = points[:, :2].min(axis=0)
    ij = np.floor((points[:, :2] - lo) / res).astype(np.int64)
    shape = tuple(ij.max(axis=0) + 1)
    height = np.full(shape, -np.inf)
    np.maximum.at(height, (ij[:, 0], ij[:, 1]), points[:, 2])
    occupied = np.isfinite(height)
    floor = height[occupied].min() - 1.0
    filled = np.where(occupied, height, floor)
    k = max(1, int(round(config.plant_separation / res)))
    di, dj = np.mgrid[-k : k + 1, -k : k + 1]
    peaks = np.argwhere(
        occupied & (filled == ndimage.maximum_filter(filled, footprint=di**2 + dj**2 <= k * k))
    )
    peaks = peaks[np.argsort(-filled[tuple(peaks.T)], kind="stable")]
    kept: list[np.ndarray] = []
    for pk in peaks:  # greedy NMS: a few peaks per cluster
        if all(np.sum((pk - q) ** 2) > k * k for q in kept):
            kept.append(pk)
    if len(kept) <= 1:
        return np.zeros(len(points), dtype=np.int64)
    markers = np.zeros(shape, dtype=np.int64)
    for m, pk in enumerate(kept, start=1):
        markers[tuple(pk)] = m
    cells = watershed(-filled, markers, mask=occupied)
    # a basin holding fewer than min_cluster_size vertices is no plant: its cells join the nearest
    # big basin (as do cells no flood reached)
    counts = np.bincount(cells[ij[:, 0], ij[:, 1]], minlength=len(kept) + 1)
    small = counts < config.min_cluster_size
    small[0] = True
    if small[1:].all():
        return np.zeros(len(points), dtype=np.int64)
    orphan = small[cells]
    if orphan.any():
        _, (ni, nj) = ndimage.distance_transform_edt(orphan, return_indices=True)
        cells = cells[ni, nj]
    _, seg = np.unique(cells[ij[:, 0], ij[:, 1]], return_inverse=True)
    return seg.reshape(-1)


class ObjectSegmenter:
    """Turns each keyframe's updated mesh vertices into plant-object updates of an ``ObjectMap``."""

    def __init__(self, config: ClusteringConfig | None = None, objects: ObjectMap | None = None) -> None:
        self.config = config or ClusteringConfig()
        self.objects = objects if objects is not None else ObjectMap()
        self.ground = GroundHeights(self.config.ground_cell)
        self._reported: set[int] = set()  # ids consumers know (published at least once, not removed)

    def process(
        self, points: np.ndarray, labels: np.ndarray, vertex_ids: np.ndarray, stamp_ns: int
    ) -> ObjectUpdate:
        """Cluster this update's vertices and merge the clusters into the map.

        ``points`` (n,3) in the world frame, ``labels`` (n,) semantic class ids, ``vertex_ids`` (n,)
        mesh vertex ids (unique). Vertices of existing objects that now carry a non-produce label
        leave their object first (Hydra's ``updateOldNodes`` pruning). Each new cluster and the
        objects it matches form a region that is re-split into plants (``split_plants``); the
        resulting segments inherit the ids of the objects they share most vertices with."""
        # small clusters are kept: a plant seen a little per keyframe (far away) grows across keyframes
        clusters = extract_clusters(points, labels, vertex_ids, replace(self.config, min_cluster_size=1))
        update = ObjectUpdate()
        touched: set[int] = set()
        self._prune_relabelled(points, labels, vertex_ids, stamp_ns, update, touched)
        if self.config.ground_search_radius > 0:
            ground = np.isin(np.asarray(labels).reshape(-1), list(self.config.ground_labels))
            self.ground.add(np.asarray(points, dtype=np.float64).reshape(-1, 3)[ground])
        for cluster_idx, object_ids in self._groups(clusters):
            region = VertexSet.empty()
            for oid in object_ids:
                region = region.union(self.objects[oid].vertices)
            for k in cluster_idx:
                region = region.union(clusters[k])
            touched |= self._resegment(region, object_ids, stamp_ns, update)
        for oid in touched:
            if oid in self.objects:
                self.objects.set_ground(oid, self._ground_below(self.objects[oid].vertices.position))
        return self._report(update, touched)

    def _report(self, internal: ObjectUpdate, touched: set[int]) -> ObjectUpdate:
        """The update as consumers see it: objects count once they hold ``min_cluster_size``
        vertices; an object reported before that shrinks below it (or vanishes) is removed."""
        big = {
            i
            for i in touched
            if i in self.objects and len(self.objects[i].vertices) >= self.config.min_cluster_size
        }
        gone = [i for i in internal.removed if i in self._reported]
        gone += sorted(i for i in touched if i in self._reported and i in self.objects and i not in big)
        out = ObjectUpdate(
            updated=[self.objects[i] for i in sorted(big)],
            removed=gone,
            merged={a: b for a, b in internal.merged.items() if a in self._reported and b in big},
        )
        self._reported = (self._reported - set(gone)) | big
        return out

    def _ground_below(self, position: np.ndarray) -> float | None:
        if self.config.ground_search_radius == 0:
            return None
        z = float(self.ground.at(position[:2], self.config.ground_search_radius)[0])
        return None if np.isnan(z) else z

    def _groups(self, clusters: list[VertexSet]) -> list[tuple[list[int], list[int]]]:
        """Connected groups of (clusters, existing objects) under the match relation, in cluster order."""
        parent: dict[tuple[str, int], tuple[str, int]] = {}

        def find(x):
            parent.setdefault(x, x)
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for k, cluster in enumerate(clusters):
            find(("c", k))
            for oid in self._matches(PlantObject(-1, cluster, 0, 0, self._ground_below(cluster.position))):
                parent[find(("o", oid))] = find(("c", k))
        groups: dict[tuple[str, int], tuple[list[int], list[int]]] = {}
        for key in sorted(parent):
            kind, idx = key
            group = groups.setdefault(find(key), ([], []))
            group[0 if kind == "c" else 1].append(idx)
        return sorted(groups.values(), key=lambda g: g[0][0])

    def _resegment(
        self, region: VertexSet, old_ids: list[int], stamp_ns: int, update: ObjectUpdate
    ) -> set[int]:
        """Split ``region`` into plants and give each segment an id: the old object it shares most
        vertices with (each old id once, largest overlap first) or a new one; old ids left without a
        segment are merged into the segment holding most of their vertices."""
        seg = split_plants(region.points, self.config)
        sizes = np.bincount(seg)
        order = np.argsort(-sizes, kind="stable")
        segments = [region.subset(seg == s) for s in order if sizes[s] > 0]
        overlap = np.array(
            [
                [
                    np.isin(sg.vertex_ids, self.objects[o].vertices.vertex_ids, assume_unique=True).sum()
                    for o in old_ids
                ]
                for sg in segments
            ],
            dtype=np.int64,
        ).reshape(len(segments), len(old_ids))
        owner: dict[int, int] = {}  # segment index -> object id
        for flat in np.argsort(-overlap, axis=None, kind="stable"):
            s, o = divmod(int(flat), len(old_ids))
            if overlap[s, o] == 0:
                break
            if s not in owner and old_ids[o] not in owner.values():
                owner[s] = old_ids[o]
        first_seen = {o: self.objects[o].first_seen_ns for o in old_ids}
        for s, sg in enumerate(segments):
            if s in owner:
                self.objects.set_vertices(owner[s], sg, stamp_ns)
            else:
                owner[s] = self.objects.add(sg, stamp_ns).id
        for o_idx, oid in enumerate(old_ids):
            if oid in owner.values():
                continue
            self.objects.remove(oid)
            update.removed.append(oid)
            if len(segments) and overlap[:, o_idx].max() > 0:
                into = owner[int(np.argmax(overlap[:, o_idx]))]
                update.merged[oid] = into
                self.objects[into].first_seen_ns = min(self.objects[into].first_seen_ns, first_seen[oid])
        return set(owner.values())

    def _matches(self, cand: PlantObject) -> list[int]:
        """Ids (ascending) of the objects a candidate (a new cluster) matches (see module docstring)."""
        tol = self.config.cluster_tolerance
        vs, lo, hi, c = cand.vertices, cand.bbox_min, cand.bbox_max, cand.position
        tree = None
        hits = []
        for oid in self.objects.overlapping(lo, hi, margin=tol):
            obj = self.objects[oid]
            o_lo, o_hi = obj.bbox_min, obj.bbox_max
            if (
                np.all((o_lo <= c) & (c <= o_hi))
                or np.all((lo <= obj.position) & (obj.position <= hi))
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
