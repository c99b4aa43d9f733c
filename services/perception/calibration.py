"""Pick per-level visibility thresholds (method §4) for an encoder from labelled sim frames.

Labels come from segmentation: a frame is "visible" when the target has at least `min_visible_px`
pixels in view, "occluded" when it has none (frames in between are left out as ambiguous). For each
level independently, a grid of (w_r, w_sigma) candidates (quantiles of the observed r and sigma)
is searched for the pair that maximises F1 of "this level passes" against the label; ties go to
the higher precision. Then a few rounds of coordinate ascent re-tune one level at a time (the
others fixed) for the F1 of the combined rule the service uses to say "not occluded" (some level
passes), since per-level optima OR-ed together over-report. The report gives each level's
precision and recall, and those of the two combined rules: the paper's binary rule (visible iff
some level passes = state != "occluded") and the project's "visible" state (the coarse level
passes).

Frames are rendered from seeds disjoint from the compact encoder's training and held-out seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Sample:
    r: list[float]
    sigma: list[float]
    visible: bool
    meta: dict[str, Any]


def prf(pred: np.ndarray, label: np.ndarray) -> dict[str, float]:
    tp = int((pred & label).sum())
    fp = int((pred & ~label).sum())
    fn = int((~pred & label).sum())
    p = tp / (tp + fp) if tp + fp else 1.0
    r = tp / (tp + fn) if tp + fn else 1.0
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return {"precision": p, "recall": r, "f1": f1, "tp": tp, "fp": fp, "fn": fn,
            "tn": int((~pred & ~label).sum())}


def best_thresholds(r: np.ndarray, sigma: np.ndarray, label: np.ndarray, n_grid: int = 40
                    ) -> tuple[float, float, dict[str, float]]:
    """(w_r, w_sigma) maximising F1 of (r > w_r) & (sigma > w_sigma) on one level."""
    qs = np.linspace(0.0, 1.0, n_grid)
    r_c = np.unique(np.concatenate([[-math.inf], np.quantile(r, qs)]))
    s_c = np.unique(np.concatenate([[0.0], np.quantile(sigma, qs)]))
    best: tuple[float, float, float, float] | None = None
    for wr in r_c:
        pr = r > wr
        for ws in s_c:
            m = prf(pr & (sigma > ws), label)
            key = (m["f1"], m["precision"])
            if best is None or key > best[:2]:
                best = (m["f1"], m["precision"], float(wr), float(ws))
    assert best is not None
    wr, ws = best[2], best[3]
    # Report finite thresholds: "-inf" means "any r"; 0 is the least r can be.
    wr = 0.0 if not math.isfinite(wr) else wr
    return wr, ws, prf((r > wr) & (sigma > ws), label)


def _grid(v: np.ndarray, n_grid: int, floor: float) -> np.ndarray:
    return np.unique(np.concatenate([[floor], np.round(np.quantile(v, np.linspace(0.0, 1.0, n_grid)), 5)]))


def calibrate(samples: Sequence[Sample], rounds: int = 3, n_grid: int = 40) -> dict[str, Any]:
    label = np.array([s.visible for s in samples])
    R = np.array([s.r for s in samples])
    S = np.array([s.sigma for s in samples])
    n_lv = R.shape[1]
    th = []
    for lv in range(n_lv):
        wr, ws, _ = best_thresholds(R[:, lv], S[:, lv], label, n_grid)
        th.append((round(wr, 4), round(ws, 5)))

    def passes(th: list[tuple[float, float]]) -> np.ndarray:
        return np.stack([(R[:, i] > th[i][0]) & (S[:, i] > th[i][1]) for i in range(n_lv)], 1)

    def score(th: list[tuple[float, float]]) -> tuple[float, float]:
        m = prf(passes(th).any(1), label)
        return m["f1"], m["precision"]

    # "never passes" is a candidate too: a level may be better left out of the OR.
    never = (math.inf, math.inf)
    for _ in range(rounds):
        for lv in range(n_lv):
            best, best_key = th[lv], score(th)
            for wr in [*_grid(R[:, lv], n_grid, 0.0), never[0]]:
                for ws in [*_grid(S[:, lv], n_grid, 0.0), never[1]]:
                    cand = [*th[:lv], (float(wr), float(ws)), *th[lv + 1:]]
                    key = score(cand)
                    if key > best_key:
                        best, best_key = (float(wr), float(ws)), key
            th[lv] = best
    P = passes(th)
    levels = []
    for lv in range(n_lv):
        levels.append({"level": lv, "r": th[lv][0], "sigma": th[lv][1], **prf(P[:, lv], label)})
    return {
        "n_frames": len(samples), "n_visible": int(label.sum()), "n_occluded": int((~label).sum()),
        "levels": levels,
        "rule_any_level (paper: visible iff some level passes)": prf(P.any(1), label),
        "rule_coarse_level (state 'visible')": prf(P[:, -1], label),
    }


def json5_snippet(kind: str, report: dict[str, Any]) -> str:
    def num(v: float) -> str:
        return "Infinity" if v == math.inf else str(v)

    items = ", ".join(f"{{r: {num(lv['r'])}, sigma: {num(lv['sigma'])}}}" for lv in report["levels"])
    return f"{kind}: [{items}],"
