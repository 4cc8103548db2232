"""The farm's ground truth as an `osiris_ground_truth/1` document (README), in the odom frame.

{"schema", "frame": "odom", "farm", "profile" (the generating profile, for spacing bounds),
 "plants": [{id, position (bbox centre), bbox_min, bbox_max, crop, line, rows (extra: the rows of its
             line), section}],
 "lines": [{id, points (polyline every ~1 m), crop, section, plants}],
 "rows": [{id, lines [a, b], centerline, width (line-to-line spacing), section}],
 "sections": [{id, crop, rows, lines, polygon}],
 "lanes": [{id, kind "row" | "headland", row, centerline, width (free width between canopies)}]
           (headlands at both farm ends and the roads between sections are kind "headland"),
 "posts": [{id, position, line}]}
"""

from __future__ import annotations

import numpy as np

from osiris_ros.sim.layout import Ground, Layout, lateral_offset
from osiris_ros.sim.profile import FarmProfile, profile_to_dict

GT_SCHEMA = "osiris_ground_truth/1"


def _to_odom_xy(T: np.ndarray, xy: np.ndarray, ground: Ground) -> np.ndarray:
    """Farm-frame ground points (x, y, height(x, y)) -> odom x, y."""
    p = np.c_[xy, ground.height(xy[:, 0], xy[:, 1])] @ T[:3, :3].T + T[:3, 3]
    return p[:, :2]


def ground_truth_json(
    profile: FarmProfile,
    lay: Layout,
    ground: Ground,
    T_odom_farm: np.ndarray,
    obj_v_odom: np.ndarray,
    obj_f: np.ndarray,
    plant_faces: list[tuple[int, int]],
) -> dict:
    """The `osiris_ground_truth/1` document (README) in the odom frame."""
    T = T_odom_farm
    rows, lanes, sections = [], [], []
    line_rows: dict[int, list[int]] = {}
    for s_id, sec in enumerate(profile.sections):
        sec_lines = [ln for ln in lay.lines if ln["section"] == s_id]
        crop = profile.crops[sec.crop]
        row_ids = []
        for a, b in zip(sec_lines[:-1], sec_lines[1:], strict=True):
            xs = np.linspace(a["x0"], a["x1"], max(int(a["x1"] - a["x0"]) + 1, 2))
            yc = 0.5 * (a["y"] + b["y"]) + lateral_offset(profile, xs)
            cl = _to_odom_xy(T, np.c_[xs, yc], ground)
            rid = len(rows)
            rows.append(
                {
                    "id": rid,
                    "lines": [a["id"], b["id"]],
                    "centerline": cl.round(4).tolist(),
                    "width": sec.lane_spacing,
                    "section": s_id,
                }
            )
            lanes.append(
                {
                    "id": len(lanes),
                    "kind": "row",
                    "row": rid,
                    "centerline": cl.round(4).tolist(),
                    "width": round(sec.lane_spacing - float(np.mean(crop.depth)), 3),
                }
            )
            row_ids.append(rid)
            line_rows.setdefault(a["id"], []).append(rid)
            line_rows.setdefault(b["id"], []).append(rid)
        sp = sec.lane_spacing
        xs = np.linspace(-0.4, sec_lines[0]["x1"] + 0.4, max(int(sec_lines[0]["x1"]) + 1, 2))
        lo = sec_lines[0]["y"] - sp / 2 + lateral_offset(profile, xs)
        hi = sec_lines[-1]["y"] + sp / 2 + lateral_offset(profile, xs)
        poly = np.concatenate([np.c_[xs, lo], np.c_[xs[::-1], hi[::-1]]])
        sections.append(
            {
                "id": s_id,
                "crop": sec.crop,
                "rows": row_ids,
                "lines": [ln["id"] for ln in sec_lines],
                "polygon": _to_odom_xy(T, poly, ground).round(4).tolist(),
            }
        )
    x_end = max(s.line_length for s in profile.sections)
    ys = np.linspace(lay.y_min, lay.y_max, 8)
    for xc in (-profile.headland_width / 2, x_end + profile.headland_width / 2):
        cl = _to_odom_xy(T, np.c_[np.full_like(ys, xc), ys], ground)
        lanes.append(
            {
                "id": len(lanes),
                "kind": "headland",
                "row": None,
                "centerline": cl.round(4).tolist(),
                "width": profile.headland_width,
            }
        )
    for s_id in range(len(profile.sections) - 1):
        a = [ln for ln in lay.lines if ln["section"] == s_id][-1]
        xs = np.linspace(-profile.headland_width / 2, x_end + profile.headland_width / 2, 8)
        cl = _to_odom_xy(T, np.c_[xs, a["y"] + profile.section_gap / 2 + lateral_offset(profile, xs)], ground)
        lanes.append(
            {
                "id": len(lanes),
                "kind": "headland",
                "row": None,
                "centerline": cl.round(4).tolist(),
                "width": profile.section_gap - float(np.mean(profile.crops[a["crop"]].depth)),
            }
        )

    plants = []
    line_plants: dict[int, list[int]] = {ln["id"]: [] for ln in lay.lines}
    for spec, (f0, f1) in zip(lay.plants, plant_faces, strict=True):
        v = obj_v_odom[np.unique(obj_f[f0:f1])]
        lo, hi = v.min(axis=0), v.max(axis=0)
        plants.append(
            {
                "id": spec.id,
                "position": ((lo + hi) / 2).round(4).tolist(),
                "bbox_min": lo.round(4).tolist(),
                "bbox_max": hi.round(4).tolist(),
                "crop": spec.crop,
                "line": spec.line,
                "rows": line_rows.get(spec.line, []),
                "section": spec.section,
            }
        )
        line_plants[spec.line].append(spec.id)
    lines = []
    for ln in lay.lines:
        xs = np.linspace(ln["x0"], ln["x1"], max(int(ln["x1"] - ln["x0"]) + 1, 2))
        pts = _to_odom_xy(T, np.c_[xs, ln["y"] + lateral_offset(profile, xs)], ground)
        lines.append(
            {
                "id": ln["id"],
                "points": pts.round(4).tolist(),
                "crop": ln["crop"],
                "section": ln["section"],
                "plants": line_plants[ln["id"]],
            }
        )
    posts = []
    for p in lay.posts:
        pos = T[:3, :3] @ p["position"] + T[:3, 3]
        posts.append({"id": p["id"], "position": pos.round(4).tolist(), "line": p["line"]})
    return {
        "schema": GT_SCHEMA,
        "frame": "odom",
        "farm": profile.name,
        "profile": profile_to_dict(profile),
        "plants": plants,
        "lines": lines,
        "rows": rows,
        "sections": sections,
        "lanes": lanes,
        "posts": posts,
    }
