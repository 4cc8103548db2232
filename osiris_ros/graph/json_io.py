"""JSON document of the Osiris scene graph, in Spark-DSG's layout (docs/architecture.md, "JSON documents").

The document has the layout ``spark_dsg.DynamicSceneGraph.save()`` writes (Spark-DSG 1.1, Hydra's
scene-graph library; attribute fields we leave out take Spark-DSG's defaults), so
``spark_dsg.DynamicSceneGraph.load(path)`` reads it, plus a top-level ``"schema":
"osiris_scene_graph/1"``.  Positions are metres in ``metadata.frame`` (odom).  A planner needs
nothing but ``json`` (see :mod:`osiris_ros.graph.reader`)::

    {"schema": "osiris_scene_graph/1",
     "SPARK_DSG_header": {"project_name": "osiris", "version": {"major": 1, "minor": 1, "patch": 3}},
     "directed": false, "multigraph": false,
     "metadata": {"schema": ..., "frame": "odom", "next_id": N, "stamp_ns": int | null},
     "layer_keys": [{"layer": 1, "partition": 0}, ... 6],
     "layer_names": {"mesh": {"layer": 1, "partition": 0}, "paths": ..., "plants": ..., "lines": ...,
                     "rows": ..., "sections": ...},
     "nodes": [{"id": int, "layer": 1..6, "partition": 0,
                "attributes": {"type": <Spark-DSG attribute class>, "position": [x, y, z],
                               ["name": str,] <native fields>, "metadata": {<Osiris attributes>}}}],
     "edges": [{"source": int, "target": int,
                "info": {"type": "EdgeAttributes"[, "weighted": true, "weight": float]}}]}

Design decisions (constrained by Spark-DSG):

* Layers are Spark-DSG layer keys 1..6 (partition 0) named as :class:`Layer` in lower case; Spark-DSG
  accepts any layer ids when ``layer_keys``/``layer_names`` list them.
* Node ids are our integer ids as they are (Spark-DSG ids are 64-bit ``NodeSymbol`` values and
  need not carry a category letter); ids are unique over the whole graph in both libraries.
* Attribute types: mesh vertices and planting lines ``SemanticNodeAttributes``, paths
  ``PlaceNodeAttributes`` (``distance``, ``num_basis_points``), plants ``ObjectNodeAttributes``
  (axis-aligned ``bounding_box``, ``last_update_time_ns``), rows ``RoomNodeAttributes`` (Hydra's
  navigable regions above places), sections ``SemanticNodeAttributes``.  Spark-DSG defaults every
  missing attribute field, but a ``bounding_box`` needs all its keys and every edge needs ``info``.
* ``attributes.metadata`` holds every field of the Osiris attribute dataclass (+ ``name`` when set,
  keeping its str/int type): it is the source of truth on load; the native Spark-DSG fields are
  derived from it for Spark-DSG users.  A document re-saved by Spark-DSG therefore still loads here.
* Edges: parent -> child edges are written as ``source`` = parent; intra-layer edges with the smaller
  id first.  Paths edges carry their Euclidean length as weight.  Spark-DSG allows several parents.

A delta document (:func:`delta_to_json`, :func:`apply_delta`) carries one update's changes with the
same node and edge entries, for incremental publication.  :class:`DocumentWriter` produces the full
document text after each update from cached per-node/per-edge text (for a latched full-graph topic).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from osiris_ros.graph.scene_graph import (
    Delta,
    Edge,
    Layer,
    Node,
    SceneGraph,
    attrs_from_dict,
    attrs_to_dict,
)

SCHEMA = "osiris_scene_graph/1"
DELTA_SCHEMA = "osiris_scene_graph_delta/1"
SCHEMA_PATH = Path(__file__).resolve().parent / "schema" / "scene_graph.schema.json"
SPARK_DSG_VERSION = {"major": 1, "minor": 1, "patch": 3}

#: Spark-DSG attribute class written for each layer.
SPARK_TYPE: dict[Layer, str] = {
    Layer.MESH: "SemanticNodeAttributes",
    Layer.PATHS: "PlaceNodeAttributes",
    Layer.PLANTS: "ObjectNodeAttributes",
    Layer.LINES: "SemanticNodeAttributes",
    Layer.ROWS: "RoomNodeAttributes",
    Layer.SECTIONS: "SemanticNodeAttributes",
}


def layer_key(layer: Layer) -> dict:
    return {"layer": int(layer), "partition": 0}


def node_to_json(node: Node) -> dict:
    """One ``nodes`` entry: Spark-DSG attributes derived from the node + Osiris fields in ``metadata``."""
    meta = attrs_to_dict(node.attrs)
    if node.name is not None:
        meta["name"] = node.name
    attrs: dict = {"type": SPARK_TYPE[node.layer], "position": list(node.position), "metadata": meta}
    if node.name is not None:
        attrs["name"] = str(node.name)
    a = node.attrs
    if node.layer in (Layer.MESH, Layer.PLANTS):
        attrs["semantic_label"] = a.label
    if node.layer == Layer.PATHS:
        attrs["distance"] = a.distance
        attrs["num_basis_points"] = a.num_basis_points
    if node.layer == Layer.PLANTS:
        attrs["bounding_box"] = {
            "type": "AABB",
            "dimensions": [hi - lo for lo, hi in zip(a.bbox_min, a.bbox_max, strict=True)],
            "world_P_center": [(lo + hi) / 2 for lo, hi in zip(a.bbox_min, a.bbox_max, strict=True)],
            "world_R_center": {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0},
        }
        attrs["last_update_time_ns"] = a.last_seen_ns
    return {"id": node.id, "layer": int(node.layer), "partition": 0, "attributes": attrs}


def edge_to_json(graph: SceneGraph, edge: Edge) -> dict:
    """One ``edges`` entry; paths-graph edges are weighted by their length (m), other edges carry
    Spark-DSG's defaults (unweighted) implicitly."""
    src, dst = graph.node(edge[0]), graph.node(edge[1])
    info: dict = {"type": "EdgeAttributes"}
    if src.layer == dst.layer == Layer.PATHS:
        info["weighted"] = True
        info["weight"] = math.dist(src.position, dst.position)
    return {"source": edge[0], "target": edge[1], "info": info}


