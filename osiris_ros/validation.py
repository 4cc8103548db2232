"""Limits of physical meaning at the boundaries: every parser of our JSON, clouds and images uses these.

A value outside them is not a farm: a coordinate beyond :data:`MAX_COORDINATE_M` of the world
origin, an object larger than :data:`MAX_OBJECT_SIZE_M`, an id that does not fit a signed 64-bit
integer, a class label above 255, a stamp outside ``builtin_interfaces/Time``, a JSON document
nested deeper than :data:`MAX_JSON_DEPTH` or larger than :data:`MAX_DOCUMENT_BYTES`, an image
smaller than :data:`MIN_IMAGE_SIDE` pixels. Each check raises :class:`InputError` (a ValueError)
naming the input and what was expected, so a node logs it, skips the message and goes on.

Image inputs: colour/grey keyframe images must be 8-bit (:data:`IMAGE_ENCODINGS`); depth is
``32FC1`` metres or ``16UC1`` millimetres and is returned in metres (``depth_as_metres``); class-id
images are ``mono8``/``8UC1`` only (labels 0...255).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from msg_adapters.images import depth_as_metres, image_to_numpy

MAX_COORDINATE_M = 1.0e5  # 100 km from the world origin: a farm, with a wide margin
MAX_OBJECT_SIZE_M = 100.0  # extent of one object (a plant, a box) along any axis
MAX_ID = 2**63 - 1  # ids are signed 64-bit integers on every format we read or write
MAX_LABEL = 255  # class ids are uint8 (osiris_ros/semantics.py)
MAX_STAMP_SEC = 2**31 - 1  # builtin_interfaces/Time.sec is int32
MAX_JSON_DEPTH = 32
MAX_DOCUMENT_BYTES = 64 * 2**20
MIN_IMAGE_SIDE = 16  # px; smaller images cannot be matched, segmented or integrated
IMAGE_ENCODINGS = ("mono8", "bgr8", "rgb8", "bgra8", "rgba8", "8UC1", "8UC3", "8UC4")
DEPTH_ENCODINGS = ("32FC1", "16UC1")
LABEL_ENCODINGS = ("mono8", "8UC1")


class InputError(ValueError):
    """An input outside the limits of physical meaning; the message names it and the limit."""


# ---------------------------------------------------------------- JSON documents
def _depth(value: Any) -> int:
    """Nesting depth of decoded JSON, iteratively (no recursion limit)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, depth)
            if depth > MAX_JSON_DEPTH:
                return depth
            stack.extend((v, depth + 1) for v in (item.values() if isinstance(item, dict) else item))
    return deepest


def parse_document(text: str, what: str, schema: str) -> dict[str, Any]:
    """Decode a pipeline JSON document and check its size, nesting and ``schema``."""
    if len(text) > MAX_DOCUMENT_BYTES:
        raise InputError(f"{what}: document of {len(text)} bytes, expected at most {MAX_DOCUMENT_BYTES}")
    too_deep = f"{what}: JSON nested too deeply (expected at most {MAX_JSON_DEPTH} levels)"
    try:
        doc = json.loads(text)
    except RecursionError:
        raise InputError(too_deep) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{what}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{what}: expected a JSON object, got {type(doc).__name__}")
    if _depth(doc) > MAX_JSON_DEPTH:
        raise InputError(too_deep)
    if doc.get("schema") != schema:
        raise InputError(f"{what}: expected schema {schema!r}, got {doc.get('schema')!r}")
    return doc


def parse_stamp(doc: dict[str, Any], what: str) -> int:
    """``{"stamp": {"sec", "nanosec"}}`` -> ns, within ``builtin_interfaces/Time``."""
    stamp = doc.get("stamp")
    if not isinstance(stamp, dict) or not {"sec", "nanosec"} <= stamp.keys():
        raise InputError(f"{what}: expected 'stamp': {{'sec': int, 'nanosec': int}}, got {stamp!r}")
    sec, nsec = stamp["sec"], stamp["nanosec"]
    ok = all(isinstance(v, int) and not isinstance(v, bool) for v in (sec, nsec))
    if not (ok and 0 <= sec <= MAX_STAMP_SEC and 0 <= nsec < 1_000_000_000):
        raise InputError(
            f"{what}: stamp must be sec in [0, {MAX_STAMP_SEC}] and nanosec in [0, 1e9), got {stamp!r}"
        )
    return sec * 1_000_000_000 + nsec


