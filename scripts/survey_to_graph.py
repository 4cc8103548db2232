#!/usr/bin/env python3
"""Build a scene graph (plants, planting lines, rows, sections) from a surveyed plant map.

    scripts/survey_to_graph.py --plants FILE --out scene_graph.json [--farm config/osiris.yaml]
                               [--method coral|ransac|hough] [--set key=value ...]

FILE: CSV with a header x,y[,z][,id][,crop] (metres) or lat,lon[,id][,crop] (degrees, converted to a
local east-north frame around their mean), or GeoJSON Point features (properties id, crop optional);
see osiris_ros/reasoning/survey.py.  Each plant node keeps the survey id as its name.  --farm reads
the ``farm:`` block (the farm profile) of a yaml file (top level or under any node's
``ros__parameters``); ``--set key=value`` overrides single farm parameters.  ``--method`` picks the
planting-line search: CORAL (the paper's, default), sequential RANSAC or Hough (same scale, same
post-processing, same rows and sections; for comparison, see scripts/compare_line_methods.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.graph import json_io  # noqa: E402
from osiris_ros.reasoning.scene import METHODS, SceneConfig  # noqa: E402
from osiris_ros.reasoning.survey import build_graph, read_survey  # noqa: E402


def farm_block(path: Path) -> dict:
    """The ``farm`` mapping of a yaml file: top level, or inside any ``ros__parameters``."""
    doc = yaml.safe_load(path.read_text()) or {}
    if "farm" in doc:
        return doc["farm"]
    for node in doc.values():
        params = (node or {}).get("ros__parameters", {}) if isinstance(node, dict) else {}
        if "farm" in params:
            return params["farm"]
    raise ValueError(f"{path}: no 'farm:' block")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", type=Path, required=True, help="plant map (.csv or .geojson)")
    ap.add_argument("--out", type=Path, required=True, help="scene graph JSON to write")
    ap.add_argument("--farm", type=Path, help="yaml file with a farm: block (farm profile)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="farm parameter override")
    ap.add_argument("--method", choices=METHODS, default="coral", help="planting-line search (default coral)")
    a = ap.parse_args(argv)
    try:
        farm = farm_block(a.farm) if a.farm else {}
        for kv in a.set:
            key, sep, value = kv.partition("=")
            if not sep:
                raise ValueError(f"--set {kv!r}: expected KEY=VALUE")
            farm[key.strip()] = value
        cfg = SceneConfig.from_mapping(farm)
        plants = read_survey(a.plants)
        for w in plants.warnings:
            print(f"survey_to_graph.py: warning: {w}", file=sys.stderr)
        graph, st = build_graph(plants, cfg, a.method)
    except (OSError, ValueError) as exc:
        print(f"survey_to_graph.py: {exc}", file=sys.stderr)
        return 2
    a.out.parent.mkdir(parents=True, exist_ok=True)
    json_io.save(graph, a.out)
    widths = [r.width for r in st.rows]
    summary = {"plants": len(plants.names), "lines": len(st.lines), "rows": len(st.rows),
               "sections": len(st.sections), "unassigned_plants": len(plants.names) - len(st.plant_to_line),
               "row_width_median_m": float(np.median(widths)) if widths else None, "method": a.method,
               "line_tolerance_m": st.state.lines.scale.tolerance if st.state.lines.scale else None,
               "origin_latlon": plants.origin_latlon, "out": str(a.out)}
    print(f"{summary['plants']} plants -> {summary['lines']} planting lines, {summary['rows']} rows, "
          f"{summary['sections']} sections; wrote {a.out}")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
