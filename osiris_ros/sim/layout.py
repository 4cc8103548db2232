"""Farm layout (farm frame: lines along +x, sections side by side along +y) and the ground surface.

Sections of one crop each hold `lines` planting lines `lane_spacing` apart, separated by a
`section_gap` road; every line gets plants at random spacing with missing slots, canopies capped to
keep `min_gap` to their neighbours, and posts at both ends (plus optional trellis posts). All lines
share a gentle lateral curvature. The ground is a slope plus gentle undulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from osiris_ros.sim.plants import PlantSpec
from osiris_ros.sim.profile import CropProfile, FarmProfile


@dataclass
class Ground:
    """Ground height z = slope . (x, y) + undulation (two products of sinusoids), farm frame."""

    slope: tuple[float, float]
    amplitude: float
    wavelength: float
    phases: np.ndarray  # (4,)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        k = 2 * np.pi / self.wavelength
        p = self.phases
        und = np.sin(k * x + p[0]) * np.sin(0.7 * k * y + p[1]) + 0.5 * np.sin(
            0.37 * k * x + 1.3 * k * y + p[2]
        )
        return self.slope[0] * x + self.slope[1] * y + self.amplitude * und / 1.5

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = 2 * np.pi / self.wavelength
        p = self.phases
        a = self.amplitude / 1.5
        c = np.cos(0.37 * k * x + 1.3 * k * y + p[2])
        gx = self.slope[0] + a * (k * np.cos(k * x + p[0]) * np.sin(0.7 * k * y + p[1]) + 0.5 * 0.37 * k * c)
        gy = self.slope[1] + a * (
            0.7 * k * np.sin(k * x + p[0]) * np.cos(0.7 * k * y + p[1]) + 0.5 * 1.3 * k * c
        )
        return gx, gy


@dataclass
class Layout:
    """Farm-frame layout: lines (with plants), rows, sections, lanes, posts."""

    lines: list[dict] = field(default_factory=list)  # id, section, crop, y, x0, x1
    plants: list[PlantSpec] = field(default_factory=list)
    posts: list[dict] = field(default_factory=list)  # id, line, xy
    x_min: float = 0.0
    x_max: float = 0.0
    y_min: float = 0.0
    y_max: float = 0.0


def lateral_offset(profile: FarmProfile, x: np.ndarray) -> np.ndarray:
    """Common lateral offset of all lines at farm x (gentle curvature)."""
    if profile.curvature_amplitude == 0.0:
        return np.zeros_like(np.asarray(x, dtype=np.float64))
    return profile.curvature_amplitude * np.sin(2 * np.pi * np.asarray(x) / profile.curvature_wavelength)


def _limit_canopies(plants: list[PlantSpec], crop: CropProfile) -> None:
    """Cap each canopy so neighbouring canopies along a line keep `crop.min_gap` free between them.

    The lobes' surface displacement reaches up to (1 + roughness) of the nominal half-width, and
    leaf clusters protrude by up to their radius.
    """
    if crop.min_gap < 0 or len(plants) < 2:
        return
    x = np.array([p.base[0] for p in plants])
    gaps = np.diff(x)
    nearest = np.minimum(np.r_[np.inf, gaps], np.r_[gaps, np.inf])
    protrude = 2 * crop.leaf_cluster_radius[1] if crop.leaf_clusters[1] > 0 else 0.0
    for p, d in zip(plants, nearest, strict=True):
        p.max_width = max((d - crop.min_gap - protrude) / (1.0 + crop.roughness), 0.2)


def make_layout(profile: FarmProfile, ground: Ground, rng: np.random.Generator) -> Layout:
    lay = Layout()
    y = 0.0
    for s_id, sec in enumerate(profile.sections):
        crop = profile.crops[sec.crop]
        for i in range(sec.lines):
            ly = y + i * sec.lane_spacing
            lid = len(lay.lines)
            lay.lines.append(
                {
                    "id": lid,
                    "section": s_id,
                    "crop": sec.crop,
                    "y": ly,
                    "x0": 0.0,
                    "x1": sec.line_length,
                    "spacing": sec.lane_spacing,
                }
            )
            x = rng.uniform(0.3, 0.6)
            while x < sec.line_length - 0.3:
                if rng.random() >= crop.missing:
                    py = ly + float(lateral_offset(profile, x)) + rng.normal(0, 0.03)
                    px = x + rng.normal(0, 0.02)
                    lay.plants.append(
                        PlantSpec(
                            len(lay.plants),
                            lid,
                            s_id,
                            sec.crop,
                            np.array([px, py, float(ground.height(px, py))]),
                        )
                    )
                x += rng.uniform(*crop.spacing)
            _limit_canopies([p for p in lay.plants if p.line == lid], crop)
            post_x = [-0.4, sec.line_length + 0.4]
            if crop.post_every > 0:
                post_x += list(np.arange(crop.post_every, sec.line_length - 0.5, crop.post_every))
            for px in post_x:
                py = ly + float(lateral_offset(profile, px))
                lay.posts.append({"id": len(lay.posts), "line": lid, "xy": np.array([px, py])})
        y += (sec.lines - 1) * sec.lane_spacing + profile.section_gap
    ymax_line = y - profile.section_gap
    amp = abs(profile.curvature_amplitude)
    lay.x_min = -profile.headland_width
    lay.x_max = max(s.line_length for s in profile.sections) + profile.headland_width
    lay.y_min = -profile.sections[0].lane_spacing - amp
    lay.y_max = ymax_line + profile.sections[-1].lane_spacing + amp
    return lay
