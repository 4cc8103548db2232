"""A rerun recording (``.rrd``) of a pipeline run, made offline from its results bag.

Everything over time (timeline ``stamp``: seconds of keyframe stamp since the first message): the
keyframe camera (pose, pinhole, left image, depth, semantic classes), the labelled mesh vertices
accumulated so far (or the mesh, where ``/osiris/mesh`` was published), the odometry trajectory,
and every layer of each scene graph the pipeline published (path graph, plants coloured by line,
planting lines, rows, sections). Its default blueprint (:func:`blueprint`) shows the map and the graph
in 3D from above the mapped area, the camera image with its classes and the depth beside it, with the
time cursor following the end, so it opens on the whole run: ``rerun OUT/osiris.rrd``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from msg_adapters.camera_info import camera_info_to_model
from msg_adapters.clouds import pointcloud2_to_array
from msg_adapters.images import image_to_numpy
from msg_adapters.poses import pose_stamped_to_matrix
from msg_adapters.stamps import stamp_to_ns
from osiris_ros.graph.reader import GraphReader
from osiris_ros.playback.bag_source import BagSource
from osiris_ros.semantics import CLASSES, class_palette

LINE_COLORS = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                        (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)])
PATH_COLOR = (255, 205, 0)  # yellow: apart from the lines' tab10 colours, the magenta rows, white sections
TOPICS = ("/osiris/odometry", "/osiris/keyframe/left/camera_info", "/osiris/keyframe/pose",
          "/osiris/keyframe/left/image_rect", "/osiris/keyframe/depth", "/osiris/keyframe/semantics",
          "/osiris/mesh/updated_vertices", "/osiris/mesh", "/osiris/scene_graph")


def _stamp_ns(msg, topic: str) -> int | None:
    if topic == "/osiris/scene_graph":
        return json.loads(msg.data).get("metadata", {}).get("stamp_ns")
    header = getattr(msg, "header", None)
    return stamp_to_ns(header.stamp) if header is not None else None


def log_graph(rr, rec, reader: GraphReader) -> None:
    """Every layer of one scene graph under ``world/graph/*``."""
    z_of = {"paths": 0.05, "lines": 0.1, "rows": 0.08, "sections": 0.02}
    lines = sorted(reader.ids("lines"))
    color_of = {ln: LINE_COLORS[k % len(LINE_COLORS)] for k, ln in enumerate(lines)}
    plants = reader.ids("plants")
    if plants:
        pos = np.array([reader.position(p) for p in plants])
        colors = np.array([color_of.get(reader.line_of_plant(p), (150, 150, 150)) for p in plants])
        rec.log("world/graph/plants", rr.Points3D(pos, colors=colors, radii=0.12,
                                                  labels=[f"plant {p}" for p in plants]))
    else:
        rec.log("world/graph/plants", rr.Clear(recursive=False))
    strips = []
    for ln in lines:
        a = reader.attrs(ln)
        p, d = np.asarray(a["point"]), np.asarray(a["direction"])
        strips.append([(*(p + e * d), z_of["lines"]) for e in a["extent"]])
    rec.log("world/graph/lines", rr.LineStrips3D(strips, colors=[color_of[ln] for ln in lines], radii=0.04)
            if strips else rr.Clear(recursive=False))
    rows = sorted(reader.ids("rows"))
    rec.log("world/graph/rows", rr.LineStrips3D(
        [[(*reader.attrs(r)["start"], z_of["rows"]), (*reader.attrs(r)["end"], z_of["rows"])] for r in rows],
        colors=(230, 60, 230), radii=0.06, labels=[f"row {k + 1}" for k in range(len(rows))])
        if rows else rr.Clear(recursive=False))
    outlines = []
    for s in sorted(reader.ids("sections")):
        poly = [(*xy, z_of["sections"]) for xy in reader.attrs(s).get("polygon") or []]
        if poly:
            outlines.append([*poly, poly[0]])
    rec.log("world/graph/sections", rr.LineStrips3D(outlines, colors=(250, 250, 250), radii=0.05)
            if outlines else rr.Clear(recursive=False))
    paths = reader.ids("paths")
    if paths:
        nodes = [reader.position(p) for p in paths]
        rec.log("world/graph/paths/nodes", rr.Points3D(nodes, colors=PATH_COLOR, radii=0.06))
        edges = [[reader.position(a), reader.position(b)] for a, b in reader.path_edges()]
        rec.log("world/graph/paths/edges", rr.LineStrips3D(edges, colors=PATH_COLOR, radii=0.02))


def export_rrd(results_bag: str | Path, out_rrd: str | Path, map_every: int = 5,
               application_id: str = "osiris") -> Path:
    """Write ``out_rrd`` from a results bag; the vertex map is re-logged every ``map_every`` keyframes."""
    import rerun as rr

    rec = rr.RecordingStream(application_id)
    rec.save(str(out_rrd))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    palette = class_palette()
    rec.log("world/camera/image", rr.AnnotationContext(
        [(c.id, c.name, tuple(int(v) for v in palette[c.id])) for c in CLASSES]), static=True)
    vertices: list[np.ndarray] = []  # per update: id, x, y, z, label
    trajectory: list[tuple[float, float, float]] = []
    t0: int | None = None
    keyframes = meshes = 0
    camera = last_mesh = None
    with BagSource(results_bag) as bag:
        for m in bag.messages([t for t in TOPICS if t in {i.topic for i in bag.topics()}]):
            msg = bag.deserialize(m.cdr, m.msgtype)
            stamp = _stamp_ns(msg, m.topic)
            if stamp is None:
                continue
            t0 = stamp if t0 is None else t0
            rec.set_time("stamp", duration=(stamp - t0) * 1e-9)
            if m.topic == "/osiris/odometry":
                p = msg.pose.pose.position
                trajectory.append((p.x, p.y, p.z))
                if len(trajectory) % 5 == 1:
                    _log_trajectory(rr, rec, trajectory)
            elif m.topic == "/osiris/keyframe/left/camera_info" and camera is None:
                camera = camera_info_to_model(msg)
                rec.log("world/camera/image", rr.Pinhole(
                    image_from_camera=camera.K, width=camera.width, height=camera.height,
                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.5), static=True)
            elif m.topic == "/osiris/keyframe/pose":
                T = pose_stamped_to_matrix(msg)
                rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            elif m.topic == "/osiris/keyframe/left/image_rect":
                img = image_to_numpy(msg)
                rgb = img[..., 2::-1] if img.ndim == 3 else img  # BGR(A) -> RGB
                image = rr.Image(np.ascontiguousarray(rgb)).compress(jpeg_quality=85)
                rec.log("world/camera/image/rgb", image)
            elif m.topic == "/osiris/keyframe/depth":
                depth = np.nan_to_num(image_to_numpy(msg))  # NaN (unknown) -> 0, rerun's "no depth"
                rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))
            elif m.topic == "/osiris/keyframe/semantics":
                rec.log("world/camera/image/semantics", rr.SegmentationImage(image_to_numpy(msg)))
            elif m.topic == "/osiris/mesh/updated_vertices":
                cloud = pointcloud2_to_array(msg)
                vertices.append(np.stack([cloud[k] for k in ("id", "x", "y", "z", "label")], axis=1))
                keyframes += 1
                if keyframes % map_every == 1:
                    _log_vertices(rr, rec, vertices)
            elif m.topic == "/osiris/mesh":  # the active mesh: every map_every-th, and the last
                meshes += 1
                last_mesh = msg
                if meshes % map_every == 1:
                    _log_mesh_marker(rr, rec, msg)
            elif m.topic == "/osiris/scene_graph":
                log_graph(rr, rec, GraphReader.from_text(msg.data))
        if vertices:
            _log_vertices(rr, rec, vertices)
        if last_mesh is not None:
            _log_mesh_marker(rr, rec, last_mesh)
        if trajectory:
            _log_trajectory(rr, rec, trajectory)
    mapped = np.concatenate(vertices)[:, 1:4] if vertices else np.asarray(trajectory, float).reshape(-1, 3)
    rec.send_blueprint(blueprint(mapped), make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()
    return Path(out_rrd)


def blueprint(points: np.ndarray):
    """The recording's layout: the 3D map + graph (eye above and to the side of ``points``' centre,
    looking down at ~45 deg), the keyframe image, its classes and its depth; time follows the end."""
    import rerun.blueprint as rrb

    eye = None
    if len(points):
        lo, hi = np.percentile(points, 2, axis=0), np.percentile(points, 98, axis=0)
        centre, reach = (lo + hi) / 2, max(float(np.max(hi[:2] - lo[:2])) / 2, 5.0)
        centre[2] = lo[2]
        eye = rrb.EyeControls3D(position=centre + np.array([-0.2, -1.4, 1.5]) * reach,
                                look_target=centre, eye_up=(0.0, 0.0, 1.0))
    image = "world/camera/image"
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="map and scene graph", eye_controls=eye,
                              contents=["+ world/**", f"- {image}/**"]),
            rrb.Vertical(
                rrb.Spatial2DView(origin=image, name="keyframe image", contents=["+ $origin/rgb"]),
                rrb.Spatial2DView(origin=image, name="classes", contents=["+ $origin/semantics"]),
                rrb.Spatial2DView(origin=image, name="depth", contents=["+ $origin/depth"]),
            ),
            column_shares=[3, 1],
        ),
        rrb.TimePanel(timeline="stamp", play_state="following", state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def _log_trajectory(rr, rec, trajectory: list) -> None:
    rec.log("world/trajectory", rr.LineStrips3D([trajectory], colors=(20, 20, 20), radii=0.03))


def _log_vertices(rr, rec, updates: list[np.ndarray]) -> None:
    """The map so far: the latest position and label of every vertex id."""
    arr = np.concatenate(updates)[::-1]
    _, last = np.unique(arr[:, 0], return_index=True)
    arr = arr[last]
    colors = class_palette()[arr[:, 4].astype(np.uint8)]
    rec.log("world/map/vertices", rr.Points3D(arr[:, 1:4], colors=colors, radii=0.025))


def _log_mesh_marker(rr, rec, marker) -> None:
    """A visualization_msgs/Marker TRIANGLE_LIST as a rerun mesh."""
    pts = np.array([(p.x, p.y, p.z) for p in marker.points], np.float32)
    if len(pts) < 3:
        return
    colors = (np.array([(c.r, c.g, c.b) for c in marker.colors]) * 255).astype(np.uint8) \
        if len(marker.colors) == len(pts) else None
    triangles = np.arange(len(pts) // 3 * 3).reshape(-1, 3)
    mesh = rr.Mesh3D(vertex_positions=pts, triangle_indices=triangles, vertex_colors=colors)
    rec.log("world/map/mesh", mesh)
