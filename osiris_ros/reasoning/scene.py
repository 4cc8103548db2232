"""Scene-level reasoning entry point (paper III-E .. III-G): plants -> lines -> rows -> sections.

``reason(positions, ids, crops, config, previous)`` runs CORAL planting-line detection on the
bird's-eye view of all plant positions, then row detection and section consolidation, and returns
a :class:`SceneStructure` with stable ids (warm-started from ``previous``).  :class:`SceneReasoner`
keeps that state between keyframes.  :class:`SceneConfig` is the farm profile (``farm:`` block of
config/osiris.yaml).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from osiris_ros.settings import setting

from .bow import BOW_REFITS, BlockBow, bent_structure, estimate_bow
from .coral import CoralConfig
from .lines import LineFitConfig, LineFitState, PlantingLine, fit_lines
from .rows import Row, RowConfig, find_rows
from .sections import Section, SectionConfig, find_sections


@dataclass
class SceneConfig:
    """Farm profile: the physical structure of the farm the reasoning expects (metres, degrees)."""

    row_spacing_min: float = setting(
        0.5, 'Smallest distance between the two planting lines of a robot row.', lo=0, lo_open=True
    )
    row_spacing_max: float = setting(
        4.0, 'Largest distance between the two planting lines of a robot row.', lo=0, lo_open=True
    )
    parallel_tolerance_deg: float = setting(
        5.0, 'Largest angle between two planting lines of one row (t_parallel of III-F).', lo=0, hi=90
    )
    line_tolerance: float = setting(
        0.0, "Largest distance of a plant from its planting line's axis (the CORAL outlier cost); "
        "0 = measured: tolerance_sigmas x the plants' robust scatter about their lines.", lo=0,
    )
    tolerance_sigmas: float = setting(
        3.0, 'The measured line tolerance, in standard deviations of the scatter.', lo=0, lo_open=True
    )
    tolerance_min: float = setting(
        0.1, 'Smallest measured line tolerance (m).', lo=0, lo_open=True
    )
    gap_spacings: float = setting(
        5.0, 'A gap of more than this many in-row spacings inside a line is bridged only when the '
        'neighbouring lines have plants beside it; a gap they share is an alley that ends the lines.',
        lo=0, lo_open=True,
    )
    line_gap: float = setting(
        5.0, "Largest gap bridged inside a planting line without neighbouring lines to compare with.",
        lo=0, lo_open=True,
    )
    line_gap_max: float = setting(
        30.0, "Largest gap ever bridged inside one planting line (a wider gap is a headland).",
        lo=0, lo_open=True,
    )
    min_line_plants: int = setting(
        4, 'Fewest plants of a planting line.', lo=2
    )
    coral_lambda: float = setting(
        0.4, 'CORAL smoothness weight lambda (Eq. 1), in units of the line tolerance.', lo=0
    )
    coral_beta: float = setting(
        3.3, 'CORAL label cost beta (Eq. 1), in units of the line tolerance (about the plants a line '
        'must explain to pay for itself).', lo=0
    )
    coral_neighbours: int = setting(
        6, 'k of the k-nearest-neighbour graph of the smoothness term.', lo=1
    )
    min_row_overlap: float = setting(
        0.3, 'Overlap of the two lines of a row, as a fraction of the shorter one.', lo=0, hi=1
    )
    section_spacing_change: float = setting(
        0.25, 'Relative change of row width that starts a new section.', lo=0, lo_open=True
    )
    section_plant_spacing_change: float = setting(
        0.5, 'Relative change of plant spacing along the lines that starts a new section.', lo=0, lo_open=True
    )
    bent_blocks: bool = setting(
        True, "Measure the bow the planting lines of a block share (rows planted side by side bend "
        "together) and fit the lines with it taken out (reasoning/bow.py)."
    )
    seed: int = setting(
        0, 'Seed of the random choices of the line search (repeatable runs).', lo=0
    )

    @classmethod
    def from_mapping(cls, data: dict | None) -> SceneConfig:
        """Build from a dict (e.g. the yaml ``farm:`` block); unknown keys are an error."""
        data = dict(data or {})
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"farm profile: unknown parameter(s) {unknown}; "
                             f"expected some of {sorted(names)}")
        out = {}
        for k, v in data.items():
            try:
                out[k] = int(v) if names[k].type in ("int", int) else float(v)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"farm profile: parameter {k!r} must be a number, got {v!r}") from exc
        cfg = cls(**out)
        if not 0 < cfg.row_spacing_min <= cfg.row_spacing_max:
            raise ValueError("farm profile: need 0 < row_spacing_min <= row_spacing_max")
        if cfg.line_tolerance < 0 or cfg.line_gap <= 0 or cfg.tolerance_sigmas <= 0 or cfg.gap_spacings <= 0:
            raise ValueError("farm profile: need line_tolerance >= 0 (0 = measured) and positive line_gap, "
                             "tolerance_sigmas, gap_spacings")
        return cfg

    def to_dict(self) -> dict:
        return asdict(self)

    def line_config(self) -> LineFitConfig:
        return LineFitConfig(
            coral=CoralConfig(neighbours=self.coral_neighbours), lam=self.coral_lambda, beta=self.coral_beta,
            tolerance=self.line_tolerance, tolerance_sigmas=self.tolerance_sigmas,
            tolerance_min=self.tolerance_min, row_spacing_min=self.row_spacing_min,
            row_spacing_max=self.row_spacing_max, gap_spacings=self.gap_spacings, line_gap=self.line_gap,
            line_gap_max=self.line_gap_max, min_line_plants=self.min_line_plants,
            match_angle_deg=self.parallel_tolerance_deg, seed=self.seed)

    def row_config(self) -> RowConfig:
        return RowConfig(spacing_min=self.row_spacing_min, spacing_max=self.row_spacing_max,
                         parallel_tolerance_deg=self.parallel_tolerance_deg, min_overlap=self.min_row_overlap)

    def section_config(self) -> SectionConfig:
        return SectionConfig(parallel_tolerance_deg=self.parallel_tolerance_deg,
                             spacing_change=self.section_spacing_change,
                             plant_spacing_change=self.section_plant_spacing_change,
                             spacing_min_plants=2 * self.min_line_plants)


@dataclass
class SceneState:
    """What one reasoning pass leaves for the next (warm start, stable ids)."""

    lines: LineFitState
    rows: list[Row]
    sections: list[Section]
    next_row_id: int
    next_section_id: int
    bow: BlockBow | None = None
    """The block's common bow, once measured: later passes fit the plants with it taken out."""


