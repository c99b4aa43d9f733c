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
    return p, max(0.0, centre - half), min(1.0, centre + half)


def mean_ci(values: list[float], floor: float | None = None) -> tuple[float | None, float | None, float | None]:
    """Mean with a normal-approximation interval (t would be wider for n < 10; n is reported).
    `floor` clips the lower end for quantities that cannot go below it (a path length)."""
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, None
    m = sum(vals) / len(vals)
    if len(vals) < 2:
        return m, m, m
    sd = math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1))
    half = Z95 * sd / math.sqrt(len(vals))
    lo = m - half if floor is None else max(floor, m - half)
    return m, lo, m + half
