"""Scene-graph core: layers, typed attributes, stable ids, multi-parent links and exact deltas.

``grid_farm()`` builds the known synthetic farm the JSON and reader tests also use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from osiris_ros.graph.scene_graph import (
    Layer,
    LineAttrs,
    MeshVertexAttrs,
    PlaceAttrs,
    PlantAttrs,
    RowAttrs,
    SceneGraph,
    SectionAttrs,
)

LINE_SPACING = 2.0  # m between planting lines
PLANTS_PER_LINE = 10  # one plant per metre, x = 0 .. 9
VERTS_PER_PLANT = 4
HEADLAND_X = -1.5


@dataclass
class Farm:
    """A grid farm and the ids of every concept in it (the ground truth of the tests)."""

    graph: SceneGraph
    sections: dict[str, int] = field(default_factory=dict)  # crop -> id
    lines: dict[float, int] = field(default_factory=dict)  # line y -> id
    rows: dict[float, int] = field(default_factory=dict)  # centreline y -> id
    plants_of_line: dict[int, set[int]] = field(default_factory=dict)
    lines_of_row: dict[int, set[int]] = field(default_factory=dict)
    rows_of_section: dict[int, set[int]] = field(default_factory=dict)
    lane_paths: dict[int, list[int]] = field(default_factory=dict)  # row id -> path ids by x
    headland: list[int] = field(default_factory=list)  # path ids by y

    def plants_of_row(self, row: int) -> set[int]:
        return set().union(*(self.plants_of_line[ln] for ln in self.lines_of_row[row]))


def grid_farm() -> Farm:
    """Two sections: "berry" with lines at y = 0, 2, 4 (two rows sharing the line y = 2) and "grape"
    with lines at y = 10, 12 (one row).  Every line has 10 plants (x = 0..9, 4 mesh vertices each);
    every row has a lane of 10 path nodes on its centreline, linked to a headland path at x = -1.5;
    every path node has its ground mesh vertex.  336 nodes in all."""
    g = SceneGraph()
    farm = Farm(g)
    layout = {"berry": [0.0, 2.0, 4.0], "grape": [10.0, 12.0]}
    survey_id = 100
    for crop, ys in layout.items():
        for y in ys:
            line = g.upsert_node(
                Layer.LINES, None, (4.5, y, 0.5),
                LineAttrs((0.0, y), (1.0, 0.0), (0.0, 9.0), PLANTS_PER_LINE, crop),
            )
            farm.lines[y] = line
            farm.plants_of_line[line] = set()
            for k in range(PLANTS_PER_LINE):
                x = float(k)
                plant = g.upsert_node(
                    Layer.PLANTS, None, (x, y, 0.5),
                    PlantAttrs((x - 0.2, y - 0.2, 0.2), (x + 0.2, y + 0.2, 0.8), 3, crop, VERTS_PER_PLANT,
                               1_000 + k, 2_000 + k),
                    name=survey_id,
                )
                survey_id += 1
                farm.plants_of_line[line].add(plant)
                g.add_edge(plant, line)
                for dx, dy, z in ((0.2, 0, 0.5), (-0.2, 0, 0.5), (0, 0.2, 0.8), (0, -0.2, 0.2)):
                    v = g.upsert_node(Layer.MESH, None, (x + dx, y + dy, z), MeshVertexAttrs(3))
                    g.add_edge(v, plant)
        section = g.upsert_node(
            Layer.SECTIONS, None, (4.5, sum(ys) / len(ys), 0.0),
            SectionAttrs(crop, ((0.0, ys[0]), (9.0, ys[0]), (9.0, ys[-1]), (0.0, ys[-1]))),
            name=f"section-{crop}",
        )
        farm.sections[crop] = section
        farm.rows_of_section[section] = set()
        for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
            yc = (y0 + y1) / 2
            row = g.upsert_node(
                Layer.ROWS, None, (4.5, yc, 0.5),
                RowAttrs(y1 - y0, (1.0, 0.0), (0.0, yc), (9.0, yc), crop), name=f"row-{yc:g}",
            )
            farm.rows[yc] = row
            farm.lines_of_row[row] = {farm.lines[y0], farm.lines[y1]}
            farm.rows_of_section[section].add(row)
            g.add_edge(farm.lines[y0], row)
            g.add_edge(farm.lines[y1], row)
            g.add_edge(row, section)
            lane = [_path_node(g, float(k), yc, 1.0, 4) for k in range(PLANTS_PER_LINE)]
            for a, b in zip(lane[:-1], lane[1:], strict=True):
                g.add_edge(a, b)
            for p in lane:
                g.add_edge(p, row)
            farm.lane_paths[row] = lane
    farm.headland = [_path_node(g, HEADLAND_X, y, 0.75, 3) for y in range(-1, 14, 2)]
    for a, b in zip(farm.headland[:-1], farm.headland[1:], strict=True):
        g.add_edge(a, b)
    for row, lane in farm.lane_paths.items():
        yc = g.node(row).attrs.start[1]
        g.add_edge(lane[0], next(h for h in farm.headland if g.node(h).position[1] == yc))
    return farm


def _path_node(g: SceneGraph, x: float, y: float, distance: float, basis: int) -> int:
    place = g.upsert_node(Layer.PATHS, None, (x, y, 0.3), PlaceAttrs(distance, basis))
    ground = g.upsert_node(Layer.MESH, None, (x, y, 0.0), MeshVertexAttrs(2))
    g.add_edge(place, ground)
    return place


# ---------------------------------------------------------------------------------------- tests
def test_grid_farm_has_all_layers_and_shared_line():
    farm = grid_farm()
    g = farm.graph
    counts = {layer: g.num_nodes(layer) for layer in Layer}
    assert counts == {Layer.MESH: 238, Layer.PATHS: 38, Layer.PLANTS: 50, Layer.LINES: 5,
                      Layer.ROWS: 3, Layer.SECTIONS: 2}
    assert g.num_nodes() == 336
    # 200 vertex->plant, 38 vertex->path, 50 plant->line, 6 line->row, 3 row->section, 30 path->row,
    # 27 lane + 7 headland + 3 lane-headland path edges
    assert g.num_edges() == 200 + 38 + 50 + 6 + 3 + 30 + 27 + 7 + 3
    shared = farm.lines[2.0]
    assert g.parents(shared, Layer.ROWS) == {farm.rows[1.0], farm.rows[3.0]}
    assert g.parents(shared) == {farm.rows[1.0], farm.rows[3.0]}
    assert g.children(farm.rows[1.0], Layer.LINES) == {farm.lines[0.0], farm.lines[2.0]}
    assert g.children(farm.sections["berry"]) == {farm.rows[1.0], farm.rows[3.0]}
    lane = farm.lane_paths[farm.rows[11.0]]
    assert g.parents(lane[3]) == {farm.rows[11.0]}
    assert g.neighbors(lane[3]) == {lane[2], lane[4]}
    assert len(g.children(lane[3], Layer.MESH)) == 1
    assert g.find(Layer.PLANTS, 100) == min(farm.plants_of_line[farm.lines[0.0]])
    assert g.find(Layer.ROWS, "row-11") == farm.rows[11.0]
    assert g.find(Layer.LINES, "row-11") is None
    assert [n.id for n in g.nodes(Layer.SECTIONS)] == [farm.sections["berry"], farm.sections["grape"]]


def test_edge_keys_and_allowed_links():
    farm = grid_farm()
    g = farm.graph
    line, row = farm.lines[0.0], farm.rows[1.0]
    assert g.edge_key(line, row) == (row, line) == g.edge_key(row, line)
    lane = farm.lane_paths[row]
    assert g.edge_key(lane[5], lane[4]) == (lane[4], lane[5])
    assert g.has_edge(line, row) and g.has_edge(row, line)
    assert g.add_edge(row, line) is False  # already there, either direction
    plant = next(iter(farm.plants_of_line[line]))
    with pytest.raises(ValueError, match="no ROWS->PLANTS link"):
        g.add_edge(plant, row)
    with pytest.raises(ValueError, match="self-loop"):
        g.add_edge(row, row)
    with pytest.raises(KeyError, match="no node 99999"):
        g.add_edge(row, 99999)
    assert set(g.edges()) >= {(row, line), (lane[0], lane[1])}
    assert len(set(g.edges())) == g.num_edges()


def test_attribute_validation_names_the_field():
    with pytest.raises(ValueError, match="LineAttrs.direction: expected a unit 2D vector"):
        LineAttrs((0, 0), (1, 1))
    with pytest.raises(ValueError, match="bbox_min .* exceeds bbox_max"):
        PlantAttrs((0, 0, 1), (1, 1, 0))
    with pytest.raises(ValueError, match="PlantAttrs.bbox_max: expected 3 finite numbers"):
        PlantAttrs((0, 0, 0), (1, math.nan, 1))
    with pytest.raises(ValueError, match="RowAttrs.width: expected > 0"):
        RowAttrs(0.0, (1, 0), (0, 0), (1, 0))
    with pytest.raises(ValueError, match="last_seen_ns 1 precedes first_seen_ns 5"):
        PlantAttrs((0, 0, 0), (1, 1, 1), first_seen_ns=5, last_seen_ns=1)
    g = SceneGraph()
    with pytest.raises(TypeError, match="layer PLANTS expects PlantAttrs, got PlaceAttrs"):
        g.upsert_node(Layer.PLANTS, None, (0, 0, 0), PlaceAttrs(1.0, 3))
    with pytest.raises(ValueError, match=r"position: expected 3 finite numbers"):
        g.upsert_node(Layer.PATHS, None, (0, 0), PlaceAttrs(1.0, 3))
    assert PlantAttrs([0, 0, 0], [1, 1, 1]).bbox_max == (1.0, 1.0, 1.0)  # lists normalised to tuples
    assert LineAttrs((1, 2), (0, 1), (-1, 3)).endpoints() == ((1.0, 1.0), (1.0, 5.0))


def test_ids_are_stable_and_never_reused():
    g = SceneGraph()
    a = g.upsert_node(Layer.PATHS, None, (0, 0, 0), PlaceAttrs(1.0, 3))
    b = g.upsert_node(Layer.PATHS, None, (1, 0, 0), PlaceAttrs(1.0, 3))
    assert (a, b) == (0, 1)
    assert g.upsert_node(Layer.PATHS, a, (0, 0, 1), PlaceAttrs(2.0, 4)) == a  # update in place
    assert g.node(a).position == (0.0, 0.0, 1.0) and g.node(a).attrs == PlaceAttrs(2.0, 4)
    g.remove_node(b)
    c = g.upsert_node(Layer.PATHS, None, (2, 0, 0), PlaceAttrs(1.0, 3))
    assert c == 2
    with pytest.raises(ValueError, match="ids are never reused"):
        g.upsert_node(Layer.PATHS, b, (1, 0, 0), PlaceAttrs(1.0, 3))
    assert g.upsert_node(Layer.PATHS, 50, (5, 0, 0), PlaceAttrs(1.0, 3)) == 50  # caller's own fresh id
    assert g.upsert_node(Layer.PATHS, None, (6, 0, 0), PlaceAttrs(1.0, 3)) == 51
    with pytest.raises(ValueError, match="node 50 is in layer PATHS, not ROWS"):
        g.upsert_node(Layer.ROWS, 50, (0, 0, 0), RowAttrs(2.0, (1, 0), (0, 0), (1, 0)))
    # external names: upsert by name keeps the id; names are unique per layer
    p = g.upsert_node(Layer.PLANTS, None, (0, 0, 0), PlantAttrs((0, 0, 0), (1, 1, 1)), name=7)
    assert g.upsert_node(Layer.PLANTS, None, (0, 0, 1), PlantAttrs((0, 0, 0), (1, 1, 2)), name=7) == p
    assert g.num_nodes(Layer.PLANTS) == 1 and g.node(p).position == (0.0, 0.0, 1.0)
    line = g.upsert_node(Layer.LINES, None, (0, 0, 0), LineAttrs((0, 0), (1, 0)), name=7)
    assert line != p and g.find(Layer.LINES, 7) == line
    other = g.upsert_node(Layer.PLANTS, None, (0, 0, 0), PlantAttrs((0, 0, 0), (1, 1, 1)), name="x")
    with pytest.raises(ValueError, match=f"name 7 already names node {p} of PLANTS"):
        g.upsert_node(Layer.PLANTS, other, (0, 0, 0), PlantAttrs((0, 0, 0), (1, 1, 1)), name=7)
    g.upsert_node(Layer.PLANTS, other, (0, 0, 0), PlantAttrs((0, 0, 0), (1, 1, 1)), name="y")  # rename
    assert g.find(Layer.PLANTS, "x") is None and g.find(Layer.PLANTS, "y") == other
    g.remove_node(p)
    assert g.find(Layer.PLANTS, 7) is None
    assert g.upsert_node(Layer.PLANTS, None, (0, 0, 0), PlantAttrs((0, 0, 0), (1, 1, 1)), name=7) > p


def test_numpy_integers_become_plain_ints():
    g = SceneGraph()
    attrs = PlaceAttrs(np.float32(0.5), np.int32(3))
    a = g.upsert_node(Layer.PATHS, np.int64(3), np.array([0.0, 1.0, 2.0]), attrs)
    b = g.upsert_node(Layer.PATHS, None, (1, 1, 2), PlaceAttrs(0.5, 3), name=np.int64(9))
    assert g.add_edge(np.int64(a), np.int64(b))
    assert type(g.node(a).id) is int and g.node(b).name == 9 and type(g.node(b).name) is int
    assert all(type(i) is int for e in g.edges() for i in e)
    assert g.node(a).attrs == PlaceAttrs(0.5, 3) and type(g.node(a).attrs.num_basis_points) is int
    with pytest.raises(TypeError, match="node_id must be an int, got 2.5"):
        g.upsert_node(Layer.PATHS, 2.5, (0, 0, 0), PlaceAttrs(0.5, 3))
    with pytest.raises(ValueError, match="PlaceAttrs.num_basis_points: expected a non-negative integer"):
        PlaceAttrs(0.5, 2.5)


def test_remove_node_removes_its_edges():
    farm = grid_farm()
    g = farm.graph
    shared, r1, r3 = farm.lines[2.0], farm.rows[1.0], farm.rows[3.0]
    plants = farm.plants_of_line[shared]
    edges_before = g.num_edges()
    g.remove_node(shared)
    assert g.num_edges() == edges_before - 12  # 10 plant edges + 2 row edges
    assert g.children(r1, Layer.LINES) == {farm.lines[0.0]}
    assert g.children(r3, Layer.LINES) == {farm.lines[4.0]}
    assert all(g.parents(p) == set() for p in plants)
    assert not any(shared in e for e in g.edges())
    with pytest.raises(KeyError):
        g.parents(shared)
    lane = farm.lane_paths[r1]
    g.remove_node(lane[4])
    assert g.neighbors(lane[3]) == {lane[2]} and g.neighbors(lane[5]) == {lane[6]}
    assert lane[4] not in g.children(r1)


def test_delta_is_exact_net_change():
    farm = grid_farm()
    g = farm.graph
    line0, shared, r1 = farm.lines[0.0], farm.lines[2.0], farm.rows[1.0]
    moved = min(farm.plants_of_line[line0])
    old_moved_node = g.node(moved)
    lane = farm.lane_paths[r1]
    g.begin_update()
    with pytest.raises(RuntimeError, match="already open"):
        g.begin_update()
    # a new plant with its vertex on line 0
    new_attrs = PlantAttrs((9.3, -0.2, 0.2), (9.7, 0.2, 0.8))
    new_plant = g.upsert_node(Layer.PLANTS, None, (9.5, 0, 0.5), new_attrs)
    new_vertex = g.upsert_node(Layer.MESH, None, (9.5, 0, 0.5), MeshVertexAttrs(3))
    g.add_edge(new_vertex, new_plant)
    g.add_edge(new_plant, line0)
    # re-assign a plant to the shared line and move it (an update)
    g.set_parents(moved, Layer.LINES, [shared])
    g.upsert_node(Layer.PLANTS, moved, (0.1, 0.0, 0.5), old_moved_node.attrs, old_moved_node.name)
    # a transient node: added and removed within the update -> absent from the delta
    tmp = g.upsert_node(Layer.PATHS, None, (20, 20, 0), PlaceAttrs(1.0, 3))
    g.add_edge(tmp, lane[9])
    g.remove_node(tmp)
    # an edge removed and re-added -> no change; an upsert with identical content -> no update
    g.remove_edge(lane[0], lane[1])
    g.add_edge(lane[1], lane[0])
    same = g.node(lane[5])
    g.upsert_node(Layer.PATHS, lane[5], same.position, same.attrs)
    # a removed path node and its 4 edges (2 lane neighbours, row, mesh vertex)
    removed_vertex = next(iter(g.children(lane[5], Layer.MESH)))
    g.remove_node(lane[5])
    delta = g.end_update()
    with pytest.raises(RuntimeError, match="no open update"):
        g.end_update()

    assert set(delta.added_nodes) == {new_plant, new_vertex}
    assert delta.added_nodes[new_plant] == g.node(new_plant)
    assert set(delta.updated_nodes) == {moved}
    assert delta.updated_nodes[moved].position == (0.1, 0.0, 0.5)
    assert set(delta.removed_nodes) == {lane[5]}
    assert delta.removed_nodes[lane[5]] == same
    assert delta.added_edges == {(new_plant, new_vertex), (line0, new_plant), (shared, moved)}
    assert delta.removed_edges == {(line0, moved), (lane[4], lane[5]), (lane[5], lane[6]), (r1, lane[5]),
                                   (lane[5], removed_vertex)}
    g.begin_update()
    assert g.end_update().is_empty()