def _header(graph: SceneGraph, stamp_ns: int | None, frame: str) -> dict:
    """Every top-level field of the document but ``nodes`` and ``edges`` (which come last)."""
    return {
        "schema": SCHEMA,
        "SPARK_DSG_header": {"project_name": "osiris", "version": dict(SPARK_DSG_VERSION)},
        "directed": False,
        "multigraph": False,
        "metadata": {"schema": SCHEMA, "frame": frame, "next_id": graph.next_id, "stamp_ns": stamp_ns},
        "layer_keys": [layer_key(layer) for layer in Layer],
        "layer_names": {layer.name.lower(): layer_key(layer) for layer in Layer},
    }


def to_json(graph: SceneGraph, *, stamp_ns: int | None = None, frame: str = "odom") -> dict:
    """The whole graph as a JSON-ready dict (nodes sorted by id, edges by (source, target))."""
    doc = _header(graph, stamp_ns, frame)
    doc["nodes"] = [node_to_json(n) for n in sorted(graph.nodes(), key=lambda n: n.id)]
    doc["edges"] = [edge_to_json(graph, e) for e in sorted(graph.edges())]
    return doc


class DocumentWriter:
    """Incremental :func:`dumps` of :func:`to_json` for publishing the whole graph after every update.

    Keeps the JSON text of each node and edge; :meth:`apply` re-serialises only what an update's
    :class:`Delta` touched, so :meth:`dumps` costs a join of cached strings instead of serialising
    every mesh vertex again.  The text is byte-identical to ``dumps(to_json(graph, ...))`` as long as
    every change to ``graph`` reaches :meth:`apply` (call it right after each ``end_update()``;
    :meth:`rebuild` resynchronises after changes made outside updates)."""

    def __init__(self, graph: SceneGraph) -> None:
        self.graph = graph
        self._nodes: dict[int, str] = {}
        self._edges: dict[Edge, str] = {}
        self.rebuild()

    def rebuild(self) -> None:
        """Serialise every node and edge of the graph afresh."""
        g = self.graph
        self._nodes = {n.id: dumps(node_to_json(n)) for n in sorted(g.nodes(), key=lambda n: n.id)}
        self._edges = {e: dumps(edge_to_json(g, e)) for e in g.edges()}

    def apply(self, delta: Delta) -> None:
        """Bring the cached text up to date with one update of the graph."""
        g = self.graph
        for nid in delta.removed_nodes:
            del self._nodes[nid]
        for key in delta.removed_edges:
            del self._edges[key]
        for nid, node in delta.updated_nodes.items():
            self._nodes[nid] = dumps(node_to_json(node))
        # new ids exceed every id allocated before, so appending in id order keeps the dict sorted
        for nid in sorted(delta.added_nodes):
            self._nodes[nid] = dumps(node_to_json(delta.added_nodes[nid]))
        stale = set(delta.added_edges)
        for nid, node in delta.updated_nodes.items():  # path edge weights follow their end points
            if node.layer == Layer.PATHS:
                stale.update(g.edge_key(nid, other) for other in g.neighbors(nid))
        for key in stale:
            self._edges[key] = dumps(edge_to_json(g, key))

    def dumps(self, *, stamp_ns: int | None = None, frame: str = "odom") -> str:
        """The document text of the graph as of the last :meth:`apply`."""
        head = dumps(_header(self.graph, stamp_ns, frame))
        edges = ",".join(self._edges[k] for k in sorted(self._edges))
        return f'{head[:-1]},"nodes":[{",".join(self._nodes.values())}],"edges":[{edges}]}}'


