"""Evaluation: the paper's metrics (IV-B) against an ``osiris_ground_truth/1`` document."""

from .ground_truth import GroundTruth, load_ground_truth, perturb_plants
from .metrics import EstimatedStructure, evaluate, object_metrics, set_precision_recall, structure_metrics

__all__ = ["EstimatedStructure", "GroundTruth", "evaluate", "load_ground_truth", "object_metrics",
           "perturb_plants", "set_precision_recall", "structure_metrics"]
