"""The ``/osiris/places`` JSON document (layer 2 and its mesh links): the one writer and parser.

The mapping stage writes it (:func:`places_to_json`), the scene-graph updater reads it
(:func:`places_from_json`)::

    {"schema": "osiris_places/1", "stamp": {"sec": int, "nanosec": int}, "frame_id": "odom",
     "nodes": [{"id": int, "position": [x, y, z],           # id: stable place id of the mapper
                "distance": float, "num_basis_points": int,  # optional (GVD clearance [m], basis points)
                "mesh_vertex": {"id": int, "position": [x, y, z], "label": int}}],   # optional
     "edges": [[id, id], ...],                               # traversability edges between places
     "removed": [id, ...],                                   # places that no longer exist
     "removed_edges": [[id, id], ...]}                       # optional: edges gone between places kept

``nodes`` are the places this update created or changed, ``edges`` every edge of those places;
``removed`` the place ids that are gone (with their edges), ``removed_edges`` edges that are gone
between places that remain.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from osiris_ros.validation import (
    MAX_COORDINATE_M,
    parse_document,
    parse_id,
    parse_int,
    parse_label,
    parse_number,
    parse_point,
    parse_stamp,
)

PLACES_SCHEMA = "osiris_places/1"


@dataclass(frozen=True)
class MeshLink:
    vertex_id: int
    position: tuple[float, float, float]
    label: int = 0


@dataclass(frozen=True)
class PlaceRecord:
    """A path node: ``distance`` its clearance [m] (ESDF), ``num_basis_points`` of its GVD voxel."""

    id: int
    position: tuple[float, float, float]
    distance: float = 0.0
    num_basis_points: int = 0
    mesh_vertex: MeshLink | None = None


@dataclass(frozen=True)
class PlacesMessage:
    stamp_ns: int
    frame_id: str = "odom"
    nodes: tuple[PlaceRecord, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    removed: tuple[int, ...] = ()
    removed_edges: tuple[tuple[int, int], ...] = ()


def places_to_json(msg: PlacesMessage) -> str:
    """The JSON text of ``msg`` (what mapping_node publishes)."""
    sec, nanosec = divmod(int(msg.stamp_ns), 1_000_000_000)
    nodes = []
    for n in msg.nodes:
        node = {"id": int(n.id), "position": [float(v) for v in n.position], "distance": float(n.distance),
                "num_basis_points": int(n.num_basis_points)}
        if n.mesh_vertex is not None:
            m = n.mesh_vertex
            node["mesh_vertex"] = {"id": int(m.vertex_id), "position": [float(v) for v in m.position],
                                   "label": int(m.label)}
        nodes.append(node)
    doc = {"schema": PLACES_SCHEMA, "stamp": {"sec": sec, "nanosec": nanosec},
           "frame_id": msg.frame_id, "nodes": nodes, "edges": [[int(a), int(b)] for a, b in msg.edges],
           "removed": [int(r) for r in msg.removed],
           "removed_edges": [[int(a), int(b)] for a, b in msg.removed_edges]}
    return json.dumps(doc)


def _parse_node(n: object, where: str) -> PlaceRecord:
    if not isinstance(n, dict) or not {"id", "position"} <= n.keys():
        raise ValueError(f"{where}: expected {{'id', 'position', ...}}, got {n!r}")
    link = n.get("mesh_vertex")
    if link is not None:
        if not isinstance(link, dict) or not {"id", "position"} <= link.keys():
            raise ValueError(f"{where}.mesh_vertex: expected {{'id', 'position', 'label'}}, got {link!r}")
        link = MeshLink(
            parse_id(link["id"], f"{where}.mesh_vertex.id"),
            parse_point(link["position"], f"{where}.mesh_vertex.position"),
            parse_label(link.get("label", 0), f"{where}.mesh_vertex.label"),
        )
    return PlaceRecord(
        parse_id(n["id"], f"{where}.id"),
        parse_point(n["position"], f"{where}.position"),
        parse_number(n.get("distance", 0.0), f"{where}.distance", 0.0, MAX_COORDINATE_M),
        parse_int(n.get("num_basis_points", 0), f"{where}.num_basis_points", 0),
        link,
    )


def places_from_json(text: str) -> PlacesMessage:
    """Parse and validate an ``/osiris/places`` document; ValueError says what is wrong."""
    doc = parse_document(text, "/osiris/places", PLACES_SCHEMA)
    stamp_ns = parse_stamp(doc, "/osiris/places")
    nodes_doc, edges_doc = doc.get("nodes", []), doc.get("edges", [])
    if not isinstance(nodes_doc, list) or not isinstance(edges_doc, list):
        raise ValueError("/osiris/places: 'nodes' and 'edges' must be lists")
    nodes = tuple(_parse_node(n, f"/osiris/places nodes[{k}]") for k, n in enumerate(nodes_doc))
    edges = _parse_edges(edges_doc, "edges")
    removed_edges_doc = doc.get("removed_edges", [])
    if not isinstance(removed_edges_doc, list):
        raise ValueError("/osiris/places: 'removed_edges' must be a list")
    removed = doc.get("removed", [])
    if not isinstance(removed, list):
        raise ValueError("/osiris/places: 'removed' must be a list of ids")
    return PlacesMessage(
        stamp_ns,
        str(doc.get("frame_id", "odom")),
        nodes,
        edges,
        tuple(parse_id(r, "/osiris/places removed") for r in removed),
        _parse_edges(removed_edges_doc, "removed_edges"),
    )


def _parse_edges(edges_doc: list, name: str) -> tuple[tuple[int, int], ...]:
    edges = []
    for k, e in enumerate(edges_doc):
        where = f"/osiris/places {name}[{k}]"
        if not (isinstance(e, list) and len(e) == 2):
            raise ValueError(f"{where}: expected [id, id], got {e!r}")
        edges.append((parse_id(e[0], where), parse_id(e[1], where)))
    return tuple(edges)
