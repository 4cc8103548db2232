"""The ``/osiris/objects`` JSON document (std_msgs/String), written by clustering_node, read by the
scene-graph updater. One document per keyframe update::

    {"schema": "osiris_objects/1",
     "stamp": {"sec": int, "nanosec": int},      # the keyframe's original image stamp (join key)
     "frame_id": "odom",
     "objects": [                                 # plant objects created or changed by this update
        {"id": int,                               # stable across updates
         "label": int, "label_name": str,         # majority semantic class of its vertices
         "position": [x, y, z],                   # node position: bounding-box centre (metres)
         "centroid": [x, y, z], "bbox_min": [x, y, z], "bbox_max": [x, y, z],   # vertex mean, box
         "num_vertices": int,
         "vertex_ids": [int, ...],                # mesh vertex ids (layer-1 links), ascending
         "anchor_vertex": {"id": int, "position": [x, y, z]},    # vertex nearest the position
         "first_seen_ns": int, "last_seen_ns": int}],             # keyframe stamps it was seen at
     "removed": [int, ...],                       # ids that no longer exist (merged ones included)
     "merged": [{"from": int, "into": int}, ...]} # the merged subset of removed, and the survivor
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from osiris_ros.objects.objects import LABEL_NAMES, ObjectUpdate

SCHEMA = "osiris_objects/1"
_OBJECT_FIELDS = frozenset(
    {"id", "label", "position", "centroid", "bbox_min", "bbox_max", "vertex_ids", "anchor_vertex"}
)


@dataclass(frozen=True)
class ObjectRecord:
    id: int
    label: int
    position: tuple[float, float, float]
    centroid: tuple[float, float, float]
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    vertex_ids: tuple[int, ...]
    anchor_id: int
    anchor_position: tuple[float, float, float]
    first_seen_ns: int = 0
    last_seen_ns: int = 0


@dataclass(frozen=True)
class ObjectsMessage:
    stamp_ns: int
    frame_id: str = "odom"
    objects: tuple[ObjectRecord, ...] = ()
    removed: tuple[int, ...] = ()
    merged: dict[int, int] = field(default_factory=dict)


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)


def from_update(update: ObjectUpdate, stamp_ns: int, frame_id: str = "odom") -> ObjectsMessage:
    """The message for one ``ObjectSegmenter.process`` result."""
    records = []
    for obj in update.updated:
        anchor_id, anchor_pos = obj.vertices.anchor_vertex
        records.append(
            ObjectRecord(
                id=obj.id,
                label=obj.label,
                position=_vec(obj.position),
                centroid=_vec(obj.centroid),
                bbox_min=_vec(obj.bbox_min),
                bbox_max=_vec(obj.bbox_max),
                vertex_ids=tuple(int(i) for i in obj.vertices.vertex_ids),
                anchor_id=anchor_id,
                anchor_position=_vec(anchor_pos),
                first_seen_ns=obj.first_seen_ns,
                last_seen_ns=obj.last_seen_ns,
            )
        )
    return ObjectsMessage(stamp_ns, frame_id, tuple(records), tuple(update.removed), dict(update.merged))


def to_json(msg: ObjectsMessage) -> str:
    doc = {
        "schema": SCHEMA,
        "stamp": {"sec": msg.stamp_ns // 1_000_000_000, "nanosec": msg.stamp_ns % 1_000_000_000},
        "frame_id": msg.frame_id,
        "objects": [
            {
                "id": r.id,
                "label": r.label,
                "label_name": LABEL_NAMES.get(r.label, "unknown"),
                "position": list(r.position),
                "centroid": list(r.centroid),
                "bbox_min": list(r.bbox_min),
                "bbox_max": list(r.bbox_max),
                "num_vertices": len(r.vertex_ids),
                "vertex_ids": list(r.vertex_ids),
                "anchor_vertex": {"id": r.anchor_id, "position": list(r.anchor_position)},
                "first_seen_ns": r.first_seen_ns,
                "last_seen_ns": r.last_seen_ns,
            }
            for r in msg.objects
        ],
        "removed": list(msg.removed),
        "merged": [{"from": a, "into": b} for a, b in msg.merged.items()],
    }
    return json.dumps(doc)


def parse_stamp(doc: dict[str, Any], what: str) -> int:
    """``{"stamp": {"sec", "nanosec"}}`` -> ns; ValueError naming ``what`` otherwise."""
    stamp = doc.get("stamp")
    if not isinstance(stamp, dict) or not {"sec", "nanosec"} <= stamp.keys():
        raise ValueError(f"{what}: expected 'stamp': {{'sec': int, 'nanosec': int}}, got {stamp!r}")
    sec, nsec = stamp["sec"], stamp["nanosec"]
    if not (isinstance(sec, int) and isinstance(nsec, int) and sec >= 0 and 0 <= nsec < 1_000_000_000):
        raise ValueError(f"{what}: stamp sec/nanosec must be non-negative integers, got {stamp!r}")
    return sec * 1_000_000_000 + nsec


def parse_point(value: Any, what: str) -> tuple[float, float, float]:
    """A finite [x, y, z] list -> tuple; ValueError naming ``what`` otherwise."""
    if not (isinstance(value, list | tuple) and len(value) == 3):
        raise ValueError(f"{what}: expected [x, y, z], got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected [x, y, z] numbers, got {value!r}") from None
    if not all(np.isfinite(out)):
        raise ValueError(f"{what}: coordinates must be finite, got {value!r}")
    return out


def parse_int(value: Any, what: str) -> int:
    """An integer field (bools rejected); ValueError names ``what``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    return value


