"""Feature-level re-identification (method §7): is this high-scoring tile the target we saw before?

A candidate tile (its embedding e and its prompt score p) is checked against the descriptors D_k of
the reference keyframes (the anchor tiles of clear sightings): the committed keyframes stamped
before the request's reference_before, never provisional ones nor the candidate's own frame (the
index is built by impls.MemoryCore). With unit vectors,

    cos_k       = <e / |e|, D_k / |D_k|>
    consistency = max_k cos_k                       (consistency = "max", the default)
                | sum_k v_k cos_k                   (consistency = "weighted_mean"; v_k = the
                                                     keyframes' saliency weights, normalised)
    p_min       = max(min_prompt_score, prompt_score_ratio * sum_k v_k s_k)
    is_target   = p >= p_min  AND  consistency >= min_consistency(encoder of the keyframes)

where s_k are the keyframes' own anchor scores. The relative half of p_min is what makes the
prompt test encoder-agnostic: the compact encoder's softmax scores, CLIP cosines and the oracle's
pixel fractions live on different scales, but a candidate scored by the same encoder and fusion as
the keyframes (the planner sends the frame's anchor score) can be compared with what a clear
sighting scored. min_prompt_score is an absolute floor on top (0 by default).

Both halves are required: a tile similar to the prompt but unlike what we saw is a look-alike
(another water tower), and a tile like the stored view but not like the prompt is a false match of
the background the keyframe tile also held. "max" is the default because the target's look changes
with viewpoint and distance: the closest stored view is the relevant one.

With no keyframe descriptors (empty window, or an encoder that sends none) nothing can be
re-identified: every verdict is not-target with that reason. Pure: numpy in, verdicts out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.memory.config import ReidParams
from services.memory.keyframes import Keyframe
from shared.messages import ReidVerdict


class ReidError(ValueError):
    """A request that cannot be scored against this window (e.g. a descriptor size mismatch)."""


@dataclass(frozen=True, eq=False)
class ReidIndex:
    """An immutable snapshot of the window's descriptors: the queryable reads it from its own thread
    while the node loop builds the next one, so no lock is needed (one reference swap)."""

    descriptors: np.ndarray  # (K, D) float32, unit rows
    weights: np.ndarray  # (K,) float64, sum 1 (or empty)
    keyframe_count: int  # window length, including keyframes without a descriptor
    score_ref: float = 0.0  # sum_k v_k s_k: the keyframes' weighted mean anchor score
    encoder: str = ""  # whose descriptors these are: its calibrated min_consistency applies

    @staticmethod
    def empty() -> ReidIndex:
        return ReidIndex(np.zeros((0, 0), np.float32), np.zeros(0), 0)

    @staticmethod
    def from_keyframes(keyframes: list[Keyframe], saliency: np.ndarray | None = None) -> ReidIndex:
        """Descriptors of the newest keyframe's size (memory passes one encoder's keyframes: after a
        swap, the new encoder's first sighting is trusted, and its keyframes become the reference)."""
        units = [(i, k.unit_descriptor) for i, k in enumerate(keyframes) if k.unit_descriptor is not None]
        if not units:
            return ReidIndex(np.zeros((0, 0), np.float32), np.zeros(0), len(keyframes))
        dim = units[-1][1].size
        units = [(i, u) for i, u in units if u.size == dim]
        D = np.stack([u for _, u in units]).astype(np.float32)
        picked = [i for i, _ in units]
        v = np.ones(len(units)) if saliency is None else np.asarray(saliency, dtype=float)[picked]
        v = v / v.sum() if v.sum() > 0 else np.full(len(units), 1.0 / len(units))
        scores = np.array([keyframes[i].score for i in picked], dtype=float)
        return ReidIndex(D, v, len(keyframes), float(v @ scores), keyframes[picked[-1]].encoder)

    @property
    def dim(self) -> int:
        return int(self.descriptors.shape[1]) if self.descriptors.shape[0] else 0


def consistency(index: ReidIndex, embeddings: np.ndarray, mode: str) -> np.ndarray:
    """Per candidate consistency with the stored descriptors (module equation); NaN for a zero
    embedding. Raises ReidError when the embedding size differs from the stored descriptors'."""
    E = np.asarray(embeddings, dtype=np.float32)
    if E.ndim != 2:
        raise ReidError(f"embeddings must be 2-D, got {E.ndim}-D")
    if index.dim == 0 or E.shape[0] == 0:
        return np.full(E.shape[0], np.nan)
    if E.shape[1] != index.dim:
        raise ReidError(f"embedding size {E.shape[1]} differs from the keyframe descriptors' {index.dim}")
    n = np.linalg.norm(E, axis=1)
    ok = n > 1e-12
    U = np.zeros_like(E)
    U[ok] = E[ok] / n[ok, None]
    cos = (U @ index.descriptors.T).astype(float)  # (M, K)
    out = cos.max(axis=1) if mode == "max" else cos @ index.weights
    out = np.clip(out, -1.0, 1.0)
    out[~ok] = np.nan
    return out


def prompt_threshold(index: ReidIndex, params: ReidParams) -> float:
    """p_min of the module equation (just the absolute floor while there are no keyframes)."""
    if index.dim == 0:
        return params.min_prompt_score
    return max(params.min_prompt_score, params.prompt_score_ratio * index.score_ref)


def verdicts(index: ReidIndex, embeddings: np.ndarray, prompt_scores: list[float],
             params: ReidParams) -> list[ReidVerdict]:
    """One verdict per candidate, in request order."""
    cons = consistency(index, embeddings, params.consistency)
    p_min = prompt_threshold(index, params)
    c_min = params.threshold(index.encoder)
    out = []
    for c, p in zip(cons, prompt_scores, strict=True):
        reasons = []
        if index.dim == 0:
            reasons.append("no keyframe descriptors")
        elif not np.isfinite(c):
            reasons.append("candidate embedding is zero")
        elif c < c_min:
            reasons.append(f"consistency {c:.3f} < {c_min:.3f}")
        if p < p_min:
            reasons.append(f"prompt score {p:.3f} < {p_min:.3f}")
        c_out = float(c) if np.isfinite(c) else 0.0
        out.append(ReidVerdict(consistency=c_out, prompt_score=float(p), is_target=not reasons,
                               reason="; ".join(reasons) if reasons else "target"))
    return out


def not_target_verdicts(prompt_scores: list[float], reason: str) -> list[ReidVerdict]:
    """Every candidate rejected for one reason (the fixed-heading baseline has no re-ID)."""
    return [ReidVerdict(consistency=0.0, prompt_score=float(p), is_target=False, reason=reason)
            for p in prompt_scores]
