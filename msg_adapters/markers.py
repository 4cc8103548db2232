"""Builders for ``visualization_msgs/Marker`` and ``MarkerArray`` (RViz display of mesh and graph).

Colours are RGBA floats in [0, 1]: one colour for the whole marker, or one per point/vertex
(N x 3 or N x 4, floats in [0, 1] or uint8 in [0, 255]).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from msg_adapters.stamps import make_header

Color = Sequence[float] | np.ndarray


def _rgba(color: Any) -> np.ndarray:
    c = np.asarray(color)
    c = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    if c.shape[-1] == 3:
        c = np.concatenate([c, np.ones(c.shape[:-1] + (1,))], axis=-1)
    if c.shape[-1] != 4:
        raise ValueError(f"marker colour must have 3 or 4 components, got shape {np.asarray(color).shape}")
    return np.clip(c, 0.0, 1.0)


# Large lists (a mesh has 10^5 corners) are built with check_fields=False: the values are already
# validated floats, and skipping rclpy's per-field checks makes construction ~3x faster.
def _color_msgs(rgba: np.ndarray) -> list:
    from std_msgs.msg import ColorRGBA

    return [ColorRGBA(r=r, g=g, b=b, a=a, check_fields=False) for r, g, b, a in rgba.reshape(-1, 4).tolist()]


def _color_msg(rgba: np.ndarray) -> Any:
    return _color_msgs(np.asarray(rgba, dtype=np.float64))[0]


def _points(xyz: np.ndarray) -> list:
    from geometry_msgs.msg import Point

    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(xyz)):
        raise ValueError("marker points must be finite")
    return [Point(x=x, y=y, z=z, check_fields=False) for x, y, z in xyz.tolist()]


def _marker(marker_type: int, stamp: Any, frame_id: str, ns: str, marker_id: int) -> Any:
    from visualization_msgs.msg import Marker

    msg = Marker(header=make_header(stamp, frame_id), ns=ns, id=int(marker_id), type=marker_type)
    msg.action = Marker.ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    return msg


def _apply_colors(msg: Any, colors: Color, count: int) -> None:
    rgba = _rgba(colors)
    if rgba.ndim == 1:
        msg.color = _color_msg(rgba)
        return
    if rgba.shape[0] != count:
        raise ValueError(f"marker {msg.ns!r}: {rgba.shape[0]} colours for {count} points")
    msg.color = _color_msg(np.array([1.0, 1.0, 1.0, 1.0]))
    msg.colors = _color_msgs(rgba)


def _list_marker(marker_type: int, points: np.ndarray, scale: tuple[float, float, float], colors: Color,
                 stamp: Any, frame_id: str, ns: str, marker_id: int) -> Any:
    """A marker drawn from a list of points (SPHERE_LIST, LINE_LIST), one colour or one per point."""
    msg = _marker(marker_type, stamp, frame_id, ns, marker_id)
    msg.scale.x, msg.scale.y, msg.scale.z = scale
    msg.points = _points(points)
    _apply_colors(msg, colors, len(msg.points))
    return msg


def mesh_marker(
    vertices: np.ndarray,
    triangles: np.ndarray,
    colors: Color,
    stamp: Any,
    frame_id: str = "odom",
    ns: str = "mesh",
    marker_id: int = 0,
) -> Any:
    """TRIANGLE_LIST of a triangle mesh; ``colors`` per vertex (N x 3/4) or one colour."""
    msg, vertices, corners, rgba = _mesh_shell(vertices, triangles, colors, stamp, frame_id, ns, marker_id)
    corners = corners.tolist()
    # one message object per vertex, referenced by every triangle corner that uses it
    vertex_points = _points(vertices)
    msg.points = [vertex_points[i] for i in corners]
    if rgba.ndim == 2:
        vertex_colors = _color_msgs(rgba)
        msg.colors = [vertex_colors[i] for i in corners]
    return msg


def mesh_marker_cdr(vertices: np.ndarray, triangles: np.ndarray, colors: Color, stamp: Any,
                    frame_id: str = "odom", ns: str = "mesh", marker_id: int = 0) -> bytes:
    """:func:`mesh_marker` serialised (CDR, what a publisher accepts as ``bytes``), the same message made
    without 10^5 ``Point`` and ``ColorRGBA`` objects: rclpy serialises the marker without its corner
    arrays and numpy's float64 corners and float32 colours are spliced in (a 10^5-corner mesh took
    ~0.3 CPU-s to build and serialise)."""
    from rclpy.serialization import serialize_message

    msg, vertices, corners, rgba = _mesh_shell(vertices, triangles, colors, stamp, frame_id, ns, marker_id)
    if not np.all(np.isfinite(vertices)):
        raise ValueError("marker points must be finite")
    shell = serialize_message(msg)
    if shell[:2] != b"\x00\x01":  # CDR little-endian: numpy's byte order below
        raise ValueError(f"mesh_marker_cdr: unexpected CDR encapsulation {shell[:2]!r}")
    at, pad = _points_slot(msg, shell)
    points = np.ascontiguousarray(vertices[corners], dtype="<f8").tobytes()
    per_corner = rgba.ndim == 2
    colours = np.ascontiguousarray(rgba[corners], dtype="<f4").tobytes() if per_corner else b""
    count = np.array([len(corners), len(corners) if per_corner else 0], "<u4")
    return b"".join((shell[:at], count[:1].tobytes(), b"\x00" * pad if len(corners) else b"", points,
                     count[1:].tobytes(), colours, shell[at + 8:]))


def _mesh_shell(vertices, triangles, colors: Color, stamp: Any, frame_id: str, ns: str,
                marker_id: int) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray]:
    """(TRIANGLE_LIST marker without points and colours, vertices (N,3) float64, corner vertex indices,
    RGBA (4,) or (N,4)), the inputs checked."""
    from visualization_msgs.msg import Marker

    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if triangles.size and (triangles.min() < 0 or triangles.max() >= len(vertices)):
        raise ValueError(f"mesh_marker: triangle indices outside [0, {len(vertices)})")
    msg = _marker(Marker.TRIANGLE_LIST, stamp, frame_id, ns, marker_id)
    rgba = _rgba(colors)
    if rgba.ndim == 1:
        msg.color = _color_msg(rgba)
    elif rgba.shape[0] != len(vertices):
        raise ValueError(f"mesh_marker: {rgba.shape[0]} colours for {len(vertices)} vertices")
    else:
        msg.color = _color_msg(np.ones(4))
    return msg, vertices, triangles.reshape(-1), rgba


def _points_slot(shell_msg: Any, shell: bytes) -> tuple[int, int]:
    """(offset of the ``points`` count in the CDR ``shell`` of a marker without points and colours (the
    ``colors`` count follows it), padding before a first point): from the same marker serialised with
    one sentinel point, found by its bytes (padding bytes are not initialised: no byte-wise diff)."""
    from geometry_msgs.msg import Point
    from rclpy.serialization import serialize_message

    sentinel = np.array([1.2345678901234567e-300, -9.87654321e300, 3.3e-200], "<f8")
    shell_msg.points = [Point(x=float(sentinel[0]), y=float(sentinel[1]), z=float(sentinel[2]))]
    one = serialize_message(shell_msg)
    shell_msg.points = []
    pad = len(one) - len(shell) - 24
    return one.index(sentinel.tobytes()) - 4 - pad, pad


def sphere_list_marker(
    centers: np.ndarray,
    diameter: float,
    colors: Color,
    stamp: Any,
    frame_id: str = "odom",
    ns: str = "spheres",
    marker_id: int = 0,
) -> Any:
    """SPHERE_LIST of equal spheres (graph nodes, plant centroids)."""
    from visualization_msgs.msg import Marker

    d = float(diameter)
    return _list_marker(Marker.SPHERE_LIST, centers, (d, d, d), colors, stamp, frame_id, ns, marker_id)


def line_list_marker(
    segments: np.ndarray,
    width: float,
    colors: Color,
    stamp: Any,
    frame_id: str = "odom",
    ns: str = "lines",
    marker_id: int = 0,
) -> Any:
    """LINE_LIST from ``segments`` (M x 2 x 3 endpoints; graph edges); colours per endpoint or one."""
    from visualization_msgs.msg import Marker

    endpoints = np.asarray(segments).reshape(-1, 2, 3)
    return _list_marker(Marker.LINE_LIST, endpoints, (float(width), 1.0, 1.0), colors, stamp, frame_id, ns,
                        marker_id)


def text_marker(
    position: Sequence[float],
    text: str,
    height: float,
    color: Color,
    stamp: Any,
    frame_id: str = "odom",
    ns: str = "labels",
    marker_id: int = 0,
) -> Any:
    """TEXT_VIEW_FACING label at ``position``; ``height`` is the letter height in metres."""
    from visualization_msgs.msg import Marker

    msg = _marker(Marker.TEXT_VIEW_FACING, stamp, frame_id, ns, marker_id)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
    msg.scale.z = float(height)
    msg.text = text
    msg.color = _color_msg(_rgba(color))
    return msg


def delete_all_marker(stamp: Any, frame_id: str = "odom", ns: str = "") -> Any:
    """DELETEALL: clears every marker (of ``ns`` if RViz honours it) before a full redraw."""
    from visualization_msgs.msg import Marker

    msg = _marker(Marker.CUBE, stamp, frame_id, ns, 0)
    msg.action = Marker.DELETEALL
    return msg


def marker_array(markers: Iterable[Any]) -> Any:
    """``MarkerArray`` of ``markers`` (put :func:`delete_all_marker` first for a full redraw)."""
    from visualization_msgs.msg import MarkerArray

    return MarkerArray(markers=list(markers))
