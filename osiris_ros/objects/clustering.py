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
vertices. Objects count (are reported) once their vertices, summed over keyframes, stand for
``min_plant_area`` of visible surface, so a plant seen a little at a time from far away still becomes
an object. Sizes are physical (m² of surface), converted to vertex counts with the mesh's vertex
spacing (:func:`vertices_for_area`), so they mean the same whatever the mapping's voxel size. A plant stands
on the ground: its box reaches down to the ground height measured nearby (soil, path and grass
vertices), and its node position is the centre of that box, as Hydra's object nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from skimage.segmentation import watershed

from osiris_ros.objects.objects import GroundHeights, ObjectMap, ObjectUpdate, PlantObject, VertexSet
from osiris_ros.semantics import PRODUCE_IDS
from osiris_ros.settings import setting

MESH_VERTICES_PER_VOXEL_FACE = 1.5
"""Vertices per ``voxel_size``² of surface of a marching-cubes mesh (one vertex per grid edge the
surface crosses) or of a voxel-centre cloud (one per voxel it crosses): a plane of unit normal n
crosses (|n_x| + |n_y| + |n_z|) / s² edges (voxels) per m², 1.5 / s² on average over directions."""


def vertices_for_area(area_m2: float, vertex_spacing: float) -> int:
    """Vertices (at least 1) of a mesh of grid spacing ``vertex_spacing`` [m] covering ``area_m2``."""
    if not vertex_spacing > 0:
        raise ValueError(f"vertex_spacing must be > 0 m, got {vertex_spacing}")
    return max(1, int(np.ceil(MESH_VERTICES_PER_VOXEL_FACE * area_m2 / vertex_spacing**2 - 1e-9)))