@dataclass
class SceneStructure:
    """Layers 4-6 derived from the plants (ids are stable across calls with the same state)."""

    lines: list[PlantingLine]
    """Planting lines; ``line.plants`` index the input arrays."""
    rows: list[Row]
    sections: list[Section]
    plant_to_line: dict[int, int]
    """Plant id -> line id (plants on no line are absent)."""
    line_position: dict[int, np.ndarray]
    """Line id -> mean 3D position of its plants (III-E)."""
    line_crop: dict[int, str | None]
    row_position: dict[int, np.ndarray]
    """Row id -> mean of its two line positions (III-F)."""
    section_position: dict[int, np.ndarray]
    """Section id -> mean of its row positions (of its line positions for a single-line section)."""
    state: SceneState
    stats: dict = field(default_factory=dict)

    def line(self, line_id: int) -> PlantingLine:
        return next(ln for ln in self.lines if ln.id == line_id)


METHODS = ("coral", "ransac", "hough")
"""Planting-line methods: CORAL (the paper's), and the peers of :mod:`osiris_ros.reasoning.baselines`."""


def reason(positions: np.ndarray, ids: np.ndarray | None = None, crops: list | None = None,
           config: SceneConfig | None = None, previous: SceneState | None = None,
           method: str = "coral") -> SceneStructure:
    """One full reasoning pass over all plants.

    positions: (N, 3) (or (N, 2)) plant centroids in the world frame; ids: (N,) stable plant ids
    (default 0..N-1); crops: N crop names or None (unknown); method: one of :data:`METHODS` (the
    planting-line search; rows and sections are the same for all)."""
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    cfg = config or SceneConfig()
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise ValueError(f"positions: expected an (N, 3) array of plant centroids, got shape {pos.shape}")
    if pos.shape[1] == 2:
        pos = np.column_stack([pos, np.zeros(len(pos))])
    n = len(pos)
    ids = np.arange(n) if ids is None else np.asarray(ids)
    if ids.shape != (n,):
        raise ValueError(f"ids: expected {n} plant ids, got shape {ids.shape}")
    if len(np.unique(ids)) != n:
        raise ValueError("ids: plant ids must be unique")
    if crops is not None and len(crops) != n:
        raise ValueError(f"crops: expected {n} entries, got {len(crops)}")
    t0 = time.perf_counter()
    if method == "coral":
        fitter = fit_lines
    else:
        from .baselines import hough_lines, sequential_ransac

        fitter = sequential_ransac if method == "ransac" else hough_lines
    # lines, rows and sections are found on the plants with the block's bow taken out (``flat``); the
    # structure returned is put back on it, the state kept flat for the next pass
    bow = previous.bow if previous is not None else None
    remeasure = bow is not None and not bow.covers(pos)  # the block grew past where it was measured
    if remeasure:
        bow = None
    flat = bow.straighten(pos) if bow is not None else pos
    before = _cold(previous.lines, n) if remeasure else previous.lines if previous else None
    fit = fitter(flat[:, :2], cfg.line_config(), before, point_keys=ids)
    if remeasure:
        _keep_line_ids(fit.state, previous.lines)
    for _ in range(BOW_REFITS if bow is None and cfg.bent_blocks else 0):
        # the bow left in the lines of the last fit (all of it at first; what a first fit's pieces
        # did not show after): fit again, cold (the pieces change frame), keeping the line ids
        if fit.state.scale is None:
            break
        more = estimate_bow(flat[:, :2], fit.lines, 3 * cfg.min_line_plants, fit.state.scale.tolerance)
        if more is None:
            break
        bow = more if bow is None else replace(bow, c=bow.c + more.c)
        flat = bow.straighten(pos)
        refit = fitter(flat[:, :2], cfg.line_config(), _cold(fit.state, n), point_keys=ids)
        _keep_line_ids(refit.state, fit.state)
        fit = refit
    t1 = time.perf_counter()
    lines = fit.lines
    rows, next_row = find_rows(lines, cfg.row_config(), previous.rows if previous else None,
                               previous.next_row_id if previous else 0)
    line_crops = []
    for ln in lines:
        known = [crops[i] for i in ln.plants if crops is not None and crops[i] not in (None, "")]
        line_crops.append(Counter(known).most_common(1)[0][0] if known else None)
    sections, next_sec = find_sections(lines, rows, line_crops, cfg.section_config(),
                                       previous.sections if previous else None,
                                       previous.next_section_id if previous else 0, flat,
                                       fit.state.scale.sigma if fit.state.scale is not None else 0.0)
    t2 = time.perf_counter()
    line_pos = {ln.id: pos[ln.plants].mean(axis=0) for ln in lines}
    row_pos = {r.id: 0.5 * (line_pos[r.lines[0]] + line_pos[r.lines[1]]) for r in rows}
    sec_pos = {}
    for s in sections:
        src = [row_pos[r] for r in s.rows] or [line_pos[k] for k in s.lines]
        sec_pos[s.id] = np.mean(src, axis=0)
    on_line = np.concatenate([ln.plants for ln in lines]).astype(np.int64) if lines else np.zeros(0, np.int64)
    line_ids = np.repeat([ln.id for ln in lines], [len(ln.plants) for ln in lines]).astype(np.int64)
    plant_to_line = dict(zip(ids[on_line].tolist(), line_ids.tolist(), strict=True))
    state = SceneState(lines=fit.state, rows=rows, sections=sections, next_row_id=next_row,
                       next_section_id=next_sec, bow=bow)
    if bow is not None:
        lines, rows, sections = bent_structure(lines, rows, sections, pos[:, :2], bow)
    stats = {"plants": n, "lines": len(lines), "rows": len(rows), "sections": len(sections),
             "rounds": fit.rounds, "coral_iterations": fit.iterations, "energy": fit.energy,
             "time_lines_s": t1 - t0, "time_rows_sections_s": t2 - t1}
    return SceneStructure(lines=lines, rows=rows, sections=sections, plant_to_line=plant_to_line,
                          line_position=line_pos, line_crop={ln.id: c for ln, c in zip(lines, line_crops,
                                                                                        strict=True)},
                          row_position=row_pos, section_position=sec_pos, state=state, stats=stats)


