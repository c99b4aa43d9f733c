"""`oracle`: tile scores from the simulator's ground-truth segmentation (an upper bound).

Score of a tile = the fraction of its pixels labelled as the goal's target, in [0, 1], so the
navigation stack can be tested apart from perception. Its "embedding" of a tile is the tile's
L2-normalised label histogram over the 256 possible labels: a real descriptor (two views of the
same object give similar histograms) so keyframes and re-identification work with it too.

Which label is the target: the label whose class name (Segmentation.classes / truth.json) matches
the goal's target_kind (exact, then the kind contained in the name); without a target_kind, the
class whose name (underscores as spaces) occurs in the prompt. A goal that names no class is
rejected (check_prompt) with the classes of the segmentation, instead of an all-zero map that reads
"occluded" for ever.
"""

from __future__ import annotations

import time

import numpy as np

from services.perception.encoders.base import Encoder, FrameAux, UngroundablePrompt, l2_normalize

N_LABELS = 256


def target_label(classes: list[str], target_kind: str | None, prompt: str = "") -> int | None:
    names = [c.lower() for c in classes]
    if target_kind:
        k = target_kind.lower()
        for cand in (k, k.replace("_", " ")):
            if cand in names:
                return names.index(cand)
        for i, n in enumerate(names):
            if k in n or k.replace("_", " ") in n.replace("_", " "):
                return i
        return None
    p = " ".join(prompt.lower().replace("_", " ").split())
    best, best_len = None, 0
    for i, n in enumerate(names):
        nn_ = n.replace("_", " ")
        if nn_ and nn_ in p and len(nn_) > best_len:
            best, best_len = i, len(nn_)
    return best


class OracleEncoder(Encoder):
    name = "oracle"
    score_mode = "fraction"

    def __init__(self) -> None:
        super().__init__()
        self.dim = N_LABELS
        self._label: int | None = None

    def check_prompt(self, prompt: str, target_kind: str | None = None, classes: list[str] | None = None) -> None:
        """Grounded iff the goal's target_kind or the prompt names one of the segmentation's classes;
        without the classes (no segmentation seen yet) only a blank prompt can be judged."""
        super().check_prompt(prompt)
        if not classes or target_label(classes, target_kind, prompt) is not None:
            return
        named = f"target kind {target_kind!r}" if target_kind else f"the prompt {prompt!r}"
        raise UngroundablePrompt(
            f"oracle encoder cannot ground {named}: the segmentation's classes are "
            f"{', '.join(c.replace('_', ' ') for c in classes)} (name one of them, or set the goal's target_kind)")

    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: FrameAux | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        if aux is None or aux.labels is None:
            raise ValueError("the oracle encoder needs the frame's segmentation (camera/segmentation or seg.png)")
        labels = aux.labels
        hist = np.zeros((len(boxes), N_LABELS), np.float32)
        for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes, dtype=np.int64)):
            hist[i] = np.bincount(labels[y0:y1, x0:x1].ravel(), minlength=N_LABELS)[:N_LABELS]
        self.timing = {"preprocess_ms": 0.0, "forward_ms": (time.perf_counter() - t0) * 1e3}
        return l2_normalize(hist)

    def _encode_texts(self, texts: list[str]) -> np.ndarray:
        v = np.zeros((len(texts), N_LABELS), np.float32)
        v[:, self._label if self._label is not None else 0] = 1.0
        return v

    def score(self, emb: np.ndarray, prompt: str, aux: FrameAux | None = None) -> np.ndarray:
        """Target pixel fraction per tile: hist[label] / sum(hist), recovered from the unit histogram."""
        label = None
        if aux is not None:
            label = target_label(aux.classes, aux.target_kind, prompt)
        if label != self._label:
            self._label = label
            self._text_cache.clear()
        if label is None:
            return np.zeros(len(emb), np.float64)
        e = emb.astype(np.float64)
        total = e.sum(axis=1)  # proportional to the pixel count; the norm cancels in the ratio
        return np.divide(e[:, label], total, out=np.zeros(len(e)), where=total > 0)
