#!/usr/bin/env python3
"""Benchmark the scene-graph core at farm scale: build, per-keyframe update + delta, JSON and reader.

Default scale: 5,000 plants with 10 mesh vertices each (50k mesh vertices), 50 planting lines,
49 rows, 2,500 path nodes.  Prints one figure per line.

    .venv/bin/python scripts/bench_graph.py [--plants 5000] [--verts-per-plant 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.graph import json_io  # noqa: E402
from osiris_ros.graph.reader import GraphReader  # noqa: E402
from osiris_ros.graph.scene_graph import (  # noqa: E402
    Layer,
    LineAttrs,
    MeshVertexAttrs,
    PlaceAttrs,
    PlantAttrs,
    RowAttrs,
    SceneGraph,
    SectionAttrs,
)

LINE_SPACING = 2.5  # m
PLANT_SPACING = 0.5  # m


def build(n_plants: int, verts_per_plant: int) -> tuple[SceneGraph, list[int]]:
    """A farm of 50 lines along x, rows between neighbouring lines, one section; returns the row ids."""
    g = SceneGraph()
    n_lines = 50
    per_line = max(1, n_plants // n_lines)
    length = per_line * PLANT_SPACING
    width = (n_lines - 1) * LINE_SPACING
    outline = ((0, 0), (length, 0), (length, width), (0, width))
    section = g.upsert_node(Layer.SECTIONS, None, (length / 2, width / 2, 0), SectionAttrs("berry", outline))
    lines, rows = [], []
    for li in range(n_lines):
        y = li * LINE_SPACING
        line = g.upsert_node(Layer.LINES, None, (length / 2, y, 0.5),
                             LineAttrs((0, y), (1, 0), (0, length), per_line, "berry"))
        lines.append(line)
        for k in range(per_line):
            x = k * PLANT_SPACING
            plant = g.upsert_node(Layer.PLANTS, None, (x, y, 0.5),
                                  PlantAttrs((x - 0.1, y - 0.1, 0.3), (x + 0.1, y + 0.1, 0.7), 3, "berry",
                                             verts_per_plant))
            g.add_edge(plant, line)
            for v in range(verts_per_plant):
                vertex = g.upsert_node(Layer.MESH, None, (x + 0.01 * v, y, 0.5), MeshVertexAttrs(3))
                g.add_edge(vertex, plant)
    for li in range(n_lines - 1):
        yc = (li + 0.5) * LINE_SPACING
        row = g.upsert_node(Layer.ROWS, None, (length / 2, yc, 0),
                            RowAttrs(LINE_SPACING, (1, 0), (0, yc), (length, yc), "berry"))
        rows.append(row)
        g.add_edge(lines[li], row)
        g.add_edge(lines[li + 1], row)
        g.add_edge(row, section)
        prev = None
        for k in range(max(2, per_line // 2)):
            place = g.upsert_node(Layer.PATHS, None, (k * 2 * PLANT_SPACING, yc, 0.3), PlaceAttrs(1.0, 3))
            g.add_edge(place, row)
            if prev is not None:
                g.add_edge(prev, place)
            prev = place
    # a headland joining the first place of every row
    firsts = [min(g.children(r, Layer.PATHS)) for r in rows]
    for a, b in zip(firsts[:-1], firsts[1:], strict=True):
        g.add_edge(a, b)
    return g, rows


def timed(fn, repeat: int = 1):
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return out, (time.perf_counter() - t0) / repeat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", type=int, default=5000)
    ap.add_argument("--verts-per-plant", type=int, default=10)
    args = ap.parse_args()

    (g, rows), t_build = timed(lambda: build(args.plants, args.verts_per_plant))
    print(f"graph: {g!r}")
    print(f"build: {t_build:.2f} s ({g.num_nodes() / t_build:,.0f} nodes/s incl. edges)")

    # one keyframe's worth of change: 200 plants move, 2000 new mesh vertices, 100 plants removed
    plants = [n.id for n in g.nodes(Layer.PLANTS)]
    def keyframe():
        g.begin_update()
        for pid in plants[:200]:
            n = g.node(pid)
            g.upsert_node(Layer.PLANTS, pid, (n.position[0], n.position[1], n.position[2] + 0.01), n.attrs)
        for v in range(2000):
            vid = g.upsert_node(Layer.MESH, None, (v * 0.01, -1.0, 0.0), MeshVertexAttrs(2))
            g.add_edge(vid, plants[-1])
        for pid in plants[-100:]:
            if g.has_node(pid):
                g.remove_node(pid)
        return g.end_update()
    writer = json_io.DocumentWriter(g)
    delta, t_kf = timed(keyframe)
    print(f"keyframe update (200 moved, 2000 vertices added, 100 plants removed + "
          f"{len(delta.removed_edges)} edges): {t_kf * 1e3:.1f} ms")

    doc, t_doc = timed(lambda: json_io.to_json(g))
    text, t_dump = timed(lambda: json_io.dumps(doc))
    print(f"to_json: {t_doc * 1e3:.0f} ms; dumps: {t_dump * 1e3:.0f} ms; document {len(text) / 1e6:.1f} MB")
    _, t_apply = timed(lambda: writer.apply(delta))
    cached, t_cached = timed(lambda: writer.dumps())
    assert cached == text
    print(f"DocumentWriter after the keyframe: apply {t_apply * 1e3:.0f} ms + dumps {t_cached * 1e3:.0f} ms "
          f"(same text as to_json + dumps)")
    delta_text, t_delta = timed(lambda: json_io.dumps(json_io.delta_to_json(g, delta)))
    print(f"delta document: {t_delta * 1e3:.0f} ms, {len(delta_text) / 1e6:.2f} MB")
    back, t_from = timed(lambda: json_io.from_json(doc))
    assert back == g
    print(f"from_json: {t_from * 1e3:.0f} ms (round trip equal)")
    try:
        import spark_dsg
    except ImportError:
        print("spark_dsg load: skipped (spark-dsg not installed)")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "scene_graph.json"
            path.write_text(text)
            dsg, t_dsg = timed(lambda: spark_dsg.DynamicSceneGraph.load(str(path)))
        same = (dsg.num_nodes(), dsg.num_edges()) == (g.num_nodes(), g.num_edges())
        print(f"spark_dsg load: {t_dsg * 1e3:.0f} ms ({dsg.num_nodes()} nodes, {dsg.num_edges()} edges, "
              f"{'same counts' if same else 'COUNTS DIFFER'})")
    reader, t_reader = timed(lambda: GraphReader.from_text(text))
    print(f"reader load: {t_reader * 1e3:.0f} ms")
    _, t_plants = timed(lambda: [reader.plants_of_row(r) for r in rows], repeat=3)
    print(f"plants_of_row, all {len(rows)} rows: {t_plants * 1e3:.1f} ms")
    reader.path_to_row((0.0, 0.0), rows[-1])  # builds the paths graph once
    plan, t_path = timed(lambda: reader.path_to_row((0.0, 0.0), rows[-1]), repeat=5)
    print(f"path_to_row across the farm: {t_path * 1e3:.1f} ms ({len(plan.node_ids)} waypoints, "
          f"{plan.length:.1f} m)")


if __name__ == "__main__":
    main()
