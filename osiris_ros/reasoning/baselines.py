"""Peer methods for planting-line detection, run on the same plant sets as CORAL.

* Sequential RANSAC (Fischler & Bolles 1981, applied greedily to multiple models, e.g. Vincent &
  Laganiere 2001): repeatedly find the line with most inliers from random minimal samples, refit it
  by total least squares, remove its inliers.
* Hough transform over the point set (OpenCV ``HoughLinesPointSet``): accumulator peaks in
  (rho, theta) visited by votes, near-duplicate peaks suppressed, each peak takes the still
  unassigned plants within the tolerance.

Both share CORAL's scale (the line tolerance measured from the data, osiris_ros.reasoning.scale)
and post-processing (TLS refit, inlier gate, split at gaps, minimum plants per line, chaining of the
pieces of one line across bends and in-row gaps, alleys) so that the comparison is about the model
search alone.
"""

from __future__ import annotations

import cv2
import numpy as np

from .geometry import as_points2d, line_through, tls_fit
from .lines import (
    LineFitConfig,
    LineFitResult,
    LineFitState,
    call_scale,
    finish_fit,
    lines_from_segments,
    segments_from_labels,
)
from .scale import LineScale


def _finish(pts: np.ndarray, labels: np.ndarray, n_labels: int, cfg: LineFitConfig, scale: LineScale,
            previous: LineFitState | None, keys: np.ndarray | None) -> LineFitResult:
    lines, out = lines_from_segments(pts, segments_from_labels(pts, labels, n_labels, cfg, scale), cfg, scale)
    return finish_fit(lines, out, np.arange(len(pts)) if keys is None else np.asarray(keys), previous, 1, 0,
                      0.0, cfg, scale)


def sequential_ransac(points: np.ndarray, config: LineFitConfig | None = None,
                      previous: LineFitState | None = None, point_keys: np.ndarray | None = None,
                      iterations: int = 500, seed: int | None = None) -> LineFitResult:
    """Sequential RANSAC with uniform two-point samples, ``iterations`` samples per extracted line, drawn
    with ``seed`` (default: the config's search seed, as CORAL's draws) (``previous`` / ``point_keys``
    only keep line ids stable, as in :func:`fit_lines`)."""
    cfg = config or LineFitConfig()
    pts = as_points2d(points)
    rng = np.random.default_rng(cfg.seed if seed is None else seed)
    scale = call_scale(pts, cfg, None, rng)
    tol = scale.tolerance
    labels = np.full(len(pts), -1, dtype=np.int64)
    free = np.arange(len(pts))
    n_lines = 0
    while len(free) >= max(cfg.min_line_plants, 2):
        a = rng.integers(0, len(free), iterations)
        b = rng.integers(0, len(free), iterations)
        hyp = line_through(pts[free[a]], pts[free[b]])
        hyp = hyp[np.any(hyp[:, :2] != 0, axis=1)]
        if not len(hyp):
            break
        counts = (np.abs(pts[free] @ hyp[:, :2].T - hyp[:, 2]) < tol).sum(axis=0)
        best = int(np.argmax(counts))
        if counts[best] < cfg.min_line_plants:
            break
        inl = np.abs(pts[free] @ hyp[best, :2] - hyp[best, 2]) < tol
        line, _ = tls_fit(pts[free[inl]])
        inl = np.abs(pts[free] @ line[:2] - line[2]) < tol  # inliers of the refined model
        if inl.sum() < cfg.min_line_plants:
            break
        labels[free[inl]] = n_lines
        n_lines += 1
        free = free[~inl]
    return _finish(pts, labels, n_lines, cfg, scale, previous, point_keys)


def hough_lines(points: np.ndarray, config: LineFitConfig | None = None, previous: LineFitState | None = None,
                point_keys: np.ndarray | None = None, theta_step_deg: float = 0.25,
                max_peaks: int = 2000) -> LineFitResult:
    """Hough transform of the plant set (rho step = the line tolerance)."""
    cfg = config or LineFitConfig()
    pts = as_points2d(points)
    scale = call_scale(pts, cfg, None, np.random.default_rng(cfg.seed))
    tol = scale.tolerance
    centre = pts.mean(axis=0)
    q = pts - centre
    r_max = float(np.max(np.linalg.norm(q, axis=1))) + tol
    found = cv2.HoughLinesPointSet(q.reshape(-1, 1, 2).astype(np.float32), max_peaks, cfg.min_line_plants,
                                   -r_max, r_max, tol, 0.0, np.pi, np.radians(theta_step_deg))
    labels = np.full(len(pts), -1, dtype=np.int64)
    if found is None:
        return _finish(pts, labels, 0, cfg, scale, previous, point_keys)
    found = found.reshape(-1, 3)
    n_lines = 0
    taken: list[tuple[float, float]] = []
    for _, rho, theta in found[np.argsort(-found[:, 0], kind="stable")]:
        if any(abs(rho - r) < 2 * tol and abs(theta - t) < np.radians(2.0) for r, t in taken):
            continue
        taken.append((float(rho), float(theta)))
        n = np.array([np.cos(theta), np.sin(theta)])
        inl = (labels < 0) & (np.abs(q @ n - rho) < tol)
        if inl.sum() >= cfg.min_line_plants:
            labels[inl] = n_lines
            n_lines += 1
    return _finish(pts, labels, n_lines, cfg, scale, previous, point_keys)