def node_from_json(entry: dict) -> Node:
    """Parse one ``nodes`` entry; ValueError naming the node and the problem."""
    try:
        nid, layer, attrs = entry["id"], Layer(entry["layer"]), entry["attributes"]
        meta = dict(attrs["metadata"])
        position = attrs["position"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"scene graph JSON: node entry {str(entry)[:120]} is malformed ({exc!r})") from None
    if attrs.get("type") != SPARK_TYPE[layer]:
        raise ValueError(
            f"scene graph JSON: node {nid} of layer {layer.name} has type {attrs.get('type')!r}, "
            f"expected {SPARK_TYPE[layer]!r}"
        )
    name = meta.pop("name", None)
    try:
        node_attrs = attrs_from_dict(layer, meta)
    except ValueError as exc:
        raise ValueError(f"scene graph JSON: node {nid}: {exc}") from None
    return Node(nid, layer, tuple(float(v) for v in position), node_attrs, name)  # type: ignore[arg-type]


def _upsert_nodes(graph: SceneGraph, entries: list[dict]) -> None:
    """Upsert the parsed ``nodes`` entries in id order; ValueError naming the node on a bad one."""
    nodes = sorted((node_from_json(e) for e in entries), key=lambda n: n.id)
    for prev, n in zip(nodes, nodes[1:], strict=False):
        if prev.id == n.id:
            raise ValueError(f"scene graph JSON: node id {n.id} appears twice")
    for n in nodes:
        try:
            graph.upsert_node(n.layer, n.id, n.position, n.attrs, n.name)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"scene graph JSON: node {n.id}: {exc}") from None


