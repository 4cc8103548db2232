"""Sentence embeddings of prompts: a BERT WordPiece tokenizer and the all-MiniLM-L6-v2 encoder (ONNX).

The tokenizer is BERT's (Devlin et al., 2019) "basic" pre-tokenisation (lower case, accents
stripped, punctuation and CJK characters split off, whitespace split) followed by greedy
longest-match-first WordPiece over the model's vocabulary (``##`` marks word continuations), framed
by ``[CLS]`` … ``[SEP]``. It reads only the vocabulary file, so nothing is downloaded, and it is
tested token for token against the reference implementation (HF ``tokenizers``).

The encoder is sentence-transformers' all-MiniLM-L6-v2 (Reimers & Gurevych 2019; Apache-2.0),
exported once to ONNX and int8-quantised (``scripts/export_text_encoder.py``, model card
``models/segmentation_text_encoder.json``): 6 layers, 384-d; mean pooling over the attention mask and
L2 normalisation give the sentence embedding, so the dot product of two embeddings is their cosine.
"""

from __future__ import annotations

import unicodedata
from functools import lru_cache
from pathlib import Path

import numpy as np

from osiris_ros.perception.onnx_model import OnnxModel, sha256_of

MODELS = Path(__file__).resolve().parents[3] / "models"
TEXT_ENCODER = MODELS / "segmentation_text_encoder.onnx"
VOCAB = MODELS / "segmentation_text_vocab.txt"


def _is_punctuation(ch: str) -> bool:
    cp = ord(ch)
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(ch).startswith("P")


def _is_cjk(cp: int) -> bool:
    return (
        0x4E00 <= cp <= 0x9FFF
        or 0x3400 <= cp <= 0x4DBF
        or 0x20000 <= cp <= 0x2A6DF
        or 0x2A700 <= cp <= 0x2B73F
        or 0x2B740 <= cp <= 0x2B81F
        or 0x2B820 <= cp <= 0x2CEAF
        or 0xF900 <= cp <= 0xFAFF
        or 0x2F800 <= cp <= 0x2FA1F
    )


class WordPieceTokenizer:
    """BERT uncased tokenizer over a ``vocab.txt`` (one token per line, line number = id)."""

    def __init__(self, vocab_path: str | Path, max_chars_per_word: int = 100) -> None:
        path = Path(vocab_path)
        if not path.is_file():
            raise ValueError(f"tokenizer vocabulary {path}: file not found")
        tokens = path.read_text(encoding="utf-8").split("\n")
        if tokens and tokens[-1] == "":
            tokens.pop()
        self.vocab = {t: i for i, t in enumerate(tokens)}
        for special in ("[CLS]", "[SEP]", "[UNK]", "[PAD]"):
            if special not in self.vocab:
                raise ValueError(f"tokenizer vocabulary {path}: no {special} token")
        self.cls, self.sep, self.unk = self.vocab["[CLS]"], self.vocab["[SEP]"], self.vocab["[UNK]"]
        self.max_chars = max_chars_per_word

    def basic_tokens(self, text: str) -> list[str]:
        """Lower-cased, accent-stripped words and punctuation marks."""
        out, word = [], []
        text = unicodedata.normalize("NFD", text.lower())
        for ch in text:
            cp = ord(ch)
            if cp == 0 or cp == 0xFFFD or (unicodedata.category(ch).startswith("C") and ch not in "\t\n\r"):
                continue
            if unicodedata.category(ch) == "Mn":  # combining accent
                continue
            if ch.isspace():
                if word:
                    out.append("".join(word))
                    word = []
            elif _is_punctuation(ch) or _is_cjk(cp):
                if word:
                    out.append("".join(word))
                    word = []
                out.append(ch)
            else:
                word.append(ch)
        if word:
            out.append("".join(word))
        return out

    def wordpieces(self, word: str) -> list[int]:
        if len(word) > self.max_chars:
            return [self.unk]
        ids, start = [], 0
        while start < len(word):
            end = len(word)
            while end > start:
                piece = word[start:end] if start == 0 else "##" + word[start:end]
                if piece in self.vocab:
                    ids.append(self.vocab[piece])
                    break
                end -= 1
            else:
                return [self.unk]
            start = end
        return ids

    def encode(self, text: str, max_length: int = 128) -> list[int]:
        """Token ids ``[CLS] … [SEP]`` of ``text`` (truncated to ``max_length``)."""
        ids = [i for w in self.basic_tokens(text) for i in self.wordpieces(w)]
        return [self.cls, *ids[: max_length - 2], self.sep]


class TextEncoder:
    """Unit-length 384-d sentence embeddings (cosine = dot product) of short texts."""

    def __init__(self, model: str | Path = TEXT_ENCODER, vocab: str | Path = VOCAB, threads: int = 1) -> None:
        self.model = OnnxModel(model, threads=threads)
        want = (self.model.card or {}).get("vocab_sha256")
        if want and sha256_of(Path(vocab)) != want:
            raise ValueError(f"tokenizer vocabulary {vocab}: sha256 does not match the encoder's model card")
        self.tokenizer = WordPieceTokenizer(vocab)

    def embed(self, texts: list[str] | tuple[str, ...]) -> np.ndarray:
        """(N, 384) float32 embeddings, one row per text."""
        if not texts:
            return np.zeros((0, 384), np.float32)
        ids = [self.tokenizer.encode(t) for t in texts]
        n = max(len(i) for i in ids)
        input_ids = np.zeros((len(ids), n), np.int64)
        mask = np.zeros((len(ids), n), np.int64)
        for k, seq in enumerate(ids):
            input_ids[k, : len(seq)] = seq
            mask[k, : len(seq)] = 1
        feeds = {"input_ids": input_ids, "attention_mask": mask, "token_type_ids": np.zeros_like(input_ids)}
        hidden = self.model.run(feeds)[0]  # (N, T, 384) last hidden state
        m = mask[..., None].astype(np.float32)
        pooled = (hidden * m).sum(axis=1) / np.maximum(m.sum(axis=1), 1e-9)
        return (pooled / np.maximum(np.linalg.norm(pooled, axis=1, keepdims=True), 1e-12)).astype(np.float32)


@lru_cache(maxsize=2)
def shared_encoder(threads: int = 1) -> TextEncoder:
    """One encoder per process (the prompt matching of every backend uses it at start-up)."""
    return TextEncoder(threads=threads)
