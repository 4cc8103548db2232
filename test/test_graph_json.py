"""Scene-graph JSON: exact round trip, JSON Schema validity, Spark-DSG loading, delta documents."""

from __future__ import annotations

import copy
import json
from collections import Counter

import jsonschema
import pytest
import spark_dsg
from test_scene_graph import grid_farm

from osiris_ros.graph import json_io
from osiris_ros.graph.reader import GraphReader
from osiris_ros.graph.scene_graph import Layer, MeshVertexAttrs, PlaceAttrs, SceneGraph


def _layer_counts(graph: SceneGraph) -> tuple[Counter, Counter, Counter]:
    """Nodes per layer, intra-layer edges per layer, inter-layer edges per (parent, child) layer."""
    nodes = Counter(int(n.layer) for n in graph.nodes())
    intra, inter = Counter(), Counter()
    for a, b in graph.edges():
        la, lb = int(graph.node(a).layer), int(graph.node(b).layer)
        if la == lb:
            intra[la] += 1
        else:
            inter[(la, lb)] += 1
    return nodes, intra, inter


def test_round_trip_is_exact(tmp_path):
    farm = grid_farm()
    g = farm.graph
    g.remove_node(farm.lane_paths[farm.rows[1.0]][9])  # a gap in the ids: next_id must survive
    doc = json_io.to_json(g, stamp_ns=123_456_789)
    assert doc["schema"] == "osiris_scene_graph/1"
    assert doc["metadata"] == {"schema": "osiris_scene_graph/1", "frame": "odom", "next_id": 336,
                               "stamp_ns": 123_456_789}
    back = json_io.from_json(json.loads(json_io.dumps(doc)))
    assert back == g
    assert {n.id: n for n in back.nodes()} == {n.id: n for n in g.nodes()}
    assert set(back.edges()) == set(g.edges())
    assert back.next_id == g.next_id == 336
    assert json_io.to_json(back, stamp_ns=123_456_789) == doc  # the document is stable too
    path = tmp_path / "scene_graph.json"
    json_io.save(g, path)
    assert json_io.load(path) == g
    assert not (tmp_path / "scene_graph.json.tmp").exists()
    # names keep their types (int survey ids, str row names); ids are the graph's ids
    plant = next(e for e in doc["nodes"] if e["layer"] == 3)
    assert plant["attributes"]["metadata"]["name"] == 100 and plant["attributes"]["name"] == "100"
    assert back.find(Layer.ROWS, "row-3") == farm.rows[3.0]
    assert back.upsert_node(Layer.PATHS, None, (0, 0, 0), PlaceAttrs(1.0, 3)) == 336


def test_document_validates_against_schema():
    doc = json_io.to_json(grid_farm().graph)
    json_io.validate(doc)
    bad = copy.deepcopy(doc)
    plant = next(e for e in bad["nodes"] if e["layer"] == 3)
    del plant["attributes"]["metadata"]["crop"]
    with pytest.raises(jsonschema.ValidationError, match="'crop' is a required property"):
        json_io.validate(bad)
    bad = copy.deepcopy(doc)
    next(e for e in bad["nodes"] if e["layer"] == 5)["attributes"]["type"] = "ObjectNodeAttributes"
    with pytest.raises(jsonschema.ValidationError, match="'RoomNodeAttributes' was expected"):
        json_io.validate(bad)
    bad = copy.deepcopy(doc)
    bad["edges"][0]["source"] = -1
    with pytest.raises(jsonschema.ValidationError, match="-1 is less than the minimum of 0"):
        json_io.validate(bad)


def test_spark_dsg_loads_same_layers_nodes_and_edges(tmp_path):
    farm = grid_farm()
    g = farm.graph
    path = tmp_path / "scene_graph.json"
    json_io.save(g, path)
    dsg = spark_dsg.DynamicSceneGraph.load(str(path))
    nodes, intra, inter = _layer_counts(g)
    assert nodes == {1: 238, 2: 38, 3: 50, 4: 5, 5: 3, 6: 2}
    assert intra == {2: 37}
    assert inter == {(3, 1): 200, (2, 1): 38, (4, 3): 50, (5, 4): 6, (6, 5): 3, (5, 2): 30}
    assert list(dsg.layer_keys) == [spark_dsg.LayerKey(i) for i in range(1, 7)]
    assert dsg.layer_names == {"mesh": 1, "paths": 2, "plants": 3, "lines": 4, "rows": 5, "sections": 6}
    assert dsg.num_nodes() == g.num_nodes() == 336
    assert dsg.num_edges() == g.num_edges() == 364
    for layer in Layer:
        dl = dsg.get_layer(layer.name.lower())
        assert dl.num_nodes() == nodes[int(layer)], layer
        assert dl.num_edges() == intra[int(layer)], layer
        assert {n.id.value for n in dl.nodes} == {n.id for n in g.nodes(layer)}
    dsg_inter = Counter((dsg.get_node(e.source).layer.layer, dsg.get_node(e.target).layer.layer)
                        for e in dsg.interlayer_edges)
    assert Counter({tuple(sorted(k, reverse=True)): v for k, v in dsg_inter.items()}) == inter
    # the shared planting line has both rows as parents in spark_dsg too
    shared = dsg.get_node(farm.lines[2.0])
    assert shared.parents() == {farm.rows[1.0], farm.rows[3.0]}
    plant_id = min(farm.plants_of_line[farm.lines[0.0]])
    plant = dsg.get_node(plant_id).attributes
    assert type(plant).__name__ == "ObjectNodeAttributes"
    assert list(plant.position) == list(g.node(plant_id).position)
    assert plant.metadata.get()["crop"] == "berry" and plant.name == "100"
    assert list(plant.bounding_box.dimensions) == pytest.approx([0.4, 0.4, 0.6])
    place = dsg.get_node(farm.headland[0]).attributes
    assert (place.distance, place.num_basis_points) == (0.75, 3)
    lane = farm.lane_paths[farm.rows[1.0]]
    assert dsg.get_edge(lane[0], lane[1]).info.weight == pytest.approx(1.0)
    assert dsg.metadata.get()["next_id"] == g.next_id
    # a document re-saved by spark_dsg still loads here, unchanged
    resaved = tmp_path / "resaved.json"
    dsg.save(str(resaved), include_mesh=False)
    assert json_io.load(resaved) == g
    reader = GraphReader.load(resaved)
    assert reader.rows_of_line(farm.lines[2.0]) == {farm.rows[1.0], farm.rows[3.0]}