def _add_edges(graph: SceneGraph, entries: list[dict]) -> None:
    """Add the ``edges`` entries; ValueError naming the edge on a bad one."""
    for entry in entries:
        try:
            src, dst = int(entry["source"]), int(entry["target"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"scene graph JSON: edge {str(entry)[:120]}: needs int source, target") from None
        try:
            graph.add_edge(src, dst)
        except (KeyError, ValueError) as exc:
            raise ValueError(f"scene graph JSON: edge {src}->{dst}: {exc.args[0]}") from None


def _check_schema(doc: dict, expected: str) -> None:
    if not isinstance(doc, dict):
        raise ValueError(f"scene graph JSON: expected an object, got {type(doc).__name__}")
    schema = doc.get("schema") or (doc.get("metadata") or {}).get("schema")
    if schema != expected:
        raise ValueError(f"scene graph JSON: schema is {schema!r}, expected {expected!r}")


def from_json(doc: dict) -> SceneGraph:
    """Rebuild the graph of :func:`to_json` (ids, attributes, edges and the id allocator exactly)."""
    _check_schema(doc, SCHEMA)
    graph = SceneGraph()
    _upsert_nodes(graph, doc.get("nodes", []))
    _add_edges(graph, doc.get("edges", []))
    graph.advance_ids(int((doc.get("metadata") or {}).get("next_id") or 0))
    return graph


def save(graph: SceneGraph, path: str | Path, *, stamp_ns: int | None = None, frame: str = "odom") -> None:
    """Write :func:`to_json` to ``path`` (:func:`write_atomic`)."""
    write_atomic(path, dumps(to_json(graph, stamp_ns=stamp_ns, frame=frame)))


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash leaves the old file or the new one, never a part:
    a temporary file beside it, fsync'd, renamed over it, and the folder fsync'd."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def dumps(doc: dict) -> str:
    """Compact JSON text of a document (what is published on /osiris/scene_graph)."""
    return json.dumps(doc, separators=(",", ":"), allow_nan=False)


def load(path: str | Path) -> SceneGraph:
    """Read a document written by :func:`save` (or re-saved by Spark-DSG)."""
    return load_with_stamp(path)[0]


def load_with_stamp(path: str | Path) -> tuple[SceneGraph, int | None]:
    """The graph of a saved document and its ``metadata.stamp_ns`` (the last keyframe in it)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"scene graph JSON {path}: not valid JSON ({exc})") from None
    graph = from_json(doc)
    stamp = (doc.get("metadata") or {}).get("stamp_ns")
    if stamp is not None and (isinstance(stamp, bool) or not isinstance(stamp, int) or stamp < 0):
        raise ValueError(f"scene graph JSON {path}: metadata.stamp_ns must be an integer >= 0, got {stamp!r}")
    return graph, stamp


def validate(doc: dict) -> None:
    """Validate a scene-graph document, or a delta document (by its ``schema``), against the shipped
    JSON Schema (needs ``jsonschema``); raises ``jsonschema.ValidationError`` on the first violation."""
    import jsonschema
    from referencing import Registry, Resource

    schema = json.loads(SCHEMA_PATH.read_text())
    if isinstance(doc, dict) and doc.get("schema") == DELTA_SCHEMA:
        registry = Registry().with_resource(schema["$id"], Resource.from_contents(schema))
        delta = {"$ref": f"{schema['$id']}#/$defs/delta_document"}
        jsonschema.Draft202012Validator(delta, registry=registry).validate(doc)
    else:
        jsonschema.Draft202012Validator(schema).validate(doc)


def delta_to_json(graph: SceneGraph, delta: Delta, *, stamp_ns: int | None = None) -> dict:
    """The changes of one update as a document: added/updated nodes (full entries), removed node ids,
    added edges (full entries) and removed edges as [source, target]; ``graph`` is the graph after
    the update (for edge weights)."""
    changed = {**delta.added_nodes, **delta.updated_nodes}
    return {
        "schema": DELTA_SCHEMA,
        "stamp_ns": stamp_ns,
        "next_id": graph.next_id,
        "nodes": [node_to_json(changed[i]) for i in sorted(changed)],
        "removed_nodes": sorted(delta.removed_nodes),
        "edges": [edge_to_json(graph, e) for e in sorted(delta.added_edges)],
        "removed_edges": [list(e) for e in sorted(delta.removed_edges)],
    }


def apply_delta(graph: SceneGraph, doc: dict) -> None:
    """Apply a :func:`delta_to_json` document to ``graph`` (a replica of the graph before the update):
    removals first, then node upserts, then new edges."""
    _check_schema(doc, DELTA_SCHEMA)
    for src, dst in doc.get("removed_edges", []):
        graph.remove_edge(src, dst)
    for nid in doc.get("removed_nodes", []):
        graph.remove_node(nid)
    _upsert_nodes(graph, doc.get("nodes", []))
    _add_edges(graph, doc.get("edges", []))
    graph.advance_ids(int(doc.get("next_id") or 0))

