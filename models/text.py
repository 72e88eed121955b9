"""Instruction encoders, by registry name. The default works offline with no weights at all.

`hashed`: words are lower-cased, mapped through a small lexicon of manipulation synonyms
("grab" -> pick, "block" -> cube, "marker" -> goal ...) and crudely stemmed; the canonical words,
word bigrams and character trigrams of the raw words are signed-hashed (BLAKE2b, stable across
processes, unlike Python's `hash`) into a fixed-width vector, with function words down-weighted,
then L2-normalised. Paraphrases of one instruction thus land near each other and away from other
tasks' instructions, and an unseen word still shares character trigrams with its relatives.
Embeddings are cached per unique string.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Sequence

import torch

# Each group maps to its first word. Groups are kept to senses a tabletop instruction uses.
SYNONYM_GROUPS: tuple[tuple[str, ...], ...] = (
    ("pick", "grab", "grasp", "take", "seize", "get", "collect", "fetch"),
    ("lift", "raise", "elevate", "hoist", "bring", "carry", "hold", "transport"),
    ("push", "shove", "slide", "nudge", "press", "poke"),
    ("pull", "drag", "draw", "tug", "haul", "retrieve"),
    ("stack", "place", "put", "set", "pile", "rest", "lay", "deposit", "drop"),
    ("cube", "block", "box", "brick", "square", "object", "item"),
    (
        "goal",
        "target",
        "marker",
        "destination",
        "spot",
        "mark",
        "point",
        "location",
        "zone",
        "area",
        "region",
        "position",
    ),
    ("top", "above", "onto", "atop", "upon"),
    ("back", "backward", "backwards", "toward", "towards", "closer", "near", "behind"),
    ("red", "crimson", "scarlet"),
    ("green", "emerald", "lime"),
    ("blue", "azure", "navy"),
    ("up", "upward", "upwards", "high", "higher", "air"),
)
CANONICAL = {word: group[0] for group in SYNONYM_GROUPS for word in group[1:]}
STOP_WORDS = frozenset(
    "a an the it its to into in on of and then please robot arm with so that until at by from "
    "for this that there you your is be using use gently carefully".split()
)
STOP_WEIGHT = 0.2
BIGRAM_WEIGHT = 0.5
TRIGRAM_WEIGHT = 0.35


def _stem(word: str) -> str:
    for suffix in ("ing", "ed", "es", "s"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 3:
            return word[: -len(suffix)]
    return word


def _canonical(word: str) -> str:
    if word in CANONICAL:
        return CANONICAL[word]
    stem = _stem(word)
    return CANONICAL.get(stem, stem)


def _features(text: str) -> list[tuple[str, float]]:
    words = re.findall(r"[a-z]+", text.lower())
    canon = [_canonical(w) for w in words]
    feats: list[tuple[str, float]] = []
    for word in canon:
        feats.append((f"w:{word}", STOP_WEIGHT if word in STOP_WORDS else 1.0))
    content = [w for w in canon if w not in STOP_WORDS]
    feats += [(f"b:{a}_{b}", BIGRAM_WEIGHT) for a, b in zip(content, content[1:], strict=False)]
    for word in words:
        if word in STOP_WORDS:
            continue
        padded = f"<{word}>"
        grams = [padded[i : i + 3] for i in range(len(padded) - 2)]
        feats += [(f"c:{g}", TRIGRAM_WEIGHT / len(grams)) for g in grams]
    return feats


def _bucket(feature: str, dim: int) -> tuple[int, float]:
    digest = hashlib.blake2b(feature.encode(), digest_size=8).digest()
    value = int.from_bytes(digest, "little")
    return value % dim, 1.0 if (value >> 63) & 1 else -1.0


class HashedTextEncoder:
    """Deterministic, offline instruction embedding of width `dim`."""

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self._cache: dict[str, torch.Tensor] = {}

    def embed_one(self, text: str) -> torch.Tensor:
        if text not in self._cache:
            vec = torch.zeros(self.dim)
            for feature, weight in _features(text):
                index, sign = _bucket(feature, self.dim)
                vec[index] += sign * weight
            self._cache[text] = vec / vec.norm().clamp_min(1e-8)
        return self._cache[text]

    def __call__(self, texts: Sequence[str]) -> torch.Tensor:
        """[B] strings -> float32 [B, dim], rows of unit norm (zero for an empty string)."""
        return torch.stack([self.embed_one(t) for t in texts])


TextEncoder = Callable[[Sequence[str]], torch.Tensor]
TEXT_ENCODERS: dict[str, Callable[[int], TextEncoder]] = {"hashed": HashedTextEncoder}


def build_text_encoder(name: str, dim: int) -> TextEncoder:
    if name not in TEXT_ENCODERS:
        raise ValueError(f"text_encoder: expected one of {sorted(TEXT_ENCODERS)}, got {name!r}")
    return TEXT_ENCODERS[name](dim)
