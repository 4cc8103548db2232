"""Survey plant maps -> scene graph (scripts/survey_to_graph.py) on the real Riseholme vineyard map."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from osiris_ros.eval.ground_truth import from_dict
from osiris_ros.eval.metrics import evaluate
from osiris_ros.graph import json_io
from osiris_ros.graph.reader import GraphReader
from osiris_ros.reasoning.survey import build_graph, latlon_to_local, read_survey
from osiris_ros.reasoning.testbeds import riseholme_truth

ROOT = Path(__file__).resolve().parents[1]
RISEHOLME = "lcas_riseholme_vineyard_gt"


@pytest.fixture(scope="module")
def riseholme(real_data):
    return real_data / RISEHOLME


def test_latlon_conversion_matches_the_surveyed_grid(riseholme):
    """Local ENU from lat/lon against the same vines' British National Grid coordinates: pairwise
    distances agree to the grid's scale factor (~0.9996 + 0.04 %) within 2 cm."""
    geo = read_survey(riseholme / "riseholme_vineyard_lat_long_vines.csv")
    bng = read_survey(riseholme / "riseholme_vineyard_easting_northing_vines.csv")
    assert geo.names == bng.names and len(geo.names) == 120 and geo.origin_latlon is not None
    d_geo = np.linalg.norm(geo.positions[:, None, :2] - geo.positions[None, :, :2], axis=-1)
    d_bng = np.linalg.norm(bng.positions[:, None, :2] - bng.positions[None, :, :2], axis=-1)
    assert np.max(np.abs(d_geo - d_bng)) < 0.02
    e, n, _ = latlon_to_local(np.array([53.0, 53.0 + 1 / 60]), np.array([0.0, 0.0]), 53.0, 0.0)
    assert abs(n[1] - 1855.3) < 1.0 and abs(e[1]) < 1e-9  # one arc minute of latitude at 53 deg


@pytest.mark.parametrize("name", ["riseholme_vineyard_lat_long_vines.csv", "ground_truth/vine_locations.csv",
                                  "riseholme_vineyard_easting_northing_vines.csv"])
def test_riseholme_survey_graph(riseholme, name):
    plants = read_survey(riseholme / name)
    graph, st = build_graph(plants)
    doc = json_io.to_json(graph)
    g = GraphReader(doc)
    counts = [len(g.ids(layer)) for layer in ("plants", "lines", "rows", "sections")]
    assert counts == [120, 10, 9, 1]
    node = g.find("plants", "ROW03VINE07")  # survey ids are kept as names
    assert node is not None and g.line_of_plant(node) is not None
    same_line = {g.attrs(p)["name"][:5] for p in g.plants_of_line(g.line_of_plant(node))}
    assert same_line == {"ROW03"} and len(g.plants_of_line(g.line_of_plant(node))) == 12
    widths = sorted(g.attrs(r)["width"] for r in g.ids("rows"))
    assert 2.3 < widths[0] and widths[-1] < 2.7
    truth = riseholme_truth(plants.names, plants.positions)
    m = evaluate(doc, truth, radius=0.1)
    assert m["lines"]["precision"] == m["lines"]["recall"] == 1.0
    assert m["rows"]["precision"] == m["rows"]["recall"] == 1.0
    assert m["sections"]["exact"] and m["objects"]["found"] == 100.0


def test_cli_writes_graph_and_json_summary(riseholme, tmp_path):
    out = tmp_path / "sg.json"
    r = subprocess.run([sys.executable, str(ROOT / "scripts/survey_to_graph.py"), "--plants",
                        str(riseholme / "riseholme_vineyard_lat_long_vines.csv"), "--out", str(out),
                        "--set", "row_spacing_max=3.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert (summary["lines"], summary["rows"], summary["sections"]) == (10, 9, 1)
    assert json_io.load(out).num_nodes() == 120 + 10 + 9 + 1
    for method in ("ransac", "hough"):  # the peers through the same command
        plants = str(riseholme / "riseholme_vineyard_easting_northing_vines.csv")
        r = subprocess.run([sys.executable, str(ROOT / "scripts/survey_to_graph.py"), "--plants", plants,
                            "--out", str(out), "--method", method],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        summary = json.loads(r.stdout.strip().splitlines()[-1])
        assert summary["method"] == method
        assert (summary["lines"], summary["rows"], summary["sections"]) == (10, 9, 1)
    bad = subprocess.run([sys.executable, str(ROOT / "scripts/survey_to_graph.py"), "--plants",
                          str(riseholme / "SOURCE.txt"), "--out", str(out)], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "unknown plant map format" in bad.stderr


def test_geojson_points_and_bad_csv(riseholme, tmp_path):
    poles = read_survey(riseholme / "riseholme_rtk_gps_poles.geojson")
    assert len(poles.names) == 40 and poles.names[0] == "ROW01POLE01"
    assert "ROW07POLE01~2" in poles.names and len(poles.warnings) == 1  # the file repeats one id
    jojo = read_survey(riseholme / "jojo" / "jojo_rtk_gps_poles.geojson")
    assert len(jojo.names) == 184
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="neither x,y"):
        read_survey(bad)
    bad.write_text("x,y\n1,oops\n")
    with pytest.raises(ValueError, match="numeric"):
        read_survey(bad)


def test_truth_document_from_ids_is_valid(riseholme):
    plants = read_survey(riseholme / "riseholme_vineyard_easting_northing_vines.csv")
    gt = from_dict(riseholme_truth(plants.names, plants.positions))
    assert len(gt.lines) == 10 and all(len(v) == 12 for v in gt.lines.values()) and len(gt.rows) == 9
