"""Farm profile: the dataclass configuration of a synthetic row-crop farm, loaded from YAML.

A profile (`config/farms/<name>.yaml`) describes the crops (plant size, spacing, colours, fruit,
posts), the sections (one crop each: number of planting lines, line length, lane spacing), the
ground (slope, undulation, strips), the sun, the robot's drive (lanes, speed, camera mount,
vibration) and the camera stream (resolution, rate, duration). Defaults model the paper's berry farm
(lane spacing ~3 m, bushes 0.7-1.2 m apart). Unknown keys are errors, so typos do not pass silently.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

import yaml

Range = tuple[float, float]


def _check_ranges(obj: object) -> None:
    """Every (lo, hi) range field of a profile dataclass must have 0 <= lo <= hi."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.type == "Range" and not (0 <= value[0] <= value[1]):
            raise ValueError(
                f"{type(obj).__name__}.{f.name} = {list(value)}: expected [lo, hi] with 0 <= lo <= hi"
            )


@dataclass(frozen=True)
class FruitProfile:
    count: Range = (15.0, 40.0)  # fruit (or bunches) per plant
    radius: Range = (0.012, 0.02)  # m, one berry
    color: tuple[float, float, float] = (0.18, 0.2, 0.42)  # linear RGB
    color_jitter: float = 0.05
    zone: Range = (0.25, 0.95)  # fraction of plant height where fruit hangs
    bunch: int = 1  # berries per bunch (grapes: ~12)
    bunch_length: float = 0.05  # m, length of a hanging bunch


@dataclass(frozen=True)
class CropProfile:
    spacing: Range = (0.7, 1.2)  # m between neighbouring plants along the line
    missing: float = 0.06  # probability that a planting slot is empty
    height: Range = (1.0, 1.5)  # m, top of canopy above ground
    width: Range = (0.7, 1.1)  # m, canopy extent along the line
    depth: Range = (0.6, 0.9)  # m, canopy extent across the line
    min_gap: float = 0.1  # m kept free between neighbouring canopies along the line (< 0: may overlap)
    canopy_base: float = 0.0  # m, canopy starts this high (vines: trunk below)
    lobes: Range = (5.0, 9.0)  # ellipsoid lobes per canopy
    lobe_subdivisions: int = 2  # icosphere subdivisions per lobe (2: 320 faces, 1: 80 for huge farms)
    roughness: float = 0.22  # relative radial displacement of the lobe surfaces
    leaf_clusters: Range = (20.0, 40.0)  # small bumpy leaf clusters on the canopy surface per plant
    leaf_cluster_radius: Range = (0.05, 0.12)  # m
    trunk_radius: float = 0.0  # m, 0 = no visible trunk
    leaf_color: tuple[float, float, float] = (0.13, 0.28, 0.07)
    color_jitter: float = 0.04
    fruit: FruitProfile = field(default_factory=FruitProfile)
    soil_strip: float = 1.0  # m, bare soil band under the planting line
    post_height: float = 1.6
    post_radius: float = 0.05
    post_every: float = 0.0  # m between intermediate trellis posts (0 = only at line ends)

    def __post_init__(self) -> None:
        _check_ranges(self)
        _check_ranges(self.fruit)
        if self.spacing[0] <= 0:
            raise ValueError(f"CropProfile.spacing = {list(self.spacing)}: plant spacing must be > 0 m")


@dataclass(frozen=True)
class SectionProfile:
    crop: str = "blueberry"
    lines: int = 5
    line_length: float = 18.0
    lane_spacing: float = 3.0  # m between neighbouring planting lines


@dataclass(frozen=True)
class GroundProfile:
    slope: tuple[float, float] = (0.0, 0.0)  # dz/dx, dz/dy
    undulation: float = 0.04  # m amplitude of gentle ground waves
    undulation_wavelength: float = 12.0  # m
    path_width: float = 0.9  # m, bare track along lane centres and headlands
    margin: float = 12.0  # m of modelled grass around the farm (beyond: coarse ground to horizon)
    horizon: float = 250.0  # m, ground extent
    raster_resolution: float = 0.05  # m, ground class / shadow raster cell
    mesh_resolution: float = 0.5  # m, ground mesh cell inside farm + margin


@dataclass(frozen=True)
class TrajectoryProfile:
    lanes: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (0, 3))  # (section, row) driven in order
    speed: float = 1.0  # m/s along rows
    turn_speed: float = 0.6  # m/s in U-turns
    accel: float = 0.4  # m/s^2 longitudinal
    start_before: float = 2.5  # m before the line ends where the drive starts
    turn_overshoot: float = 1.0  # m beyond the line ends where U-turns start
    camera_height: float = 0.7
    camera_pitch_deg: float = 10.0
    vibration_deg: float = 0.25  # rms roll/pitch vibration
    vibration_z: float = 0.003  # m rms vertical bounce
    lateral_wander: float = 0.05  # m rms slow lateral deviation from the lane centre
    path_smoothing: float = 0.5  # m, Gaussian smoothing of the planned path (rounds the U-turns)