def parse_number(value: Any, what: str, lo: float, hi: float) -> float:
    """A finite number in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{what}: expected a number, got {value!r}")
    out = float(value) if abs(value) < 1e308 or isinstance(value, float) else math.inf
    if not (math.isfinite(out) and lo <= out <= hi):
        raise InputError(f"{what}: expected a finite number in [{lo:g}, {hi:g}], got {value!r}")
    return out


def parse_point(value: Any, what: str) -> tuple[float, float, float]:
    """[x, y, z] in metres, each finite and within :data:`MAX_COORDINATE_M` of the origin."""
    if not (isinstance(value, list | tuple) and len(value) == 3):
        raise InputError(f"{what}: expected [x, y, z], got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise InputError(f"{what}: expected [x, y, z] numbers, got {value!r}")
    out = tuple(float(v) if isinstance(v, float) or abs(v) < 1e308 else math.inf for v in value)
    if not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE_M for v in out):
        raise InputError(
            f"{what}: expected coordinates within {MAX_COORDINATE_M:g} m of the origin, got {value!r}"
        )
    return out  # type: ignore[return-value]


def parse_box(lo: Any, hi: Any, what: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """An axis-aligned box: both corners valid points, min <= max, extent <= MAX_OBJECT_SIZE_M."""
    a, b = parse_point(lo, f"{what}.bbox_min"), parse_point(hi, f"{what}.bbox_max")
    if any(x > y for x, y in zip(a, b, strict=True)):
        raise InputError(f"{what}: bbox_min {list(a)} exceeds bbox_max {list(b)}")
    if any(y - x > MAX_OBJECT_SIZE_M for x, y in zip(a, b, strict=True)):
        raise InputError(f"{what}: box {list(a)}..{list(b)} larger than {MAX_OBJECT_SIZE_M:g} m")
    return a, b


def parse_int(value: Any, what: str, lo: int = -MAX_ID - 1, hi: int = MAX_ID) -> int:
    """An integer in [lo, hi] (bools rejected)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{what}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise InputError(f"{what}: expected an integer in [{lo}, {hi}], got {value}")
    return value


def parse_id(value: Any, what: str) -> int:
    """A non-negative id that fits a signed 64-bit integer."""
    return parse_int(value, what, 0, MAX_ID)


def parse_label(value: Any, what: str) -> int:
    """A class id 0...255."""
    return parse_int(value, what, 0, MAX_LABEL)


def parse_id_list(value: Any, what: str) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise InputError(f"{what}: expected a list of ids, got {type(value).__name__}")
    return tuple(parse_id(v, what) for v in value)


# ---------------------------------------------------------------- arrays (clouds)
def check_points(points: np.ndarray, what: str) -> np.ndarray:
    """(N, 3) finite coordinates within :data:`MAX_COORDINATE_M`; returns float64."""
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{what}: expected (N, 3) points, got shape {pts.shape}")
    bad = ~np.isfinite(pts).all(axis=1) | (np.abs(pts) > MAX_COORDINATE_M).any(axis=1)
    if bad.any():
        first = pts[np.argmax(bad)]
        raise InputError(
            f"{what}: {int(bad.sum())} point(s) not finite or beyond {MAX_COORDINATE_M:g} m of the origin "
            f"(first {first.tolist()})"
        )
    return pts


def check_labels(labels: np.ndarray, what: str) -> np.ndarray:
    """Class ids 0...255 of any integer dtype -> uint8 (values above 255 are an error, not wrapped)."""
    arr = np.asarray(labels)
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"{what}: expected integer class ids, got dtype {arr.dtype}")
    if arr.size and (int(arr.min()) < 0 or int(arr.max()) > MAX_LABEL):
        lo, hi = int(arr.min()), int(arr.max())
        raise InputError(f"{what}: class ids must be 0...{MAX_LABEL}, got {lo}...{hi}")
    return arr.astype(np.uint8, copy=False)


def check_ids(ids: np.ndarray, what: str) -> np.ndarray:
    """Non-negative integer ids -> int64."""
    arr = np.asarray(ids)
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"{what}: expected integer ids, got dtype {arr.dtype}")
    if arr.size and (int(arr.min()) < 0 or (arr.dtype == np.uint64 and int(arr.max()) > MAX_ID)):
        raise InputError(f"{what}: ids must be 0...{MAX_ID}")
    return arr.astype(np.int64, copy=False)


# ---------------------------------------------------------------- images
def _check_size(arr: np.ndarray, what: str) -> np.ndarray:
    h, w = arr.shape[:2]
    if min(h, w) < MIN_IMAGE_SIDE:
        raise InputError(f"{what}: image {w}x{h} px, expected at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE}")
    return arr


def image_pixels(msg: Any, what: str) -> np.ndarray:
    """A colour or grey 8-bit image (:data:`IMAGE_ENCODINGS`) as numpy, of a usable size."""
    if msg.encoding not in IMAGE_ENCODINGS:
        raise InputError(f"{what}: encoding {msg.encoding!r}, expected one of {list(IMAGE_ENCODINGS)}")
    return _check_size(image_to_numpy(msg), what)


def depth_metres(msg: Any, what: str) -> np.ndarray:
    """A depth image, ``32FC1`` metres or ``16UC1`` millimetres, as float32 metres (NaN = unknown)."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise InputError(
            f"{what}: encoding {msg.encoding!r}, expected 32FC1 (metres) or 16UC1 (millimetres)"
        )
    return depth_as_metres(_check_size(image_to_numpy(msg), what))


def label_image(msg: Any, what: str) -> np.ndarray:
    """A class-id image, ``mono8``/``8UC1`` only (labels 0...255), as uint8."""
    if msg.encoding not in LABEL_ENCODINGS:
        raise InputError(f"{what}: encoding {msg.encoding!r}, expected mono8 or 8UC1 class ids (0...255)")
    return _check_size(image_to_numpy(msg), what)
