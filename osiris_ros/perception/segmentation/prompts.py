"""A user's prompts matched to the segmenter's classes by sentence-embedding similarity.

Each class of ``osiris_ros.semantics`` has description phrases; a prompt is embedded with
all-MiniLM-L6-v2 (``text_encoder.py``) and scored against each class by its best cosine with that
class's descriptions. It takes the best class if that cosine reaches ``threshold`` (0.5: unrelated
phrases such as "spaceship" or "keyboard" score 0.3-0.45, farm words 0.55-1.0); otherwise start-up
fails with one line naming the prompt and its nearest class. The class ``unknown`` is never matched.
Only classes some prompt matched are output by a backend; pixels of other classes become 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from osiris_ros.semantics import CLASSES, SemanticClass

MATCH_THRESHOLD = 0.5


@dataclass(frozen=True)
class PromptMatch:
    prompt: str
    class_id: int
    class_name: str
    score: float  # cosine similarity with the class's nearest description


@dataclass(frozen=True)
class PromptTable:
    """The matched prompts and the class-id remapping they imply."""

    matches: tuple[PromptMatch, ...]

    @property
    def class_ids(self) -> frozenset[int]:
        return frozenset(m.class_id for m in self.matches)

    def ids_of(self, prompts: Sequence[str], what: str) -> frozenset[int]:
        """Class ids of ``prompts`` (each must be one of the matched prompts)."""
        by_prompt = {m.prompt: m.class_id for m in self.matches}
        unknown = [p for p in prompts if p not in by_prompt]
        if unknown:
            raise ValueError(f"{what}: {unknown} are not among the prompts {sorted(by_prompt)}")
        return frozenset(by_prompt[p] for p in prompts)

    def lut(self, n: int = 256) -> np.ndarray:
        """uint8 lookup: class id -> itself if prompted, else 0 (unknown)."""
        lut = np.zeros(n, np.uint8)
        for cid in self.class_ids:
            lut[cid] = cid
        return lut

    def describe(self) -> str:
        return ", ".join(f"{m.prompt!r}->{m.class_name} ({m.score:.2f})" for m in self.matches)


def match_prompts(
    prompts: Sequence[str],
    encoder,
    classes: Sequence[SemanticClass] = CLASSES,
    threshold: float = MATCH_THRESHOLD,
) -> PromptTable:
    """Match each prompt to a class (``encoder``: a ``TextEncoder``); ValueError if one matches none."""
    prompts = [str(p).strip() for p in prompts]
    if not prompts or any(not p for p in prompts):
        raise ValueError(f"prompts={list(prompts)!r}: expected a non-empty list of non-empty phrases")
    candidates = [c for c in classes if c.descriptions and c.name != "unknown"]
    phrases = [d for c in candidates for d in c.descriptions]
    owner = np.array([k for k, c in enumerate(candidates) for _ in c.descriptions])
    sims = encoder.embed(prompts) @ encoder.embed(phrases).T  # (P, D) cosines
    matches = []
    for prompt, row in zip(prompts, sims, strict=True):
        per_class = np.array([row[owner == k].max() for k in range(len(candidates))])
        best = int(per_class.argmax())
        cls = candidates[best]
        if per_class[best] < threshold:
            raise ValueError(
                f"prompt {prompt!r} matches no class (nearest {cls.name!r} at cosine {per_class[best]:.2f} < "
                f"{threshold}); the classes are {[c.name for c in candidates]}"
            )
        matches.append(PromptMatch(prompt, cls.id, cls.name, round(float(per_class[best]), 3)))
    return PromptTable(tuple(matches))