@dataclass(frozen=True)
class ClusteringConfig:
    """Parameters of plant-object detection (lengths in metres, areas in m² of visible surface).

    ``cluster_tolerance``: max gap between vertices of one plant (the paper's best: 0.22 m).
    ``vertex_spacing``: the mesh's grid spacing (mapping_node's ``tsdf.voxel_size``), which turns the
    areas below into vertex counts (:func:`vertices_for_area`). ``min_plant_area``: an object is
    reported once its vertices cover that much surface (the smallest part of a plant the camera must
    see to tell a plant; Hydra's 40-vertex minimum at 5 cm is about 0.07 m²); an object whose
    vertices are relabelled away below it is removed. ``min_segment_area``: a part split off a
    cluster of touching canopies must cover that much (a whole plant's visible side, not a lump of
    one canopy). Clusters larger than ``max_plant_area`` are dropped (not an object; 0 = no limit),
    as in PCL and Hydra.
    ``plant_separation``: least distance between the tops of two neighbouring plants (about half
    the closest plant spacing of the crop), used to split touching canopies (0 disables);
    ``min_plant_spacing``: least distance between the centres of two neighbouring plants' visible
    surfaces (somewhat under the crop's closest in-row spacing): parts of a split closer than it are
    lobes of one canopy, reported as one plant (0 disables; ``ObjectSegmenter._regroup``);
    ``height_map_resolution``: cell of the canopy height model.
    ``ground_labels`` (soil, path, grass): classes whose vertices give the ground height, averaged
    per ``ground_cell``; a plant's box reaches down to the ground found within
    ``ground_search_radius`` of it (0 disables)."""

    cluster_tolerance: float = setting(0.22, "m; closer vertices join one object", lo=0, lo_open=True)
    vertex_spacing: float = setting(0.1, "m; the mesh's voxel size (mapping_node tsdf.voxel_size)", lo=0,
                                    lo_open=True)
    min_plant_area: float = setting(0.1, "m²; visible surface of the smallest reported plant", lo=0,
                                    lo_open=True)
    min_segment_area: float = setting(0.25, "m²; least surface of a plant split off touching canopies",
                                      lo=0, lo_open=True)
    max_plant_area: float = setting(0.0, "m²; larger clusters are dropped (0 = no limit)", lo=0)
    produce_labels: frozenset[int] = setting(PRODUCE_IDS, "class ids clustered into plants", lo=0, hi=255)
    plant_separation: float = setting(0.35, "m; least distance between plant tops (0 = no split)", lo=0)
    min_plant_spacing: float = setting(
        0.5, "m; parts of a split whose centres lie closer are one plant (0 = never joined)", lo=0)
    height_map_resolution: float = setting(0.1, "m; canopy height model cell", lo=0, lo_open=True)
    crown_smoothing: float = setting(0.1, "m; Gaussian sigma of the canopy height model (0 = none)", lo=0)
    ground_labels: frozenset[int] = setting(frozenset({1, 2, 7}), "class ids of the ground", lo=0, hi=255)
    ground_cell: float = setting(0.5, "m; ground height cell", lo=0, lo_open=True)
    ground_search_radius: float = setting(5.0, "m; 0 = boxes not ground-anchored", lo=0)

    @property
    def min_vertices(self) -> int:
        """Vertices of the smallest reported plant (``min_plant_area`` at ``vertex_spacing``)."""
        return vertices_for_area(self.min_plant_area, self.vertex_spacing)

    @property
    def min_segment_vertices(self) -> int:
        return vertices_for_area(self.min_segment_area, self.vertex_spacing)

    @property
    def max_vertices(self) -> int | None:
        """Vertices of the largest cluster kept (None: no limit)."""
        return vertices_for_area(self.max_plant_area, self.vertex_spacing) if self.max_plant_area else None

    def __post_init__(self) -> None:
        if not self.cluster_tolerance > 0:
            raise ValueError(f"cluster_tolerance must be > 0 m, got {self.cluster_tolerance}")
        if not (self.vertex_spacing > 0 and self.min_plant_area > 0 and self.min_segment_area > 0):
            raise ValueError(
                f"need vertex_spacing (got {self.vertex_spacing} m), min_plant_area (got "
                f"{self.min_plant_area} m²) and min_segment_area (got {self.min_segment_area} m²) > 0"
            )
        if self.max_plant_area and self.max_plant_area < self.min_plant_area:
            raise ValueError(
                f"need max_plant_area ({self.max_plant_area} m²) = 0 (no limit) or >= min_plant_area "
                f"({self.min_plant_area} m²)"
            )
        if not self.produce_labels:
            raise ValueError("produce_labels must name at least one semantic class")
        if self.ground_search_radius < 0 or not self.ground_cell > 0:
            raise ValueError(
                f"need ground_search_radius >= 0 m (got {self.ground_search_radius}) and ground_cell > 0 m "
                f"(got {self.ground_cell})"
            )
        if self.plant_separation < 0 or self.min_plant_spacing < 0 or not self.height_map_resolution > 0:
            raise ValueError(
                f"need plant_separation >= 0 m (got {self.plant_separation}), min_plant_spacing >= 0 m "
                f"(got {self.min_plant_spacing}) and height_map_resolution > 0 m (got "
                f"{self.height_map_resolution})"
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
    points: np.ndarray, labels: np.ndarray, vertex_ids: np.ndarray, config: ClusteringConfig,
    min_vertices: int | None = None,
) -> list[VertexSet]:
    """Euclidean clusters of the produce-labelled vertices within the size bounds (``min_vertices``,
    default the config's ``min_vertices``, up to its ``max_vertices``), largest first."""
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
    lo = config.min_vertices if min_vertices is None else min_vertices
    hi = config.max_vertices or np.iinfo(np.int64).max
    keep = np.flatnonzero((sizes >= lo) & (sizes <= hi))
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
    model assigns cells to tops, and each vertex takes its cell's segment. Basins covering less than
    ``min_segment_area``, and cells that no flood reaches (a gap in the model), join the nearest big
    basin."""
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
    if config.crown_smoothing > 0:  # normalised convolution: a Gaussian over the occupied cells only
        sigma = config.crown_smoothing / res
        weight = ndimage.gaussian_filter(occupied.astype(np.float64), sigma, mode="constant")
        total = ndimage.gaussian_filter(np.where(occupied, height, 0.0), sigma, mode="constant")
        height = np.where(occupied, total / np.maximum(weight, 1e-12), -np.inf)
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
    # a basin covering less than min_segment_area is no plant: its cells join the nearest big basin
    # (as do cells no flood reached)
    counts = np.bincount(cells[ij[:, 0], ij[:, 1]], minlength=len(kept) + 1)
    small = counts < config.min_segment_vertices
    small[0] = True
    if small[1:].all():
        return np.zeros(len(points), dtype=np.int64)
    orphan = small[cells]
    if orphan.any():
        _, (ni, nj) = ndimage.distance_transform_edt(orphan, return_indices=True)
        cells = cells[ni, nj]
    _, seg = np.unique(cells[ij[:, 0], ij[:, 1]], return_inverse=True)
    return seg.reshape(-1)


def join_close(centres: np.ndarray, weights: np.ndarray, spacing: float) -> np.ndarray:
    """Group index (0..g-1, in order of each group's first item) of items at bird's-eye ``centres``
    (k, 2) of ``weights`` (k,): the two groups whose weighted centres lie closest are joined, again
    and again while that distance is under ``spacing`` (agglomerative, centroid linkage; weighted by
    the parts' vertex counts, which scipy's ``linkage(method="centroid")`` cannot take)."""
    k = len(centres)
    parent = np.arange(k)
    if k <= 1 or spacing <= 0:
        return parent
    weight = np.asarray(weights, dtype=np.float64).copy()
    total = np.asarray(centres, dtype=np.float64)[:, :2] * weight[:, None]
    alive = np.ones(k, dtype=bool)
    while alive.sum() > 1:
        centre = total / np.maximum(weight, 1e-12)[:, None]
        dist = np.linalg.norm(centre[:, None] - centre[None], axis=2)
        dist[~(alive[:, None] & alive[None])] = np.inf
        np.fill_diagonal(dist, np.inf)
        a, b = sorted(np.unravel_index(int(np.argmin(dist)), dist.shape))
        if not dist[a, b] < spacing:
            break
        weight[a] += weight[b]
        total[a] += total[b]
        alive[b] = False
        parent[parent == b] = a
    return np.unique(parent, return_inverse=True)[1]


class ObjectSegmenter:
    """Turns each keyframe's updated mesh vertices into plant-object updates of an ``ObjectMap``."""

    def __init__(self, config: ClusteringConfig | None = None, objects: ObjectMap | None = None) -> None:
        self.config = config or ClusteringConfig()
        self.objects = objects if objects is not None else ObjectMap()
        self.ground = GroundHeights(self.config.ground_cell)
        self._reported: set[int] = set()  # ids consumers know (published at least once, not removed)
        # objects (segments) grouped into plants (``min_plant_spacing``): object -> its plant's id
        # (the group's oldest object), and plant id -> the objects of the group
        self._plant_of: dict[int, int] = {}
        self._members: dict[int, list[int]] = {}
        self._held: set[int] = set()  # parts kept alone as new in the last update (``_regroup``)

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
        clusters = extract_clusters(points, labels, vertex_ids, self.config, min_vertices=1)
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
        affected = self._regroup(touched | set(update.removed) | self._held, stamp_ns)
        return self._report(update, affected)

    def _regroup(self, touched: set[int], stamp_ns: int) -> set[int]:
        """Group the objects around ``touched`` into plants and return every object id concerned.

        The crown split cuts a lobed canopy, or the noisy stereo surface of its side, into parts; the
        centres of neighbouring plants lie a spacing apart, so parts whose centres are closer than
        ``min_plant_spacing`` are one plant (:func:`join_close`). The parts stay objects of their own,
        with the ids the overlap of vertices gives them, and only the reported plant is their union
        under the id of its oldest part: a plant's id then survives its parts being cut, joined and
        re-cut as more of it is seen. A part first seen in this keyframe stays alone until the next
        update (it is often the first glimpse of the next plant at the edge of the view, whose centre
        lies too near its neighbour's), which groups it again whether or not it sees more of it: a
        part no later keyframe touches would otherwise stay a plant of its own however near its
        neighbour (on the demo's near lines, 3 of the 10 estimates too many)."""
        near = {i for i in touched if i in self.objects}
        spacing = self.config.min_plant_spacing
        if spacing > 0:
            reach = np.array([spacing, spacing, np.inf])
            for i in list(near):
                c = self.objects[i].centroid
                near.update(self.objects.overlapping(c - reach, c + reach))
        for i in list(near | touched):  # whole groups, members removed from the map included
            near.update(self._members.get(self._plant_of.get(i, i), ()))
        for plant in {self._plant_of.pop(i, i) for i in near}:  # whole groups: dissolve them
            self._members.pop(plant, None)
        ids = sorted(i for i in near if i in self.objects)
        old = [i for i in ids if self.objects[i].first_seen_ns < stamp_ns]
        self._held = {i for i in ids if i not in old}
        groups: list[list[int]] = [[i] for i in sorted(self._held)]
        if old:
            objs = [self.objects[i] for i in old]
            centres = np.array([o.centroid[:2] for o in objs])
            which = join_close(centres, np.array([len(o.vertices) for o in objs]), spacing)
            groups += [[old[j] for j in np.flatnonzero(which == g)] for g in range(int(which.max()) + 1)]
        for members in groups:
            plant = min(members, key=lambda i: (self.objects[i].first_seen_ns, i))
            self._members[plant] = members
            for i in members:
                self._plant_of[i] = plant
        return near

    def _plant(self, plant: int) -> PlantObject:
        """The reported plant ``plant``: its object, or the union of its group's objects."""
        members = self._members.get(plant, [plant])
        if len(members) == 1:
            return self.objects[plant]
        objs = [self.objects[i] for i in members]
        vertices = VertexSet.empty()
        for o in objs:
            vertices = vertices.union(o.vertices)
        return PlantObject(plant, vertices, min(o.first_seen_ns for o in objs),
                           max(o.last_seen_ns for o in objs), self._ground_below(vertices.position))

    def _report(self, internal: ObjectUpdate, affected: set[int]) -> ObjectUpdate:
        """The update as consumers see it: one plant per group of objects (``_regroup``), counted once
        it holds ``min_vertices`` vertices (``min_plant_area``); a plant reported before that shrinks
        below it, vanishes or joins another is removed (joined: merged into that one)."""
        plants = {self._plant_of[i]: self._plant(self._plant_of[i]) for i in affected if i in self.objects}
        big = {i for i, o in plants.items() if len(o.vertices) >= self.config.min_vertices}
        gone = {i for i in affected if i in self._reported and i not in big}
        # into: the object a removed one was merged into, or the plant a joined one now belongs to
        into = {**internal.merged, **{i: self._plant_of[i] for i in gone if self._plant_of.get(i, i) != i}}
        merged = {a: self._plant_of.get(b, b) for a, b in sorted(into.items()) if a in gone}
        out = ObjectUpdate(
            updated=[plants[i] for i in sorted(big)],
            removed=sorted(gone),
            merged={a: b for a, b in merged.items() if b in big},
        )
        self._reported = (self._reported - gone) | big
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
            if len(rest) < self.config.min_vertices:
                self.objects.remove(oid)
                update.removed.append(oid)
            else:
                self.objects.set_vertices(oid, rest, stamp_ns)
                touched.add(oid)
