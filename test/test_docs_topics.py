"""Every topic the docs name is one of the code's topic defaults (osiris_ros/nodes/topics.py), written
relative as the code has it (``osiris/objects``, not ``/osiris/objects``), unless the sentence says what
a relative name resolves to."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest

from osiris_ros.nodes.topics import DEFAULTS

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# a pipeline topic: optional leading slash (and namespace), then one of our topic roots
ROOTS = "osiris|zed/zed_node|bag_player|ground_truth"
TOPIC = re.compile(r"(?<![\w.~-])((?:/[A-Za-z]\w*)*/?(?:" + ROOTS + r")/[\w/{},*\[\]]*)")


def _expand(name: str) -> list[str]:
    """``a/{left,right}/b[/compressed]`` -> every name it stands for (``[/compressed]`` optional)."""
    name = name.rstrip("/,.")
    alternatives = [[p] if i % 2 == 0 else p.split(",") for i, p in enumerate(re.split(r"[{}]", name))]
    names = ["".join(c) for c in itertools.product(*alternatives)]
    out = []
    for n in names:
        out += [n.replace("[/compressed]", ""), n.replace("[/compressed]", "/compressed")]
    return sorted(set(out))


def _topics(text: str) -> list[tuple[int, str, str]]:
    """(line number, name as written, the line) of every topic-like name in ``text``."""
    found = []
    for k, line in enumerate(text.splitlines(), 1):
        for m in TOPIC.finditer(line):
            if line[m.end():m.end() + 1] in (".",) and re.match(r"\.\w", line[m.end():]):
                continue  # a file name (osiris/foo.py), not a topic
            found.append((k, m.group(1), line))
    return found


KNOWN = set(DEFAULTS.values()) | {v + "/compressed" for v in DEFAULTS.values()}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_topic_in_the_docs_is_a_relative_name_of_the_code(doc: Path):
    problems = []
    for k, written, line in _topics(doc.read_text()):
        relative = written
        if written.startswith("/"):
            if "resolve" not in line and "without a namespace" not in line:
                problems.append(f"{doc.name}:{k}: {written} is absolute; write it relative, as the code")
                continue
            relative = re.sub(r"^(/[A-Za-z]\w*)*?/(?=osiris/|zed/|bag_player/)", "", written)
        if relative.endswith("*"):  # osiris/*: all of them
            assert any(v.startswith(relative[:-1]) for v in KNOWN), f"{doc.name}:{k}: {written}"
            continue
        for name in _expand(relative):
            if name not in KNOWN:
                problems.append(f"{doc.name}:{k}: {name} (from {written}) is not a topic of topics.py")
    assert not problems, "\n".join(problems)


def test_the_architecture_table_lists_every_stream():
    text = (ROOT / "docs" / "architecture.md").read_text()
    named = {n for _, w, _ in _topics(text) if not w.startswith("/") for n in _expand(w)}
    assert set(DEFAULTS.values()) <= named, sorted(set(DEFAULTS.values()) - named)
