"""Per-class intersection over union of class images (the segmentation figures of issue 8)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

# coarse groups the targets name: ground/path = every walkable or bare ground class
GROUPS: Mapping[str, tuple[str, ...]] = {
    "plant": ("plant", "fruit"),
    "ground": ("soil", "path", "grass"),
    "sky": ("sky",),
}


def confusion(pred: np.ndarray, truth: np.ndarray, n: int) -> np.ndarray:
    """(n, n) int64 counts, rows = truth, columns = prediction."""
    pred = np.asarray(pred, np.int64).ravel()
    truth = np.asarray(truth, np.int64).ravel()
    if pred.shape != truth.shape:
        raise ValueError(f"confusion: prediction {pred.shape} and truth {truth.shape} differ")
    return np.bincount(truth * n + np.clip(pred, 0, n - 1), minlength=n * n).reshape(n, n)


def _iou(c: np.ndarray, ids: Sequence[int]) -> float | None:
    ids = list(ids)
    inter = c[np.ix_(ids, ids)].sum()
    union = c[ids, :].sum() + c[:, ids].sum() - inter
    return round(float(inter / union), 4) if c[ids, :].sum() > 0 else None


def iou_table(c: np.ndarray, names: Sequence[str]) -> dict[str, float | None]:
    """IoU per class (None where the truth has no pixel of it) and per group of :data:`GROUPS`."""
    out: dict[str, float | None] = {name: _iou(c, [i]) for i, name in enumerate(names)}
    index = {name: i for i, name in enumerate(names)}
    for group, members in GROUPS.items():
        ids = [index[m] for m in members if m in index]
        if ids:
            out[f"group:{group}"] = _iou(c, ids)
    return out
