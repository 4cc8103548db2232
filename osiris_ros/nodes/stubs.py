"""Entry points of nodes whose issue is not done yet: they say so and exit with status 2.

depth_node, segmentation_node and mapping_node (semantic TSDF, mesh, ESDF, GVD) belong to
issues that have not been delivered; until then the pipeline runs on the simulator's ground
truth (see README, "What works today").
"""

from __future__ import annotations

import sys


def _not_implemented(node: str, what: str) -> None:
    print(
        f"osiris_ros {node}: not implemented yet ({what}); no delivered issue provides it. "
        "See README.md, 'What works today'.",
        file=sys.stderr,
    )
    sys.exit(2)


def depth_main() -> None:
    _not_implemented("depth_node", "stereo depth for keyframes")


def segmentation_main() -> None:
    _not_implemented("segmentation_node", "prompt-guided semantic segmentation")


def mapping_main() -> None:
    _not_implemented("mapping_node", "semantic TSDF, mesh, ESDF and GVD path graph")
