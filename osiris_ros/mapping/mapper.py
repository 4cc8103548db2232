"""The mapping stage (paper III-A, III-B): layers 1-2 from each keyframe, without ROS.

Per keyframe, :meth:`Mapper.process`:

1. fuses the keyframe's depth and class images into the semantic TSDF (``mapping/tsdf.py``);
2. extracts the mesh of the active blocks (marching cubes), labels its vertices by class votes and
   gives them stable ids (``mapping/mesh.py``); blocks beyond the active radius have their mesh
   archived and leave the TSDF;
3. builds the robot-centred occupancy window of the surface (``OccupancyWindow``), its ESDF, GVD and
   sparse path graph (``mapping/esdf.py``, ``gvd.py``, ``path_graph.py``), and links every path node
   to its nearest mesh vertex (layer 1 <-> 2, a k-d tree over the active mesh);
4. returns a :class:`MapperUpdate`: the mesh vertices this keyframe created or changed (what the plant
   clustering consumes), the ids of vertices that vanished from the surface (republished with the
   class ``unknown`` so that consumers drop them), the active mesh, the places message, timings.

The same object runs in mapping_node, offline (``scripts/eval_mapping.py``) and in benchmarks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from osiris_ros.mapping.esdf import OccupancyWindow
from osiris_ros.mapping.mesh import (
    BlockMesher,
    Mesh,
    MeshArchive,
    SerialIds,
    edge_blocks,
    isin_ids,
    merge_meshes,
    save_ply,
)
from osiris_ros.mapping.path_graph import PathGraphUpdate
from osiris_ros.mapping.places import PlacesConfig, PlacesPipeline
from osiris_ros.mapping.places_msg import MeshLink, PlaceRecord, PlacesMessage
from osiris_ros.mapping.tsdf import SemanticTsdf, TsdfConfig, pack_block_keys
from osiris_ros.settings import setting, validate

UNKNOWN_LABEL = 0


@dataclass(frozen=True)
class MapperConfig:
    """``tsdf``: the semantic TSDF. ``window_radius`` [m]: horizontal radius of the occupancy window
    handed to the ESDF (at most the TSDF's active radius). ``vertex_move_threshold`` [m]: a vertex
    that moved less than this and kept its label is not republished. ``build_paths``: run layer 2
    (``mapping/places.py``: ESDF, GVD, path graph, configured by :class:`Mapper`'s ``places``)."""

    tsdf: TsdfConfig = field(default_factory=TsdfConfig)
    window_radius: float = setting(8.0, "m; radius of the ESDF window around the robot", lo=0, lo_open=True)
    vertex_move_threshold: float = setting(0.01, "m; smaller vertex moves are not republished", lo=0)
    build_paths: bool = setting(True, "build layer 2 (ESDF, GVD, path graph)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class VertexBatch:
    """Mesh vertices: positions (N,3) float32, labels (N,) uint8, ids (N,) uint32."""

    points: np.ndarray
    labels: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class MapperUpdate:
    stamp_ns: int
    vertices: VertexBatch  # created or changed this keyframe, plus vanished ones labelled unknown
    mesh: Mesh  # the active mesh
    places: PlacesMessage
    timings_ms: dict[str, float]
    archived_blocks: int = 0
    window: OccupancyWindow | None = None  # what layer 2 got (None when it is off)


class Mapper:
    """Layers 1-2 of one robot's map; feed it keyframes in time order."""

    def __init__(self, config: MapperConfig | None = None, places: PlacesConfig | None = None) -> None:
        self.config = config or MapperConfig()
        self.tsdf = SemanticTsdf(self.config.tsdf)
        self.archive = MeshArchive()
        # ids of archived blocks' vertices leave RAM (and come back if the robot does)
        self.ids = SerialIds(group=partial(edge_blocks, block_resolution=self.config.tsdf.block_resolution))
        self.mesher = BlockMesher(self.tsdf, self.ids)
        self._prev_ids = np.zeros(0, np.uint32)  # sorted ids of the last active mesh
        self._prev_points = np.zeros((0, 3), np.float32)
        self._prev_labels = np.zeros(0, np.uint8)
        self.mesh = Mesh.empty()
        self.keyframes = 0
        self.places = PlacesPipeline(places) if self.config.build_paths else None

    # ------------------------------------------------------------------ per keyframe
    def process(self, depth: np.ndarray, labels: np.ndarray, K: np.ndarray, T_odom_cam: np.ndarray,  # noqa: N803
                stamp_ns: int, frame_id: str = "odom") -> MapperUpdate:
        """Integrate one keyframe (z-depth [m], class ids, 3x3 ``K``, left optical frame pose in odom)."""
        t = {}
        t0 = time.perf_counter()
        stats = self.tsdf.integrate(depth, labels, K, T_odom_cam)
        t1 = time.perf_counter()
        self.mesher.update(stats.blocks)
        position = np.asarray(T_odom_cam, dtype=np.float64)[:3, 3]
        far = self.tsdf.blocks_beyond(position)
        archived_ids = np.zeros(0, np.uint32)
        if len(far):
            piece = self.mesher.pop(far)
            self.archive.add(piece)
            self.tsdf.erase_blocks(far)
            self.ids.spill(pack_block_keys(self.tsdf.active_blocks()[0]))
            archived_ids = piece.ids
        mesh = self.mesher.mesh()
        self.mesh = mesh
        vertices = self._changed_vertices(mesh, archived_ids)
        t2 = time.perf_counter()
        t["tsdf_integration"] = 1e3 * (t1 - t0)
        t["meshing"] = 1e3 * (t2 - t1)
        places = PlacesMessage(int(stamp_ns), frame_id)
        window = None
        if self.places is not None:
            window = self.occupancy_window(position)
            places = places_message(self.places.update(window), int(stamp_ns), frame_id)
            pt = self.places.timings
            t.update(esdf=pt.esdf_ms, gvd=pt.gvd_ms, sparsification=pt.sparsify_ms)
            t3 = time.perf_counter()
            places = self._link_places(places)
            t["place_mesh_links"] = 1e3 * (time.perf_counter() - t3)
        self.keyframes += 1
        return MapperUpdate(int(stamp_ns), vertices, mesh, places, t, len(far), window)

    def _changed_vertices(self, mesh: Mesh, archived_ids: np.ndarray) -> VertexBatch:
        """Vertices new, moved or relabelled since the last keyframe, plus vanished ones as unknown."""
        ids, pts, lab = mesh.ids, mesh.vertices.astype(np.float32), mesh.labels
        if len(ids) > 1 and not (ids[1:] > ids[:-1]).all():  # the mesher's are sorted already
            order = np.argsort(ids)
            ids, pts, lab = ids[order], pts[order], lab[order]
        pos = np.searchsorted(self._prev_ids, ids)
        pos_c = np.minimum(pos, max(len(self._prev_ids) - 1, 0))
        known = (self._prev_ids[pos_c] == ids) if len(self._prev_ids) else np.zeros(len(ids), bool)
        changed = ~known
        if known.any():
            k = np.flatnonzero(known)
            step = np.linalg.norm(pts[k] - self._prev_points[pos_c[k]], axis=1)
            moved = step > self.config.vertex_move_threshold
            relabelled = lab[k] != self._prev_labels[pos_c[k]]
            changed[k] = moved | relabelled
        vanished = ~isin_ids(self._prev_ids, ids)
        vanished &= ~np.isin(self._prev_ids, archived_ids)
        out = VertexBatch(
            np.concatenate([pts[changed], self._prev_points[vanished]]),
            np.concatenate([lab[changed], np.full(int(vanished.sum()), UNKNOWN_LABEL, np.uint8)]),
            np.concatenate([ids[changed], self._prev_ids[vanished]]),
        )
        self._prev_ids, self._prev_points, self._prev_labels = ids, pts, lab
        return out

    def _link_places(self, places: PlacesMessage) -> PlacesMessage:
        """Each path node -> its nearest active mesh vertex (layer 1 <-> 2 edge)."""
        if not places.nodes or not len(self.mesh):
            return places
        # exact nearest neighbours either way; a sliding-midpoint tree builds in ~60 % of the time
        tree = cKDTree(self.mesh.vertices, balanced_tree=False, compact_nodes=False)
        _, nearest = tree.query(np.array([n.position for n in places.nodes]), k=1)
        nodes = []
        for n, k in zip(places.nodes, nearest.tolist(), strict=True):
            link = MeshLink(int(self.mesh.ids[k]), tuple(float(v) for v in self.mesh.vertices[k]),
                            int(self.mesh.labels[k]))
            nodes.append(PlaceRecord(n.id, n.position, n.distance, n.num_basis_points, link))
        return replace(places, nodes=tuple(nodes))

    # ------------------------------------------------------------------ layer 2 input
    def occupancy_window(self, position: np.ndarray) -> OccupancyWindow:
        """The ``OccupancyWindow`` (mapping/esdf.py) of the active TSDF around ``position``."""
        c = self.config.tsdf
        origin_idx, observed, occupied, labels = self.tsdf.window_masks(position, self.config.window_radius)
        return OccupancyWindow(
            origin=origin_idx.astype(np.float64) * c.voxel_size,
            voxel_size=float(c.voxel_size),
            occupied=occupied,
            observed=observed,
            labels=labels,
            robot_position=np.asarray(position, dtype=np.float64).copy(),
        )

    # ------------------------------------------------------------------ whole run
    def full_mesh(self) -> Mesh:
        """The whole run's mesh: the archive and the active mesh, joined by vertex id."""
        return merge_meshes([self.archive.mesh(), self.mesh])

    def save_mesh(self, path: str | Path) -> Path:
        return save_ply(self.full_mesh(), path)


def places_message(up: PathGraphUpdate, stamp_ns: int, frame_id: str) -> PlacesMessage:
    """The places message of a path-graph update (the mapper adds the mesh links)."""
    nodes = tuple(PlaceRecord(int(n.id), tuple(float(v) for v in n.position), float(n.clearance),
                              int(n.basis_count)) for n in up.nodes)
    return PlacesMessage(stamp_ns, frame_id, nodes, tuple((int(a), int(b)) for a, b in up.edges),
                         tuple(int(r) for r in up.removed),
                         tuple((int(a), int(b)) for a, b in up.removed_edges))
