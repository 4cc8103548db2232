"""Scene-graph consolidation (paper III-G): rows grouped into sections (areas of one crop).

Two rows sharing a planting line belong to the same section unless the crop changes (where the
crop of the lines is known) or the geometry changes: their directions differ by more than the
parallel tolerance, their widths (line spacings) differ by more than ``spacing_change`` (given the
plants' positions, also by more than the level of the spacing test in standard errors of the widths'
difference, each line's offset known to its scatter / sqrt(plants) and its bend), or the in-row
spacings of their lines differ by more than ``plant_spacing_change`` (relative; compared only for lines
of ``spacing_min_plants`` plants or more; given the plants' positions, the spacings allowing for
missing plants and only where the difference is significant over all the pairs compared,
:func:`osiris_ros.reasoning.scale.spacings_differ`, else the lines' median steps).  Rows that do not
share a line (a headland or a gap wider than ``line_gap`` splits the planting lines) are in
different sections.  A planting line that is in no row forms a section of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError

from .geometry import angle_between
from .lines import PlantingLine
from .rows import Row
from .scale import bound_sigmas, rel_change, spacings_differ


@dataclass
class SectionConfig:
    parallel_tolerance_deg: float = 5.0
    spacing_change: float = 0.25
    """Largest relative change of row width inside one section."""
    plant_spacing_change: float = 0.5
    """Largest relative change of plant spacing along the lines inside one section."""
    spacing_min_plants: int = 8
    """Fewest plants of a line whose plant spacing is compared (SceneConfig: 2 x min_line_plants): a
    line seen only in part (a far line through the gaps of a near one) has few plants and gaps over
    the plants missed, so its median gap says little about its crop."""


@dataclass
class Section:
    id: int
    rows: list[int]
    """Row ids."""
    lines: list[int]
    """Planting-line ids (the lines of its rows, or its single line)."""
    crop: str | None
    polygon: np.ndarray
    """(K, 2) convex hull of the section's line end points (counter-clockwise)."""


