"""What visibility thresholds alone could buy on a set of views: a diagnostic, never a calibration.

The range benchmark's question "detect far targets without false detections" has two parts, the
encoder's scores and the §4 thresholds on them. To tell which one limits a result, this scales each
level's sigma threshold (w_sigma, the one that separates for the compact encoder; w_r is kept) over
a grid and, for each cap on the false-detection rate, finds the highest detection rate at the far
distance that any scaling reaches while the false-detection rate stays within the cap at *every*
distance. If even that falls short of a goal, no threshold meets it and the encoder must change.

It is computed on the very views it reports on (the test set), so its thresholds must never be
shipped: `ezreal perception calibrate` picks thresholds on frames of its own.

Pure: numpy in, dicts out. Inputs per view: the per-level r and sigma (finest first), whether the
view is target-absent, its distance.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.perception.visibility import levels_pass

SCALES = tuple(float(s) for s in np.round(np.linspace(0.8, 2.6, 19), 3))  # factors tried per level
CAPS = (0.05, 0.10)


def frontier(r: np.ndarray, sigma: np.ndarray, thresholds: Sequence[tuple[float, float]], negative: np.ndarray,
             distance: np.ndarray, far_distance: float, caps: Sequence[float] = CAPS,
             scales: Sequence[float] = SCALES) -> list[dict[str, Any]]:
    """For each cap: the best far-distance detection rate (detected = some level passes) over the
    per-level scalings of the sigma thresholds whose false-detection rate is <= cap at every
    distance, with those thresholds and their false-detection rate per distance; None where no
    scaling keeps within the cap. The thresholds as given come first (cap None)."""
    r, sigma = np.asarray(r, np.float64), np.asarray(sigma, np.float64)
    negative, distance = np.asarray(negative, bool), np.asarray(distance, np.float64)
    dists = sorted(set(distance.tolist()))
    neg_at = [negative & (distance == d) for d in dists]
    far = ~negative & (distance == far_distance)
    if not far.any() or not all(m.any() for m in neg_at):
        raise ValueError("need target views at the far distance and target-absent views at every distance")
    base = [(float(wr), float(ws)) for wr, ws in thresholds]

    def evaluate(th: list[tuple[float, float]]) -> tuple[float, list[float]]:
        detected = levels_pass(r, sigma, th).any(axis=1)
        return float(detected[far].mean()), [float(detected[m].mean()) for m in neg_at]

    def entry(cap: float | None, th: list[tuple[float, float]], det: float, fa: list[float]) -> dict[str, Any]:
        return {"cap": cap, "thresholds": [(wr, round(ws, 5)) for wr, ws in th], "detection_far": det,
                "false_rate_by_distance": dict(zip(dists, fa, strict=True))}

    tried = []
    for factors in itertools.product(scales, repeat=len(base)):
        th = [(wr, ws * f) for (wr, ws), f in zip(base, factors, strict=True)]
        tried.append((th, *evaluate(th)))
    out = [entry(None, base, *evaluate(base))]
    for cap in caps:
        ok = [t for t in tried if max(t[2]) <= cap + 1e-12]
        if ok:
            out.append(entry(cap, *max(ok, key=lambda t: (t[1], -max(t[2])))))
        else:
            out.append({"cap": cap, "thresholds": None, "detection_far": None, "false_rate_by_distance": None})
    return out
