"""Six-layer agricultural 3D scene graph O = (V, E) of Osiris (paper Sec. III, docs/architecture.md).

The node set is partitioned into six layers, bottom to top (:class:`Layer`):

====  ==========  =========================================================  =====================
 id    layer       node meaning                                               attributes
====  ==========  =========================================================  =====================
  1    MESH        vertex of the metric-semantic mesh other layers link to    :class:`MeshVertexAttrs`
  2    PATHS       sparse GVD place of free space (traversability graph)      :class:`PlaceAttrs`
  3    PLANTS      one plant object (centroid of a vertex cluster)            :class:`PlantAttrs`
  4    LINES       one planting line (2D line model in bird's-eye view)       :class:`LineAttrs`
  5    ROWS        robot-navigable lane between two near-parallel lines       :class:`RowAttrs`
  6    SECTIONS    area of one crop                                           :class:`SectionAttrs`
====  ==========  =========================================================  =====================

Every node has a graph-unique integer ``id`` (allocated by the graph, never reused, kept across
JSON saves), its ``layer``, a ``position`` (x, y, z) in the world frame ``odom`` and typed, immutable
``attrs``.  A node may also carry an external key ``name`` (str or int, unique within its layer), e.g.
the id of a surveyed plant, so callers can upsert "plant 12 of the survey" without tracking our ids:
``find(layer, name)`` returns the node id.

Edges are of two kinds:

* intra-layer, undirected (``neighbors``): the traversability edges of the paths graph, or any other
  same-layer relation;
* inter-layer, parent -> child with the parent in the higher layer (``parents``/``children``). Only
  the links of the paper are allowed (:data:`ALLOWED_LINKS`): mesh<->path, mesh<->plant,
  plant->line, line->row, row->section and path->row.  A child may have several parents (a planting
  line shared by two rows, Sec. III-F; a path vertex in a row), unlike Hydra's single-parent rule.

An edge is named by its canonical key :data:`Edge` = ``(source, target)``: ``(parent, child)`` for
inter-layer edges, ``(min id, max id)`` for intra-layer edges.

Incremental updates: wrap mutations in ``begin_update()`` ... ``end_update()``; the latter returns
the net :class:`Delta` of that update (nodes added / updated / removed, edges added / removed),
computed by comparing each touched node and edge with its state at ``begin_update()``: a node added
then removed in the same update does not appear at all.  Removing a node removes its edges.

All containers are dicts and sets keyed by id; every operation is O(degree) so a graph of ~50k mesh
vertices and thousands of plants stays cheap to update.  No ROS imports (pure core).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, fields
from enum import IntEnum

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Edge = tuple[int, int]
NodeName = str | int


class Layer(IntEnum):
    """The six layers of Osiris, bottom (1) to top (6); values equal the paper's layer numbers."""

    MESH = 1
    PATHS = 2
    PLANTS = 3
    LINES = 4
    ROWS = 5
    SECTIONS = 6