def find_sections(lines: list[PlantingLine], rows: list[Row], line_crops: list[str | None] | None = None,
                  config: SectionConfig | None = None, previous: list[Section] | None = None,
                  next_id: int = 0, points: np.ndarray | None = None,
                  sigma: float = 0.0) -> tuple[list[Section], int]:
    """Group ``rows`` (computed from ``lines``) into sections; ``line_crops[k]`` is the crop of
    ``lines[k]`` or None; ``points`` the (N, >=2) plant positions the lines index and ``sigma`` the
    plants' scatter about their lines (the in-row spacings then allow for missing plants and the
    positions' noise).  Section ids are kept from ``previous`` by largest line
    overlap.  Returns ``(sections, next_id)``."""
    cfg = config or SectionConfig()
    crops = list(line_crops) if line_crops is not None else [None] * len(lines)
    if len(crops) != len(lines):
        raise ValueError(f"line_crops: expected {len(lines)} entries, got {len(crops)}")
    tol = np.radians(cfg.parallel_tolerance_deg)
    by_line: dict[int, list[int]] = {}
    for ri, r in enumerate(rows):
        for k in r.line_index:
            by_line.setdefault(k, []).append(ri)
    # every pair of rows sharing a line may compare its lines' spacings
    spacing = _Spacings(lines, points, sigma, sum(len(rs) * (len(rs) - 1) // 2 for rs in by_line.values()))
    ea, eb = [], []
    for k, rs in by_line.items():
        for x in range(len(rs)):
            for y in range(x + 1, len(rs)):
                r1, r2 = rows[rs[x]], rows[rs[y]]
                if _compatible(r1, r2, k, lines, crops, tol, cfg, spacing):
                    ea.append(rs[x])
                    eb.append(rs[y])
    n = len(rows)
    groups: list[tuple[list[int], list[int]]] = []
    if n:
        adj = coo_matrix((np.ones(len(ea)), (ea, eb)), shape=(n, n))
        _, comp = connected_components(adj, directed=False)
        for c in np.unique(comp):
            members = [int(r) for r in np.flatnonzero(comp == c)]
            idx = sorted({k for r in members for k in rows[r].line_index})
            groups.append((members, idx))
    in_row = {k for r in rows for k in r.line_index}
    groups += [([], [k]) for k in range(len(lines)) if k not in in_row]

    sections = []
    for members, idx in groups:
        known = [crops[k] for k in idx if crops[k] is not None]
        crop = max(set(known), key=known.count) if known else None
        pts = np.array([p for k in idx for p in (lines[k].start, lines[k].end)])
        sections.append(Section(id=-1, rows=sorted(rows[r].id for r in members),
                                lines=sorted(lines[k].id for k in idx), crop=crop, polygon=_hull(pts)))
    return _keep_ids(sections, previous or [], next_id)


class _Spacings:
    """Whether the in-row spacings of two lines (cached per pair of lines) or the widths of two rows
    differ significantly."""

    def __init__(self, lines: list[PlantingLine], points: np.ndarray | None, sigma: float,
                 tests: int) -> None:
        self.lines, self.points, self.sigma, self.tests, self.cache = lines, points, sigma, tests, {}
        self.level = bound_sigmas(3.0, tests)

    def differ(self, a: int, b: int, change: float) -> bool:
        la, lb = self.lines[a], self.lines[b]
        if self.points is None:  # the median steps
            s1, s2 = la.plant_spacing, lb.plant_spacing
            return bool(s1 > 0 and s2 > 0 and rel_change(s1, s2) > change)
        key = (min(a, b), max(a, b))
        if key not in self.cache:
            self.cache[key] = spacings_differ(self.along(a), self.along(b), max(self.sigma, la.rms, lb.rms),
                                              change, tests=self.tests)
        return self.cache[key]

    def along(self, k: int) -> np.ndarray:
        """Coordinates of line ``k``'s plants along it (cached: a line is in several pairs)."""
        if ("t", k) not in self.cache:
            ln = self.lines[k]
            self.cache[("t", k)] = self.points[ln.plants, :2] @ ln.direction
        return self.cache[("t", k)]

    def widths_differ(self, change: float, shared: int, a: int, b: int) -> bool:
        """Whether the widths of the rows (``shared``, ``a``) and (``shared``, ``b``), ``change`` apart,
        differ significantly: by more than the level of :meth:`differ` in standard errors of their
        difference, each line's offset known to its scatter / sqrt(plants) and to the bend of its
        plants about its straight axis (rms^2 - sigma^2: a width is measured between axes, which a
        bending line's plants leave by that much; the vineyard profile's rows, bowing 1 m, came out
        2.2 and 2.9 m wide for 2.5 m), the shared line's counting twice in each width's difference.
        So on rows bowing 1 m over 40 m a change of width under ~1.4 m does not start a section.
        Without plant positions, any change differs."""
        if self.points is None:
            return True
        var = [max(self.sigma, ln.rms) ** 2 / max(len(ln.plants), 1) + max(ln.rms ** 2 - self.sigma ** 2, 0.0)
               for ln in (self.lines[shared], self.lines[a], self.lines[b])]  # scatter / sqrt(n), bend
        return bool(abs(change) > self.level * np.sqrt(4.0 * var[0] + var[1] + var[2]))


def _compatible(r1: Row, r2: Row, shared: int, lines, crops, tol, cfg: SectionConfig,
                spacing: _Spacings) -> bool:
    """Whether two rows sharing line ``shared`` continue the same section."""
    if len({crops[k] for k in (*r1.line_index, *r2.line_index)} - {None}) > 1:
        return False
    d1 = r1.centerline[1] - r1.centerline[0]
    d2 = r2.centerline[1] - r2.centerline[0]
    if angle_between(np.r_[-d1[1], d1[0]] / max(np.linalg.norm(d1), 1e-9),
                     np.r_[-d2[1], d2[0]] / max(np.linalg.norm(d2), 1e-9)) > tol:
        return False
    other1 = [k for k in r1.line_index if k != shared][0]
    other2 = [k for k in r2.line_index if k != shared][0]
    if rel_change(r1.width, r2.width) > cfg.spacing_change and \
            spacing.widths_differ(r1.width - r2.width, shared, other1, other2):
        return False
    if min(len(lines[other1].plants), len(lines[other2].plants)) < cfg.spacing_min_plants:
        return True
    return not spacing.differ(other1, other2, cfg.plant_spacing_change)


def _hull(pts: np.ndarray) -> np.ndarray:
    try:
        return pts[ConvexHull(pts).vertices]
    except (QhullError, ValueError):
        return pts


def _keep_ids(sections: list[Section], previous: list[Section], next_id: int) -> tuple[list[Section], int]:
    """Give each section the id of the previous section sharing most of its lines (one-to-one)."""
    scores = []
    for i, s in enumerate(sections):
        for j, p in enumerate(previous):
            common = len(set(s.lines) & set(p.lines))
            if common:
                scores.append((common, i, j))
    taken_new, taken_old = set(), set()
    for _, i, j in sorted(scores, reverse=True):
        if i not in taken_new and j not in taken_old:
            sections[i].id = previous[j].id
            taken_new.add(i)
            taken_old.add(j)
    for s in sections:
        if s.id < 0:
            s.id, next_id = next_id, next_id + 1
    return sections, next_id
