"""Heading fusion under occlusion (method §6): one weighted mean of unit vectors, in one place.

The equation, exactly as `fuse()` implements it. For keyframes i = 1..K of the window, with world
unit directions d_i, stamps t_i, sparsity ratios r_i and level std sigma_i of their anchor level,
evaluated at the current message stamp t (sim time in lockstep, never wall time):

    a_i = max(t - t_i, 0)                                  age of keyframe i
    s_i = max( max(r_i, 0)^p_r * max(sigma_i, 0)^p_s , eps )  saliency (p_r = r_exponent,
                                                           p_s = sigma_exponent, eps = saliency_floor;
                                                           capped at SALIENCY_MAX, see saliency())
    g_i = 2^(-a_i / h)   if a_i <= A_max,  else 0          decay (h = half_life_s, A_max = max_age_s)
    w_i = s_i g_i / sum_j s_j g_j                          weights, normalised: sum_i w_i = 1
    m   = sum_i w_i d_i                                    weighted resultant vector (3-D)
    R   = |m|                                              resultant length in [0, 1]: agreement
    d   = m / R,   theta = atan2(d_y, d_x)                 fused direction and bearing
    c   = R * 2^(-a_newest / h_c)                          confidence (h_c = confidence_half_life_s)

Why unit vectors and not angles: the mean of +179 deg and -179 deg is 180 deg, but the mean of the
numbers is 0 deg, the opposite direction. Averaging vectors is wrap-safe by construction.

Why an exponential decay: normalised, 2^(-a_i/h) / sum_j 2^(-a_j/h) does not depend on t, only on
the keyframes' relative ages, so a fused heading held through a long occlusion stays put (no drift
as time passes); time only lowers the confidence. A keyframe older than A_max drops out entirely;
when none is left there is no fused heading (source "none"). When R < min_resultant the directions
cancel out (e.g. two opposite sightings): d is then the newest usable keyframe's direction and c = 0.

With p_r = p_s = 0 and h large this reduces to the released code's unweighted circular mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.memory.config import FusionParams


@dataclass(frozen=True, eq=False)
class FusedHeading:
    direction: np.ndarray  # (3,) unit
    bearing: float
    resultant: float  # R
    confidence: float  # c
    weights: np.ndarray  # (K,) w_i, sum 1 (zeros for keyframes past max_age_s)


# Larger than any real r^p_r sigma^p_s, small enough that a window of them sums finitely.
SALIENCY_MAX = 1e150


def saliency(r: np.ndarray, sigma: np.ndarray, params: FusionParams) -> np.ndarray:
    """s_i of the module equation, capped at SALIENCY_MAX. Why the cap: r and sigma are only
    required to be finite, and a huge pair overflows the product to inf (or 0 x inf to NaN); one
    such keyframe made the weights' sum non-finite, so the whole window lost its heading, also after
    a restart (found in review). Capped, it weighs as the most salient keyframe can."""
    r = np.maximum(np.asarray(r, dtype=float), 0.0)
    sigma = np.maximum(np.asarray(sigma, dtype=float), 0.0)
    with np.errstate(over="ignore", invalid="ignore"):
        s = np.power(r, params.r_exponent) * np.power(sigma, params.sigma_exponent)
    s = np.nan_to_num(s, nan=params.saliency_floor, posinf=SALIENCY_MAX)  # NaN: 0 x inf, r or sigma 0
    return np.clip(s, params.saliency_floor, SALIENCY_MAX)


def decay(ages: np.ndarray, params: FusionParams) -> np.ndarray:
    """g_i of the module equation."""
    ages = np.maximum(np.asarray(ages, dtype=float), 0.0)
    g = np.power(2.0, -ages / params.half_life_s)
    return np.where(ages <= params.max_age_s, g, 0.0)


def fusion_weights(r: np.ndarray, sigma: np.ndarray, ages: np.ndarray, params: FusionParams) -> np.ndarray:
    """w_i: saliency times decay, normalised to sum to one (all zeros if every keyframe is too old)."""
    raw = saliency(r, sigma, params) * decay(ages, params)
    total = float(raw.sum())
    if total <= 0.0 or not math.isfinite(total):
        return np.zeros_like(raw)
    return raw / total


def weighted_resultant(directions: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, float]:
    """m = sum w_i d_i and R = |m|."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    m = (np.asarray(weights, dtype=float)[:, None] * d).sum(axis=0)
    return m, float(np.linalg.norm(m))


def fuse(
    directions: np.ndarray,
    stamps: np.ndarray,
    r: np.ndarray,
    sigma: np.ndarray,
    now: float,
    params: FusionParams,
) -> FusedHeading | None:
    """The module equation over one window (oldest first); None when no keyframe is usable."""
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    if directions.shape[0] == 0:
        return None
    stamps = np.asarray(stamps, dtype=float)
    ages = now - stamps
    w = fusion_weights(r, sigma, ages, params)
    if not w.any():
        return None
    m, length = weighted_resultant(directions, w)
    usable = np.flatnonzero(w > 0)
    latest = stamps[usable]
    newest = usable[np.flatnonzero(latest == latest.max())[-1]]  # ties: the later in window order
    freshness = 2.0 ** (-max(now - float(stamps[newest]), 0.0) / params.confidence_half_life_s)
    if length < params.min_resultant:
        d = directions[newest] / np.linalg.norm(directions[newest])
        return FusedHeading(d, math.atan2(d[1], d[0]), length, 0.0, w)
    d = m / length
    conf = float(np.clip(length * freshness, 0.0, 1.0))
    return FusedHeading(d, math.atan2(d[1], d[0]), min(length, 1.0), conf, w)


def smooth_live(live: np.ndarray, previous: np.ndarray | None, alpha: float) -> np.ndarray:
    """Live pass-through, optionally smoothed: d = normalize((1 - alpha) d_live + alpha d_prev).

    alpha = live_smoothing; 0 (the default) passes the live direction through unchanged, which is
    what a lockstep planner wants. A previous output opposite to the live one (cancelling sum)
    yields the live direction.
    """
    live = np.asarray(live, dtype=float)
    live = live / np.linalg.norm(live)
    if previous is None or alpha <= 0.0:
        return live
    v = (1.0 - alpha) * live + alpha * np.asarray(previous, dtype=float)
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else live
