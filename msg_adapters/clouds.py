"""``sensor_msgs/PointCloud2`` <-> structured numpy arrays with named fields.

Osiris clouds carry ``x, y, z`` (float32), ``label`` (uint8/uint16 semantic class), ``id``
(uint32 mesh vertex or object id) and ``rgb`` (PCL-style packed colour: 0x00RRGGBB stored in a
float32 or uint32). Any field layout is decoded: ``point_step``, field offsets, ``count`` > 1,
``row_step`` padding and big-endian data are honoured.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from msg_adapters._buffers import as_uint8, to_msg_bytes

# sensor_msgs/PointField datatype constants
_DATATYPES: dict[int, np.dtype] = {
    1: np.dtype(np.int8),
    2: np.dtype(np.uint8),
    3: np.dtype(np.int16),
    4: np.dtype(np.uint16),
    5: np.dtype(np.int32),
    6: np.dtype(np.uint32),
    7: np.dtype(np.float32),
    8: np.dtype(np.float64),
}
_CODES = {dtype: code for code, dtype in _DATATYPES.items()}


def cloud_dtype(fields: Any, point_step: int, big_endian: bool = False) -> np.dtype:
    """numpy dtype of one point from PointField descriptions (names, offsets, itemsize = point_step)."""
    order = ">" if big_endian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if int(f.datatype) not in _DATATYPES:
            raise ValueError(f"PointCloud2 field {f.name!r}: unknown PointField datatype {f.datatype}")
        base = _DATATYPES[int(f.datatype)].newbyteorder(order)
        count = int(f.count) if int(f.count) > 0 else 1
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """PointCloud2 -> 1-D structured array of ``height * width`` points (row-major), native byte order."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    dtype = cloud_dtype(msg.fields, point_step, bool(msg.is_bigendian))
    buf = as_uint8(msg.data)
    if row_step < width * point_step or buf.size < (height - 1) * row_step + width * point_step:
        raise ValueError(
            f"PointCloud2 {width}x{height}: {buf.size} data bytes, row_step {row_step}, "
            f"point_step {point_step} are inconsistent"
        )
    rows = [np.frombuffer(buf, dtype, count=width, offset=r * row_step) for r in range(height)]
    points = rows[0] if height == 1 else np.concatenate(rows)
    native = np.dtype(
        {
            "names": dtype.names,
            "formats": [dtype.fields[n][0].newbyteorder("=") for n in dtype.names],
            "offsets": [dtype.fields[n][1] for n in dtype.names],
            "itemsize": dtype.itemsize,
        }
    )
    return points if native == dtype else points.astype(native)


def array_to_pointcloud2(arr: np.ndarray, header: Any = None) -> Any:
    """Structured array (1-D, fields of PointField types) -> rclpy ``PointCloud2`` (unorganised).

    ``is_dense`` is true when no x/y/z is NaN or infinite.
    """
    from sensor_msgs.msg import PointCloud2, PointField

    arr = np.asarray(arr).reshape(-1)
    if arr.dtype.names is None:
        raise ValueError("array_to_pointcloud2: expected a structured array with named fields (x, y, z, ...)")
    fields = []
    for name in arr.dtype.names:
        ftype, offset = arr.dtype.fields[name][:2]
        base, count = (ftype.base, int(np.prod(ftype.shape))) if ftype.shape else (ftype, 1)
        code = _CODES.get(base.newbyteorder("="))
        if code is None:
            raise ValueError(f"array_to_pointcloud2: field {name!r} has dtype {base}, not a PointField type")
        fields.append(PointField(name=name, offset=int(offset), datatype=code, count=count))
    msg = PointCloud2()
    if header is not None:
        msg.header = header
    msg.height, msg.width = 1, int(arr.size)
    msg.fields = fields
    msg.is_bigendian = sys.byteorder == "big"
    msg.point_step = int(arr.dtype.itemsize)
    msg.row_step = int(arr.dtype.itemsize * arr.size)
    xyz = [n for n in ("x", "y", "z") if n in arr.dtype.names]
    msg.is_dense = bool(all(np.isfinite(arr[n]).all() for n in xyz))
    msg.data = to_msg_bytes(arr)
    return msg


def pack_rgb(colors: np.ndarray) -> np.ndarray:
    """N x 3 uint8 RGB -> PCL packed float32 (bits 0x00RRGGBB reinterpreted as float)."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    return ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).astype(np.uint32).view(np.float32)


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """PCL packed rgb (float32 or uint32) -> N x 3 uint8 RGB."""
    bits = np.ascontiguousarray(packed).reshape(-1)
    bits = bits.view(np.uint32) if bits.dtype == np.float32 else bits.astype(np.uint32)
    return np.stack([(bits >> 16) & 0xFF, (bits >> 8) & 0xFF, bits & 0xFF], axis=1).astype(np.uint8)