def _cold(state: LineFitState, n: int) -> LineFitState:
    """``state`` for a cold start on ``n`` plants in another frame: only its id counter (the ids are
    then kept by shared plants, :func:`_keep_line_ids`); its lines, pieces and scale were in the old
    frame."""
    return replace(state, lines=[], segments=np.zeros((0, 3)),
                   segment_of_point=np.full(n, -1, dtype=np.int64), scale=None)


def _keep_line_ids(state: LineFitState, old: LineFitState) -> None:
    """Give the lines of ``state`` the ids of the lines of ``old`` that held most of their plants (by
    plant key; at least half of the smaller of the two), one to one, the most shared first; the other lines
    keep their ids unless one of those went to a line here, then they get new ones.  When the frame
    changes (the bow taken out or measured again) a line's axis moves by up to the bow's sagitta, more
    than the axis-based matching of a fit allows; its plants do not."""
    was = dict(zip(np.asarray(old.point_keys).tolist(), np.asarray(old.line_of_point).tolist(), strict=True))
    keys = np.asarray(state.point_keys).tolist()
    present = Counter(was.get(key, -1) for key in keys)  # each old line's plants still here
    votes = []
    for k, ln in enumerate(state.lines):
        held = Counter(was.get(keys[i], -1) for i in ln.plants)
        held.pop(-1, None)
        votes += [(m, k, lid) for lid, m in held.items() if m >= 0.5 * min(len(ln.plants), present[lid])]
    given: dict[int, int] = {}
    for _, k, lid in sorted(votes, key=lambda v: (-v[0], v[1], v[2])):
        if k not in given and lid not in given.values():
            given[k] = lid
    next_id = max([state.next_id, old.next_id, *(ln.id + 1 for ln in state.lines)])
    for k, ln in enumerate(state.lines):
        if k in given:
            ln.id = given[k]
        elif ln.id in given.values():
            ln.id, next_id = next_id, next_id + 1
    state.next_id = next_id
    state.line_of_point = np.full(len(state.point_keys), -1, dtype=np.int64)
    for ln in state.lines:
        state.line_of_point[ln.plants] = ln.id


class SceneReasoner:
    """Stateful wrapper: call :meth:`reason` after every keyframe with all plants of the scene."""

    def __init__(self, config: SceneConfig | None = None) -> None:
        self.config = config or SceneConfig()
        self.state: SceneState | None = None

    def reason(self, positions: np.ndarray, ids: np.ndarray | None = None,
               crops: list | None = None) -> SceneStructure:
        out = reason(positions, ids, crops, self.config, self.state)
        self.state = out.state
        return out
