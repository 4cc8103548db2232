"""Layer 2 of the mapping stage in one object: ESDF -> GVD -> sparse path graph, timed.

``PlacesPipeline.update(window)`` runs :func:`~osiris_ros.mapping.esdf.compute_esdf`,
:func:`~osiris_ros.mapping.gvd.extract_gvd` and :meth:`~osiris_ros.mapping.path_graph.PathGraph.update`
on the TSDF's active window (paper III-B) and returns what changed in the path graph; ``timings``
holds the three steps' wall times of that call, ``esdf`` / ``gvd`` the last fields (for links and
debugging).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from osiris_ros.mapping.esdf import Esdf, EsdfConfig, OccupancyWindow, compute_esdf
from osiris_ros.mapping.gvd import Gvd, extract_gvd
from osiris_ros.mapping.path_graph import PathGraph, PathGraphConfig, PathGraphUpdate
from osiris_ros.settings import setting


@dataclass(frozen=True)
class PlacesConfig:
    """The steps' configurations (ROS parameters ``esdf.*``, ``paths.*``, ``paths.gvd.*``)."""

    esdf: EsdfConfig = setting(default_factory=EsdfConfig, description="ESDF height band and ground")
    paths: PathGraphConfig = setting(default_factory=PathGraphConfig, description="GVD and sparse path graph")


@dataclass(frozen=True)
class PlacesTimings:
    """Wall time [ms] of each step of the last update, and their process CPU time [ms] (``*_cpu_ms``:
    what the step costs, insensitive to other processes waiting for the same cores)."""

    esdf_ms: float = 0.0
    gvd_ms: float = 0.0
    sparsify_ms: float = 0.0
    esdf_cpu_ms: float = 0.0
    gvd_cpu_ms: float = 0.0
    sparsify_cpu_ms: float = 0.0

    @property
    def cpu_ms(self) -> float:
        return self.esdf_cpu_ms + self.gvd_cpu_ms + self.sparsify_cpu_ms

    @property
    def total_ms(self) -> float:
        return self.esdf_ms + self.gvd_ms + self.sparsify_ms


class PlacesPipeline:
    """Keeps the path graph (stable place ids) across keyframes."""

    def __init__(self, config: PlacesConfig | None = None) -> None:
        self.config = config or PlacesConfig()
        self.graph = PathGraph(self.config.paths)
        self.timings = PlacesTimings()
        self.esdf: Esdf | None = None
        self.gvd: Gvd | None = None

    def update(self, window: OccupancyWindow) -> PathGraphUpdate:
        t0, c0 = time.perf_counter(), time.process_time()
        self.esdf = compute_esdf(window, self.config.esdf)
        t1, c1 = time.perf_counter(), time.process_time()
        self.gvd = extract_gvd(self.esdf, self.config.paths.gvd)
        t2, c2 = time.perf_counter(), time.process_time()
        update = self.graph.update(self.gvd, self.esdf)
        t3, c3 = time.perf_counter(), time.process_time()
        steps = (t1 - t0, t2 - t1, t3 - t2, c1 - c0, c2 - c1, c3 - c2)
        self.timings = PlacesTimings(*(1e3 * d for d in steps))
        return update