def _int_list(value: Any, what: str) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise ValueError(f"{what}: expected a list of integers, got {type(value).__name__}")
    return tuple(parse_int(v, what) for v in value)


def parse_document(text: str, what: str, schema: str) -> dict[str, Any]:
    """Decode a pipeline JSON document and check its ``schema``; ValueError names ``what``."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("schema") != schema:
        raise ValueError(f"{what}: expected schema {schema!r}, got {doc.get('schema')!r}")
    return doc


def from_json(text: str) -> ObjectsMessage:
    """Parse and validate an ``/osiris/objects`` document; ValueError says what is wrong."""
    doc = parse_document(text, "/osiris/objects", SCHEMA)
    stamp_ns = parse_stamp(doc, "/osiris/objects")
    objects_doc = doc.get("objects", [])
    if not isinstance(objects_doc, list):
        raise ValueError("/osiris/objects: 'objects' must be a list")
    records = []
    for k, o in enumerate(objects_doc):
        where = f"/osiris/objects objects[{k}]"
        if not isinstance(o, dict):
            raise ValueError(f"{where}: expected an object, got {type(o).__name__}")
        missing = _OBJECT_FIELDS - o.keys()
        if missing:
            raise ValueError(f"{where}: missing fields {sorted(missing)}")
        anchor = o["anchor_vertex"]
        if not isinstance(anchor, dict) or not {"id", "position"} <= anchor.keys():
            raise ValueError(f"{where}: anchor_vertex must be {{'id', 'position'}}, got {anchor!r}")
        bbox_min = parse_point(o["bbox_min"], f"{where}.bbox_min")
        bbox_max = parse_point(o["bbox_max"], f"{where}.bbox_max")
        if any(a > b for a, b in zip(bbox_min, bbox_max, strict=True)):
            raise ValueError(f"{where}: bbox_min {list(bbox_min)} exceeds bbox_max {list(bbox_max)}")
        records.append(
            ObjectRecord(
                id=parse_int(o["id"], f"{where}.id"),
                label=parse_int(o["label"], f"{where}.label"),
                position=parse_point(o["position"], f"{where}.position"),
                centroid=parse_point(o["centroid"], f"{where}.centroid"),
                bbox_min=bbox_min,
                bbox_max=bbox_max,
                vertex_ids=_int_list(o["vertex_ids"], f"{where}.vertex_ids"),
                anchor_id=parse_int(anchor["id"], f"{where}.anchor_vertex.id"),
                anchor_position=parse_point(anchor["position"], f"{where}.anchor_vertex.position"),
                first_seen_ns=parse_int(o.get("first_seen_ns", 0), f"{where}.first_seen_ns"),
                last_seen_ns=parse_int(o.get("last_seen_ns", 0), f"{where}.last_seen_ns"),
            )
        )
    merged_doc = doc.get("merged", [])
    if not isinstance(merged_doc, list) or not all(
        isinstance(m, dict) and {"from", "into"} <= m.keys() for m in merged_doc
    ):
        raise ValueError("/osiris/objects: 'merged' must be a list of {'from': id, 'into': id}")
    merged = {
        parse_int(m["from"], "/osiris/objects merged.from"):
            parse_int(m["into"], "/osiris/objects merged.into")
        for m in merged_doc
    }
    removed = _int_list(doc.get("removed", []), "/osiris/objects removed")
    frame_id = doc.get("frame_id", "odom")
    if not isinstance(frame_id, str):
        raise ValueError(f"/osiris/objects: frame_id must be a string, got {frame_id!r}")
    return ObjectsMessage(stamp_ns, frame_id, tuple(records), removed, merged)
