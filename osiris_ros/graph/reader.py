"""Planner-facing reader of an ``osiris_scene_graph/1`` document (file or /osiris/scene_graph message).

Needs nothing but ``json`` (``networkx`` only for :meth:`GraphReader.path_to_row`) and does not import
the rest of Osiris, so a planner can vendor this one file.  Ids are the document's node ids; every
answer is a node id (or a set / list of them) that :meth:`GraphReader.node`, :meth:`position` and
:meth:`attrs` resolve.  Links are read from the edges by layer (the higher layer is the parent), so
they hold whichever way round an edge is written.  Example::

    reader = GraphReader.load("scene_graph.json")
    plant = reader.find("plants", 12)          # the node of survey plant 12 (None if not mapped)
    row = min(reader.rows_of_plant(plant))     # a row from which it can be reached
    reader.plants_of_row(row)                  # every plant reachable from that row
    plan = reader.path_to_row((x, y), row)     # route over the paths layer to the nearer row entry
    plan.waypoints                             # [(x, y, z), ...] in the document's frame
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

SCHEMA = "osiris_scene_graph/1"
LAYER_NAMES = ("mesh", "paths", "plants", "lines", "rows", "sections")


@dataclass(frozen=True)
class PathPlan:
    """A route over the paths layer: node ids in order, their positions, and its length (m)."""

    node_ids: list[int]
    waypoints: list[tuple[float, float, float]]
    length: float


class GraphReader:
    """Queries on a scene-graph JSON document (see :mod:`osiris_ros.graph.json_io` for the layout)."""

    def __init__(self, doc: dict) -> None:
        if not isinstance(doc, dict):
            raise ValueError(f"GraphReader: expected a {SCHEMA!r} JSON object, got {type(doc).__name__}")
        # a document re-saved by Spark-DSG keeps only the copy of the schema in its metadata
        got = doc.get("schema") or (doc.get("metadata") or {}).get("schema")
        if got != SCHEMA:
            raise ValueError(f"GraphReader: expected a {SCHEMA!r} document, got schema {got!r}")
        names = doc.get("layer_names", {})
        missing = [n for n in LAYER_NAMES if n not in names]
        if missing:
            raise ValueError(f"GraphReader: document lacks layer_names {missing}")
        self._layer_id = {name: int(names[name]["layer"]) for name in LAYER_NAMES}
        self._nodes: dict[int, dict] = {int(e["id"]): e for e in doc.get("nodes", [])}
        self._layer = {nid: int(e["layer"]) for nid, e in self._nodes.items()}
        self._by_layer: dict[int, list[int]] = {lid: [] for lid in self._layer_id.values()}
        for nid, lid in self._layer.items():
            self._by_layer.setdefault(lid, []).append(nid)
        self._parents: dict[int, set[int]] = {nid: set() for nid in self._nodes}
        self._children: dict[int, set[int]] = {nid: set() for nid in self._nodes}
        self._neighbors: dict[int, set[int]] = {nid: set() for nid in self._nodes}
        for e in doc.get("edges", []):
            a, b = int(e["source"]), int(e["target"])
            if a not in self._nodes or b not in self._nodes:
                raise ValueError(f"GraphReader: edge {a}-{b} names a node that is not in the document")
            la, lb = self._layer[a], self._layer[b]
            if la == lb:
                self._neighbors[a].add(b)
                self._neighbors[b].add(a)
            else:
                parent, child = (a, b) if la > lb else (b, a)
                self._children[parent].add(child)
                self._parents[child].add(parent)
        self._names = {(self._layer[i], e["attributes"]["metadata"]["name"]): i
                       for i, e in self._nodes.items() if "name" in e["attributes"].get("metadata", {})}
        self.metadata: dict = dict(doc.get("metadata") or {})
        self._paths_graph = None  # networkx graph of the paths layer, built on first use

    @classmethod
    def load(cls, path: str | Path) -> GraphReader:
        """Read a document from a file."""
        return cls(json.loads(Path(path).read_text()))

    @classmethod
    def from_text(cls, text: str) -> GraphReader:
        """Read a document from JSON text (e.g. the ``data`` of a /osiris/scene_graph message)."""
        return cls(json.loads(text))

    # ------------------------------------------------------------------ nodes
    def ids(self, layer: str) -> list[int]:
        """Ids of the nodes of ``layer`` ("mesh", "paths", "plants", "lines", "rows", "sections")."""
        return list(self._by_layer[self._lid(layer)])

    def node(self, node_id: int) -> dict:
        """The document's entry of ``node_id`` (KeyError if absent)."""
        try:
            return self._nodes[node_id]
        except KeyError:
            raise KeyError(f"GraphReader: no node {node_id!r} in the document") from None

    def layer_of(self, node_id: int) -> str:
        """Layer name of a node."""
        lid = int(self.node(node_id)["layer"])
        return next(name for name, i in self._layer_id.items() if i == lid)

    def position(self, node_id: int) -> tuple[float, float, float]:
        """World position (x, y, z) of a node, frame ``metadata["frame"]`` (odom)."""
        x, y, z = self.node(node_id)["attributes"]["position"]
        return (float(x), float(y), float(z))

    def attrs(self, node_id: int) -> dict:
        """Osiris attributes of a node (e.g. a plant's bbox_min/bbox_max/crop, a row's start/end/width)."""
        return self.node(node_id)["attributes"]["metadata"]

    def find(self, layer: str, name: str | int) -> int | None:
        """Id of the node of ``layer`` whose external name is ``name`` (e.g. a survey plant id), or None."""
        return self._names.get((self._lid(layer), name))

    # ------------------------------------------------------------------ hierarchy
    def lines_of_row(self, row: int) -> set[int]:
        """The planting lines bounding ``row`` (normally two)."""
        return self._linked(self._children, row, "rows", "lines")

    def rows_of_line(self, line: int) -> set[int]:
        """The rows a planting line borders (one or two: a line between two lanes is shared)."""
        return self._linked(self._parents, line, "lines", "rows")

    def plants_of_line(self, line: int) -> set[int]:
        return self._linked(self._children, line, "lines", "plants")

    def plants_of_row(self, row: int) -> set[int]:
        """The plants reachable from ``row``: those of both its planting lines."""
        return set().union(*(self.plants_of_line(ln) for ln in self.lines_of_row(row)))

    def line_of_plant(self, plant: int) -> int | None:
        """The planting line of ``plant`` (None if reasoning has not assigned it to one yet)."""
        return min(self._linked(self._parents, plant, "plants", "lines"), default=None)

    def rows_of_plant(self, plant: int) -> set[int]:
        """The rows from which ``plant`` can be reached (those of its line; empty if it has none)."""
        line = self.line_of_plant(plant)
        return set() if line is None else self.rows_of_line(line)

    def rows_of_section(self, section: int) -> set[int]:
        return self._linked(self._children, section, "sections", "rows")

    def section_of_row(self, row: int) -> int | None:
        return min(self._linked(self._parents, row, "rows", "sections"), default=None)

    def paths_of_row(self, row: int) -> set[int]:
        """The path nodes lying inside ``row``."""
        return self._linked(self._children, row, "rows", "paths")

    def path_edges(self) -> list[tuple[int, int]]:
        """The edges of the paths layer (traversable links between path nodes), each once (a < b)."""
        paths = set(self.ids("paths"))
        return sorted((a, b) for a in paths for b in self._neighbors[a] if a < b and b in paths)

    # ------------------------------------------------------------------ navigation
    def nearest_path_node(self, position: Sequence[float], candidates: Iterable[int] | None = None) -> int:
        """The path node closest to a robot ``position``: (x, y) compares in the ground plane,
        (x, y, z) in 3D.  ``candidates`` restricts the search (default: every path node)."""
        if len(position) not in (2, 3):
            raise ValueError(f"GraphReader: position must be (x, y) or (x, y, z), got {position!r}")
        pool = list(self.ids("paths") if candidates is None else candidates)
        if not pool:
            raise ValueError("GraphReader: the document has no path nodes to search")
        dim = len(position)
        return min(pool, key=lambda i: (math.dist(self.position(i)[:dim], position), i))

    def row_entries(self, row: int) -> list[int]:
        """The path nodes where a robot enters ``row``: the row's path nodes nearest the start and the
        end of its centreline (start first; one id if they coincide).  A row without path nodes of its
        own uses the nearest path nodes of the graph."""
        a = self.attrs(row)
        own = self.paths_of_row(row) or None
        ends = [self.nearest_path_node(a[key], own) for key in ("start", "end")]
        return ends[:1] if ends[0] == ends[1] else ends

    def path_to_row(self, position: Sequence[float], row: int) -> PathPlan:
        """Shortest route over the paths layer (edge weight = Euclidean length) from the path node
        nearest ``position`` to the nearer (by route length) of :meth:`row_entries`.  ValueError if
        no entry is reachable."""
        import networkx as nx

        graph = self._paths()
        start = self.nearest_path_node(position)
        entries = self.row_entries(row)
        try:  # Dijkstra from all entries at once; the route found ends at the nearest one
            length, route = nx.multi_source_dijkstra(graph, set(entries), target=start)
        except nx.NetworkXNoPath:
            raise ValueError(f"GraphReader: no route over the paths layer from node {start} "
                             f"to the entries {entries} of row {row}") from None
        route = route[::-1]
        return PathPlan(route, [self.position(i) for i in route], float(length))

    # ------------------------------------------------------------------ internals
    def _lid(self, layer: str) -> int:
        try:
            return self._layer_id[layer]
        except KeyError:
            raise ValueError(f"GraphReader: unknown layer {layer!r}; expected one of {LAYER_NAMES}") from None

    def _linked(self, table: dict[int, set[int]], node_id: int, layer: str, other: str) -> set[int]:
        if int(self.node(node_id)["layer"]) != self._lid(layer):
            raise ValueError(f"GraphReader: node {node_id} is in {self.layer_of(node_id)!r}, not {layer!r}")
        lid = self._lid(other)
        return {i for i in table[node_id] if self._layer[i] == lid}

    def _paths(self):
        if self._paths_graph is None:
            import networkx as nx

            graph = nx.Graph()
            paths = self.ids("paths")
            graph.add_nodes_from(paths)
            for a in paths:
                for b in self._neighbors[a]:
                    if a < b:
                        graph.add_edge(a, b, weight=math.dist(self.position(a), self.position(b)))
            self._paths_graph = graph
        return self._paths_graph
