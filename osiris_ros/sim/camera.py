"""ZED 2i stereo camera model for the simulator (rectified pinhole pair).

The intrinsics are the ZED factory values of the real ZED 2 in the TerraSentia dataset
(`test/data/terrasentia_zed2_calib/sensor_parameters.txt`, 1280x720 rectified SVO images:
fx = fy = 527.21, cx = 627.53, cy = 341.21) scaled to the requested resolution; the baseline is the
ZED 2i's 0.12 m. Rectified images carry no distortion, so CameraInfo D is all zeros and the right
camera's projection has P[0, 3] = -fx * baseline (ROS convention).

Mounting (COMMON conventions): the left optical frame (x right, y down, z forward) sits
`height` metres above base_link, pitched down by `pitch_deg`, with no lateral offset; the right
optical frame is `baseline` metres along the left optical x axis.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

#: ZED factory rectified intrinsics at HD720 (fx, fy, cx, cy), from the TerraSentia calibration file.
HD720_INTRINSICS = (527.20909706, 527.20909706, 627.52751277, 341.21312068)
ZED2I_BASELINE_M = 0.12
RESOLUTIONS: dict[str, tuple[int, int]] = {"vga": (672, 376), "hd720": (1280, 720), "hd1080": (1920, 1080)}
LEFT_FRAME = "zed_left_camera_optical_frame"
RIGHT_FRAME = "zed_right_camera_optical_frame"


def read_hd720_intrinsics(path: str | Path) -> tuple[float, float, float, float]:
    """Read the 1280x720 `intrinsics: [fx, fy, cx, cy]` line of a TerraSentia sensor_parameters.txt."""
    text = Path(path).read_text()
    for line in text.splitlines():
        if "intrinsics" in line and "1280x720" in line:
            nums = re.findall(r"[-+]?\d+\.\d+(?:[eE][-+]?\d+)?", line.split("#")[0])
            if len(nums) == 4:
                fx, fy, cx, cy = (float(n) for n in nums)
                return fx, fy, cx, cy
    raise ValueError(f"{path}: no 'intrinsics: [fx, fy, cx, cy] ... 1280x720' line found")


@dataclass(frozen=True)
class StereoCamera:
    """Rectified stereo pair: shared intrinsics, right camera `baseline` m along +x of the left."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float = ZED2I_BASELINE_M

    @classmethod
    def zed2i(
        cls, resolution: str = "vga", intrinsics_hd720: tuple[float, float, float, float] = HD720_INTRINSICS
    ) -> StereoCamera:
        """ZED 2i at a named resolution (vga, hd720, hd1080), scaled from the HD720 calibration.

        The image is scaled by s = width / 1280 (square pixels stay square) and cropped symmetrically
        to the target height; centres keep the pixel-centre convention c' = (c + 0.5) * s - 0.5 - crop.
        """
        if resolution not in RESOLUTIONS:
            raise ValueError(f"camera resolution {resolution!r}: expected one of {sorted(RESOLUTIONS)}")
        w, h = RESOLUTIONS[resolution]
        fx, fy, cx, cy = intrinsics_hd720
        s = w / 1280.0
        crop = (720.0 * s - h) / 2.0
        return cls(w, h, fx * s, fy * s, (cx + 0.5) * s - 0.5, (cy + 0.5) * s - 0.5 - crop)

    @classmethod
    def pinhole(cls, width: int, height: int, hfov_deg: float, baseline: float) -> StereoCamera:
        """A rectified pair of any size: square pixels, centred principal point, given horizontal FOV."""
        if width <= 0 or height <= 0 or not 0 < hfov_deg < 180 or baseline <= 0:
            raise ValueError(
                f"pinhole stereo camera {width}x{height}, hfov {hfov_deg} deg, baseline {baseline} m: "
                "expected a positive size, 0 < hfov < 180 and a positive baseline"
            )
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0, float(baseline))

    @classmethod
    def from_profile(
        cls, resolution: str, hfov_deg: float = 0.0, baseline: float = ZED2I_BASELINE_M
    ) -> StereoCamera:
        """The camera of a farm profile: a named ZED 2i resolution or "WxH" with `hfov_deg`, any baseline."""
        m = re.fullmatch(r"(\d+)x(\d+)", resolution)
        if m is None:
            cam = cls.zed2i(resolution)
            if hfov_deg > 0:
                cam = cls.pinhole(cam.width, cam.height, hfov_deg, baseline)
            return replace(cam, baseline=float(baseline))
        if hfov_deg <= 0:
            raise ValueError(f"camera resolution {resolution!r} needs camera.hfov_deg > 0")
        return cls.pinhole(int(m.group(1)), int(m.group(2)), hfov_deg, baseline)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def P(self, right: bool = False) -> np.ndarray:
        """3x4 projection of the rectified left (or right: P[0,3] = -fx * baseline) camera."""
        p = np.zeros((3, 4))
        p[:, :3] = self.K
        if right:
            p[0, 3] = -self.fx * self.baseline
        return p

    def to_dict(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "baseline": self.baseline,
        }

    @classmethod
    def from_dict(cls, d: dict) -> StereoCamera:
        return cls(
            int(d["width"]),
            int(d["height"]),
            float(d["fx"]),
            float(d["fy"]),
            float(d["cx"]),
            float(d["cy"]),
            float(d.get("baseline", ZED2I_BASELINE_M)),
        )


