"""Hierarchical target-saliency fusion (method §2), the paper's equations in one place.

For a parent tile p with 2x2 child set C(p) at the finer level:

    sigma_hat(p) = clip(std(C(p)), 0, 1)        population std (ddof=0) of the children's scores
    beta(p)      = base ** sigma_hat(p)         one base per level transition (1.5 by default)
    T1 -> T2:  s2'(p) = s2(p) + beta(p) * (sum of the TOP-2 child scores s1 in C(p))
    T2 -> T3:  s3'(p) = s3(p) + beta(p) * (the TOP-1 child score s2' in C(p))

At each transition sigma is the std of the children actually being aggregated at that step: the raw
s1 children for T1 -> T2, the already fused s2' children for T2 -> T3 (as the released code does).
A peaked child set (one tile much more prompt-like than its siblings) amplifies its parent; a flat one
(uniform sky, a wall) does not. Everything is vectorised: a (2R, 2C) child map becomes (R, C, 4) child
sets by one reshape, no Python loop over tiles.

Ablations (method §2): no amplification = beta fixed at 1; no hierarchical fusion = the coarse level
keeps its raw scores (s3' = s3); no pyramid is handled by the pipeline (only the coarse level exists).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def child_sets(child: np.ndarray) -> np.ndarray:
    """(2R, 2C) -> (R, C, 4): the 2x2 children of each parent, row-major within the block."""
    h, w = child.shape
    if h % 2 or w % 2:
        raise ValueError(f"child map {child.shape} is not 2x the parent grid")
    return child.reshape(h // 2, 2, w // 2, 2).transpose(0, 2, 1, 3).reshape(h // 2, w // 2, 4)


def amplification(children: np.ndarray, base: float, enabled: bool = True) -> np.ndarray:
    """beta = base ** clip(std(children), 0, 1), per parent; 1 everywhere when disabled."""
    if not enabled:
        return np.ones(children.shape[:-1], dtype=np.float64)
    sigma_hat = np.clip(np.std(children, axis=-1), 0.0, 1.0)
    return np.power(float(base), sigma_hat)


def fuse_step(parent: np.ndarray, child: np.ndarray, base: float, top_k: int, amplify: bool = True) -> np.ndarray:
    """One transition: parent' = parent + beta * (sum of the top_k children)."""
    parent = np.asarray(parent, dtype=np.float64)
    sets = child_sets(np.asarray(child, dtype=np.float64))
    if sets.shape[:2] != parent.shape:
        raise ValueError(f"child map implies parents {sets.shape[:2]}, got parent map {parent.shape}")
    top = np.sort(sets, axis=-1)[..., -top_k:].sum(axis=-1)
    return parent + amplification(sets, base, amplify) * top


def fuse(s1: np.ndarray, s2: np.ndarray, s3: np.ndarray, base12: float = 1.5, base23: float = 1.5
         ) -> tuple[np.ndarray, np.ndarray]:
    """The paper's three-level fusion: (s1, s2, s3) of shapes (4R,4C), (2R,2C), (R,C) -> (s2', s3')."""
    s1, s2, s3 = (np.asarray(a, dtype=np.float64) for a in (s1, s2, s3))
    R, C = s3.shape
    if s2.shape != (2 * R, 2 * C) or s1.shape != (4 * R, 4 * C):
        raise ValueError(f"shapes {s1.shape}, {s2.shape}, {s3.shape} are not (4R,4C), (2R,2C), (R,C)")
    s2f = fuse_step(s2, s1, base12, top_k=2)
    s3f = fuse_step(s3, s2f, base23, top_k=1)
    return s2f, s3f


def fuse_pyramid(
    raw: Sequence[np.ndarray],
    bases: Sequence[float] = (1.5, 1.5),
    top_k: Sequence[int] = (2, 1),
    amplify: bool = True,
    hierarchical: bool = True,
) -> list[np.ndarray]:
    """Any number of dyadic levels, finest first -> fused maps (the finest is returned unchanged).

    With the defaults and three levels this is exactly `fuse`. `hierarchical=False` returns the raw
    maps (the "w/o hierarchical fusion" ablation: the anchor comes from raw s3).
    """
    fused = [np.asarray(raw[0], dtype=np.float64)]
    for i in range(1, len(raw)):
        if not hierarchical:
            fused.append(np.asarray(raw[i], dtype=np.float64))
            continue
        fused.append(fuse_step(raw[i], fused[i - 1], bases[i - 1], top_k[i - 1], amplify))
    return fused
