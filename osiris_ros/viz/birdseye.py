"""Bird's-eye picture of a scene graph: sections, rows, planting lines, plants coloured by line, paths.

Reads an ``osiris_scene_graph/1`` document through the planner reader (``graph/reader.py``), so the
picture shows exactly what a planner gets: each section as its polygon, each row as the lane between
its two lines (centre segment and width), each planting line as its fitted segment, the plants in the
colour of their line (grey crosses: no line yet), the path graph (nodes and edges) and, if given, the
robot's trajectory. Every layer has a colour of its own (sections pastel fills, rows amber lanes, lines
the tab10 colours, paths dark grey), and the view is the mapped area (the true lines of a whole farm,
if given, are clipped to it). Matplotlib with the Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from osiris_ros.graph.reader import GraphReader


def _line_segment(attrs: dict) -> np.ndarray:
    p, d, (lo, hi) = np.asarray(attrs["point"]), np.asarray(attrs["direction"]), attrs["extent"]
    return np.stack([p + lo * d, p + hi * d])


def _row_band(attrs: dict) -> np.ndarray:
    """The row's lane as a rectangle: its centre segment widened by its width."""
    a, b = np.asarray(attrs["start"], float), np.asarray(attrs["end"], float)
    along = (b - a) / max(np.linalg.norm(b - a), 1e-9)
    side = np.array([-along[1], along[0]]) * attrs["width"] / 2
    return np.stack([a + side, b + side, b - side, a - side])


ROW_FACE, ROW_EDGE, PATH_COLOR = "#ffd966", "#b8860b", "#3d3d3d"


def _extent(reader: GraphReader, trajectory: np.ndarray | None, margin: float = 1.5) -> np.ndarray | None:
    """[[xmin, ymin], [xmax, ymax]] of everything the graph maps and the drive, widened by ``margin``."""
    pts = [np.array(reader.position(n)[:2]) for layer in ("plants", "paths") for n in reader.ids(layer)]
    pts += list(_line_segment(reader.attrs(n)) for n in reader.ids("lines"))
    pts += [np.asarray(reader.attrs(n).get("polygon") or [], float).reshape(-1, 2)
            for n in reader.ids("sections")]
    if trajectory is not None and len(trajectory):
        pts.append(np.asarray(trajectory)[:, :2])
    pts = [np.asarray(p, float).reshape(-1, 2) for p in pts if np.size(p)]
    if not pts:
        return None
    xy = np.concatenate(pts)
    return np.stack([xy.min(axis=0) - margin, xy.max(axis=0) + margin])


