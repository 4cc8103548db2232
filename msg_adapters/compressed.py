"""``sensor_msgs/CompressedImage`` <-> numpy (image_transport's compressed and compressedDepth).

Format strings understood (those written by ``compressed_image_transport`` and
``compressed_depth_image_transport``, ROS 1 and ROS 2):

- ``"<encoding>; jpeg compressed <target>"`` / ``"... png compressed ..."``, e.g.
  ``"rgb8; jpeg compressed bgr8"``, ``"mono8; jpeg compressed "``, ``"16UC1; png compressed "``;
- plain ``"jpeg"``, ``"jpg"``, ``"png"`` (older drivers);
- ``"16UC1; compressedDepth"`` / ``"32FC1; compressedDepth png"``: a 12-byte ``ConfigHeader``
  (int32 format, float32 depthQuantA, float32 depthQuantB) then a 16-bit PNG; for 32FC1 the PNG holds
  quantised inverse depth ``q = A / z + B`` and decodes to ``z = A / (q - B)`` metres (q = 0: NaN).

Decoded arrays follow :mod:`msg_adapters.images`: BGR(A) colour, ``(H, W)`` grey, ``uint16`` mm for
16UC1 depth and ``float32`` metres for 32FC1 depth.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from msg_adapters._buffers import as_uint8, to_msg_bytes

IMAGE_CODECS = ("jpeg", "png")
DEPTH_CODECS = ("png",)  # compressedDepth payloads; RVL is not implemented
SUPPORTED = (
    "'<enc>; jpeg compressed <enc>', '<enc>; png compressed <enc>', 'jpeg', 'png', "
    "'16UC1; compressedDepth [png]', '32FC1; compressedDepth [png]'"
)
_CONFIG_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport::ConfigHeader
_INV_DEPTH = 0  # ConfigHeader.format value written by the encoder
DEPTH_MAX_M = 10.0  # compressed_depth_image_transport defaults
DEPTH_QUANTIZATION = 100.0


class UnsupportedCompressionError(ValueError):
    """The CompressedImage uses a codec or layout this adapter cannot decode."""


@dataclass(frozen=True)
class CompressedFormat:
    """A parsed ``CompressedImage.format`` string."""

    codec: str  # "jpeg", "png" or "compressedDepth"
    encoding: str  # original raw encoding ("" if the string does not say)
    depth_codec: str = ""  # payload codec of compressedDepth ("png" or e.g. "rvl")


def _error(topic: str, fmt: str, why: str) -> UnsupportedCompressionError:
    where = f"topic {topic!r}: " if topic else ""
    return UnsupportedCompressionError(
        f"{where}cannot decode CompressedImage format {fmt!r} ({why}); supported: {SUPPORTED}"
    )


def parse_format(fmt: str, topic: str = "") -> CompressedFormat:
    """Parse an image_transport format string; unknown codecs raise :class:`UnsupportedCompressionError`."""
    text = fmt.strip()
    if ";" not in text:
        codec = {"jpg": "jpeg"}.get(text.lower(), text.lower())
        if codec not in IMAGE_CODECS:
            raise _error(topic, fmt, f"unknown codec {text!r}")
        return CompressedFormat(codec, "")
    encoding, rest = (part.strip() for part in text.split(";", 1))
    words = rest.split()
    if not words:
        raise _error(topic, fmt, "no codec after ';'")
    if words[0] == "compressedDepth":
        depth_codec = words[1].lower() if len(words) > 1 else "png"
        if encoding not in ("16UC1", "32FC1") or depth_codec not in DEPTH_CODECS:
            raise _error(topic, fmt, f"compressedDepth of {encoding!r} with {depth_codec!r} payload")
        return CompressedFormat("compressedDepth", encoding, depth_codec)
    codec = {"jpg": "jpeg"}.get(words[0].lower(), words[0].lower())
    if codec not in IMAGE_CODECS:
        found = ", ".join(repr(token) for token in (encoding, *words))
        raise _error(topic, fmt, f"no supported codec in it, found {found}")
    return CompressedFormat(codec, encoding)


def _imdecode(payload: np.ndarray, topic: str, fmt: str) -> np.ndarray:
    image = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise _error(topic, fmt, f"OpenCV could not decode the {payload.size}-byte payload")
    return image


def compressed_to_numpy(msg: Any, topic: str = "") -> np.ndarray:
    """Decode a CompressedImage (rclpy or rosbags); ``topic`` only names the source in errors."""
    fmt = parse_format(msg.format, topic)
    data = as_uint8(msg.data)
    if fmt.codec != "compressedDepth":
        return _imdecode(data, topic, msg.format)
    if data.size <= _CONFIG_HEADER.size:
        raise _error(topic, msg.format, f"{data.size} bytes cannot hold the 12-byte ConfigHeader and a PNG")
    _, quant_a, quant_b = _CONFIG_HEADER.unpack(data[: _CONFIG_HEADER.size].tobytes())
    raw = _imdecode(data[_CONFIG_HEADER.size :], topic, msg.format)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise _error(topic, msg.format, f"payload decodes to {raw.dtype} {raw.shape}, expected 16-bit grey")
    if fmt.encoding == "16UC1":
        return raw
    metres = np.float32(quant_a) / (raw.astype(np.float32) - np.float32(quant_b))
    metres[raw == 0] = np.nan
    return metres


def _target_encoding(arr: np.ndarray, codec: str) -> str:
    """Target encoding image_transport writes after "compressed" (empty for grey images)."""
    if arr.ndim == 2:
        return ""
    return "bgra8" if codec == "png" and arr.shape[2] == 4 else "bgr8"


def _to_inverse_depth(
    metres: np.ndarray, depth_max: float, quantization: float
) -> tuple[np.ndarray, float, float]:
    """compressed_depth_image_transport's inverse-depth quantisation of float metres."""
    quant_a = np.float32(quantization * (quantization + 1.0))
    quant_b = np.float32(1.0 - quant_a / np.float32(depth_max))
    inv = np.zeros(metres.shape, np.uint16)
    nearest = quant_a / (np.float32(65535.0) - quant_b)  # closer depths overflow uint16: no reading
    valid = np.isfinite(metres) & (metres > nearest) & (metres < depth_max)
    inv[valid] = (quant_a / metres[valid] + quant_b).astype(np.uint16)
    return inv, float(quant_a), float(quant_b)


