"""Loading an ONNX model for onnxruntime (CPU), checked against its model card.

A model shipped in ``models/`` has a card beside it (``<name>.json``, ``osiris_model_card/1``) whose
``sha256`` must match the file: a truncated or swapped model is refused at start-up with one line,
instead of producing garbage. A user's own model (the ``grounded`` backend's exports, a depth model) may
come without a card; then only its input/output signature is checked by the backend that uses it.
Sessions use ``threads`` intra-op threads (1 by default: a 2-core robot runs many nodes).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_card(model_path: str | Path) -> dict[str, Any] | None:
    """The model card ``<model>.json`` beside ``model_path``, or None if there is none."""
    card = Path(model_path).with_suffix(".json")
    if not card.is_file():
        return None
    try:
        return json.loads(card.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"model card {card}: not JSON ({exc})") from exc


class OnnxModel:
    """An onnxruntime session plus the model's card (if any) and its input/output names."""

    def __init__(self, path: str | Path, threads: int = 1, require_card: bool = True) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"ONNX model {self.path}: file not found")
        self.card = read_card(self.path)
        if self.card is None and require_card:
            raise ValueError(
                f"ONNX model {self.path}: no model card {self.path.with_suffix('.json').name} beside it"
            )
        if self.card is not None and "sha256" in self.card:
            digest = sha256_of(self.path)
            if digest != self.card["sha256"]:
                raise ValueError(
                    f"ONNX model {self.path}: sha256 {digest[:16]}… does not match its model card "
                    f"({str(self.card['sha256'])[:16]}…): the file is damaged or not the documented model"
                )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(int(threads), 1)
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for bad files
            raise ValueError(f"ONNX model {self.path}: onnxruntime cannot load it: {exc}") from exc
        self.inputs = {i.name: i for i in self.session.get_inputs()}
        self.outputs = [o.name for o in self.session.get_outputs()]

    def require(self, inputs: dict[str, int], outputs: list[str], what: str) -> None:
        """Check input names and ranks and output names against a documented signature."""
        for name, rank in inputs.items():
            if name not in self.inputs:
                raise ValueError(f"{what} {self.path}: no input {name!r} (has {sorted(self.inputs)})")
            if len(self.inputs[name].shape) != rank:
                raise ValueError(
                    f"{what} {self.path}: input {name!r} has rank {len(self.inputs[name].shape)}, "
                    f"expected {rank}"
                )
        missing = [o for o in outputs if o not in self.outputs]
        if missing:
            raise ValueError(f"{what} {self.path}: no outputs {missing} (has {self.outputs})")

    def run(self, feeds: dict[str, np.ndarray], outputs: list[str] | None = None) -> list[np.ndarray]:
        return self.session.run(outputs, {k: v for k, v in feeds.items() if k in self.inputs})
