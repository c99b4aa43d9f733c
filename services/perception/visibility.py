"""Visibility detection (method §4): is the prompted target in view, partly, or not at all?

Per level l, over that level's tile scores s_l:

    mu_l = mean(s_l),  sigma_l = std(s_l) (population),  r_l = max(s_l) / (mu_l + eps)

and the level passes iff r_l > w_r(l) AND sigma_l > w_sigma(l); thresholds are per level and per
encoder, calibrated by `ezreal perception calibrate` (config perception.visibility.thresholds).

States (the project's rule; the paper names the three states but gives no rule for "partial"):
- visible:  the coarsest level passes, i.e. the level the anchor (and so the heading) comes from;
- partial:  the coarsest level fails but at least `partial_min_levels` finer levels pass: the target
            shows only as local evidence in small tiles (mostly hidden, or very far);
- occluded: no level passes (the paper's "fully occluded").
The paper's binary rule ("visible iff some level passes") is `state != "occluded"`.

Why the scores must be non-negative: r = max / mean is a sparsity ratio only when every score is
>= 0. With raw cosines that straddle 0, mu can be ~0 or negative and r explodes or flips sign. So
every encoder's scores are defined to be >= 0: the compact encoder's are probabilities (softmax of
the prompt against background captions), the oracle's are target pixel fractions, and hf cosines
can be shifted to (cos + 1) / 2 (score_mode "shifted") or softmaxed. Raw CLIP cosines (the paper's
choice) are positive in practice (~0.15-0.35), so r stays meaningful there too. mu + eps with eps
> 0 keeps an all-zero map (oracle, no target) at r = 0: occluded, never a division by zero; a map
whose mean is <= -eps (raw cosines of an unsuited encoder) also reads r = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

State = Literal["visible", "partial", "occluded"]
# The paper's binary "visible" (some level passes): what every benchmark counts as a detection or
# a re-observation. Only the planner's stopping rule asks for the stricter "visible".
PAPER_VISIBLE: frozenset[str] = frozenset({"visible", "partial"})


@dataclass(frozen=True)
class Stats:
    """One level's evidence: mu, sigma, sparsity ratio r, max, and whether it passed its thresholds."""

    level: int
    mu: float
    sigma: float
    r: float
    max: float
    passed: bool


def level_stats(scores: np.ndarray, eps: float = 1e-6) -> tuple[float, float, float, float]:
    """(mu, sigma, r, max) of one level's score map."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    mu = float(s.mean())
    sigma = float(s.std())
    mx = float(s.max())
    den = mu + eps
    # r is a sparsity ratio only for a positive mean; a score map outside that domain reads r = 0.
    r = mx / den if den > 0 else 0.0
    return mu, sigma, r if np.isfinite(r) else 0.0, mx


def levels_pass(r: np.ndarray, sigma: np.ndarray, thresholds: Sequence[tuple[float, float]]) -> np.ndarray:
    """The per-level test of `evaluate` for many frames at once: (frames, levels) bool from their
    r and sigma (frames, levels) and one (w_r, w_sigma) per level. For the searches over
    thresholds (calibration.py, ezreal/eval/threshold_frontier.py), which re-test the same stats."""
    w = np.asarray(thresholds, dtype=np.float64)
    return (np.asarray(r) > w[:, 0]) & (np.asarray(sigma) > w[:, 1])


def evaluate(
    maps: Sequence[np.ndarray],
    thresholds: Sequence[tuple[float, float]],
    eps: float = 1e-6,
    partial_min_levels: int = 1,
) -> tuple[State, list[Stats]]:
    """Apply §4 to each level's map (finest first; thresholds (w_r, w_sigma) per level)."""
    if len(thresholds) < len(maps):
        raise ValueError(f"{len(maps)} levels but only {len(thresholds)} thresholds")
    stats = []
    for i, m in enumerate(maps):
        mu, sigma, r, mx = level_stats(m, eps)
        w_r, w_s = thresholds[i]
        stats.append(Stats(i, mu, sigma, r, mx, bool(r > w_r and sigma > w_s)))
    return classify(stats, partial_min_levels), stats


def classify(stats: Sequence[Stats], partial_min_levels: int = 1) -> State:
    """The documented rule above: coarsest passes -> visible; enough finer ones -> partial."""
    if stats[-1].passed:
        return "visible"
    if sum(s.passed for s in stats[:-1]) >= partial_min_levels:
        return "partial"
    return "occluded"