def numpy_to_compressed(
    arr: np.ndarray,
    fmt: str = "jpeg",
    encoding: str = "bgr8",
    header: Any = None,
    jpeg_quality: int = 95,
    depth_max: float = DEPTH_MAX_M,
) -> Any:
    """Encode ``arr`` (BGR(A) colour, grey, or depth) as an rclpy ``sensor_msgs.msg.CompressedImage``.

    ``fmt`` is ``"jpeg"``, ``"png"`` or ``"compressedDepth"``; ``encoding`` is the raw encoding the
    array stands for (written into the format string as image_transport does). JPEG drops alpha.
    """
    from sensor_msgs.msg import CompressedImage

    arr = np.asarray(arr)
    if fmt == "compressedDepth":
        if encoding == "16UC1" and arr.dtype == np.uint16:
            payload = np.where(arr > np.uint16(depth_max * 1000.0), np.uint16(0), arr)
            config = _CONFIG_HEADER.pack(_INV_DEPTH, 0.0, 0.0)
        elif encoding == "32FC1" and arr.dtype == np.float32:
            payload, quant_a, quant_b = _to_inverse_depth(arr, depth_max, DEPTH_QUANTIZATION)
            config = _CONFIG_HEADER.pack(_INV_DEPTH, quant_a, quant_b)
        else:
            raise ValueError(
                f"compressedDepth needs 16UC1 uint16 or 32FC1 float32 depth, got {encoding} {arr.dtype}"
            )
        ok, png = cv2.imencode(".png", payload)
        if not ok:
            raise ValueError(f"OpenCV could not encode a {arr.shape} depth image as PNG")
        data = config + png.tobytes()
        format_string = f"{encoding}; compressedDepth png"
    elif fmt in IMAGE_CODECS:
        image = arr[:, :, :3] if fmt == "jpeg" and arr.ndim == 3 and arr.shape[2] == 4 else arr
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else []
        ok, encoded = cv2.imencode(f".{fmt}", np.ascontiguousarray(image), params)
        if not ok:
            raise ValueError(f"OpenCV could not encode a {arr.dtype} {arr.shape} array as {fmt}")
        data = encoded.tobytes()
        format_string = f"{encoding}; {fmt} compressed {_target_encoding(arr, fmt)}"
    else:
        raise ValueError(f"numpy_to_compressed: fmt must be 'jpeg', 'png' or 'compressedDepth', got {fmt!r}")
    msg = CompressedImage()
    if header is not None:
        msg.header = header
    msg.format = format_string
    msg.data = to_msg_bytes(np.frombuffer(data, np.uint8))
    return msg
