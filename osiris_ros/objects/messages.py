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

import numpy as np

from osiris_ros.objects.objects import LABEL_NAMES, ObjectUpdate
from osiris_ros.validation import (  # noqa: F401 - parse_* are this format's parsers, re-exported
    InputError,
    parse_box,
    parse_document,
    parse_id,
    parse_id_list,
    parse_int,
    parse_label,
    parse_point,
    parse_stamp,
)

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


def from_json(text: str) -> ObjectsMessage:
    """Parse and validate an ``/osiris/objects`` document (limits of ``osiris_ros/validation.py``).

    InputError (a ValueError) says what is wrong."""
    doc = parse_document(text, "/osiris/objects", SCHEMA)
    stamp_ns = parse_stamp(doc, "/osiris/objects")
    objects_doc = doc.get("objects", [])
    if not isinstance(objects_doc, list):
        raise InputError("/osiris/objects: 'objects' must be a list")
    records = []
    for k, o in enumerate(objects_doc):
        where = f"/osiris/objects objects[{k}]"
        if not isinstance(o, dict):
            raise InputError(f"{where}: expected an object, got {type(o).__name__}")
        missing = _OBJECT_FIELDS - o.keys()
        if missing:
            raise InputError(f"{where}: missing fields {sorted(missing)}")
        anchor = o["anchor_vertex"]
        if not isinstance(anchor, dict) or not {"id", "position"} <= anchor.keys():
            raise InputError(f"{where}: anchor_vertex must be {{'id', 'position'}}, got {anchor!r}")
        bbox_min, bbox_max = parse_box(o["bbox_min"], o["bbox_max"], where)
        records.append(
            ObjectRecord(
                id=parse_id(o["id"], f"{where}.id"),
                label=parse_label(o["label"], f"{where}.label"),
                position=parse_point(o["position"], f"{where}.position"),
                centroid=parse_point(o["centroid"], f"{where}.centroid"),
                bbox_min=bbox_min,
                bbox_max=bbox_max,
                vertex_ids=parse_id_list(o["vertex_ids"], f"{where}.vertex_ids"),
                anchor_id=parse_id(anchor["id"], f"{where}.anchor_vertex.id"),
                anchor_position=parse_point(anchor["position"], f"{where}.anchor_vertex.position"),
                first_seen_ns=parse_int(o.get("first_seen_ns", 0), f"{where}.first_seen_ns", 0),
                last_seen_ns=parse_int(o.get("last_seen_ns", 0), f"{where}.last_seen_ns", 0),
            )
        )
    merged_doc = doc.get("merged", [])
    if not isinstance(merged_doc, list) or not all(
        isinstance(m, dict) and {"from", "into"} <= m.keys() for m in merged_doc
    ):
        raise InputError("/osiris/objects: 'merged' must be a list of {'from': id, 'into': id}")
    merged = {
        parse_id(m["from"], "/osiris/objects merged.from"): parse_id(m["into"], "/osiris/objects merged.into")
        for m in merged_doc
    }
    removed = parse_id_list(doc.get("removed", []), "/osiris/objects removed")
    frame_id = doc.get("frame_id", "odom")
    if not isinstance(frame_id, str):
        raise InputError(f"/osiris/objects: frame_id must be a string, got {frame_id!r}")
    return ObjectsMessage(stamp_ns, frame_id, tuple(records), removed, merged)
