"""RViz markers of the scene graph (``osiris/scene_graph/markers``): one format, one module.

Nodes as spheres per layer (paths, plants, sections), planting lines and rows as segments at their
height, edges between layers above the mesh as thin grey lines; the first marker deletes the
previous array (``msg_adapters.markers`` builds the messages).
"""

from __future__ import annotations

import numpy as np
from visualization_msgs.msg import MarkerArray

from msg_adapters import markers as mk
from osiris_ros.graph.scene_graph import Layer, SceneGraph

LAYER_COLORS = {
    Layer.PATHS: (0.2, 0.5, 1.0),
    Layer.PLANTS: (0.1, 0.8, 0.1),
    Layer.LINES: (1.0, 0.6, 0.0),
    Layer.ROWS: (0.9, 0.1, 0.9),
    Layer.SECTIONS: (1.0, 1.0, 1.0),
}


def graph_markers(graph: SceneGraph, stamp_ns: int, frame_id: str) -> MarkerArray:
    """RViz markers: nodes as spheres per layer, lines and rows as segments, edges between layers."""
    out = [mk.delete_all_marker(stamp_ns, frame_id)]
    for layer, diameter in ((Layer.PATHS, 0.15), (Layer.PLANTS, 0.3), (Layer.SECTIONS, 1.0)):
        nodes = graph.nodes(layer)
        if nodes:
            centers = np.array([n.position for n in nodes])
            out.append(
                mk.sphere_list_marker(
                    centers, diameter, LAYER_COLORS[layer], stamp_ns, frame_id, ns=layer.name.lower()
                )
            )
    segments = {
        Layer.LINES: [[(*p, n.position[2]) for p in n.attrs.endpoints()] for n in graph.nodes(Layer.LINES)],
        Layer.ROWS: [
            [(*n.attrs.start, n.position[2]), (*n.attrs.end, n.position[2])] for n in graph.nodes(Layer.ROWS)
        ],
    }
    for layer, segs in segments.items():
        if segs:
            out.append(
                mk.line_list_marker(
                    np.array(segs), 0.1, LAYER_COLORS[layer], stamp_ns, frame_id, ns=layer.name.lower()
                )
            )
    edges = [
        (graph.node(a).position, graph.node(b).position)
        for a, b in graph.edges()
        if graph.node(a).layer != Layer.MESH and graph.node(b).layer != Layer.MESH
    ]
    if edges:
        out.append(
            mk.line_list_marker(np.array(edges), 0.02, (0.7, 0.7, 0.7, 0.6), stamp_ns, frame_id, ns="edges")
        )
    return mk.marker_array(out)