@dataclass(frozen=True)
class CameraProfile:
    resolution: str = "vga"  # vga | hd720 | hd1080 (ZED 2i) or "WxH" (then hfov_deg is needed)
    hfov_deg: float = 0.0  # horizontal field of view of a "WxH" camera (0: the ZED 2i's calibration)
    baseline: float = 0.12  # m between the left and right optical centres (ZED 2i: 0.12)
    exposure_variation: float = 0.0  # rms of slow auto-exposure changes, in stops (log2 of the gain)
    exposure_period: float = 3.0  # s, typical period of those changes
    motion_blur: float = 0.0  # s of exposure time smeared by the camera motion (0 = none)
    fps: float = 15.0
    duration: float = 30.0  # s of drive rendered into the bag
    noise: float = 1.5  # sensor noise std, 8-bit levels
    jpeg_quality: int = 85
    start_time: float = 1_700_000_000.0  # s, stamp of the first frame


@dataclass(frozen=True)
class ImuProfile:
    """The ZED 2i's IMU (sim/imu.py: where the figures come from)."""

    enabled: bool = True  # write /zed/zed_node/imu/data
    rate: float = 200.0  # Hz (the ZED 2i publishes up to 400)
    accel_noise_density: float = 1.47e-3  # m/s^2/sqrt(Hz) (150 ug/sqrt(Hz))
    gyro_noise_density: float = 2.44e-4  # rad/s/sqrt(Hz) (0.014 deg/s/sqrt(Hz))
    accel_bias: float = 0.02  # m/s^2 rms per axis, constant per bag
    gyro_bias: float = 1.75e-3  # rad/s rms per axis (0.1 deg/s), constant per bag

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate <= 2000.0:
            raise ValueError(f"ImuProfile.rate = {self.rate}: expected 10 ... 2000 Hz")
        if min(self.accel_noise_density, self.gyro_noise_density, self.accel_bias, self.gyro_bias) < 0:
            raise ValueError("ImuProfile: noise densities and biases must be >= 0")


@dataclass(frozen=True)
class SunProfile:
    azimuth_deg: float = 140.0  # from +x towards +y
    elevation_deg: float = 40.0
    ambient: float = 0.35
    strength: float = 0.9


@dataclass(frozen=True)
class FarmProfile:
    name: str = "demo"
    seed: int = 7
    crops: dict[str, CropProfile] = field(default_factory=lambda: {"blueberry": CropProfile()})
    sections: tuple[SectionProfile, ...] = (SectionProfile(),)
    headland_width: float = 7.0
    section_gap: float = 6.0  # m between the last line of a section and the first of the next
    curvature_amplitude: float = 0.0  # m lateral offset of all lines (gentle curvature)
    curvature_wavelength: float = 80.0
    treeline_distance: float = 10.0  # m outside the farm where a windbreak of trees stands (0 = none)
    ground: GroundProfile = field(default_factory=GroundProfile)
    sun: SunProfile = field(default_factory=SunProfile)
    trajectory: TrajectoryProfile = field(default_factory=TrajectoryProfile)
    camera: CameraProfile = field(default_factory=CameraProfile)
    imu: ImuProfile = field(default_factory=ImuProfile)

    def __post_init__(self) -> None:
        for i, s in enumerate(self.sections):
            if s.crop not in self.crops:
                raise ValueError(
                    f"profile {self.name!r}: section {i} crop {s.crop!r} not in crops {sorted(self.crops)}"
                )
            if s.lines < 2:
                raise ValueError(f"profile {self.name!r}: section {i} needs >= 2 lines, got {s.lines}")
        for sec, row in self.trajectory.lanes:
            if not (0 <= sec < len(self.sections)) or not (0 <= row < self.sections[sec].lines - 1):
                raise ValueError(f"profile {self.name!r}: trajectory lane ({sec}, {row}) does not exist")


def _build(cls: type, data: Any, where: str) -> Any:
    """Build dataclass `cls` from a YAML mapping, recursively, rejecting unknown keys."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; expected some of {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        kwargs[key] = _convert(hints[key], value, f"{where}.{key}")
    return cls(**kwargs)


def _convert(hint: Any, value: Any, where: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where)
    origin = getattr(hint, "__origin__", None)
    args = getattr(hint, "__args__", ())
    if origin is dict:
        return {k: _convert(args[1], v, f"{where}.{k}") for k, v in (value or {}).items()}
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{where}: expected {len(args)} values, got {value!r}")
        return tuple(
            _convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if hint in (float, int, str, bool):
        try:
            return hint(value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}") from exc
    return value


def load_profile(path: str | Path) -> FarmProfile:
    """Load a farm profile YAML file (see config/farms/demo.yaml)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"farm profile {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    return profile_from_dict(data, str(path))


def profile_from_dict(data: dict, where: str = "profile") -> FarmProfile:
    return _build(FarmProfile, data, where)


def profile_to_dict(profile: FarmProfile) -> dict:
    """Plain-dict form (JSON/YAML serialisable) of a profile."""
    return dataclasses.asdict(profile)
