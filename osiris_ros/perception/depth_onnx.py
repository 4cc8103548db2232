"""The ``onnx`` depth backend: a monocular depth network in onnxruntime, metric by its output kind or
by a per-keyframe fit to sparse stereo matches.

**Contract for a depth model** (ours, ``models/depth_pydnet.onnx``, and a user's own):

* one input, float32 NCHW ``[1, 3, H, W]``, RGB in [0, 1] (``normalize`` mean/std applied after, as
  for ImageNet-trained encoders); a fixed H, W in the graph is the size the keyframe is resized to,
  dynamic ones take ``input_size`` (the card or the node parameter) or the keyframe size rounded to 32;
* its first output, float32 ``[1, 1, h, w]``, ``[1, h, w]`` or ``[h, w]``, any h, w (bilinearly
  resized to the keyframe);
* what that output means, ``output``:
  ``depth`` (metric z-depth, m), ``inverse_depth`` (1/m), ``disparity_share`` (stereo disparity as a
  share of the image width, as a Monodepth-style network trained on the same camera gives it:
  z = fx B / (s W)), or ``relative_inverse_depth`` (affine-invariant: MiDaS, Depth Anything, ...).
* ``fit``: ``scale_shift`` fits disparity = a * o + b per keyframe, ``scale`` fits disparity = a * o
  (``o`` the model's output converted to disparity, or the raw output for relative models), both by
  iteratively trimmed least squares on sparse stereo matches of the keyframe (:func:`row_matches`:
  Shi-Tomasi corners of the left image tracked into the right one by pyramidal Lucas-Kanade, kept
  on their row, within the disparity range and when tracked back to where they started), ``none``
  uses the output as it is.
  ``relative_inverse_depth`` needs ``scale_shift``; ``auto`` picks it for relative models and
  ``none`` otherwise. A keyframe with too few matches reuses the last fit (or is unknown if none yet).

These settings come from, in order: node parameters, the model card ``<model>.json`` beside the file
(``sha256`` there is checked at load: a mismatch is a start-up error), the ONNX metadata properties
(``osiris_output``, ``osiris_fit``, ``osiris_input_size`` ``"W,H"``), the defaults.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from osiris_ros.odometry.features import to_gray
from osiris_ros.odometry.flow import track_lk
from osiris_ros.odometry.stereo import StereoCamera
from osiris_ros.perception.onnx_model import OnnxModel
from osiris_ros.settings import setting

OUTPUTS = ("depth", "inverse_depth", "disparity_share", "relative_inverse_depth")
FITS = ("auto", "none", "scale", "scale_shift")


@dataclass(frozen=True)
class OnnxDepthConfig:
    """See the module docstring. ``""``/``0`` fields are taken from the card / metadata / defaults."""

    model: str = setting("", "ONNX depth model file (depth_node: empty = models/depth_pydnet.onnx)")
    output: str = setting("", "what the model outputs (empty: its card or metadata)",
                          choices=("", *OUTPUTS))
    fit: str = setting("", "per-keyframe fit to sparse stereo matches (empty: its card or metadata)",
                       choices=("", *FITS))
    input_size: tuple[int, ...] = setting((0, 0), "px (W, H) of a dynamic-size model (0, 0: card/metadata)",
                                          lo=0)
    normalize_mean: tuple[float, ...] = setting((), "RGB mean subtracted after /255 (empty: card or none)")
    normalize_std: tuple[float, ...] = setting((), "RGB std divided by after the mean (empty: card or none)")
    threads: int = setting(1, "onnxruntime intra-op threads", lo=1)
    min_depth: float = setting(0.5, "m; nearer depth is unknown", lo=0, lo_open=True)
    max_depth: float = setting(10.0, "m; farther depth is unknown", lo=0, lo_open=True)
    min_matches: int = setting(20, "stereo matches a keyframe needs for its own fit", lo=3)
    fit_corners: int = setting(400, "corners of the left image tracked into the right one for the fit",
                               lo=3)


class OnnxDepth:
    """Keyframe (left, optionally right, image) -> z-depth [m] float32 (NaN = unknown).

    The model is loaded and checked at construction; ``camera`` (the rectified stereo camera whose
    fx and baseline make the output metric) may come later, with :meth:`set_camera`."""

    def __init__(self, camera: StereoCamera | None, config: OnnxDepthConfig) -> None:
        path = Path(config.model)
        if not path.is_file():
            raise ValueError(f"onnx depth: model={config.model!r}: no such file (an ONNX depth model, "
                             "see perception/depth_onnx.py for the contract)")
        model = OnnxModel(path, threads=config.threads, require_card=False)
        self.session, card = model.session, model.card or {}
        meta = self.session.get_modelmeta().custom_metadata_map
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or inputs[0].shape[1] not in (3, "3"):
            raise ValueError(f"onnx depth: model {path}: expected one input [1, 3, H, W], got "
                             f"{[(i.name, i.shape) for i in inputs]}")
        self.input_name = inputs[0].name
        self.camera, self.config = camera, config
        self.output = config.output or card.get("output") or meta.get("osiris_output", "disparity_share")
        fit = config.fit or card.get("fit") or meta.get("osiris_fit", "auto")
        if self.output not in OUTPUTS:
            raise ValueError(f"onnx depth: output={self.output!r}: expected one of {OUTPUTS}")
        if fit not in FITS:
            raise ValueError(f"onnx depth: fit={fit!r}: expected one of {FITS}")
        if fit == "auto":
            fit = "scale_shift" if self.output == "relative_inverse_depth" else "none"
        if self.output == "relative_inverse_depth" and fit != "scale_shift":
            raise ValueError("onnx depth: a relative_inverse_depth model needs fit=scale_shift")
        self.fit = fit
        self.input_size = self._input_size(inputs[0].shape, config, card, meta)
        self.mean = np.asarray(config.normalize_mean or card.get("normalize_mean", (0, 0, 0)), np.float32)
        self.std = np.asarray(config.normalize_std or card.get("normalize_std", (1, 1, 1)), np.float32)
        self.card = card
        self._last_fit: tuple[float, float] | None = None
        if camera is not None:
            self.set_camera(camera)

    def set_camera(self, camera: StereoCamera) -> None:
        self.camera = camera
        self._last_fit = None

    @staticmethod
    def _input_size(shape: list, config: OnnxDepthConfig, card: dict, meta: dict) -> tuple[int, int] | None:
        if isinstance(shape[2], int) and isinstance(shape[3], int):
            return int(shape[3]), int(shape[2])
        size = config.input_size if len(config.input_size) == 2 and all(config.input_size) else None
        size = size or card.get("input_size")
        if not size and "osiris_input_size" in meta:
            size = [int(v) for v in meta["osiris_input_size"].split(",")]
        return (int(size[0]), int(size[1])) if size else None  # None: the keyframe size rounded to 32

    def raw(self, image: np.ndarray) -> np.ndarray:
        """The model's output for a BGR / BGRA / grey image, resized to the image (float32 HxW)."""
        h, w = image.shape[:2]
        size = self.input_size or (max(32, round(w / 32) * 32), max(32, round(h / 32) * 32))
        if image.ndim == 2:
            rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        else:
            rgb = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)
        x = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        x = (x - self.mean) / self.std
        out = self.session.run(None, {self.input_name: np.ascontiguousarray(x.transpose(2, 0, 1)[None])})[0]
        out = np.asarray(out, np.float32)
        out = out.reshape(out.shape[-2:])
        return cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)

    def to_disparity(self, out: np.ndarray) -> np.ndarray:
        """Output -> disparity [px] of the camera (relative outputs: the output itself)."""
        cam = self._camera()
        fb = cam.fx * cam.baseline
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.output == "depth":
                return cam.depth_to_disparity(out)
            if self.output == "inverse_depth":
                return fb * out - cam.doffs
            if self.output == "disparity_share":
                return out * out.shape[1]
        return out

    def depth(self, left: np.ndarray, right: np.ndarray | None = None) -> np.ndarray:
        """z-depth [m] of the left image; ``right`` is needed when the model is fitted to stereo."""
        disp = self.to_disparity(self.raw(left))
        if self.fit != "none":
            a_b = self._fit(disp, left, right)
            if a_b is None:
                return np.full(disp.shape, np.nan, np.float32)
            disp = a_b[0] * disp + a_b[1]
        cam = self._camera()
        with np.errstate(divide="ignore", invalid="ignore"):
            z = cam.disparity_to_depth(disp)
        z[~((z >= self.config.min_depth) & (z <= self.config.max_depth))] = np.nan
        return z.astype(np.float32)

    def _camera(self) -> StereoCamera:
        if self.camera is None:
            raise ValueError("onnx depth: no camera yet (set_camera)")
        return self.camera

    def _fit(self, disp: np.ndarray, left: np.ndarray,
             right: np.ndarray | None) -> tuple[float, float] | None:
        if right is None:
            raise ValueError(f"onnx depth: fit={self.fit} needs the right image of the keyframe")
        cam, c = self._camera(), self.config
        xy, matched = row_matches(to_gray(left), to_gray(right), cam.depth_to_disparity(c.max_depth),
                                  cam.depth_to_disparity(c.min_depth), c.fit_corners)
        if len(matched) >= c.min_matches:
            xy = np.rint(xy).astype(int)
            h, w = disp.shape
            xy[:, 0], xy[:, 1] = np.clip(xy[:, 0], 0, w - 1), np.clip(xy[:, 1], 0, h - 1)
            o = disp[xy[:, 1], xy[:, 0]]
            ok = np.isfinite(o)
            fitted = fit_affine(o[ok], matched[ok], self.fit == "scale_shift")
            if fitted is not None:
                self._last_fit = fitted
        return self._last_fit


