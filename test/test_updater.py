"""Scene-graph updater (III-D): incremental layers 1-3, reasoning layers 4-6, stable ids, edges."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from sim_fixtures import small_farm  # noqa: F401 (pytest fixture)

from osiris_ros.graph import json_io
from osiris_ros.graph.scene_graph import Layer
from osiris_ros.graph.updater import SceneGraphUpdater, places_from_json
from osiris_ros.objects import messages
from osiris_ros.objects.messages import ObjectsMessage

LANE = 3.0  # m between planting lines


def plant_record(oid: int, x: float, y: float, vertex0: int, stamp: int = 1) -> messages.ObjectRecord:
    """A bush of 0.8 m x 0.6 m x 1.2 m standing at (x, y) with 50 vertex ids from ``vertex0``."""
    lo, hi = (x - 0.4, y - 0.3, 0.0), (x + 0.4, y + 0.3, 1.2)
    pos = (x, y, 0.6)
    return messages.ObjectRecord(
        oid, 3, pos, pos, lo, hi, tuple(range(vertex0, vertex0 + 50)), vertex0, pos, stamp, stamp
    )


def farm_objects(lines: int, plants: tuple[int, int], stamp: int, spacing: float = 1.0) -> ObjectsMessage:
    """Objects of plants ``plants[0]..plants[1]-1`` on each of ``lines`` parallel lines along x."""
    recs = []
    for li in range(lines):
        for pi in range(*plants):
            oid = li * 100 + pi
            recs.append(plant_record(oid, pi * spacing + 0.05 * (-1) ** pi, li * LANE, 10_000 * oid, stamp))
    return ObjectsMessage(stamp, objects=tuple(recs))


def structure(g):
    """{line name: sorted plant names}, {row name: sorted line names}, {section name: sorted row names}."""

    def names(ids):
        return sorted(g.node(i).name for i in ids)

    lines = {n.name: names(g.children(n.id, Layer.PLANTS)) for n in g.nodes(Layer.LINES)}
    rows = {n.name: names(g.children(n.id, Layer.LINES)) for n in g.nodes(Layer.ROWS)}
    sections = {n.name: names(g.children(n.id, Layer.ROWS)) for n in g.nodes(Layer.SECTIONS)}
    return lines, rows, sections


def test_plants_lines_rows_keep_ids_across_keyframes_and_rows_share_a_line():
    up = SceneGraphUpdater()
    up.update(1, None, farm_objects(3, (0, 8), stamp=1))
    g = up.graph
    assert g.num_nodes(Layer.PLANTS) == 24 and g.num_nodes(Layer.MESH) == 24
    lines1, rows1, sections1 = structure(g)
    assert len(lines1) == 3 and len(rows1) == 2 and len(sections1) == 1
    assert sorted(len(p) for p in lines1.values()) == [8, 8, 8]
    # the middle line is in both rows; each row has two lines
    middle = next(name for name, plants in lines1.items() if plants[0] == 100)
    assert all(len(ls) == 2 for ls in rows1.values())
    assert sum(middle in ls for ls in rows1.values()) == 2
    plant_nodes = {n.name: n.id for n in g.nodes(Layer.PLANTS)}
    line_nodes = {n.name: n.id for n in g.nodes(Layer.LINES)}
    row_nodes = {n.name: n.id for n in g.nodes(Layer.ROWS)}

    # keyframe 2: the lines grow by 6 plants each; plant 3 of line 0 moved by 5 cm
    msg = farm_objects(3, (8, 14), stamp=2)
    moved = plant_record(3, 3.0 - 0.05 + 0.05, 0.0, 30_000, stamp=2)
    delta = up.update(2, None, ObjectsMessage(2, objects=(*msg.objects, moved)))
    lines2, rows2, sections2 = structure(g)
    assert {n.name: n.id for n in g.nodes(Layer.LINES)} == line_nodes
    assert {n.name: n.id for n in g.nodes(Layer.ROWS)} == row_nodes
    assert all(plant_nodes[name] == g.find(Layer.PLANTS, name) for name in plant_nodes)
    assert sorted(len(p) for p in lines2.values()) == [14, 14, 14] and rows2 == rows1
    assert g.node(plant_nodes[3]).position == pytest.approx((3.0, 0.0, 0.6))
    assert plant_nodes[3] in delta.updated_nodes and len(delta.added_nodes) == 18 * 2  # plants + anchors
    assert not delta.removed_nodes


def test_merged_and_removed_objects_leave_with_their_edges():
    up = SceneGraphUpdater()
    up.update(1, None, farm_objects(3, (0, 8), stamp=1))
    g = up.graph
    gone, into = g.find(Layer.PLANTS, 5), g.find(Layer.PLANTS, 4)
    (anchor,) = g.children(gone, Layer.MESH)
    (line,) = g.parents(gone, Layer.LINES)
    edges_before = g.num_edges()
    merged = plant_record(4, 4.5, 0.0, 40_000, stamp=2)  # 4 absorbed 5: one wider bush
    merged = messages.ObjectRecord(
        **{
            **merged.__dict__,
            "bbox_min": (3.55, -0.3, 0.0),
            "bbox_max": (5.45, 0.3, 1.2),
            "vertex_ids": tuple(range(40_000, 40_050)) + tuple(range(50_000, 50_050)),
        }
    )
    delta = up.update(2, None, ObjectsMessage(2, objects=(merged,), removed=(5, 107), merged={5: 4}))
    assert not g.has_node(gone) and not g.has_node(anchor) and g.find(Layer.PLANTS, 107) is None
    assert gone in delta.removed_nodes and anchor in delta.removed_nodes and into in delta.updated_nodes
    assert (line, gone) in delta.removed_edges and (gone, anchor) in delta.removed_edges
    assert all(gone not in e and anchor not in e for e in g.edges())
    assert g.num_nodes(Layer.PLANTS) == 22 and g.num_nodes(Layer.MESH) == 22
    assert len(g.children(line, Layer.PLANTS)) == 7
    assert g.num_edges() == edges_before - 4  # two plants: plant->line and plant->mesh each


def test_places_link_to_mesh_and_to_the_row_they_lie_in():
    up = SceneGraphUpdater()
    doc = {
        "schema": "osiris_places/1",
        "stamp": {"sec": 0, "nanosec": 1},
        "nodes": [
            {
                "id": 1,
                "position": [2.0, 1.5, 0.3],
                "distance": 1.2,
                "num_basis_points": 3,
                "mesh_vertex": {"id": 900, "position": [2.0, 1.0, 0.0], "label": 2},
            },
            {"id": 2, "position": [5.0, 4.4, 0.3], "distance": 1.1, "num_basis_points": 4},
            {"id": 3, "position": [-6.0, 3.0, 0.3], "distance": 2.5},  # headland, in no row
        ],
        "edges": [[1, 2], [2, 3], [3, 99]],
    }
    places = places_from_json(json.dumps(doc))
    up.update(1, places, farm_objects(3, (0, 8), stamp=1))
    g = up.graph
    p1, p2, p3 = (g.find(Layer.PATHS, i) for i in (1, 2, 3))
    rows = {
        frozenset(g.node(c).name for c in g.children(r.id, Layer.LINES)): r.id for r in g.nodes(Layer.ROWS)
    }
    assert len(rows) == 2
    row_of = {p: g.parents(p, Layer.ROWS) for p in (p1, p2, p3)}
    assert len(row_of[p1]) == 1 and len(row_of[p2]) == 1 and row_of[p3] == set()
    assert row_of[p1] != row_of[p2]  # y = 1.5 lies in the first row, y = 4.4 in the second
    assert g.neighbors(p2) == {p1, p3} and up.stats.skipped == [
        "places edge [3, 99]: unknown place or self-loop"
    ]
    assert g.node(next(iter(g.children(p1, Layer.MESH)))).name == 900
    # the place is removed: its edges and its mesh vertex go too
    up.update(
        2,
        places_from_json(
            json.dumps({"schema": "osiris_places/1", "stamp": {"sec": 0, "nanosec": 2}, "removed": [1]})
        ),
        None,
    )
    assert g.find(Layer.PATHS, 1) is None and g.find(Layer.MESH, 900) is None and g.neighbors(p2) == {p3}


def test_places_json_errors_name_the_field():
    ok = {
        "schema": "osiris_places/1",
        "stamp": {"sec": 1, "nanosec": 0},
        "nodes": [{"id": 1, "position": [0, 0, 0]}],
    }
    assert places_from_json(json.dumps(ok)).nodes[0].position == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="not valid JSON"):
        places_from_json("[1, 2")
    with pytest.raises(ValueError, match="schema"):
        places_from_json(json.dumps({**ok, "schema": "other"}))
    with pytest.raises(ValueError, match=r"nodes\[0\].position"):
        places_from_json(json.dumps({**ok, "nodes": [{"id": 1, "position": [0, 0]}]}))
    with pytest.raises(ValueError, match=r"edges\[0\]"):
        places_from_json(json.dumps({**ok, "edges": [[1]]}))


def test_ground_truth_pipeline_finds_the_plants_of_the_small_farm(small_farm, tmp_path):  # noqa: F811
    """GT depth + semantics at keyframes -> clustering -> updater + reasoning, as scripts run it."""
    out = tmp_path / "scene_graph.json"
    root = Path(__file__).resolve().parents[1]
    cmd = [
        sys.executable,
        "scripts/run_gt_pipeline.py",
        str(small_farm.root),
        "--out",
        str(out),
        "--keyframe-distance",
        "0.5",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=root, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    objects = summary["metrics"]["objects"]
    assert objects["radius"] == 0.5 and objects["n_gt"] >= 20 and summary["keyframes"] >= 5
    assert objects["found"] >= 95.0 and objects["correct"] >= 95.0, objects
    graph = json_io.load(out)
    assert graph.num_nodes(Layer.PLANTS) == objects["n_est"] == summary["counts"]["plants"]
    assert graph.num_nodes(Layer.LINES) >= 2 and graph.num_nodes(Layer.ROWS) >= 1
    assert all(len(graph.parents(p.id, Layer.LINES)) <= 1 for p in graph.nodes(Layer.PLANTS))
    assert all(len(graph.children(p.id, Layer.MESH)) == 1 for p in graph.nodes(Layer.PLANTS))