def _vec(value: Iterable[float], n: int, what: str) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats, or ValueError naming ``what``."""
    if isinstance(value, str):
        raise ValueError(f"{what}: expected {n} numbers, got the string {value!r}")
    try:
        out = tuple(map(float, value))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected {n} numbers, got {value!r}") from exc
    if len(out) != n or not all(map(math.isfinite, out)):
        raise ValueError(f"{what}: expected {n} finite numbers, got {value!r}")
    return out


def _unit(value: Iterable[float], what: str) -> Vec2:
    """``value`` as a 2D unit vector (|v| within 1e-6 of 1, not renormalised so round trips are exact)."""
    v = _vec(value, 2, what)
    if abs(math.hypot(*v) - 1.0) > 1e-6:
        raise ValueError(f"{what}: expected a unit 2D vector, got {value!r} (norm {math.hypot(*v):.6g})")
    return v


def _nonneg_int(value: int, what: str) -> int:
    if type(value) is int and value >= 0:  # fast path before the (slow) ABC check
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= 0:
        return int(value)
    raise ValueError(f"{what}: expected a non-negative integer, got {value!r}")


def _key(value: object, what: str, allow_str: bool) -> object:
    """An id or name as a plain int (numpy integers accepted) or str; TypeError for anything else."""
    if value is None or type(value) is int or (allow_str and isinstance(value, str)):
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    expected = "str, int or None" if allow_str else "an int"
    raise TypeError(f"upsert_node: {what} must be {expected}, got {value!r}")


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)  # normalise fields of a frozen dataclass in __post_init__


@dataclass(frozen=True)
class MeshVertexAttrs:
    """Layer 1: a mesh vertex; ``label`` is its semantic class id (osiris_ros.semantics)."""

    label: int = 0

    def __post_init__(self) -> None:
        _set(self, "label", _nonneg_int(self.label, "MeshVertexAttrs.label"))


@dataclass(frozen=True)
class PlaceAttrs:
    """Layer 2: a GVD place; ``distance`` to the nearest obstacle (m), ``num_basis_points`` (>= 2)."""

    distance: float = 0.0
    num_basis_points: int = 0

    def __post_init__(self) -> None:
        (d,) = _vec((self.distance,), 1, "PlaceAttrs.distance")
        if d < 0:
            raise ValueError(f"PlaceAttrs.distance: expected >= 0, got {d}")
        _set(self, "distance", d)
        _set(self, "num_basis_points", _nonneg_int(self.num_basis_points, "PlaceAttrs.num_basis_points"))


@dataclass(frozen=True)
class PlantAttrs:
    """Layer 3: a plant object (Sec. III-C): axis-aligned bbox, semantic ``label``, ``crop`` name,
    number of clustered mesh vertices and the first/last keyframe stamps (ns) it was seen in."""

    bbox_min: Vec3
    bbox_max: Vec3
    label: int = 3
    crop: str = ""
    n_vertices: int = 0
    first_seen_ns: int = 0
    last_seen_ns: int = 0

    def __post_init__(self) -> None:
        lo = _vec(self.bbox_min, 3, "PlantAttrs.bbox_min")
        hi = _vec(self.bbox_max, 3, "PlantAttrs.bbox_max")
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            raise ValueError(f"PlantAttrs: bbox_min {lo} exceeds bbox_max {hi}")
        _set(self, "bbox_min", lo)
        _set(self, "bbox_max", hi)
        _set(self, "label", _nonneg_int(self.label, "PlantAttrs.label"))
        _set(self, "crop", str(self.crop))
        _set(self, "n_vertices", _nonneg_int(self.n_vertices, "PlantAttrs.n_vertices"))
        first = _nonneg_int(self.first_seen_ns, "PlantAttrs.first_seen_ns")
        last = _nonneg_int(self.last_seen_ns, "PlantAttrs.last_seen_ns")
        if last < first:
            raise ValueError(f"PlantAttrs: last_seen_ns {last} precedes first_seen_ns {first}")
        _set(self, "first_seen_ns", first)
        _set(self, "last_seen_ns", last)


@dataclass(frozen=True)
class LineAttrs:
    """Layer 4: a planting line model M_i (Sec. III-E) in bird's-eye view: the line through ``point``
    with unit ``direction``; ``extent`` = (s_min, s_max) signed distances along ``direction`` from
    ``point`` covering its plants; ``n_plants`` assigned plants; ``crop``."""

    point: Vec2
    direction: Vec2
    extent: Vec2 = (0.0, 0.0)
    n_plants: int = 0
    crop: str = ""

    def __post_init__(self) -> None:
        _set(self, "point", _vec(self.point, 2, "LineAttrs.point"))
        _set(self, "direction", _unit(self.direction, "LineAttrs.direction"))
        ext = _vec(self.extent, 2, "LineAttrs.extent")
        if ext[0] > ext[1]:
            raise ValueError(f"LineAttrs.extent: expected s_min <= s_max, got {ext}")
        _set(self, "extent", ext)
        _set(self, "n_plants", _nonneg_int(self.n_plants, "LineAttrs.n_plants"))
        _set(self, "crop", str(self.crop))

    def endpoints(self) -> tuple[Vec2, Vec2]:
        """The two 2D ends of the line segment covering its plants."""
        (px, py), (dx, dy) = self.point, self.direction
        return tuple((px + s * dx, py + s * dy) for s in self.extent)  # type: ignore[return-value]


@dataclass(frozen=True)
class RowAttrs:
    """Layer 5: a row (Sec. III-F), the navigable lane between two planting lines: centreline from
    ``start`` to ``end`` (2D), unit ``direction``, lane ``width`` (m, line spacing) and ``crop``."""

    width: float
    direction: Vec2
    start: Vec2
    end: Vec2
    crop: str = ""

    def __post_init__(self) -> None:
        (w,) = _vec((self.width,), 1, "RowAttrs.width")
        if w <= 0:
            raise ValueError(f"RowAttrs.width: expected > 0, got {w}")
        _set(self, "width", w)
        _set(self, "direction", _unit(self.direction, "RowAttrs.direction"))
        _set(self, "start", _vec(self.start, 2, "RowAttrs.start"))
        _set(self, "end", _vec(self.end, 2, "RowAttrs.end"))
        _set(self, "crop", str(self.crop))


@dataclass(frozen=True)
class SectionAttrs:
    """Layer 6: a section (Sec. III-G), an area of one ``crop`` bounded by a 2D ``polygon``."""

    crop: str = ""
    polygon: tuple[Vec2, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "crop", str(self.crop))
        poly = tuple(_vec(p, 2, f"SectionAttrs.polygon[{i}]") for i, p in enumerate(self.polygon))
        _set(self, "polygon", poly)


NodeAttrs = MeshVertexAttrs | PlaceAttrs | PlantAttrs | LineAttrs | RowAttrs | SectionAttrs

#: Attribute class of each layer.
ATTRS_BY_LAYER: dict[Layer, type] = {
    Layer.MESH: MeshVertexAttrs,
    Layer.PATHS: PlaceAttrs,
    Layer.PLANTS: PlantAttrs,
    Layer.LINES: LineAttrs,
    Layer.ROWS: RowAttrs,
    Layer.SECTIONS: SectionAttrs,
}

#: Allowed inter-layer links as (parent layer, child layer).
ALLOWED_LINKS: frozenset[tuple[Layer, Layer]] = frozenset(
    {
        (Layer.PATHS, Layer.MESH),
        (Layer.PLANTS, Layer.MESH),
        (Layer.LINES, Layer.PLANTS),
        (Layer.ROWS, Layer.LINES),
        (Layer.SECTIONS, Layer.ROWS),
        (Layer.ROWS, Layer.PATHS),
    }
)


_FIELD_NAMES: dict[type, tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls)) for cls in ATTRS_BY_LAYER.values()
}


def _plain(v: object) -> object:
    return [_plain(x) for x in v] if isinstance(v, tuple) else v


def attrs_to_dict(attrs: NodeAttrs) -> dict:
    """Plain-JSON dict of an attribute dataclass (tuples become lists)."""
    return {name: _plain(getattr(attrs, name)) for name in _FIELD_NAMES[type(attrs)]}


def attrs_from_dict(layer: Layer, data: dict) -> NodeAttrs:
    """Inverse of :func:`attrs_to_dict` for a node of ``layer``; ValueError on unknown/missing keys."""
    cls = ATTRS_BY_LAYER[Layer(layer)]
    known = _FIELD_NAMES[cls]
    unknown = set(data).difference(known)
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown attribute(s) {sorted(unknown)}; expected {sorted(known)}")
    try:
        return cls(**data)
    except TypeError as exc:
        raise ValueError(f"{cls.__name__}: {exc}") from exc


@dataclass(frozen=True)
class Node:
    """An immutable snapshot of a node (the graph replaces it on every upsert)."""

    id: int
    layer: Layer
    position: Vec3
    attrs: NodeAttrs
    name: NodeName | None = None


@dataclass
class Delta:
    """Net change of one update: final states of added/updated nodes, last states of removed nodes,
    and canonical keys (:data:`Edge`) of added/removed edges."""

    added_nodes: dict[int, Node] = field(default_factory=dict)
    updated_nodes: dict[int, Node] = field(default_factory=dict)
    removed_nodes: dict[int, Node] = field(default_factory=dict)
    added_edges: set[Edge] = field(default_factory=set)
    removed_edges: set[Edge] = field(default_factory=set)

    def is_empty(self) -> bool:
        return not (self.added_nodes or self.updated_nodes or self.removed_nodes
                    or self.added_edges or self.removed_edges)


class SceneGraph:
    """The layered scene graph; see the module docstring for the model."""

    def __init__(self) -> None:
        self._nodes: dict[int, Node] = {}
        self._by_layer: dict[Layer, dict[int, Node]] = {layer: {} for layer in Layer}
        self._by_name: dict[Layer, dict[NodeName, int]] = {layer: {} for layer in Layer}
        self._neighbors: dict[int, set[int]] = {}
        self._parents: dict[int, set[int]] = {}
        self._children: dict[int, set[int]] = {}
        self._next_id = 0
        # state at begin_update() of every node / edge touched since (None = absent / False = absent)
        self._before_nodes: dict[int, Node | None] | None = None
        self._before_edges: dict[Edge, bool] | None = None

    # ------------------------------------------------------------------ nodes
    @property
    def next_id(self) -> int:
        """The id the allocator hands out next; ids below it are never reallocated."""
        return self._next_id

    def advance_ids(self, next_id: int) -> None:
        """Make the allocator skip every id below ``next_id`` (loaders use it to keep ids stable)."""
        self._next_id = max(self._next_id, int(next_id))

    def upsert_node(
        self,
        layer: Layer,
        node_id: int | None,
        position: Iterable[float],
        attributes: NodeAttrs,
        name: NodeName | None = None,
    ) -> int:
        """Insert or update a node and return its id.

        ``node_id`` None: the node named ``name`` in ``layer`` is updated if it exists, otherwise a new
        id is allocated.  An explicit ``node_id`` updates that node (its layer must match) or creates
        it if it is unused and >= :attr:`next_id` (ids of removed nodes are never reused).
        ``attributes`` must be the attribute class of ``layer`` (:data:`ATTRS_BY_LAYER`).
        """
        if type(layer) is not Layer:
            layer = Layer(layer)
        cls = ATTRS_BY_LAYER[layer]
        if type(attributes) is not cls:
            raise TypeError(
                f"upsert_node: layer {layer.name} expects {cls.__name__}, got {type(attributes).__name__}"
            )
        pos = _vec(position, 3, f"upsert_node({layer.name}).position")
        name = _key(name, "name", allow_str=True)
        if node_id is None and name is not None:
            node_id = self._by_name[layer].get(name)
        if node_id is None:
            node_id = self._next_id
        node_id = _key(node_id, "node_id", allow_str=False)
        if node_id < 0:
            raise ValueError(f"upsert_node: node_id must be non-negative, got {node_id}")
        old = self._nodes.get(node_id)
        if old is None and node_id < self._next_id:
            raise ValueError(
                f"upsert_node: no node {node_id} below next_id {self._next_id} (ids are never reused)"
            )
        if old is not None and old.layer != layer:
            raise ValueError(f"upsert_node: node {node_id} is in layer {old.layer.name}, not {layer.name}")
        if name is not None:
            owner = self._by_name[layer].get(name)
            if owner is not None and owner != node_id:
                raise ValueError(f"upsert_node: name {name!r} already names node {owner} of {layer.name}")
        node = Node(node_id, layer, pos, attributes, name)  # type: ignore[arg-type]
        self._touch_node(node_id, old)
        if old is None:
            self._next_id = node_id + 1
            self._neighbors[node_id] = set()
            self._parents[node_id] = set()
            self._children[node_id] = set()
        elif old.name is not None and old.name != name:
            del self._by_name[layer][old.name]
        if name is not None:
            self._by_name[layer][name] = node_id
        self._nodes[node_id] = node
        self._by_layer[layer][node_id] = node
        return node_id

    def remove_node(self, node_id: int) -> None:
        """Remove a node and all its edges; KeyError if it does not exist."""
        node = self._node(node_id)
        linked = self._neighbors[node_id] | self._parents[node_id] | self._children[node_id]
        for other in linked:
            self.remove_edge(node_id, other)
        self._touch_node(node_id, node)
        del self._nodes[node_id], self._by_layer[node.layer][node_id]
        del self._neighbors[node_id], self._parents[node_id], self._children[node_id]
        if node.name is not None:
            del self._by_name[node.layer][node.name]

    def has_node(self, node_id: int) -> bool:
        return node_id in self._nodes

    def node(self, node_id: int) -> Node:
        """The node ``node_id``; KeyError if absent."""
        return self._node(node_id)

    def find(self, layer: Layer, name: NodeName) -> int | None:
        """Id of the node named ``name`` in ``layer``, or None."""
        return self._by_name[Layer(layer)].get(name)

    def nodes(self, layer: Layer | None = None) -> list[Node]:
        """Nodes of ``layer`` (all layers if None), in insertion order."""
        if layer is None:
            return list(self._nodes.values())
        return list(self._by_layer[Layer(layer)].values())

    def num_nodes(self, layer: Layer | None = None) -> int:
        return len(self._nodes) if layer is None else len(self._by_layer[Layer(layer)])

    # ------------------------------------------------------------------ edges
    def edge_key(self, a: int, b: int) -> Edge:
        """Canonical key of the edge between existing nodes ``a`` and ``b`` (see :data:`Edge`)."""
        na, nb = self._node(a), self._node(b)
        a, b, la, lb = na.id, nb.id, na.layer, nb.layer  # plain ints even if numpy integers came in
        if la == lb:
            return (a, b) if a < b else (b, a)
        return (a, b) if la > lb else (b, a)

    def add_edge(self, a: int, b: int) -> bool:
        """Add the edge a-b (intra-layer if same layer, else parent->child, parent = higher layer).

        Returns False if it already existed.  ValueError for a self-loop or a link between layers that
        :data:`ALLOWED_LINKS` does not allow; KeyError for an unknown node."""
        if a == b:
            raise ValueError(f"add_edge: self-loop on node {a}")
        src, dst = self.edge_key(a, b)
        ls, ld = self._nodes[src].layer, self._nodes[dst].layer
        if ls != ld and (ls, ld) not in ALLOWED_LINKS:
            allowed = ", ".join(f"{p.name}->{c.name}" for p, c in sorted(ALLOWED_LINKS))
            raise ValueError(f"add_edge: no {ls.name}->{ld.name} link in the model (allowed: {allowed})")
        if self._has(src, dst, ls == ld):
            return False
        self._touch_edge((src, dst), True)
        if ls == ld:
            self._neighbors[src].add(dst)
            self._neighbors[dst].add(src)
        else:
            self._children[src].add(dst)
            self._parents[dst].add(src)
        return True

    def remove_edge(self, a: int, b: int) -> bool:
        """Remove the edge a-b; returns False if there was none.  KeyError for an unknown node."""
        src, dst = self.edge_key(a, b)
        intra = self._nodes[src].layer == self._nodes[dst].layer
        if not self._has(src, dst, intra):
            return False
        self._touch_edge((src, dst), False)
        if intra:
            self._neighbors[src].discard(dst)
            self._neighbors[dst].discard(src)
        else:
            self._children[src].discard(dst)
            self._parents[dst].discard(src)
        return True

    def has_edge(self, a: int, b: int) -> bool:
        src, dst = self.edge_key(a, b)
        return self._has(src, dst, self._nodes[src].layer == self._nodes[dst].layer)

    def set_parents(self, child: int, layer: Layer, parent_ids: Iterable[int]) -> None:
        """Make ``parent_ids`` exactly the parents of ``child`` in ``layer`` (e.g. re-assign a plant to
        its new planting line after a CORAL run); unchanged edges are not touched."""
        layer = Layer(layer)
        wanted = set(parent_ids)
        for p in wanted:
            if self._node(p).layer != layer:
                raise ValueError(f"set_parents: node {p} is not in layer {layer.name}")
        for p in self.parents(child, layer) - wanted:
            self.remove_edge(child, p)
        for p in wanted:
            self.add_edge(child, p)

    def neighbors(self, node_id: int) -> set[int]:
        """Same-layer neighbours of ``node_id`` (a copy)."""
        self._node(node_id)
        return set(self._neighbors[node_id])

    def parents(self, node_id: int, layer: Layer | None = None) -> set[int]:
        """Parents (higher-layer nodes linked to it) of ``node_id``, optionally only those in ``layer``."""
        return self._filter(self._parents, node_id, layer)

    def children(self, node_id: int, layer: Layer | None = None) -> set[int]:
        """Children (lower-layer nodes linked to it) of ``node_id``, optionally only those in ``layer``."""
        return self._filter(self._children, node_id, layer)

    def edges(self) -> Iterator[Edge]:
        """Every edge once, as its canonical key: intra-layer edges of each node, then inter-layer ones."""
        for a, nbrs in self._neighbors.items():
            for b in nbrs:
                if a < b:
                    yield (a, b)
        for p, kids in self._children.items():
            for c in kids:
                yield (p, c)

    def num_edges(self) -> int:
        intra = sum(len(s) for s in self._neighbors.values()) // 2
        return intra + sum(len(s) for s in self._children.values())

    # ------------------------------------------------------------------ updates
    def begin_update(self) -> None:
        """Start recording changes for :meth:`end_update`; RuntimeError if an update is already open."""
        if self._before_nodes is not None:
            raise RuntimeError("begin_update: an update is already open; call end_update() first")
        self._before_nodes, self._before_edges = {}, {}

    def end_update(self) -> Delta:
        """Close the open update and return its net :class:`Delta`."""
        if self._before_nodes is None or self._before_edges is None:
            raise RuntimeError("end_update: no open update; call begin_update() first")
        delta = Delta()
        for nid, before in self._before_nodes.items():
            now = self._nodes.get(nid)
            if before is None and now is not None:
                delta.added_nodes[nid] = now
            elif before is not None and now is None:
                delta.removed_nodes[nid] = before
            elif before is not None and now is not None and before != now:
                delta.updated_nodes[nid] = now
        for key, existed in self._before_edges.items():
            exists = self._edge_exists(key)
            if exists and not existed:
                delta.added_edges.add(key)
            elif existed and not exists:
                delta.removed_edges.add(key)
        self._before_nodes = self._before_edges = None
        return delta

    @property
    def in_update(self) -> bool:
        return self._before_nodes is not None

    # ------------------------------------------------------------------ misc
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SceneGraph):
            return NotImplemented
        return (
            self._nodes == other._nodes
            and self._neighbors == other._neighbors
            and self._children == other._children
            and self._next_id == other._next_id
        )

    __hash__ = None  # type: ignore[assignment]  # mutable

    def __repr__(self) -> str:
        counts = ", ".join(f"{layer.name.lower()}={self.num_nodes(layer)}" for layer in Layer)
        return f"SceneGraph({counts}, edges={self.num_edges()})"

    def _node(self, node_id: int) -> Node:
        try:
            return self._nodes[node_id]
        except (KeyError, TypeError):
            raise KeyError(f"scene graph has no node {node_id!r}") from None

    def _has(self, src: int, dst: int, intra: bool) -> bool:
        return dst in (self._neighbors[src] if intra else self._children[src])

    def _edge_exists(self, key: Edge) -> bool:
        src, dst = key
        if src not in self._nodes or dst not in self._nodes:
            return False
        return self._has(src, dst, self._nodes[src].layer == self._nodes[dst].layer)

    def _filter(self, table: dict[int, set[int]], node_id: int, layer: Layer | None) -> set[int]:
        self._node(node_id)
        ids = table[node_id]
        if layer is None:
            return set(ids)
        return {i for i in ids if self._nodes[i].layer == layer}

    def _touch_node(self, node_id: int, before: Node | None) -> None:
        if self._before_nodes is not None and node_id not in self._before_nodes:
            self._before_nodes[node_id] = before

    def _touch_edge(self, key: Edge, adding: bool) -> None:
        if self._before_edges is not None and key not in self._before_edges:
            self._before_edges[key] = not adding