def render_birdseye(reader: GraphReader, out_png: str | Path, trajectory: np.ndarray | None = None,
                    title: str = "", dpi: int = 130, truth_lines: list | None = None) -> Path:
    """Draw the graph from above (x right, y up, metres, frame of the document) into ``out_png``;
    ``truth_lines`` (polylines of (x, y)), if given, are drawn thin and dashed underneath."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    extent = _extent(reader, trajectory)
    if extent is not None:  # the figure takes the mapped area's shape (plus the legend on the right)
        dx, dy = np.maximum(extent[1] - extent[0], 1.0)
        fig, ax = plt.subplots(figsize=(12, float(np.clip(9.0 * dy / dx + 1.6, 4.0, 10.0))))
    else:
        fig, ax = plt.subplots(figsize=(12, 8))
    section_colors = plt.get_cmap("Pastel1")
    for k, sid in enumerate(sorted(reader.ids("sections"))):
        poly = np.asarray(reader.attrs(sid).get("polygon") or [], float).reshape(-1, 2)
        if len(poly) == 0:
            poly = np.array([reader.position(sid)[:2]])
        if len(poly) >= 3:
            ax.add_patch(Polygon(poly, closed=True, facecolor=section_colors(k % 9), edgecolor="0.35",
                                 linestyle="--", linewidth=1.2, alpha=0.3, zorder=0,
                                 label="sections (dashed outline)" if k == 0 else None))
        else:  # a section of one line: its outline is that line
            ax.plot(poly[:, 0], poly[:, 1], color="0.35", linestyle="--", linewidth=6, alpha=0.3, zorder=0)
        crop = reader.attrs(sid).get("crop") or ""
        ax.text(poly[:, 0].mean(), poly[:, 1].max() + 0.2, f"section {k + 1}{' · ' + crop if crop else ''}",
                ha="center", va="bottom", fontsize=10, color="0.25", weight="bold")
    for k, rid in enumerate(sorted(reader.ids("rows"))):
        attrs = reader.attrs(rid)
        band = _row_band(attrs)
        ax.add_patch(Polygon(band, closed=True, facecolor=ROW_FACE, edgecolor=ROW_EDGE, linewidth=1.0,
                             alpha=0.55,
                             zorder=1, label="rows (the lane between two lines)" if k == 0 else None))
        a, b = np.asarray(attrs["start"]), np.asarray(attrs["end"])
        mid = a + 0.15 * (b - a)  # near the row's start: clear of the path graph in its middle
        ax.text(mid[0], mid[1], f"row {k + 1}", ha="center", va="center", fontsize=9, color="#5a4200",
                weight="bold", zorder=6,
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": ROW_EDGE, "alpha": 0.9})
    for k, polyline in enumerate(truth_lines or []):
        pts = np.asarray(polyline, float).reshape(-1, 2)
        ax.plot(pts[:, 0], pts[:, 1], color="0.3", linewidth=0.8, linestyle=(0, (4, 3)), zorder=2,
                label="true planting lines" if k == 0 else None)
    line_colors = plt.get_cmap("tab10")
    color_of_line = {}
    for k, lid in enumerate(sorted(reader.ids("lines"))):
        color_of_line[lid] = line_colors(k % 10)
        seg = _line_segment(reader.attrs(lid))
        ax.plot(seg[:, 0], seg[:, 1], color=color_of_line[lid], linewidth=2.5, alpha=0.8, zorder=3,
                label=f"line {k + 1} ({len(reader.plants_of_line(lid))} plants)")
    plants = reader.ids("plants")
    if plants:
        xy = np.array([reader.position(p)[:2] for p in plants])
        lines = [reader.line_of_plant(p) for p in plants]
        on_line = np.array([ln is not None for ln in lines])
        if on_line.any():
            ax.scatter(xy[on_line, 0], xy[on_line, 1], s=36, edgecolors="black", linewidths=0.5, zorder=5,
                       c=[color_of_line[ln] for ln in lines if ln is not None])
        if (~on_line).any():
            ax.scatter(xy[~on_line, 0], xy[~on_line, 1], s=30, marker="x", color="0.4", zorder=5,
                       label=f"plants without a line ({int((~on_line).sum())})")
    paths = reader.ids("paths")
    if paths:
        pos = {p: reader.position(p)[:2] for p in paths}
        for a, b in reader.path_edges():
            ax.plot([pos[a][0], pos[b][0]], [pos[a][1], pos[b][1]], color=PATH_COLOR, linewidth=0.8,
                    alpha=0.8, zorder=4)
        xy = np.array(list(pos.values()))
        ax.scatter(xy[:, 0], xy[:, 1], s=9, color=PATH_COLOR, marker="s", zorder=4,
                   label=f"path graph ({len(paths)} nodes)")
    if trajectory is not None and len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], color="black", linewidth=1.2, linestyle="--", zorder=4,
                label="robot trajectory")
        ax.plot(*trajectory[0, :2], marker="o", color="black", zorder=6)
    counts = {layer: len(reader.ids(layer)) for layer in ("plants", "lines", "rows", "sections", "paths")}
    ax.set_title(title or "Osiris scene graph, bird's-eye view")
    ax.text(0.01, 0.01, "  ".join(f"{v} {k}" for k, v in counts.items()), transform=ax.transAxes, fontsize=9,
            va="bottom", bbox={"fc": "white", "ec": "0.7", "alpha": 0.9})
    ax.set_aspect("equal")
    if extent is not None:
        ax.set_xlim(extent[0][0], extent[1][0])
        ax.set_ylim(extent[0][1], extent[1][1])
    else:
        ax.autoscale_view()
    ax.set_xlabel("x [m] (odom)")
    ax.set_ylabel("y [m] (odom)")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png
