"""Planner reader: hierarchy queries and routes on the known synthetic grid farm."""

from __future__ import annotations

import math

import pytest
from test_scene_graph import HEADLAND_X, grid_farm

from osiris_ros.graph import json_io
from osiris_ros.graph.reader import GraphReader


@pytest.fixture(scope="module")
def farm_and_reader(tmp_path_factory):
    farm = grid_farm()
    path = tmp_path_factory.mktemp("graph") / "scene_graph.json"
    json_io.save(farm.graph, path)
    return farm, GraphReader.load(path)


def _headland_at(farm, y: float) -> int:
    return next(h for h in farm.headland if farm.graph.node(h).position[1] == y)


def test_hierarchy_queries_match_the_farm(farm_and_reader):
    farm, reader = farm_and_reader
    assert len(reader.ids("plants")) == 50 and len(reader.ids("paths")) == 38
    for row in farm.rows.values():
        assert reader.lines_of_row(row) == farm.lines_of_row[row]
        assert reader.plants_of_row(row) == farm.plants_of_row(row)
        assert reader.paths_of_row(row) == set(farm.lane_paths[row])
    r1, r3, r11 = farm.rows[1.0], farm.rows[3.0], farm.rows[11.0]
    assert len(reader.plants_of_row(r1)) == 20
    assert reader.plants_of_row(r1) & reader.plants_of_row(r3) == farm.plants_of_line[farm.lines[2.0]]
    for y, rows in ((0.0, {r1}), (2.0, {r1, r3}), (4.0, {r3}), (10.0, {r11}), (12.0, {r11})):
        line = farm.lines[y]
        assert reader.rows_of_line(line) == rows
        for plant in farm.plants_of_line[line]:
            assert reader.line_of_plant(plant) == line
            assert reader.rows_of_plant(plant) == rows
    berry, grape = farm.sections["berry"], farm.sections["grape"]
    assert reader.rows_of_section(berry) == {r1, r3} and reader.rows_of_section(grape) == {r11}
    assert reader.section_of_row(r11) == grape
    assert reader.find("plants", 100) == min(farm.plants_of_line[farm.lines[0.0]])
    assert reader.find("sections", "section-grape") == grape
    assert reader.find("rows", "nope") is None
    assert reader.attrs(r3)["width"] == 2.0 and reader.layer_of(r3) == "rows"
    assert reader.metadata["frame"] == "odom"
    with pytest.raises(ValueError, match=f"node {berry} is in 'sections', not 'rows'"):
        reader.plants_of_row(berry)
    with pytest.raises(ValueError, match="unknown layer 'trees'"):
        reader.ids("trees")


def test_nearest_path_node_and_row_entries(farm_and_reader):
    farm, reader = farm_and_reader
    lane = farm.lane_paths[farm.rows[3.0]]
    assert reader.nearest_path_node((6.2, 3.3)) == lane[6]
    assert reader.nearest_path_node((6.2, 3.3, 0.3)) == lane[6]
    assert reader.nearest_path_node((-2.0, 6.9)) == _headland_at(farm, 7.0)
    with pytest.raises(ValueError, match=r"position must be \(x, y\) or \(x, y, z\)"):
        reader.nearest_path_node((1.0,))
    for row, lane in farm.lane_paths.items():
        assert reader.row_entries(row) == [lane[0], lane[-1]]


def test_path_from_pose_to_row_entry(farm_and_reader):
    farm, reader = farm_and_reader
    r1 = farm.rows[1.0]
    # from the top of the headland: down the headland, into row 1 at its start
    plan = reader.path_to_row((-3.0, 12.5), r1)
    down_headland = [_headland_at(farm, y) for y in (13.0, 11.0, 9.0, 7.0, 5.0, 3.0, 1.0)]
    assert plan.node_ids == down_headland + [farm.lane_paths[r1][0]]
    assert plan.length == pytest.approx(6 * 2.0 + abs(HEADLAND_X))
    assert plan.waypoints[-1] == reader.position(farm.lane_paths[r1][0])
    # from inside row 3: back out along its lane, across the headland, into row 1
    lane3 = farm.lane_paths[farm.rows[3.0]]
    plan = reader.path_to_row((8.2, 3.1), r1)
    assert plan.node_ids[0] == lane3[8] and plan.node_ids[-1] in reader.row_entries(r1)
    assert plan.node_ids == lane3[8::-1] + [_headland_at(farm, 3.0), _headland_at(farm, 1.0),
                                            farm.lane_paths[r1][0]]
    assert plan.length == pytest.approx(8.0 + 1.5 + 2.0 + 1.5)
    for a, b in zip(plan.node_ids[:-1], plan.node_ids[1:], strict=True):  # connected over path edges
        assert farm.graph.has_edge(a, b)
    assert sum(math.dist(a, b) for a, b in zip(plan.waypoints[:-1], plan.waypoints[1:], strict=True)) == \
        pytest.approx(plan.length)
    # already in the row: a one-node route
    plan = reader.path_to_row((9.1, 1.0), r1)
    assert plan.node_ids == [farm.lane_paths[r1][9]] and plan.length == 0.0


def test_unreachable_row_is_reported():
    farm = grid_farm()
    r11 = farm.rows[11.0]
    farm.graph.remove_edge(farm.lane_paths[r11][0], _headland_at(farm, 11.0))
    reader = GraphReader.from_text(json_io.dumps(json_io.to_json(farm.graph)))
    with pytest.raises(ValueError, match=f"no route over the paths layer .* of row {r11}"):
        reader.path_to_row((0.0, 1.0), r11)
    with pytest.raises(ValueError, match="expected a 'osiris_scene_graph/1' document"):
        GraphReader({"schema": "something/2"})
