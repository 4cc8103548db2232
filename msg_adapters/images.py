"""``sensor_msgs/Image`` <-> numpy, for rclpy and rosbags messages alike.

Channel order convention (like OpenCV): colour arrays are **BGR** (3 channels) or **BGRA**
(4 channels) whatever the message encoding; ``rgb8``/``rgba8`` messages are swapped on the way in
and out. :func:`bgr_to_rgb` gives the RGB view for libraries that want it. Single-channel images
are ``(H, W)``; depth is ``16UC1`` millimetres (``uint16``) or ``32FC1`` metres (``float32``) and
:func:`depth_as_metres` turns either into float32 metres with NaN for invalid pixels.

Decoding honours ``step`` (row padding) and ``is_bigendian`` (ignored for 8-bit data, where it is
meaningless; real drivers set it on ``rgb8`` images). It returns a view on the message buffer
when no channel swap or byte swap is needed.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from msg_adapters._buffers import as_uint8, to_msg_bytes


@dataclass(frozen=True)
class Encoding:
    """Memory layout of one ``sensor_msgs/Image`` encoding."""

    dtype: np.dtype
    channels: int
    swap_rb: bool = False  # message order is RGB(A); arrays are BGR(A)


def _enc(dtype: type, channels: int, swap_rb: bool = False) -> Encoding:
    return Encoding(np.dtype(dtype), channels, swap_rb)


ENCODINGS: dict[str, Encoding] = {
    "bgr8": _enc(np.uint8, 3),
    "rgb8": _enc(np.uint8, 3, swap_rb=True),
    "bgra8": _enc(np.uint8, 4),
    "rgba8": _enc(np.uint8, 4, swap_rb=True),
    "bgr16": _enc(np.uint16, 3),
    "rgb16": _enc(np.uint16, 3, swap_rb=True),
    "mono8": _enc(np.uint8, 1),
    "mono16": _enc(np.uint16, 1),
    "8UC1": _enc(np.uint8, 1),
    "8UC3": _enc(np.uint8, 3),
    "8UC4": _enc(np.uint8, 4),
    "16UC1": _enc(np.uint16, 1),
    "16SC1": _enc(np.int16, 1),
    "32SC1": _enc(np.int32, 1),
    "32FC1": _enc(np.float32, 1),
    "64FC1": _enc(np.float64, 1),
}


class ImageEncodingError(ValueError):
    """An image message or array does not match what its encoding requires."""


def encoding_info(encoding: str) -> Encoding:
    """Layout of ``encoding``; raises :class:`ImageEncodingError` naming the supported ones."""
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise ImageEncodingError(
            f"unsupported image encoding {encoding!r}; supported: {', '.join(ENCODINGS)}"
        ) from None


def _swap_rb(arr: np.ndarray) -> np.ndarray:
    """RGB(A) <-> BGR(A) as a new contiguous array (OpenCV: ~1 ms at 720p, numpy indexing ~10 ms)."""
    code = cv2.COLOR_RGB2BGR if arr.shape[2] == 3 else cv2.COLOR_RGBA2BGRA
    return cv2.cvtColor(np.ascontiguousarray(arr), code)


def image_to_numpy(msg: Any) -> np.ndarray:
    """Decode an Image message: ``(H, W)`` or ``(H, W, C)`` in BGR(A) order for colour.

    The result may be a read-only view on the message buffer; copy it before writing.
    """
    enc = encoding_info(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    buf = as_uint8(msg.data)
    pixel_bytes = enc.dtype.itemsize * enc.channels
    if step < width * pixel_bytes:
        raise ImageEncodingError(
            f"image {width}x{height} {msg.encoding}: step {step} < width * {pixel_bytes} bytes per pixel"
        )
    if height and buf.size < (height - 1) * step + width * pixel_bytes:
        raise ImageEncodingError(
            f"image {width}x{height} {msg.encoding} step {step}: data has {buf.size} bytes, "
            f"expected {height * step}"
        )
    big = bool(msg.is_bigendian) and enc.dtype.itemsize > 1
    dtype = enc.dtype.newbyteorder(">" if big else "<")
    arr = np.ndarray(
        shape=(height, width, enc.channels),
        dtype=dtype,
        buffer=buf,
        strides=(step, pixel_bytes, enc.dtype.itemsize),
    )
    if not dtype.isnative:
        arr = arr.astype(dtype.newbyteorder("="))
    if enc.swap_rb:
        arr = _swap_rb(arr)
    return arr[:, :, 0] if enc.channels == 1 else arr


def numpy_to_image(arr: np.ndarray, encoding: str, header: Any = None) -> Any:
    """Encode ``arr`` (BGR(A) order for colour) as an rclpy ``sensor_msgs.msg.Image``.

    ``data`` is filled through ``array.array`` (milliseconds at 720p, not hundreds).
    """
    from sensor_msgs.msg import Image

    enc = encoding_info(encoding)
    arr = np.asarray(arr)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != enc.channels:
        raise ImageEncodingError(
            f"encoding {encoding!r} needs {enc.channels} channel(s) of {enc.dtype}, "
            f"shape (H, W) or (H, W, {enc.channels}); got shape {arr.shape}"
        )
    if arr.dtype != enc.dtype:
        raise ImageEncodingError(f"encoding {encoding!r} needs dtype {enc.dtype}, got {arr.dtype}")
    if enc.swap_rb:
        arr = _swap_rb(arr)
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = int(sys.byteorder == "big" and enc.dtype.itemsize > 1)
    msg.step = int(arr.shape[1] * enc.channels * enc.dtype.itemsize)
    msg.data = to_msg_bytes(arr)
    return msg


def bgr_to_rgb(arr: np.ndarray) -> np.ndarray:
    """RGB(A) copy of a BGR(A) array (grey arrays are returned unchanged)."""
    if arr.ndim == 2:
        return arr
    return _swap_rb(arr)


def depth_as_metres(depth: np.ndarray) -> np.ndarray:
    """Depth image -> float32 metres, NaN where invalid.

    ``uint16`` is millimetres (REP 118 ``16UC1``; 0 = no reading); float input is metres
    (``32FC1``; non-finite or <= 0 = no reading).
    """
    if depth.dtype == np.uint16:
        metres = depth.astype(np.float32) * np.float32(1e-3)
        metres[depth == 0] = np.nan
        return metres
    if np.issubdtype(depth.dtype, np.floating):
        metres = depth.astype(np.float32, copy=True)
        metres[~(metres > 0)] = np.nan  # also catches NaN
        metres[np.isinf(metres)] = np.nan
        return metres
    raise ImageEncodingError(f"depth image: expected uint16 (mm) or float (m), got {depth.dtype}")
