"""Calibrate re-identification (method §7) for an encoder: how well does a descriptor tell the
target seen before from something else the anchor lands on?

Data (rendered by `ezreal perception calibrate-reid`): per simulator world, reference descriptors
from clear sightings of its target at long range (what keyframes hold) and query descriptors from
later views. A query is *positive* when its anchor's best fine tile holds target pixels (the same
target, another distance and viewpoint), *negative* when it holds none: the camera turned away,
standing before a gate's wall, or another world's target under the same prompt (a look-alike).
Each query's consistency is memory's "max" rule, max_k <q, D_k> over its world's references
(a look-alike is scored against the references of the target it is mistaken for).

The ROC over thresholds t (accept iff consistency >= t) gives the true-accept rate TAR(t) on
positives and the false-accept rate FAR(t) on negatives. Two rules choose a threshold:
- "youden" (the default): the t maximising TAR - FAR (Youden's J). Both errors cost an episode
  here: a false accept is a false ARRIVED in front of the wrong thing, a false reject sends the
  robot away from the real target and suppresses that spot for a minute;
- "far": the lowest t with FAR(t) <= max_far, where a false accept must be bounded.
Pure: numpy in, numbers out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Query:
    world: str            # whose references it is compared with
    descriptor: np.ndarray
    positive: bool
    kind: str             # "same target", "turned away", "before a gate", "other target"
    meta: dict[str, Any]


def unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def consistencies(references: dict[str, Sequence[np.ndarray]], queries: Sequence[Query]) -> np.ndarray:
    """memory's "max" consistency of every query against its world's reference descriptors."""
    refs = {w: np.stack([unit(d) for d in ds]) for w, ds in references.items() if len(ds)}
    out = np.full(len(queries), np.nan)
    for i, q in enumerate(queries):
        r = refs.get(q.world)
        if r is not None:
            out[i] = float(np.max(r @ unit(q.descriptor)))
    return out


def roc(scores: np.ndarray, positive: np.ndarray) -> list[dict[str, float]]:
    """(threshold, TAR, FAR) at every distinct score, highest threshold first."""
    s = np.asarray(scores, dtype=float)
    y = np.asarray(positive, dtype=bool)
    keep = np.isfinite(s)
    s, y = s[keep], y[keep]
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    points = []
    for t in np.unique(np.concatenate([s, [np.inf]]))[::-1]:
        acc = s >= t
        points.append({"threshold": float(t), "tar": float((acc & y).sum() / n_pos) if n_pos else float("nan"),
                       "far": float((acc & ~y).sum() / n_neg) if n_neg else float("nan")})
    return points


def auc(points: list[dict[str, float]]) -> float:
    """Area under the ROC (trapezoid over FAR)."""
    far = np.array([p["far"] for p in points])
    tar = np.array([p["tar"] for p in points])
    order = np.argsort(far, kind="stable")
    return float(np.trapezoid(tar[order], far[order]))


def choose(points: list[dict[str, float]], max_far: float, rule: str = "far") -> dict[str, float]:
    """rule "far": the lowest threshold whose FAR stays within max_far (most true accepts at that
    cost), else the threshold of the smallest FAR; rule "youden": the threshold of the largest
    TAR - FAR. Thresholds sit halfway to the next lower score, so a descriptor that scored exactly
    like a calibration one is not on a knife edge."""
    finite = [p for p in points if np.isfinite(p["threshold"])]
    if rule == "youden":
        pick = max(finite, key=lambda p: (p["tar"] - p["far"], p["threshold"]))
    elif rule == "far":
        ok = [p for p in finite if p["far"] <= max_far]
        pick = min(ok, key=lambda p: p["threshold"]) if ok else min(finite, key=lambda p: (p["far"], -p["tar"]))
    else:
        raise ValueError(f"rule {rule!r} must be 'youden' or 'far'")
    lower = [p["threshold"] for p in finite if p["threshold"] < pick["threshold"]]
    t = (pick["threshold"] + max(lower)) / 2 if lower else pick["threshold"]
    return {"threshold": float(t), "tar": pick["tar"], "far": pick["far"]}


def report(references: dict[str, Sequence[np.ndarray]], queries: Sequence[Query], max_far: float,
           rule: str = "youden") -> dict[str, Any]:
    """ROC, AUC, the chosen threshold (by `rule`) with its TAR/FAR, the other rule's pick beside
    it, and the accepts per kind of query at the chosen threshold."""
    c = consistencies(references, queries)
    pos = np.array([q.positive for q in queries])
    pts = roc(c, pos)
    pick = choose(pts, max_far, rule)
    other = choose(pts, max_far, "far" if rule == "youden" else "youden")
    by_kind = {}
    for kind in dict.fromkeys(q.kind for q in queries):
        idx = np.array([q.kind == kind for q in queries]) & np.isfinite(c)
        by_kind[kind] = {"n": int(idx.sum()), "accepted": int((c[idx] >= pick["threshold"]).sum()),
                         "median_consistency": float(np.median(c[idx])) if idx.any() else None}
    return {"n_positive": int((pos & np.isfinite(c)).sum()), "n_negative": int((~pos & np.isfinite(c)).sum()),
            "auc": auc(pts), "rule": rule, "max_far": max_far, "chosen": pick, "other_rule": other,
            "by_kind": by_kind,
            "roc": [{k: round(v, 4) for k, v in p.items()} for p in pts if np.isfinite(p["threshold"])],
            "consistency": [None if not np.isfinite(x) else round(float(x), 4) for x in c]}