_LK_WINDOW_PX = 11


def row_matches(left: np.ndarray, right: np.ndarray, min_disp: float, max_disp: float, corners: int,
                row_px: float = 1.0, back_px: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Sparse stereo matches of a rectified grey pair: (left xy (N, 2), disparity (N,) px).

    Shi-Tomasi corners of the left image (at most ``corners``, 8 px apart) tracked into the right
    one by pyramidal Lucas-Kanade (11 px window; enough levels that the widest disparity is a few
    pixels at the top), kept when the match stays within ``row_px`` of the corner's row (the pair is
    rectified), its disparity is within [min_disp, max_disp], and it tracks back to within ``back_px``
    of the corner (the forward-backward check: a match that is not mutual is a mismatch)."""
    pts = cv2.goodFeaturesToTrack(left, corners, 0.01, 8, blockSize=5)
    if pts is None:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.float32)
    levels = max(1, int(np.ceil(np.log2(max(max_disp, 1.0) / 4))))
    p = pts[:, 0]
    fwd, ok = track_lk(left, right, p, _LK_WINDOW_PX, levels, back_px)
    disp = p[:, 0] - fwd[:, 0]
    ok &= (np.abs(fwd[:, 1] - p[:, 1]) <= row_px) & (disp >= min_disp) & (disp <= max_disp)
    return p[ok], disp[ok]


def fit_affine(x: np.ndarray, y: np.ndarray, shift: bool, rounds: int = 3,
               keep_sigma: float = 2.5, noise: float = 0.1) -> tuple[float, float] | None:
    """y ~ a x (+ b) by least squares, re-fitted ``rounds`` times without residuals beyond
    ``keep_sigma`` robust standard deviations (1.4826 MAD, at least ``noise``: the sub-pixel noise
    of the matched disparities y, so that near-exact matches are not trimmed down to one depth).
    None with fewer than 3 points or a < 0."""
    keep = np.ones(len(x), bool)
    a = b = 0.0
    for _ in range(rounds):
        if keep.sum() < 3:
            return None
        xs, ys = x[keep], y[keep]
        if shift:
            a, b = np.linalg.lstsq(np.column_stack([xs, np.ones_like(xs)]), ys, rcond=None)[0]
        else:
            a, b = float(xs @ ys / max(xs @ xs, 1e-12)), 0.0
        r = y - (a * x + b)
        sigma = max(1.4826 * float(np.median(np.abs(r[keep]))), noise)
        keep = np.abs(r) <= keep_sigma * sigma
    return (float(a), float(b)) if a > 0 else None
