"""The semantic class table shared by the segmentation backends, the TSDF and the clustering.

Class ids are what `/osiris/keyframe/semantics` (mono8) carries. The prompts are the
Grounding-DINO-style keywords of the paper (III-A) that map onto each class; `produce` marks the
classes whose mesh vertices become plant objects (III-C). The table is overridable from
`config/osiris.yaml` (`classes` parameter of the segmentation and clustering nodes).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    prompts: tuple[str, ...]
    produce: bool = False
    traversable: bool = False


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unknown", ()),
    SemanticClass(1, "soil", ("soil", "ground")),
    SemanticClass(2, "path", ("paths",), traversable=True),
    SemanticClass(3, "plant", ("plants", "bushes"), produce=True),
    SemanticClass(4, "fruit", ("fruits",), produce=True),
    SemanticClass(5, "post", ("posts", "trellis")),
    SemanticClass(6, "sky", ("sky",)),
    SemanticClass(7, "grass", ("grass",), traversable=True),
)

CLASS_BY_NAME: dict[str, SemanticClass] = {c.name: c for c in CLASSES}
PRODUCE_IDS: frozenset[int] = frozenset(c.id for c in CLASSES if c.produce)
TRAVERSABLE_IDS: frozenset[int] = frozenset(c.id for c in CLASSES if c.traversable)
