"""The one encoder interface every backend implements: tiles -> unit vectors, prompt -> unit vector.

An encoder takes ONE image and the boxes of every tile of every pyramid level, so that it can cut
and resize all tiles in one vectorised pass and run them through its model in one batched forward.
`score()` turns embeddings into the per-tile scores the fusion consumes; how depends on the
encoder's score mode (see visibility.py for why scores must be >= 0):

- "cosine":  s = <tile, prompt> (the paper's raw cosine),
- "shifted": s = (<tile, prompt> + 1) / 2, in [0, 1],
- "softmax": s = softmax_j(scale * <tile, t_j>)[prompt] over the prompt and the background
             captions t_j (building, tree, sky, ...): the probability that the tile shows the
             prompt rather than the background, in [0, 1]. Background captions closer than
             bg_exclude_cos to the prompt (synonyms of it) are left out of the competition.

Encoders record where their time went in `timing` (preprocess_ms, forward_ms) so the benchmark can
report the share of time outside the model forward.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class UngroundablePrompt(ValueError):
    """A closed-vocabulary encoder was asked for something it was never taught: it must say so and
    name what it knows, not invent a target (its scores for unknown words would be noise that the
    visibility test can still pass, i.e. a "visible" target at a made-up bearing)."""


@dataclass
class FrameAux:
    """Per-frame side inputs some encoders need (the oracle: sim segmentation and target kind)."""

    labels: np.ndarray | None = None
    classes: list[str] = field(default_factory=list)
    target_kind: str | None = None


class Encoder(ABC):
    """Base of every backend. Subclasses set `name` and implement the two encode methods."""

    name: str = "encoder"
    score_mode: str = "cosine"
    logit_scale: float = 100.0
    bg_exclude_cos: float = 0.8
    background: list[str]

    def __init__(self) -> None:
        self._text_cache: dict[str, np.ndarray] = {}
        self.timing: dict[str, float] = {"preprocess_ms": 0.0, "forward_ms": 0.0}
        self.background = []

    def check_prompt(self, prompt: str, target_kind: str | None = None, classes: list[str] | None = None) -> None:
        """Raise UngroundablePrompt when this encoder cannot ground `prompt` (closed vocabularies:
        compact, oracle); open-vocabulary encoders (hf) accept any non-blank text."""
        if not prompt.strip():
            raise UngroundablePrompt(f"{self.name} encoder: the prompt is blank")

    def known_prompts(self) -> list[str] | None:
        """What a closed-vocabulary encoder can be asked for (for help and error texts); None when
        the vocabulary is open."""
        return None

    @abstractmethod
    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: FrameAux | None = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB + (N, 4) boxes -> (N, D) float32 unit vectors."""

    @abstractmethod
    def _encode_texts(self, texts: list[str]) -> np.ndarray:
        """Uncached text encoding: list of strings -> (len, D) float32 unit vectors."""

    def encode_text(self, prompt: str) -> np.ndarray:
        """Prompt -> (D,) unit vector; cached, the text side runs once per prompt."""
        v = self._text_cache.get(prompt)
        if v is None:
            v = self._encode_texts([prompt])[0]
            self._text_cache[prompt] = v
        return v

    def _background_matrix(self, prompt: str) -> np.ndarray:
        key = "\x00bg\x00" + prompt
        m = self._text_cache.get(key)
        if m is None:
            # A background caption that means the same as the prompt (its own class's caption)
            # must not compete with it: drop those within bg_exclude_cos of the prompt.
            bg = [b for b in self.background if b != prompt]
            m = self._encode_texts(bg) if bg else np.zeros((0, 1), np.float32)
            if len(m):
                m = m[m @ self.encode_text(prompt) < self.bg_exclude_cos]
            self._text_cache[key] = m
        return m

    def score(self, emb: np.ndarray, prompt: str, aux: FrameAux | None = None) -> np.ndarray:
        """(N, D) tile embeddings -> (N,) scores for `prompt`, per the encoder's score mode."""
        t = self.encode_text(prompt)
        cos = emb @ t
        if self.score_mode == "cosine":
            return cos.astype(np.float64)
        if self.score_mode == "shifted":
            return (cos.astype(np.float64) + 1.0) / 2.0
        if self.score_mode == "softmax":
            bg = self._background_matrix(prompt)
            if bg.shape[0] == 0:
                raise ValueError(f"encoder {self.name}: score mode softmax needs background captions")
            logits = self.logit_scale * np.concatenate([cos[:, None], emb @ bg.T], axis=1).astype(np.float64)
            logits -= logits.max(axis=1, keepdims=True)
            e = np.exp(logits)
            return e[:, 0] / e.sum(axis=1)
        raise ValueError(f"unknown score mode {self.score_mode!r}")

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "score_mode": self.score_mode}


def l2_normalize(x: np.ndarray, axis: int = -1) -> np.ndarray:
    n = np.linalg.norm(x, axis=axis, keepdims=True)
    return (x / np.maximum(n, 1e-12)).astype(np.float32)
