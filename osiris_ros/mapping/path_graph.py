"""Sparse path graph (layer 2) from the GVD, with place ids kept across keyframes (paper III-B).

Sparsification of one window, as voxblox_skeleton (Oleynikova et al. 2018, "Sparse 3D topological
graphs for micro-aerial vehicle planning") and Hydra's GVD graph extractor do it, on the 2D slab of
``esdf.py``:

1. the GVD is thinned to a one-cell skeleton (Zhang-Suen style thinning, scikit-image), pieces
   shorter than ``min_component_length`` dropped and dead-end branches shorter than
   ``min_branch_length`` that end on a junction pruned (the spurs towards the gaps of a line);
2. **vertices**: skeleton cells with >= ``vertex_min_basis`` basis points (3 in a 2D slab, 4 in 3D)
   or matching the skeleton templates (an end point: one skeleton neighbour; a junction: three or
   more branches around the 8-ring), one per connected group (the one of largest clearance), plus
   the cells where the skeleton crosses a world-fixed lattice of pitch ``node_spacing`` -- so that a
   long straight lane gets places at the same spots every keyframe;
3. **edges**: the skeleton is labelled from the vertices (multi-source shortest paths along it) and
   vertices whose labels touch are joined;
4. a straight edge is **split** at the skeleton cell of its path farthest from it where that is more
   than ``split_deviation`` away, or where the straight edge comes closer than
   ``edge_min_clearance`` to an obstacle; 3-4 are iterated (``max_split_iterations``);
5. vertices without an edge are removed (and, in the persistent graph, leaves hanging off a junction
   by less than ``min_branch_length``); separate components inside the window are joined by their
   nearest pair of places within ``freespace_radius`` that see each other with the GVD's minimum
   clearance over traversable ground (Hydra's free-space edges: an open headland has no GVD ridge).

Across keyframes (:class:`PathGraph`): near the window's rim the ESDF is truncated (an obstacle
just outside could be a basis point), so only the interior -- cells farther from the rim than from
their nearest obstacle, by ``border_margin`` -- is extracted; places there are matched to the new
vertices (within ``match_radius``: same place, same id, position refreshed) or removed;
places outside it are frozen (kept with their edges, as Hydra archives places leaving the active
window). Within the interior only what changed since the previous window (ESDF, ground, reliability;
grown by ``stitch_radius``) is re-extracted, as Hydra updates places only where the ESDF changed,
and only places farther than ``node_spacing`` inside that region are replaced; vertices nearer its
boundary, where the skeleton is cut, are stitched onto a frozen place within ``stitch_radius``
(with clearance), and frozen places that lose their link into the window are re-linked to the
nearest new place, so the chain along a lane stays connected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.morphology import skeletonize

from osiris_ros.mapping.esdf import Esdf, distance_transform
from osiris_ros.mapping.gvd import Gvd, GvdConfig, count_basis
from osiris_ros.settings import setting

_EIGHT = np.ones((3, 3), dtype=bool)
# the 8-ring in cyclic order (for the crossing number of the junction template)
_CYCLE = np.array([(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)], dtype=np.int64)


@dataclass(frozen=True)
class PathGraphConfig:
    """Sparsification (lengths in metres) and id-keeping parameters; see the module docstring.
    ``gvd``: the configuration to extract the GVD with (``extract_gvd(esdf, config.gvd)``)."""

    vertex_min_basis: int = setting(3, "basis points of a vertex (3 in the 2D slab)", lo=2)
    node_spacing: float = setting(1.5, "m; pitch of the world lattice where long edges get places", lo=0,
                                  lo_open=True)
    split_deviation: float = setting(0.25, "m; an edge is split where the GVD strays farther", lo=0,
                                     lo_open=True)
    edge_min_clearance: float = setting(0.6, "m; straight edges keep this from obstacles (as the GVD's "
                                        "places: no edge through a gap the GVD refuses)", lo=0)
    max_split_iterations: int = setting(8, "label/join/split rounds per window", lo=1)
    min_component_length: float = setting(2.0, "m; shorter GVD skeleton pieces are dropped", lo=0)
    min_branch_length: float = setting(1.0, "m; shorter dead ends off a junction are pruned", lo=0)
    border_margin: float = setting(1.0, "m; the window decides a cell's GVD if its rim is farther than "
                                   "its obstacle by this", lo=0)
    match_radius: float = setting(0.5, "m; a new vertex this near a place is that place", lo=0, lo_open=True)
    stitch_radius: float = setting(2.5, "m; a cut end joins a frozen place this near", lo=0, lo_open=True)
    freespace_radius: float = setting(5.0, "m; separate components are joined by a clear straight edge "
                                      "this long at most (0: never)", lo=0)
    gvd: GvdConfig = setting(default_factory=GvdConfig, description="the GVD that is sparsified")

    def __post_init__(self) -> None:
        for name in ("node_spacing", "split_deviation", "match_radius", "stitch_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PathGraphConfig.{name}: expected > 0 m, got {getattr(self, name)}")
        if self.vertex_min_basis < 2:
            raise ValueError(f"PathGraphConfig.vertex_min_basis: expected >= 2, got {self.vertex_min_basis}")


@dataclass(frozen=True)
class SparseGraph:
    """One window's sparse graph: vertex ``cells`` (M, 2), ``positions`` (M, 3), ``clearance`` (M,),
    ``basis`` (M,), ``cut`` (M,) bool (vertices near the boundary of the extracted region, where the
    skeleton may be cut: they may stitch onto frozen places), ``edges`` (E, 2) rows of vertex
    indices; ``skeleton`` bool (nx, ny)."""

    cells: np.ndarray
    positions: np.ndarray
    clearance: np.ndarray
    basis: np.ndarray
    cut: np.ndarray
    edges: np.ndarray
    skeleton: np.ndarray


@dataclass(frozen=True)
class PathNode:
    id: int
    position: tuple[float, float, float]
    clearance: float
    basis_count: int


@dataclass(frozen=True)
class PathGraphUpdate:
    """What one keyframe changed: ``nodes`` added or updated, ``edges`` (id pairs, min first) of
    every node in ``nodes``, ``removed`` node ids, ``removed_edges`` between nodes that remain."""

    nodes: tuple[PathNode, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()
    removed: tuple[int, ...] = ()
    removed_edges: tuple[tuple[int, int], ...] = ()


# ----------------------------------------------------------------------------- one window
def _skeleton(gvd: Gvd, esdf: Esdf, region: np.ndarray, config: PathGraphConfig) -> np.ndarray:
    """One-cell skeleton of the GVD inside ``region``; short pieces dropped."""
    grown = ndimage.binary_dilation(gvd.mask, _EIGHT) & gvd.candidates & region
    skel = skeletonize(grown)
    lab, n = ndimage.label(skel, _EIGHT)
    if n == 0:
        return skel
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    keep = sizes * esdf.voxel_size >= config.min_component_length
    keep[0] = False
    return _prune_spurs(keep[lab], int(math.ceil(config.min_branch_length / esdf.voxel_size)))


def _prune_spurs(skel: np.ndarray, max_cells: int) -> np.ndarray:
    """Remove dead-end branches of at most ``max_cells`` cells that end on a junction (skeleton
    pruning): the GVD's short spurs towards the gaps between the bushes of a line."""
    on = {(int(i), int(j)) for i, j in np.argwhere(skel)}
    ring = [(int(di), int(dj)) for di, dj in _CYCLE]

    def neighbours(c: tuple[int, int]) -> list[tuple[int, int]]:
        return [n for n in ((c[0] + di, c[1] + dj) for di, dj in ring) if n in on]

    # the end points, in row-major order (= sorted(on)), from the neighbour counts of the whole mask
    ends = [(int(i), int(j)) for i, j in np.argwhere(skel & (_ring(skel).sum(axis=0) == 1))]
    for start in ends:
        if start not in on:
            continue
        trace, prev, cur = [start], None, start
        while len(trace) <= max_cells:
            nbs = [n for n in neighbours(cur) if n != prev and n not in trace]
            if len(nbs) != 1:
                break
            prev, cur = cur, nbs[0]
            if len(neighbours(cur)) > 2:  # reached a junction: the trace is a spur
                on.difference_update(trace)
                break
            trace.append(cur)
    out = np.zeros_like(skel)
    if on:
        idx = np.array(sorted(on))
        out[idx[:, 0], idx[:, 1]] = True
    return out


