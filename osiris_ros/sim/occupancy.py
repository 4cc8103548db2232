"""Synthetic labelled occupancy of a row-crop block, for the ESDF / GVD / path-graph tests and bench.

A world voxel grid (``voxel_size``) of: sloping, undulating ground (path track on the lane centres,
grass, soil strips under the planting lines), planting lines of ellipsoidal bushes (surface shells,
as a TSDF's surface voxels), one missing plant, an open headland at the lines' start and a windbreak
hedge beyond it. ``window`` crops the robot-centred active window of a mapper out of it, with the
columns the camera has seen so far as observed. ``truth`` gives the ground truth in the
``ground_truth.json`` layout (``lines``, ``lanes``), so the evaluation of ``osiris_ros.eval.paths``
runs on it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from osiris_ros.mapping.esdf import OccupancyWindow
from osiris_ros.semantics import CLASS_BY_NAME

SOIL, PATH, GRASS = (CLASS_BY_NAME[n].id for n in ("soil", "path", "grass"))
PLANT, POST = CLASS_BY_NAME["plant"].id, CLASS_BY_NAME["post"].id


@dataclass(frozen=True)
class RowBlock:
    """``lines`` planting lines along +x at y = k * ``lane_spacing`` (k = 0..lines-1), from x = 0 to
    ``line_length``; bushes every ``spacing`` (the ``missing`` indices left out), ``bush_width`` across,
    ``bush_height`` tall; a headland of ``headland`` metres before x = 0 closed by a hedge."""

    lines: int = 2
    lane_spacing: float = 3.0
    line_length: float = 12.0
    spacing: float = 1.0
    bush_width: float = 0.9
    bush_length: float = 0.95
    bush_height: float = 1.2
    missing: tuple[tuple[int, int], ...] = ((0, 6),)
    headland: float = 6.0
    outside: float = 2.5
    slope: tuple[float, float] = (0.01, -0.006)
    undulation: float = 0.03
    voxel_size: float = 0.1
    z_range: tuple[float, float] = (-0.5, 2.0)
    soil_strip: float = 1.0
    path_width: float = 0.8
    seed: int = 0
    extent: tuple[float, float, float, float] = field(init=False)

    def __post_init__(self) -> None:
        y_hi = (self.lines - 1) * self.lane_spacing + self.outside
        extent = (-self.headland - 1.0, self.line_length + 2.0, -self.outside, y_hi)
        object.__setattr__(self, "extent", extent)


def ground_height(block: RowBlock, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    wave = np.sin(2 * math.pi * x / 9.0) * np.cos(2 * math.pi * y / 13.0)
    return block.slope[0] * x + block.slope[1] * y + block.undulation * wave


@dataclass(frozen=True)
class World:
    block: RowBlock
    origin: np.ndarray  # centre of voxel (0, 0, 0)
    occupied: np.ndarray
    labels: np.ndarray

    @property
    def voxel_size(self) -> float:
        return self.block.voxel_size


def make_world(block: RowBlock | None = None) -> World:
    """Voxelise the block: ground surface voxels and bush shells with their classes."""
    b = block or RowBlock()
    vs = b.voxel_size
    x0, x1, y0, y1 = b.extent
    origin = np.array([x0, y0, b.z_range[0]])
    nx, ny, nz = (int(round((x1 - x0) / vs)) + 1, int(round((y1 - y0) / vs)) + 1,
                  int(round((b.z_range[1] - b.z_range[0]) / vs)) + 1)
    occ = np.zeros((nx, ny, nz), dtype=bool)
    lab = np.zeros((nx, ny, nz), dtype=np.uint8)
    xs, ys = x0 + np.arange(nx) * vs, y0 + np.arange(ny) * vs
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    g = ground_height(b, gx, gy)
    line_y = np.arange(b.lines) * b.lane_spacing
    d_line = np.min(np.abs(gy[..., None] - line_y), axis=-1)
    lane_c = line_y[:-1] + b.lane_spacing / 2 if b.lines > 1 else np.zeros(0)
    d_lane = np.min(np.abs(gy[..., None] - lane_c), axis=-1) if len(lane_c) else np.full_like(gy, np.inf)
    in_rows = (gx >= -0.5) & (gx <= b.line_length + 0.5)
    cls = np.full((nx, ny), GRASS, dtype=np.uint8)
    cls[(d_lane < b.path_width / 2) & in_rows] = PATH
    cls[(np.abs(gx + b.headland / 2) < b.path_width / 2) & (gx < 0)] = PATH
    cls[(d_line < b.soil_strip / 2) & in_rows] = SOIL
    kg = np.clip(np.rint((g - origin[2]) / vs).astype(np.int64), 0, nz - 1)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    occ[ii, jj, kg] = True
    lab[ii, jj, kg] = cls
    rng = np.random.default_rng(b.seed)
    zs = origin[2] + np.arange(nz) * vs
    bushes = []
    for li, ly in enumerate(line_y):
        for k, bx in enumerate(np.arange(b.spacing / 2, b.line_length, b.spacing)):
            if (li, k) in b.missing:
                continue
            bushes.append((bx + rng.uniform(-0.05, 0.05), ly + rng.uniform(-0.05, 0.05)))
    hedge_x = -b.headland - 0.5
    for by in np.arange(y0, y1 + 0.01, 0.8):
        bushes.append((hedge_x, by))
    for bx, by in bushes:
        ax, ay, az = b.bush_length / 2, b.bush_width / 2, b.bush_height / 2
        sl = (slice(max(0, int((bx - ax - x0) / vs) - 1), min(nx, int((bx + ax - x0) / vs) + 2)),
              slice(max(0, int((by - ay - y0) / vs) - 1), min(ny, int((by + ay - y0) / vs) + 2)))
        cx, cy = gx[sl], gy[sl]
        zc = ground_height(b, np.array(bx), np.array(by)) + az
        r = np.sqrt(((cx - bx) / ax)[..., None] ** 2 + ((cy - by) / ay)[..., None] ** 2
                    + ((zs - zc) / az)[None, None, :] ** 2)
        shell = (r <= 1.0) & (r >= 1.0 - 1.8 * vs / min(ax, ay, az))
        occ[sl] |= shell
        lab[sl][shell] = PLANT
    return World(b, origin, occ, lab)


def window(world: World, robot_xy: tuple[float, float], radius: float, seen: np.ndarray) -> OccupancyWindow:
    """The square active window of half-size ``radius`` around ``robot_xy``; ``seen`` bool (nx, ny)
    world columns observed so far (see :func:`observe`)."""
    vs = world.voxel_size
    nx, ny, nz = world.occupied.shape
    c = np.rint((np.asarray(robot_xy) - world.origin[:2]) / vs).astype(np.int64)
    r = int(round(radius / vs))
    lo, hi = np.maximum(c - r, 0), np.minimum(c + r + 1, [nx, ny])
    sl = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
    obs = np.broadcast_to(seen[sl][..., None], (hi[0] - lo[0], hi[1] - lo[1], nz))
    occ = world.occupied[sl] & obs
    origin = world.origin + np.array([lo[0] * vs, lo[1] * vs, 0.0])
    robot = np.array([robot_xy[0], robot_xy[1], 0.7])
    labels = np.where(occ, world.labels[sl], 0).astype(np.uint8)
    return OccupancyWindow(origin, vs, occ, np.ascontiguousarray(obs), labels, robot)


def observe(world: World, seen: np.ndarray, robot_xy, heading: float, fov_deg: float = 100.0,
            max_range: float = 8.0) -> None:
    """Mark the world columns inside the camera's horizontal field of view as seen (no occlusion
    beyond the bushes' own columns: their far sides stay unseen behind them)."""
    vs = world.voxel_size
    nx, ny = seen.shape
    xs = world.origin[0] + np.arange(nx) * vs - robot_xy[0]
    ys = world.origin[1] + np.arange(ny) * vs - robot_xy[1]
    dx, dy = np.meshgrid(xs, ys, indexing="ij")
    rng = np.hypot(dx, dy)
    ang = np.abs((np.arctan2(dy, dx) - heading + math.pi) % (2 * math.pi) - math.pi)
    seen |= (rng <= max_range) & (ang <= math.radians(fov_deg) / 2)


def truth(block: RowBlock) -> dict:
    """Ground truth of the block in the ``ground_truth.json`` layout (``lines``, ``lanes``)."""
    ys = np.arange(block.lines) * block.lane_spacing
    xs = [0.0, block.line_length]
    lines = [{"id": i, "points": [[x, float(y)] for x in xs]} for i, y in enumerate(ys)]
    free = block.lane_spacing - block.bush_width
    lanes = [{"id": i, "kind": "row", "row": i, "width": free,
              "centerline": [[x, float(y + block.lane_spacing / 2)] for x in xs]}
             for i, y in enumerate(ys[:-1])]
    y_lo, y_hi = block.extent[2], block.extent[3]
    lanes.append({"id": len(lanes), "kind": "headland", "row": None,
                  "centerline": [[-block.headland / 2, y_lo], [-block.headland / 2, y_hi]],
                  "width": block.headland})
    far = (block.line_length + block.extent[1]) / 2
    lanes.append({"id": len(lanes), "kind": "headland", "row": None,
                  "centerline": [[far, y_lo], [far, y_hi]], "width": block.extent[1] - block.line_length})
    return {"lines": lines, "lanes": lanes}
