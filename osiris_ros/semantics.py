"""The semantic class table shared by the segmentation backends, the TSDF and the clustering.

Class ids are what `/osiris/keyframe/semantics` (mono8) carries. `descriptions` are the phrases
the segmentation backends embed (all-MiniLM-L6-v2, `perception/segmentation/prompts.py`) so that a
user's own prompt ("blueberry bush", "dirt track") is matched to a class; `prompts` are the
Grounding-DINO-style keywords of the paper (III-A). `produce` marks the classes whose mesh vertices
become plant objects (III-C), `traversable` the ground a robot may drive on; segmentation_node's
`prompts`, `produce` and `traversable` parameters (`config/osiris.yaml`) choose them per farm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    prompts: tuple[str, ...]
    produce: bool = False
    traversable: bool = False
    descriptions: tuple[str, ...] = ()


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unknown", ()),  # everything else (windbreak trees, buildings): never prompted
    SemanticClass(
        1, "soil", ("soil", "ground"),
        descriptions=("soil", "bare soil", "earth", "bare ground", "tilled soil", "mud", "planting bed"),
    ),
    SemanticClass(
        2, "path", ("paths",), traversable=True,
        descriptions=("path", "dirt track", "track", "road", "trail", "lane", "tractor track", "gravel path"),
    ),
    SemanticClass(
        3, "plant", ("plants", "bushes"), produce=True,
        descriptions=(
            "plant", "crop plant", "bush", "shrub", "berry bush", "fruit bush", "vine", "grapevine",
            "grape vine", "fruit tree", "foliage", "leaves", "canopy", "hedge", "crop",
        ),
    ),
    SemanticClass(
        4, "fruit", ("fruits",), produce=True,
        descriptions=("fruit", "berries", "ripe berries", "berry", "grapes", "bunch of grapes", "produce"),
    ),
    SemanticClass(
        5, "post", ("posts", "trellis"),
        descriptions=("post", "trellis post", "pole", "stake", "fence post", "trellis", "wooden post"),
    ),
    SemanticClass(6, "sky", ("sky",), descriptions=("sky", "clouds", "blue sky")),
    SemanticClass(
        7, "grass", ("grass",), traversable=True,
        descriptions=("grass", "lawn", "weeds", "turf", "cover crop"),
    ),
)

CLASS_BY_NAME: dict[str, SemanticClass] = {c.name: c for c in CLASSES}
PRODUCE_IDS: frozenset[int] = frozenset(c.id for c in CLASSES if c.produce)
TRAVERSABLE_IDS: frozenset[int] = frozenset(c.id for c in CLASSES if c.traversable)

#: display colour (RGB) of each class id, the same everywhere a class is drawn: the mesh (PLY and the
#: RViz marker), the rerun recording, segmentation overlays (scripts/segment_images.py); unknown grey
CLASS_COLOURS: dict[int, tuple[int, int, int]] = {
    0: (128, 128, 128), 1: (140, 100, 60), 2: (200, 180, 120), 3: (40, 170, 40),
    4: (200, 30, 90), 5: (230, 120, 30), 6: (120, 180, 250), 7: (110, 200, 90),
}


def class_palette() -> np.ndarray:
    """(256, 3) uint8 RGB per mono8 class id: :data:`CLASS_COLOURS`, grey for ids without a colour."""
    palette = np.full((256, 3), 128, dtype=np.uint8)
    for cid, rgb in CLASS_COLOURS.items():
        palette[cid] = rgb
    return palette