def pixel_rays(width: int, height: int, K: np.ndarray) -> np.ndarray:
    """(H*W, 3) float32 ray directions in the optical frame with z = 1 (so ray t = z-depth)."""
    K = np.asarray(K, dtype=np.float64)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3).astype(np.float32)


def T_base_camera(height: float, pitch_deg: float) -> np.ndarray:
    """4x4 pose of the left optical frame in base_link: `height` m up, pitched down by `pitch_deg`."""
    r0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical axes in base_link
    p = np.deg2rad(pitch_deg)
    ry = np.array([[np.cos(p), 0.0, np.sin(p)], [0.0, 1.0, 0.0], [-np.sin(p), 0.0, np.cos(p)]])
    t = np.eye(4)
    t[:3, :3] = ry @ r0
    t[2, 3] = height
    return t


def T_left_right(baseline: float = ZED2I_BASELINE_M) -> np.ndarray:
    """4x4 pose of the right optical frame in the left optical frame."""
    t = np.eye(4)
    t[0, 3] = baseline
    return t


def exposure_gains(times: np.ndarray, rms_stops: float, period: float, seed: int) -> np.ndarray:
    """Per-frame auto-exposure gains: 2**(slow random sinusoids of `rms_stops` rms, ~`period` s)."""
    times = np.asarray(times, float)
    if rms_stops <= 0:
        return np.ones(len(times))
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.5, 2.0, 5) / max(period, 1e-3)
    ph = rng.uniform(0, 2 * np.pi, 5)
    a = rng.uniform(0.5, 1.0, 5)
    stops = (a[None, :] * np.sin(2 * np.pi * f[None, :] * times[:, None] + ph[None, :])).sum(axis=1)
    return np.power(2.0, stops * rms_stops / np.sqrt(0.5 * (a**2).sum()))


def blur_motion(T_now: np.ndarray, T_next: np.ndarray, fraction: float) -> np.ndarray:
    """Pose, in the current camera frame, `fraction` of the way to the next frame's camera pose
    (screw interpolation of the relative motion): the half-exposure motion for motion blur."""
    from scipy.spatial.transform import Rotation

    D = np.linalg.inv(T_now) @ T_next
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(fraction * Rotation.from_matrix(D[:3, :3]).as_rotvec()).as_matrix()
    out[:3, 3] = fraction * D[:3, 3]
    return out
