"""Scene-graph updater (paper III-D): folds each keyframe's places, plant objects and their mesh
links into the six-layer graph, then reasons over ALL plants for layers 4-6 (III-E ... III-G).

Per keyframe (one :meth:`SceneGraphUpdater.update` call, one :class:`Delta`):

1. places (layer 2) with their traversability edges and nearest mesh vertex (layer 1);
2. plant objects (layer 3) from ``/osiris/objects``: upserted under their stable object id (the node
   ``name``), linked to their anchor mesh vertex; removed / merged ids are deleted with their edges
   and orphaned mesh vertices;
3. reasoning over every plant (``osiris_ros.reasoning``), warm-started from the previous keyframe's
   structure: planting lines, rows, sections are upserted under the reasoning's stable ids, with
   edges plant->line, line->row (a line may be in two rows), row->section, and path->row for places
   lying inside a row's lane.

The ``/osiris/places`` document it reads is parsed by ``osiris_ros/mapping/places_msg.py`` (the one
places codec, shared with the mapping stage that writes it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from osiris_ros.graph.path_links import places_in_rows
from osiris_ros.graph.scene_graph import (
    Delta,
    Layer,
    LineAttrs,
    MeshVertexAttrs,
    PlaceAttrs,
    PlantAttrs,
    RowAttrs,
    SceneGraph,
    SectionAttrs,
)
from osiris_ros.mapping.places_msg import (  # noqa: F401 (re-exported: the places codec lives there)
    PLACES_SCHEMA,
    MeshLink,
    PlaceRecord,
    PlacesMessage,
    places_from_json,
)
from osiris_ros.objects.messages import ObjectsMessage
from osiris_ros.reasoning.lines import PlantingLine
from osiris_ros.reasoning.rows import Row
from osiris_ros.reasoning.scene import SceneConfig, SceneReasoner
from osiris_ros.reasoning.sections import Section
from osiris_ros.settings import setting


@dataclass
class UpdaterConfig:
    """``farm``: the farm profile of the reasoning (row spacing bounds, parallel tolerance, CORAL
    lambda/beta...); ``reason_every``: run the scene-level reasoning every n-th update (1 = every
    keyframe, as in the paper)."""

    farm: SceneConfig = field(default_factory=SceneConfig)
    reason_every: int = setting(1, "keyframes between two runs of the scene-level reasoning", lo=1)


@dataclass
class UpdateStats:
    """Layer sizes after the last update, and what it had to skip (e.g. edges to unknown places)."""

    plants: int = 0
    lines: int = 0
    rows: int = 0
    sections: int = 0
    places: int = 0
    skipped: list[str] = field(default_factory=list)


class SceneGraphUpdater:
    """Owns the :class:`SceneGraph` and keeps it consistent with the stream of keyframe updates."""

    def __init__(self, config: UpdaterConfig | None = None, graph: SceneGraph | None = None) -> None:
        self.config = config or UpdaterConfig()
        self.graph = graph if graph is not None else SceneGraph()
        self.reasoner = SceneReasoner(self.config.farm)  # keeps the warm start and stable ids
        self._updates = 0
        self.last_stamp_ns: int | None = None
        self.stats = UpdateStats()

    # ------------------------------------------------------------------ public
    def update(
        self, stamp_ns: int, places: PlacesMessage | None = None, objects: ObjectsMessage | None = None
    ) -> Delta:
        """Apply one keyframe's places and objects (either may be None), reason, return the Delta."""
        g = self.graph
        g.begin_update()
        try:
            self.stats.skipped = []
            if places is not None:
                self._apply_places(places)
            if objects is not None:
                self._apply_objects(objects)
            self._updates += 1
            if self._updates % max(1, self.config.reason_every) == 0:
                self.reason()
        finally:
            delta = g.end_update()
        # the graph's stamp never moves backwards (the node refuses older updates; this keeps it so)
        self.last_stamp_ns = stamp_ns if self.last_stamp_ns is None else max(self.last_stamp_ns, stamp_ns)
        self._count()
        return delta

    def reason(self) -> None:
        """Layers 4-6 from all plants (III-E ... III-G), warm-started; call inside an open update."""
        g = self.graph
        plants = g.nodes(Layer.PLANTS)
        positions = np.array([p.position for p in plants], dtype=np.float64).reshape(-1, 3)
        names = np.array([p.name for p in plants], dtype=np.int64)
        crops = [p.attrs.crop or None for p in plants]
        st = self.reasoner.reason(positions, names, crops)
        line_nodes = self._sync_layer(
            Layer.LINES,
            {ln.id: (st.line_position[ln.id], line_attrs(ln, st.line_crop[ln.id])) for ln in st.lines},
        )
        for p in plants:
            line_id = st.plant_to_line.get(int(p.name))
            g.set_parents(p.id, Layer.LINES, [] if line_id is None else [line_nodes[line_id]])
        row_nodes = self._sync_layer(
            Layer.ROWS, {r.id: (st.row_position[r.id], row_attrs(r, st.line_crop)) for r in st.rows}
        )
        rows_of_line: dict[int, list[int]] = {node: [] for node in line_nodes.values()}
        for r in st.rows:  # a line may be in two rows (III-F)
            for line_id in r.lines:
                rows_of_line[line_nodes[line_id]].append(row_nodes[r.id])
        for line_node, parents in rows_of_line.items():
            g.set_parents(line_node, Layer.ROWS, parents)
        section_nodes = self._sync_layer(
            Layer.SECTIONS, {s.id: (st.section_position[s.id], section_attrs(s)) for s in st.sections}
        )
        section_of_row = {row_nodes[r]: section_nodes[s.id] for s in st.sections for r in s.rows}
        for row_node in row_nodes.values():
            g.set_parents(
                row_node, Layer.SECTIONS, [section_of_row[row_node]] if row_node in section_of_row else []
            )
        self._link_paths_to_rows()

    # ------------------------------------------------------------------ layers 1-3
    def _mesh_vertex(self, link_id: int, position, label: int) -> int:
        return self.graph.upsert_node(Layer.MESH, None, position, MeshVertexAttrs(label), name=link_id)

    def _drop_orphan_mesh(self, mesh_ids: set[int]) -> None:
        for m in mesh_ids:
            if self.graph.has_node(m) and not self.graph.parents(m):
                self.graph.remove_node(m)

    def _remove_named(self, layer: Layer, name: int) -> None:
        node = self.graph.find(layer, name)
        if node is None:
            return
        mesh = self.graph.children(node, Layer.MESH)
        self.graph.remove_node(node)
        self._drop_orphan_mesh(mesh)

    def _apply_places(self, msg: PlacesMessage) -> None:
        g = self.graph
        for pid in msg.removed:
            self._remove_named(Layer.PATHS, pid)
        for p in msg.nodes:
            node = g.upsert_node(
                Layer.PATHS, None, p.position, PlaceAttrs(p.distance, p.num_basis_points), name=p.id
            )
            if p.mesh_vertex is not None:
                old = g.children(node, Layer.MESH)
                v = p.mesh_vertex
                mesh = self._mesh_vertex(v.vertex_id, v.position, v.label)
                g.set_parents(mesh, Layer.PATHS, g.parents(mesh, Layer.PATHS) | {node})
                for m in old - {mesh}:
                    g.remove_edge(node, m)
                self._drop_orphan_mesh(old - {mesh})
        for a, b in msg.removed_edges:
            na, nb = g.find(Layer.PATHS, a), g.find(Layer.PATHS, b)
            if na is not None and nb is not None:
                g.remove_edge(na, nb)
        for a, b in msg.edges:
            na, nb = g.find(Layer.PATHS, a), g.find(Layer.PATHS, b)
            if na is None or nb is None or na == nb:
                self.stats.skipped.append(f"places edge [{a}, {b}]: unknown place or self-loop")
                continue
            g.add_edge(na, nb)

    def _apply_objects(self, msg: ObjectsMessage) -> None:
        g = self.graph
        for oid in msg.removed:
            self._remove_named(Layer.PLANTS, oid)
        for o in msg.objects:
            attrs = PlantAttrs(
                bbox_min=o.bbox_min,
                bbox_max=o.bbox_max,
                label=o.label,
                n_vertices=len(o.vertex_ids),
                first_seen_ns=o.first_seen_ns,
                last_seen_ns=max(o.first_seen_ns, o.last_seen_ns),
            )
            node = g.upsert_node(Layer.PLANTS, None, o.position, attrs, name=o.id)
            old = g.children(node, Layer.MESH)
            mesh = self._mesh_vertex(o.anchor_id, o.anchor_position, o.label)
            g.add_edge(node, mesh)
            for m in old - {mesh}:
                g.remove_edge(node, m)
            self._drop_orphan_mesh(old - {mesh})

    # ------------------------------------------------------------------ layers 4-6
    def _sync_layer(self, layer: Layer, wanted: dict[int, tuple[Any, Any]]) -> dict[int, int]:
        """Make ``layer`` hold exactly the nodes named by ``wanted`` (stable id -> (position, attrs));
        returns stable id -> graph node id."""
        g = self.graph
        for node in g.nodes(layer):
            if node.name not in wanted:
                g.remove_node(node.id)
        return {sid: g.upsert_node(layer, None, pos, attrs, name=sid) for sid, (pos, attrs) in wanted.items()}

    def _link_paths_to_rows(self) -> None:
        """path->row for every place inside a row's lane (``graph/path_links.py``)."""
        g = self.graph
        places = g.nodes(Layer.PATHS)
        rows = g.nodes(Layer.ROWS)
        if not places:
            return
        inside = places_in_rows(np.array([p.position[:2] for p in places]), [r.attrs for r in rows])
        for i, p in enumerate(places):
            g.set_parents(p.id, Layer.ROWS, [rows[j].id for j in np.flatnonzero(inside[i])])

    def _count(self) -> None:
        g = self.graph
        s = self.stats
        s.plants, s.lines = g.num_nodes(Layer.PLANTS), g.num_nodes(Layer.LINES)
        s.rows, s.sections, s.places = (
            g.num_nodes(Layer.ROWS),
            g.num_nodes(Layer.SECTIONS),
            g.num_nodes(Layer.PATHS),
        )


def _unit(v: np.ndarray) -> tuple[float, float]:
    v = np.asarray(v, dtype=np.float64)[:2]
    v = v / np.linalg.norm(v)
    return float(v[0]), float(v[1])


def line_attrs(line: PlantingLine, crop: str | None) -> LineAttrs:
    """The line through its midpoint, with the extent of its plants along its direction."""
    mid, d = np.asarray(line.midpoint, dtype=np.float64), _unit(line.direction)
    ends = sorted(float(np.dot(np.asarray(e) - mid, d)) for e in (line.start, line.end))
    return LineAttrs(tuple(mid), d, tuple(ends), len(line.plants), crop or "")


def row_attrs(row: Row, line_crop: dict[int, str | None]) -> RowAttrs:
    start, end = np.asarray(row.centerline, dtype=np.float64)
    crops = {line_crop.get(i) for i in row.lines}
    crop = crops.pop() if len(crops) == 1 else None
    return RowAttrs(row.width, _unit(end - start), tuple(start), tuple(end), crop or "")


def section_attrs(section: Section) -> SectionAttrs:
    return SectionAttrs(section.crop or "", tuple(map(tuple, np.asarray(section.polygon, dtype=np.float64))))
