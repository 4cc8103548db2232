"""Prompts reach the segmenter for real: our WordPiece tokenizer equals the reference one, the int8
MiniLM encoder ranks meanings, the user's words match the right classes, nonsense is refused."""

from __future__ import annotations

import numpy as np
import pytest

from osiris_ros.perception.onnx_model import OnnxModel, sha256_of
from osiris_ros.perception.segmentation.base import DEFAULT_PROMPTS
from osiris_ros.perception.segmentation.prompts import match_prompts
from osiris_ros.perception.segmentation.text_encoder import (
    TEXT_ENCODER,
    VOCAB,
    WordPieceTokenizer,
    shared_encoder,
)

TEXTS = [
    "blueberry bush",
    "Grapevine",
    "ripe berries",
    "dirt track",
    "trellis post",
    "Café naïve, résumé!",
    "a low-growing green shrub; (pruned) 2x/year",
    "strawberries&cream",
    "ünïcödé ÀÉÎ",
    "草莓 plant",
    "supercalifragilisticexpialidocious",
    "   spaced\tout\nwords  ",
    "U.S.A. rows #3-4",
    "",
]


def test_wordpiece_equals_the_reference_tokenizer():
    tokenizers = pytest.importorskip("tokenizers", reason="the [train] extra brings the reference tokenizer")
    ref = tokenizers.BertWordPieceTokenizer(str(VOCAB), lowercase=True, strip_accents=None, clean_text=True)
    ours = WordPieceTokenizer(VOCAB)
    for text in TEXTS:
        assert ours.encode(text) == ref.encode(text).ids, text


def test_encoder_model_card_and_meaning():
    model = OnnxModel(TEXT_ENCODER)
    assert model.card["sha256"] == sha256_of(TEXT_ENCODER)
    enc = shared_encoder()
    e = enc.embed(["blueberry bush", "berry shrub", "gravel road", "dirt track"])
    assert np.allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
    sim = e @ e.T
    assert sim[0, 1] > sim[0, 2] + 0.2 and sim[3, 2] > sim[3, 0] + 0.2


def test_user_prompts_match_their_classes():
    table = match_prompts(
        [*DEFAULT_PROMPTS, "gravel road", "wooden stake", "weeds", "bunch of grapes"], shared_encoder()
    )
    got = [m.class_name for m in table.matches]
    assert got == [
        "plant",
        "plant",
        "fruit",
        "path",
        "post",
        "soil",
        "grass",
        "sky",
        "path",
        "post",
        "grass",
        "fruit",
    ]
    assert table.ids_of(["grapevine", "ripe berries"], "produce") == {3, 4}
    lut = table.lut()
    assert lut[3] == 3 and lut[0] == 0
    only = match_prompts(["grapevine"], shared_encoder())
    assert only.lut()[2] == 0 and only.lut()[3] == 3  # unprompted classes are not output


@pytest.mark.parametrize("bad", ["spaceship", "kitchen sink", "keyboard"])
def test_a_prompt_that_matches_nothing_is_refused(bad):
    with pytest.raises(ValueError, match=f"prompt '{bad}' matches no class"):
        match_prompts(["grapevine", bad], shared_encoder())


def test_damaged_model_is_refused(tmp_path):
    bad = tmp_path / "segmentation_text_encoder.onnx"
    bad.write_bytes(TEXT_ENCODER.read_bytes()[:-10] + b"0123456789")
    (tmp_path / "segmentation_text_encoder.json").write_text(TEXT_ENCODER.with_suffix(".json").read_text())
    with pytest.raises(ValueError, match="does not match its model card"):
        OnnxModel(bad)