def test_delta_document_replays_an_update_exactly():
    farm = grid_farm()
    g = farm.graph
    replica = json_io.from_json(json_io.to_json(g))
    lane = farm.lane_paths[farm.rows[11.0]]
    g.begin_update()
    g.remove_node(lane[4])
    bridge = g.upsert_node(Layer.PATHS, None, (4.0, 11.2, 0.3), PlaceAttrs(0.9, 3))
    ground = g.upsert_node(Layer.MESH, None, (4.0, 11.2, 0.0), MeshVertexAttrs(2))
    g.add_edge(bridge, ground)
    g.add_edge(bridge, lane[3])
    g.add_edge(bridge, lane[5])
    g.add_edge(bridge, farm.rows[11.0])
    g.set_parents(farm.lines[10.0], Layer.ROWS, [])
    delta = g.end_update()
    doc = json.loads(json_io.dumps(json_io.delta_to_json(g, delta, stamp_ns=7)))
    assert doc["schema"] == "osiris_scene_graph_delta/1" and doc["stamp_ns"] == 7
    json_io.validate(doc)
    with pytest.raises(jsonschema.ValidationError, match="is too short"):
        json_io.validate({**doc, "removed_edges": [[1]]})
    assert [e["id"] for e in doc["nodes"]] == [bridge, ground]
    assert doc["removed_nodes"] == [lane[4]]
    assert len(doc["edges"]) == 4 and len(doc["removed_edges"]) == 5
    assert replica != g
    json_io.apply_delta(replica, doc)
    assert replica == g


def test_bad_documents_are_rejected_with_clear_errors(tmp_path):
    doc = json_io.to_json(grid_farm().graph)
    with pytest.raises(ValueError, match="schema is 'osiris_scene_graph/0', expected 'osiris_scene_graph/1'"):
        json_io.from_json({**doc, "schema": "osiris_scene_graph/0"})
    vertex = next(i for i, e in enumerate(doc["nodes"]) if e["layer"] == 1)
    vid = doc["nodes"][vertex]["id"]
    bad = copy.deepcopy(doc)
    bad["nodes"][vertex]["attributes"]["type"] = "PlaceNodeAttributes"
    with pytest.raises(ValueError, match=f"node {vid} of layer MESH has type 'PlaceNodeAttributes'"):
        json_io.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["nodes"][vertex]["attributes"]["metadata"]["colour"] = 1
    with pytest.raises(ValueError, match=rf"node {vid}: MeshVertexAttrs: unknown attribute\(s\) \['colour"):
        json_io.from_json(bad)
    bad = copy.deepcopy(doc)
    line = doc["nodes"][0]["id"]
    bad["edges"].append({"source": vid, "target": line, "info": {"type": "EdgeAttributes"}})
    with pytest.raises(ValueError, match=f"edge {vid}->{line}: add_edge: no LINES->MESH link"):
        json_io.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["edges"].append({"source": vid, "target": 10**6, "info": {"type": "EdgeAttributes"}})
    with pytest.raises(ValueError, match=f"edge {vid}->1000000: scene graph has no node 1000000"):
        json_io.from_json(bad)
    bad = copy.deepcopy(doc)
    bad["nodes"].append(copy.deepcopy(bad["nodes"][vertex]))
    with pytest.raises(ValueError, match=f"node id {vid} appears twice"):
        json_io.from_json(bad)
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        json_io.load(path)


def test_document_writer_text_equals_full_serialisation():
    farm = grid_farm()
    g = farm.graph
    writer = json_io.DocumentWriter(g)
    assert writer.dumps(stamp_ns=1) == json_io.dumps(json_io.to_json(g, stamp_ns=1))
    lane = farm.lane_paths[farm.rows[3.0]]
    updates = [
        # move a path node (its lane edges change weight) and a plant; drop a plant
        lambda: (g.upsert_node(Layer.PATHS, lane[2], (2.0, 3.4, 0.3), PlaceAttrs(0.8, 3)),
                 g.remove_node(max(farm.plants_of_line[farm.lines[4.0]]))),
        # new path nodes and edges, a line leaving one row
        lambda: (g.add_edge(g.upsert_node(Layer.PATHS, None, (10.0, 3.0, 0.3), PlaceAttrs(1.0, 3)), lane[-1]),
                 g.set_parents(farm.lines[2.0], Layer.ROWS, [farm.rows[1.0]])),
        # remove a row: its line, section and path links go with it
        lambda: g.remove_node(farm.rows[11.0]),
    ]
    for k, change in enumerate(updates):
        g.begin_update()
        change()
        writer.apply(g.end_update())
        assert writer.dumps(stamp_ns=k, frame="odom") == json_io.dumps(json_io.to_json(g, stamp_ns=k)), k
    assert json_io.from_json(json.loads(writer.dumps())) == g