def _neighbour_pairs(cells: np.ndarray, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skeleton-cell index pairs (u, v) that are 8-neighbours (each pair once) and their step length."""
    padded = np.pad(index, 1, constant_values=-1)
    us, vs, ws = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        nb = padded[cells[:, 0] + 1 + di, cells[:, 1] + 1 + dj]
        has = nb >= 0
        us.append(np.flatnonzero(has))
        vs.append(nb[has])
        ws.append(np.full(int(has.sum()), math.hypot(di, dj)))
    return np.concatenate(us), np.concatenate(vs), np.concatenate(ws)


def _ring(skel: np.ndarray) -> np.ndarray:
    """(8, nx, ny) bool: each cell's 8 neighbours in ``skel``, in the cyclic order of ``_CYCLE``."""
    padded = np.pad(skel, 1)
    nx, ny = skel.shape
    return np.stack([padded[1 + di: 1 + di + nx, 1 + dj: 1 + dj + ny] for di, dj in _CYCLE])


def _template_vertices(skel: np.ndarray) -> np.ndarray:
    """End points (one skeleton neighbour) and junctions (>= 3 branches: 0->1 transitions around the
    cyclic 8-ring), as a bool mask."""
    ring = _ring(skel)
    degree = ring.sum(axis=0)
    crossings = (ring & ~np.roll(ring, 1, axis=0)).sum(axis=0)
    return skel & ((degree == 1) | (crossings >= 3))


def _group_best(mask: np.ndarray, score: np.ndarray) -> np.ndarray:
    """One cell per 8-connected group of ``mask`` (in label order): the one of highest ``score``, the
    first in row-major order among equal scores (ESDF clearances tie often; ``ndimage.maximum_position``
    broke ties by an unstable sort of the whole grid, which depends on numpy's SIMD sort); (K, 2)."""
    lab, n = ndimage.label(mask, _EIGHT)
    if n == 0:
        return np.zeros((0, 2), dtype=np.int64)
    cells = np.flatnonzero(lab)  # row-major
    group = lab.reshape(-1)[cells]
    order = np.lexsort((-score.reshape(-1)[cells], group))  # stable: row-major among ties
    first = order[np.r_[True, group[order][1:] != group[order][:-1]]]
    return np.column_stack(np.unravel_index(cells[first], mask.shape)).astype(np.int64)


def _lattice_vertices(skel: np.ndarray, esdf: Esdf, pitch: float) -> np.ndarray:
    """Skeleton cells where the world lattice index floor(x / pitch), floor(y / pitch) changes."""
    nx, ny = skel.shape
    xy0 = esdf.origin[:2]
    lx = np.floor((xy0[0] + np.arange(nx) * esdf.voxel_size) / pitch).astype(np.int64)
    ly = np.floor((xy0[1] + np.arange(ny) * esdf.voxel_size) / pitch).astype(np.int64)
    mark = np.zeros_like(skel)
    # a skeleton cell just past a lattice line (in +x or +y) with a skeleton neighbour before it
    step_x = lx[1:] != lx[:-1]
    step_y = ly[1:] != ly[:-1]
    padded = np.pad(skel, 1)
    before_x = padded[0:nx, 0:ny] | padded[0:nx, 1:ny + 1] | padded[0:nx, 2:ny + 2]  # row i-1
    before_y = padded[0:nx, 0:ny] | padded[1:nx + 1, 0:ny] | padded[2:nx + 2, 0:ny]  # column j-1
    mark[1:, :] |= skel[1:, :] & step_x[:, None] & before_x[1:, :]
    mark[:, 1:] |= skel[:, 1:] & step_y[None, :] & before_y[:, 1:]
    return mark


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def segment_clear(esdf: Esdf, a: np.ndarray, b: np.ndarray, min_clearance: float) -> bool:
    """Whether the straight segment a-b (world xy) keeps ``min_clearance`` from every obstacle and
    stays on seen, traversable ground, sampled every half voxel; its part outside the window is not
    checked (the graph keeps what earlier windows saw there)."""
    a, b = np.asarray(a, dtype=np.float64)[:2], np.asarray(b, dtype=np.float64)[:2]
    n = max(2, int(math.ceil(np.linalg.norm(b - a) / (0.5 * esdf.voxel_size))) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    cells = np.rint((pts - esdf.origin[:2]) / esdf.voxel_size).astype(np.int64)
    nx, ny = esdf.shape
    cells = cells[(cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)]
    if not len(cells):
        return True
    i, j = cells[:, 0], cells[:, 1]
    return bool((esdf.distance[i, j] >= min_clearance).all() and esdf.traversable[i, j].all()
                and esdf.ground_seen[i, j].all())


def core_of(region: np.ndarray, esdf: Esdf, config: PathGraphConfig) -> np.ndarray:
    """The part of ``region`` farther than ``node_spacing`` from its boundary: where a window's
    extraction is complete enough to replace the places it had before."""
    grow = int(math.ceil(config.node_spacing / esdf.voxel_size))
    return ndimage.binary_erosion(region, _EIGHT, iterations=grow, border_value=0)


def sparsify(gvd: Gvd, esdf: Esdf, config: PathGraphConfig | None = None,
             region: np.ndarray | None = None) -> SparseGraph:
    """The sparse graph of the GVD inside ``region`` (bool (nx, ny); default: the whole window)."""
    config = config or PathGraphConfig()
    nx, ny = esdf.shape
    vs = esdf.voxel_size
    region = np.ones((nx, ny), dtype=bool) if region is None else region
    skel = _skeleton(gvd, esdf, region, config)
    cells = np.argwhere(skel)
    index = np.full((nx, ny), -1, dtype=np.int64)
    index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    empty = SparseGraph(np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
                        np.zeros(0, bool), np.zeros((0, 2), np.int64), skel)
    if len(cells) == 0:
        return empty
    basis = np.zeros((nx, ny), dtype=np.int64)
    basis[cells[:, 0], cells[:, 1]] = count_basis(esdf, cells, gvd.config)
    clearance = np.where(skel, esdf.distance, -np.inf)
    # vertices: basis points, templates (one per group), lattice crossings away from them
    major = _group_best(skel & ((basis >= config.vertex_min_basis) | _template_vertices(skel)), clearance)
    lattice = _group_best(_lattice_vertices(skel, esdf, config.node_spacing), clearance)
    if len(major) and len(lattice):
        gap = np.linalg.norm(lattice[:, None, :] - major[None, :, :], axis=2).min(axis=1) * vs
        lattice = lattice[gap >= config.node_spacing / 3]
    vertex_cells = np.concatenate([major, lattice])
    u, v, w = _neighbour_pairs(cells, index)
    n = len(cells)
    graph = coo_matrix((np.r_[w, w], (np.r_[u, v], np.r_[v, u])), shape=(n, n)).tocsr()
    # every skeleton component needs a vertex to be labelled (a closed loop has no template cell)
    comp_lab, ncomp = ndimage.label(skel, _EIGHT)
    has_vertex = np.zeros(ncomp + 1, dtype=bool)
    has_vertex[comp_lab[vertex_cells[:, 0], vertex_cells[:, 1]]] = True
    missing = np.flatnonzero(~has_vertex[1:]) + 1
    if len(missing):
        extra = ndimage.maximum_position(clearance, comp_lab, missing)
        vertex_cells = np.concatenate([vertex_cells, np.asarray(extra, dtype=np.int64).reshape(-1, 2)])
    vertex_ids = list(dict.fromkeys(index[vertex_cells[:, 0], vertex_cells[:, 1]].tolist()))
    xy = esdf.cell_xy(cells)
    edges: list[tuple[int, int]] = []
    for _ in range(max(1, config.max_split_iterations)):
        edges, splits, lonely = _label_and_join(graph, vertex_ids, u, v, w, xy, esdf, config)
        new = [s for s in splits + lonely if s not in vertex_ids]
        if not new:
            break
        vertex_ids.extend(dict.fromkeys(new))
    vid = np.asarray(vertex_ids, dtype=np.int64)
    local = {c: k for k, c in enumerate(vertex_ids)}
    e = np.array([(local[a], local[b]) for a, b in edges], dtype=np.int64).reshape(-1, 2)
    degree = np.bincount(e.ravel(), minlength=len(vid))
    keep = degree > 0
    remap = np.cumsum(keep) - 1
    vid, e = vid[keep], remap[e]
    vc = cells[vid]
    band = ~core_of(region, esdf, config)
    return SparseGraph(
        vc,
        esdf.cell_position(vc),
        esdf.distance[vc[:, 0], vc[:, 1]].astype(np.float64),
        np.maximum(basis[vc[:, 0], vc[:, 1]], 2),
        band[vc[:, 0], vc[:, 1]],
        e,
        skel,
    )


def _label_and_join(graph, vertex_ids: list[int], u: np.ndarray, v: np.ndarray, w: np.ndarray,
                    xy: np.ndarray, esdf: Esdf, config: PathGraphConfig):
    """Label the skeleton from the vertices, join touching labels; returns (edges as skeleton-cell
    pairs, skeleton cells where an edge must be split, far cells of vertices without any edge)."""
    dist, pred, src = dijkstra(graph, directed=False, indices=vertex_ids, return_predecessors=True,
                               min_only=True)
    lu, lv = src[u], src[v]
    ok = (lu >= 0) & (lv >= 0) & (lu != lv)
    a, b = np.minimum(lu[ok], lv[ok]), np.maximum(lu[ok], lv[ok])
    pu, pv = np.where(lu[ok] == a, u[ok], v[ok]), np.where(lu[ok] == a, v[ok], u[ok])
    cost = dist[pu] + dist[pv] + w[ok]
    order = np.lexsort((cost, b, a))
    a, b, pu, pv = a[order], b[order], pu[order], pv[order]
    first = np.r_[True, (a[1:] != a[:-1]) | (b[1:] != b[:-1])][: len(a)]
    edges, splits = [], []
    for ea, eb, ca, cb in zip(a[first], b[first], pu[first], pv[first], strict=True):
        path = _chain(pred, ca)[::-1] + _chain(pred, cb)
        pa, pb = xy[ea], xy[eb]
        inner = np.asarray(path[1:-1], dtype=np.int64)
        dev = _point_segment_distance(xy[inner], pa, pb) if len(inner) else np.zeros(0)
        bad = not segment_clear(esdf, pa, pb, config.edge_min_clearance)
        if len(inner) and (dev.max() > config.split_deviation or bad):
            splits.append(int(inner[np.argmax(dev)]))
        elif not bad:
            edges.append((int(ea), int(eb)))
    joined = set(a[first].tolist()) | set(b[first].tolist())
    lonely = []
    for s in vertex_ids:
        if s in joined:
            continue
        mine = np.flatnonzero((src == s) & np.isfinite(dist))
        if len(mine) and dist[mine].max() * esdf.voxel_size > config.node_spacing:
            lonely.append(int(mine[np.argmax(dist[mine])]))
    return edges, splits, lonely


def _chain(pred: np.ndarray, cell: int) -> list[int]:
    """Skeleton cells from ``cell`` back to its labelling vertex (inclusive)."""
    out = [int(cell)]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out


# ----------------------------------------------------------------------------- across keyframes
class PathGraph:
    """The persistent path graph: places with stable ids, updated from each keyframe's window."""

    def __init__(self, config: PathGraphConfig | None = None) -> None:
        self.config = config or PathGraphConfig()
        self._next_id = 0
        self.positions: dict[int, np.ndarray] = {}
        self.clearance: dict[int, float] = {}
        self.basis: dict[int, int] = {}
        self.edges: set[tuple[int, int]] = set()
        self.last: SparseGraph | None = None
        self._prev: tuple[Esdf, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def ids_created(self) -> int:
        """Place ids handed out so far (ids are never reused)."""
        return self._next_id

    def nodes(self) -> list[PathNode]:
        return [self._node(i) for i in sorted(self.positions)]

    def _node(self, i: int) -> PathNode:
        return PathNode(i, tuple(map(float, self.positions[i])), float(self.clearance[i]), int(self.basis[i]))

    def interior(self, esdf: Esdf) -> np.ndarray:
        """Cells whose GVD status the window decides (bool (nx, ny)): their distance to the window's
        rim exceeds their distance to the nearest obstacle by ``border_margin``, so no obstacle outside
        the window could be one of their basis points."""
        nx, ny = esdf.shape
        i, j = np.arange(nx), np.arange(ny)
        rim = np.minimum.outer(np.minimum(i, nx - 1 - i), np.minimum(j, ny - 1 - j)) * esdf.voxel_size
        return rim > esdf.distance + self.config.border_margin

    def update(self, gvd: Gvd, esdf: Esdf) -> PathGraphUpdate:
        """Sparsify this window's GVD and fold it into the graph; returns what changed."""
        c = self.config
        reliable = self.interior(esdf)
        region = reliable & self._changed(esdf, reliable)
        self._prev = (esdf, reliable)
        sg = sparsify(gvd, esdf, c, region)
        self.last = sg
        # places the window can touch: inside it or within stitch_radius of it
        all_ids = np.array(sorted(self.positions), dtype=np.int64)
        all_pos = np.array([self.positions[i] for i in all_ids]).reshape(-1, 3)
        reach = int(math.ceil(c.stitch_radius / esdf.voxel_size))
        cells = esdf.cells_of(all_pos)
        near = ((cells >= -reach) & (cells < np.array(esdf.shape) + reach)).all(axis=1)
        old_ids, old_pos, old_cells = all_ids[near], all_pos[near], cells[near]
        active = np.zeros(len(old_ids), dtype=bool)
        inside = esdf.inside(old_cells)
        core = core_of(region, esdf, c)
        active[inside] = core[old_cells[inside, 0], old_cells[inside, 1]]
        match = self._match(sg, esdf, old_ids, old_pos, active)
        removed = {int(i) for i, a in zip(old_ids, active, strict=True) if a} - set(match.values())
        ids = []
        updated: set[int] = set()
        for k in range(len(sg.cells)):
            if k in match:
                i = match[k]
                if not active[np.searchsorted(old_ids, i)]:
                    ids.append(i)  # a frozen place keeps its attributes
                    continue
            else:
                i = self._next_id
                self._next_id += 1
            self.positions[i] = sg.positions[k].copy()
            self.clearance[i] = float(sg.clearance[k])
            self.basis[i] = int(sg.basis[k])
            ids.append(i)
            updated.add(i)
        active_ids = {int(i) for i, a in zip(old_ids, active, strict=True) if a}
        before = set(self.edges)
        self.edges = {e for e in self.edges if not (e[0] in active_ids and e[1] in active_ids)
                      and not (e[0] in removed or e[1] in removed)}
        for a, b in sg.edges:
            ia, ib = ids[a], ids[b]
            if ia != ib:
                self.edges.add((min(ia, ib), max(ia, ib)))
        # frozen places that lose their link into the window are stitched to the nearest new place
        orphaned = {f for e in before for f in e
                    if (e[0] in removed) != (e[1] in removed) and f not in removed and f not in active_ids}
        for i in removed:
            self._drop(i)
        self._restitch(orphaned, [i for i in dict.fromkeys(ids) if i not in orphaned], esdf)
        for i in self._spurs():
            removed.add(i)
            self._drop(i)
        self.edges = {e for e in self.edges if e[0] in self.positions and e[1] in self.positions}
        degree: dict[int, int] = {}
        for a, b in self.edges:
            degree[a] = degree.get(a, 0) + 1
            degree[b] = degree.get(b, 0) + 1
        for i in [i for i in self.positions if i not in degree]:  # disconnected places
            removed.add(i)
            self._drop(i)
        updated -= removed
        touched = updated | {i for i in ids if i in self.positions} | self._freespace_edges(esdf)
        return PathGraphUpdate(
            tuple(self._node(i) for i in sorted(touched)),
            tuple(sorted(e for e in self.edges if e[0] in touched or e[1] in touched)),
            tuple(sorted(removed)),
            tuple(sorted(e for e in before - self.edges if self.positions.keys() >= set(e))),
        )

    def _freespace_edges(self, esdf: Esdf) -> set[int]:
        """Join separate components of the graph inside the window by their nearest pair of places
        within ``freespace_radius`` whose straight segment keeps the GVD's minimum clearance and stays
        on traversable ground (Hydra's free-space edges): the GVD has no ridge across an open
        headland, so the lanes' chains end at their mouths. Returns the places that got an edge."""
        c = self.config
        if c.freespace_radius <= 0 or len(self.positions) < 2:
            return set()
        ids = np.array(sorted(self.positions), dtype=np.int64)
        pos = np.array([self.positions[i] for i in ids])
        m = int(math.ceil(c.border_margin / esdf.voxel_size))
        sel = esdf.inside(esdf.cells_of(pos), m)
        if sel.sum() < 2:
            return set()
        index = {int(i): k for k, i in enumerate(ids)}
        parent = list(range(len(ids)))

        def find(k: int) -> int:
            while parent[k] != k:
                parent[k] = parent[parent[k]]
                k = parent[k]
            return k

        for a, b in self.edges:
            parent[find(index[a])] = find(index[b])
        local = np.flatnonzero(sel)
        xy = pos[local, :2]
        d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2)
        iu, ju = np.triu_indices(len(local), 1)
        keep = d[iu, ju] <= c.freespace_radius
        iu, ju = iu[keep], ju[keep]
        order = np.argsort(d[iu, ju], kind="stable")
        added: set[int] = set()
        tried: set[tuple[int, int]] = set()
        for k in order:
            a, b = int(local[iu[k]]), int(local[ju[k]])
            ra, rb = find(a), find(b)
            if ra == rb or (min(ra, rb), max(ra, rb)) in tried:
                continue
            tried.add((min(ra, rb), max(ra, rb)))
            if segment_clear(esdf, pos[a], pos[b], c.gvd.min_clearance):
                ia, ib = int(ids[a]), int(ids[b])
                self.edges.add((min(ia, ib), max(ia, ib)))
                parent[ra] = rb
                added |= {ia, ib}
        return added

    def _changed(self, esdf: Esdf, reliable: np.ndarray) -> np.ndarray:
        """Cells near which this window tells something the previous one did not (their distance,
        ground or reliability changed, or they are new), grown by ``stitch_radius``: the GVD is
        re-extracted only there, as Hydra updates places only where the ESDF changed."""
        if self._prev is None or self._prev[0].voxel_size != esdf.voxel_size:
            return np.ones(esdf.shape, dtype=bool)
        prev, prev_reliable = self._prev
        off = np.rint((esdf.origin[:2] - prev.origin[:2]) / esdf.voxel_size).astype(np.int64)
        nx, ny = esdf.shape
        px, py = prev.shape
        changed = np.ones((nx, ny), dtype=bool)
        # overlap of the two windows in current cell indices
        lo = np.maximum(0, -off)
        hi = np.minimum([nx, ny], np.array([px, py]) - off)
        if np.any(hi <= lo):
            return changed
        cur = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
        old = (slice(lo[0] + off[0], hi[0] + off[0]), slice(lo[1] + off[1], hi[1] + off[1]))
        d_now, d_old = esdf.distance[cur], prev.distance[old]
        same_d = (np.abs(d_now - d_old) <= 0.5 * esdf.voxel_size) | (np.isinf(d_now) & np.isinf(d_old))
        changed[cur] = ~(same_d & (esdf.traversable[cur] == prev.traversable[old])
                         & (esdf.observed[cur] == prev.observed[old])
                         & (reliable[cur] == prev_reliable[old]))
        grow = int(math.ceil(self.config.stitch_radius / esdf.voxel_size))
        if not changed.any():
            return changed
        return distance_transform(~changed) <= grow

    def _restitch(self, frozen: set[int], window_ids: list[int], esdf: Esdf) -> None:
        """Join each frozen place without an edge to ``window_ids`` to the nearest of them within
        ``stitch_radius`` that it sees with ``edge_min_clearance``."""
        if not frozen or not window_ids:
            return
        c = self.config
        targets = np.array([self.positions[i] for i in window_ids])
        for f in sorted(frozen):
            if f not in self.positions or any((min(f, i), max(f, i)) in self.edges for i in window_ids):
                continue
            d = np.linalg.norm(targets[:, :2] - self.positions[f][:2], axis=1)
            for k in np.argsort(d):
                if d[k] > c.stitch_radius:
                    break
                if segment_clear(esdf, self.positions[f], targets[k], c.edge_min_clearance):
                    i = window_ids[int(k)]
                    self.edges.add((min(f, i), max(f, i)))
                    break

    def _spurs(self) -> list[int]:
        """Leaf places hanging off a junction by an edge shorter than ``min_branch_length`` (what
        skeleton pruning removes within a window, left over where windows meet)."""
        nbrs: dict[int, list[int]] = {}
        for a, b in self.edges:
            nbrs.setdefault(a, []).append(b)
            nbrs.setdefault(b, []).append(a)
        out = []
        for i, nb in nbrs.items():
            if len(nb) == 1 and len(nbrs[nb[0]]) >= 3:
                length = float(np.linalg.norm(self.positions[i][:2] - self.positions[nb[0]][:2]))
                if length < self.config.min_branch_length:
                    out.append(i)
        return out

    def _drop(self, i: int) -> None:
        self.positions.pop(i, None)
        self.clearance.pop(i, None)
        self.basis.pop(i, None)

    def _match(self, sg: SparseGraph, esdf: Esdf, old_ids: np.ndarray, old_pos: np.ndarray,
               active: np.ndarray) -> dict[int, int]:
        """New vertex index -> existing place id: nearest first, one to one; within ``match_radius``,
        or, for a skeleton end cut by the rim, a frozen place within ``stitch_radius`` that its
        neighbours see with clearance."""
        c = self.config
        if not len(old_ids) or not len(sg.cells):
            return {}
        d = np.linalg.norm(sg.positions[:, None, :2] - old_pos[None, :, :2], axis=2)
        ok = d <= c.match_radius
        stitch = sg.cut[:, None] & ~active[None, :] & (d <= c.stitch_radius)
        cand = np.argwhere(ok | stitch)
        cand = cand[np.argsort(d[cand[:, 0], cand[:, 1]], kind="stable")]
        neighbours: dict[int, list[int]] = {}
        for a, b in sg.edges:
            neighbours.setdefault(int(a), []).append(int(b))
            neighbours.setdefault(int(b), []).append(int(a))
        out: dict[int, int] = {}
        taken: set[int] = set()
        for k, j in cand:
            k, j = int(k), int(j)
            if k in out or j in taken:
                continue
            if not ok[k, j] and any(
                not segment_clear(esdf, old_pos[j], sg.positions[nb], c.edge_min_clearance)
                for nb in neighbours.get(k, [])
            ):
                continue
            out[k] = int(old_ids[j])
            taken.add(j)
        return out
