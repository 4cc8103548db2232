"""Byte-buffer helpers shared by the adapters (message ``data`` fields of every flavour)."""

from __future__ import annotations

import array
from typing import Any

import numpy as np


def as_uint8(data: Any) -> np.ndarray:
    """View a message ``data`` field as a flat ``uint8`` array, without copying when possible.

    rclpy gives ``array.array('B')``, rosbags a numpy array, hand-built messages bytes or a list.
    """
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
    if isinstance(data, bytes | bytearray | memoryview | array.array):
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, list | tuple):
        return np.asarray(data, dtype=np.uint8)
    raise TypeError(
        f"message data: expected bytes, array.array, list or numpy array, got {type(data).__name__}"
    )


def to_msg_bytes(arr: np.ndarray) -> array.array:
    """Bytes of ``arr`` as ``array.array('B')``: the fast way to fill an rclpy ``uint8[]`` field.

    Assigning a numpy array to an rclpy sequence field goes element by element (~350 ms at 720p);
    an ``array.array`` is taken as one buffer (~2 ms).
    """
    return array.array("B", np.ascontiguousarray(arr).tobytes())
