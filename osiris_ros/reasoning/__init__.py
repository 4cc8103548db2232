"""Scene-level reasoning (paper III-E .. III-G): CORAL planting lines, rows, sections.

Entry point: :func:`osiris_ros.reasoning.scene.reason` / :class:`SceneReasoner` with a
:class:`SceneConfig` (the farm profile).
"""

from .lines import PlantingLine
from .rows import Row
from .scene import SceneConfig, SceneReasoner, SceneState, SceneStructure, reason
from .sections import Section

__all__ = ["PlantingLine", "Row", "Section", "SceneConfig", "SceneReasoner", "SceneState", "SceneStructure",
           "reason"]
