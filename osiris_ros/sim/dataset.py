"""A synthetic farm run on disk: farm model + ground truth + ZED 2i bag, generated on demand.

Output directory layout (`make_farm_bag(..., out=OUT)`):
  OUT/bag/                rosbag2 directory (metadata.yaml + .mcap or .db3), topics in bag_writer.py
  OUT/ground_truth.json   osiris_ground_truth/1 document (README, "Ground truth format"), odom frame
  OUT/farm/               farm model (farm.json, farm.npz, trajectory.npz), reload with farm.load_farm
  OUT/manifest.json       the generation arguments + figures; written last, so its presence with the same
                          arguments means the run is complete and is not generated again
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from osiris_ros.odometry.world import R_BASE_OPTICAL
from osiris_ros.sim.bag_writer import ZedBagWriter
from osiris_ros.sim.camera import StereoCamera, blur_motion, exposure_gains
from osiris_ros.sim.farm import generate_farm, save_farm
from osiris_ros.sim.imu import STANDARD_GRAVITY, T_CAMERA_IMU, simulate_imu
from osiris_ros.sim.profile import load_profile
from osiris_ros.sim.renderer import StereoRenderer

#: 5: the IMU (/zed/zed_node/imu/data) and the ZED wrapper's tf tree (zed_left_camera_frame, zed_imu_link)
GENERATOR_VERSION = 5


@dataclass(frozen=True)
class FarmRun:
    """Paths of a generated run."""

    root: Path
    bag: Path
    ground_truth: Path
    farm_dir: Path
    manifest: dict

    @classmethod
    def at(cls, root: str | Path) -> FarmRun:
        root = Path(root)
        manifest = json.loads((root / "manifest.json").read_text())
        return cls(root, root / "bag", root / "ground_truth.json", root / "farm", manifest)


def _T_optical_camera() -> np.ndarray:  # noqa: N802
    """zed_left_camera_frame in the left optical frame (the inverse of the optical axes' rotation)."""
    T = np.eye(4)
    T[:3, :3] = R_BASE_OPTICAL.T
    return T


def _dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


class ExistingRunError(ValueError):
    """OUT already holds a run of another farm profile; it is not overwritten without ``force``."""


def make_farm_bag(
    profile_path: str | Path,
    out: str | Path,
    seed: int | None = None,
    compressed: bool = True,
    storage: str = "mcap",
    resolution: str | None = None,
    duration: float | None = None,
    force: bool = False,
    log=print,
) -> FarmRun:
    """Generate (or reuse, if OUT holds a complete run for the same arguments) a synthetic farm run.

    A run of the same profile made with other arguments is regenerated; a run of another profile is not
    replaced unless ``force`` (:class:`ExistingRunError`): a wrong ``--out`` must not wipe a dataset."""
    profile_path = Path(profile_path)
    profile = load_profile(profile_path)
    seed = profile.seed if seed is None else int(seed)
    resolution = resolution or profile.camera.resolution
    duration = profile.camera.duration if duration is None else float(duration)
    args = {
        "profile_sha1": hashlib.sha1(profile_path.read_bytes()).hexdigest(),
        "profile": profile.name,
        "seed": seed,
        "compressed": bool(compressed),
        "storage": storage,
        "resolution": resolution,
        "duration": duration,
        "generator_version": GENERATOR_VERSION,
    }
    out = Path(out)
    manifest_path = out / "manifest.json"
    if not force and manifest_path.is_file():
        old = json.loads(manifest_path.read_text()).get("args", {})
        if old == args and (out / "bag" / "metadata.yaml").is_file():
            log(f"{out}: complete run for these arguments exists, not regenerating")
            return FarmRun.at(out)
        if old.get("profile") not in (None, profile.name):
            raise ExistingRunError(
                f"{out} holds a run of the farm profile {old['profile']!r} (seed {old.get('seed')}), not "
                f"{profile.name!r}: choose another output directory, or pass --force to replace it")
        changed = sorted(k for k in args if old.get(k) != args[k])
        log(f"{out}: regenerating, the arguments changed ({', '.join(changed)})")
    for stale in (manifest_path, out / "ground_truth.json"):
        stale.unlink(missing_ok=True)
    for stale in (out / "bag", out / "farm"):
        if stale.exists():
            shutil.rmtree(stale)
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.monotonic()
    profile = replace(profile, camera=replace(profile.camera, resolution=resolution, duration=duration))
    cp = profile.camera
    camera = StereoCamera.from_profile(resolution, cp.hfov_deg, cp.baseline)
    farm, traj = generate_farm(profile, seed, camera)
    t_farm = time.monotonic() - t0
    save_farm(farm, out / "farm", traj)
    (out / "ground_truth.json").write_text(json.dumps(farm.ground_truth))
    wanted = int(round(duration * profile.camera.fps))
    n_frames = min(len(traj.times), wanted)
    if wanted > n_frames:
        log(f"the profile's drive lasts {traj.times[-1]:.1f} s < requested {duration} s: {n_frames} frames")
    renderer = StereoRenderer(farm, camera, noise=profile.camera.noise, seed=seed)
    v_body, w_body = traj.velocities()
    T_base_cam = farm.T_base_camera
    gains = exposure_gains(traj.times, cp.exposure_variation, cp.exposure_period, seed)
    t_start_ns = int(round(profile.camera.start_time * 1e9))
    imu = None
    if profile.imu.enabled:
        T_base_imu = T_base_cam @ _T_optical_camera() @ T_CAMERA_IMU
        gravity = farm.T_odom_farm[:3, :3] @ [0.0, 0.0, -STANDARD_GRAVITY]  # odom is the first base pose
        imu = simulate_imu(traj.times[:n_frames], traj.T[:n_frames] @ T_base_imu, gravity, profile.imu, seed)
    imu_next = 0
    with ZedBagWriter(
        out / "bag",
        camera,
        T_base_cam,
        storage=storage,
        compressed=compressed,
        jpeg_quality=profile.camera.jpeg_quality,
        T_camera_imu=T_CAMERA_IMU if imu is not None else None,
    ) as bag:
        bag.write_static_tf(t_start_ns)
        for k in range(n_frames):
            stamp = t_start_ns + int(round(traj.times[k] * 1e9))
            while imu is not None and imu_next < len(imu.times) and imu.times[imu_next] <= traj.times[k]:
                i = imu_next  # IMU samples up to this frame first: the bag stays in stamp order
                bag.write_imu(t_start_ns + int(round(imu.times[i] * 1e9)), imu.accel[i], imu.gyro[i],
                              imu.accel_sigma, imu.gyro_sigma)
                imu_next += 1
            nxt = min(k + 1, len(traj.times) - 1)
            motion = None
            if cp.motion_blur > 0 and nxt > k:  # half the exposure time, as a fraction of the frame step
                frac = 0.5 * cp.motion_blur / (traj.times[nxt] - traj.times[k])
                motion = blur_motion(traj.T[k] @ T_base_cam, traj.T[nxt] @ T_base_cam, frac)
            frame = renderer.render(traj.T[k] @ T_base_cam, motion, gains[k])
            bag.write_frame(stamp, frame.left, frame.right, traj.T[k], v_body[k], w_body[k])
            if k % 50 == 0:
                log(f"frame {k}/{n_frames}  {time.monotonic() - t0:.1f} s")
    elapsed = time.monotonic() - t0
    manifest = {
        "args": args,
        "frames": n_frames,
        "fps": profile.camera.fps,
        "camera": camera.to_dict(),
        "plants": len(farm.ground_truth["plants"]),
        "faces": int(len(farm.faces)),
        "farm_seconds": round(t_farm, 2),
        "total_seconds": round(elapsed, 2),
        "bag_bytes": _dir_size(out / "bag"),
        "counts": bag.counts,
        "imu": None if imu is None else {"rate": profile.imu.rate, "accel_sigma": imu.accel_sigma,
                                         "gyro_sigma": imu.gyro_sigma},
    }
    manifest_path.write_text(json.dumps(manifest, indent=1))
    log(f"{out}: {n_frames} frames, {manifest['bag_bytes'] / 1e6:.1f} MB bag, {elapsed:.1f} s")
    return FarmRun.at(out)
