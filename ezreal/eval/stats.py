"""Confidence intervals for benchmark tables (95 %)."""

from __future__ import annotations

import math

Z95 = 1.959964


def wilson(successes: int, n: int) -> tuple[float | None, float | None, float | None]:
    """Share with its Wilson score interval: honest for small n and shares near 0 or 1."""
    if n == 0:
        return None, None, None
    p = successes / n
    denom = 1 + Z95 ** 2 / n
    centre = (p + Z95 ** 2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95 ** 2 / (4 * n * n)) / denom
    return contain(p, max(0.0, centre - half), min(1.0, centre + half))


def contain(value: float, lo: float | None, hi: float | None) -> tuple[float, float | None, float | None]:
    """The interval widened, where rounding put a bound past its own value, to contain it. At k = n
    the Wilson upper bound comes out as 0.9999999999999999 for some n; an error bar of hi - value
    is then -1e-16, which plotting rejects, and a table would say the share is outside its interval."""
    return (value, None if lo is None else min(lo, value), None if hi is None else max(hi, value))


def bootstrap_mean_ci(values: list[float], resamples: int = 4000,
                      seed: int = 0) -> tuple[float | None, float | None, float | None]:
    """Mean with a percentile-bootstrap interval. Recovery path lengths and episode times are
    skewed (many short recoveries, a few sprawls): a normal interval there runs below zero and is
    symmetric where the data are not, while the bootstrap stays inside what was observed. Seeded,
    so a report rerun on the same rows prints the same interval. One value has no interval
    (None bounds), rather than a zero-width one that would look certain."""
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, None
    import numpy as np

    data = np.asarray(vals, dtype=float)
    m = float(data.mean())
    if data.size < 2:
        return m, None, None
    draws = np.random.default_rng(seed).integers(0, data.size, size=(resamples, data.size))
    means = data[draws].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return contain(m, float(lo), float(hi))


def mean_ci(values: list[float]) -> tuple[float | None, float | None, float | None]:
    """Mean with a normal-approximation interval (t would be wider for n < 10; n is reported)."""
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, None
    m = sum(vals) / len(vals)
    if len(vals) < 2:
        return m, m, m
    sd = math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))
    half = Z95 * sd / math.sqrt(len(vals))
    return contain(m, m - half, m + half)


def sign_test_p(wins: int, losses: int) -> float | None:
    """Exact two-sided sign test (McNemar's exact test) on the discordant pairs of a paired
    comparison: two methods run on the same worlds mostly end alike, so whether one beats the other
    rests on the few episodes where they differ, and overlapping Wilson intervals of the two shares
    cannot say that. None without a discordant pair (nothing to test)."""
    n = wins + losses
    if n == 0:
        return None
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2 ** n
    return min(1.0, 2.0 * tail)
