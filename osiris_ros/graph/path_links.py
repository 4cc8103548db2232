"""Path <-> row links (docs/architecture.md: "path→row for the places that lie inside a row"): a path place
belongs to every row whose lane contains it in bird's-eye view -- between the row's ends along its
centreline and within half its width across it. Pure numpy; the scene-graph updater applies it
after each reasoning pass (rows move as plants are added)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from osiris_ros.graph.scene_graph import RowAttrs


def places_in_rows(place_xy: np.ndarray, rows: Sequence[RowAttrs]) -> np.ndarray:
    """(N, R) bool: place n lies inside the lane of row r."""
    xy = np.asarray(place_xy, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros((len(xy), len(rows)), dtype=bool)
    for j, r in enumerate(rows):
        a, d = np.asarray(r.start, dtype=np.float64), np.asarray(r.direction, dtype=np.float64)
        length = float(np.dot(np.asarray(r.end, dtype=np.float64) - a, d))
        rel = xy - a
        along = rel @ d
        across = rel @ np.array([-d[1], d[0]])
        between = (along >= min(0.0, length)) & (along <= max(0.0, length))
        inside[:, j] = between & (np.abs(across) <= r.width / 2)
    return inside
