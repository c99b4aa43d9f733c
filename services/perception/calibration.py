"""Pick per-level visibility thresholds (method §4) for an encoder from labelled sim frames.

Labels come from segmentation: a frame is "visible" when the target has at least `min_visible_px`
pixels in view, "occluded" when it has none (frames in between are left out as ambiguous). For each
level independently, a grid of (w_r, w_sigma) candidates (quantiles of the observed r and sigma)
is searched for the pair that maximises F1 of "this level passes" against the label; ties go to
the higher precision. Then a few rounds of coordinate ascent re-tune one level at a time (the
others fixed) for the F1 of the combined rule the service uses to say "not occluded" (some level
passes), since per-level optima OR-ed together over-report.

The ascent is constrained (`level_f1_slack`): every level must keep its own F1 within the slack of
its own optimum. Why: the combined rule alone is indifferent to which level carries the evidence,
and for one encoder it pushed the coarse level to recall 0.31 -- the level the heading and the
"visible" state come from. With `max_false_rate` the combined rule's false-positive rate on the
occluded frames must also stay at or below it (the range benchmark's false-detection goal);
infeasible candidates lose to feasible ones, so the start point is left only for a feasible one
(or a less infeasible one when none is). The report gives each level's
precision and recall, and those of the two combined rules: the paper's binary rule (visible iff
some level passes = state != "occluded") and the project's "visible" state (the coarse level
passes).

Frames are rendered from seeds disjoint from the compact encoder's training and held-out seeds.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.perception.visibility import levels_pass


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


def calibrate(samples: Sequence[Sample], rounds: int = 3, n_grid: int = 40, level_f1_slack: float = 0.05,
              max_false_rate: float | None = None) -> dict[str, Any]:
    label = np.array([s.visible for s in samples])
    R = np.array([s.r for s in samples])
    S = np.array([s.sigma for s in samples])
    n_lv = R.shape[1]
    th = []
    own_f1 = []
    # A level no better than "always passes" carries no evidence: it gets no floor (else the
    # constraint would force an uninformative level on, and with it every false positive).
    prev = float(label.mean()) if len(label) else 0.0
    trivial = 2 * prev / (1 + prev) if prev > 0 else 0.0
    for lv in range(n_lv):
        wr, ws, m = best_thresholds(R[:, lv], S[:, lv], label, n_grid)
        th.append((round(wr, 4), round(ws, 5)))
        own_f1.append(m["f1"] if m["f1"] > trivial + 0.02 else 0.0)

    def passes(th: list[tuple[float, float]]) -> np.ndarray:
        return levels_pass(R, S, th)

    def score(th: list[tuple[float, float]]) -> tuple[float, float, float]:
        P = passes(th)
        m = prf(P.any(1), label)
        # Feasibility first (0 = feasible; negative = by how much a constraint is broken), then F1.
        short = sum(max(0.0, own_f1[i] - level_f1_slack - prf(P[:, i], label)["f1"]) for i in range(n_lv))
        fpr = m["fp"] / max(m["fp"] + m["tn"], 1)
        over = max(0.0, fpr - max_false_rate) if max_false_rate is not None else 0.0
        return -(short + over), m["f1"], m["precision"]

    # "never passes" is a candidate too: a level may be better left out of the OR.
    never = (math.inf, math.inf)
    for _ in range(rounds):
        # A joint move first: the OR's false positives fire on every level at once, so one level at a
        # time cannot lower its false-positive rate; all sigma thresholds scaled together can.
        for f in np.linspace(1.05, 3.0, 40):
            cand = [(wr, round(float(ws * f), 5)) for wr, ws in th]
            if score(cand) > score(th):
                th = cand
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
        levels.append({"level": lv, "r": th[lv][0], "sigma": th[lv][1], "own_best_f1": round(own_f1[lv], 4),
                       **prf(P[:, lv], label)})
    anyl = prf(P.any(1), label)
    return {
        "n_frames": len(samples), "n_visible": int(label.sum()), "n_occluded": int((~label).sum()),
        "objective": {"level_f1_slack": level_f1_slack, "max_false_rate": max_false_rate,
                      "feasible": score(th)[0] == 0.0,
                      "false_rate_any_level": anyl["fp"] / max(anyl["fp"] + anyl["tn"], 1)},
        "levels": levels,
        "rule_any_level (paper: visible iff some level passes)": prf(P.any(1), label),
        "rule_coarse_level (state 'visible')": prf(P[:, -1], label),
    }


NEGATIVE_ROLES = ("turned", "other", "distractor", "gate")
GATE_SEED_OFFSET = 50_000


def hard_negative_plan(plan: list[dict[str, Any]], roles: Sequence[str], kinds: Sequence[str], half_fov_deg: float,
                       seed: int) -> list[dict[str, Any]]:
    """Turn the plan's target-absent frames (turned away) into the mix `roles` cycles through:

    - "turned": kept (the same world, the target 70-180 deg off the axis);
    - "other": another target kind's world at the same distance, under this kind's prompt;
    - "distractor": 4-40 m from a target-coloured distractor (ezreal/training/renderer.py distractor_view);
    - "gate": 2-15 m before the first gate of a short/long/mixed scenario world, turned 40-75 deg off
      the approach (the gate's wall and pillars close in view, the target beside the frame; where it
      still shows, the frame is a positive).

    These are what the navigation's false ARRIVED and false detections come from. Labels are decided
    after rendering, from the prompted kind's pixels, so a frame that does show the target counts as
    visible whatever its role. Deterministic from `seed`."""
    bad = [r for r in roles if r not in NEGATIVE_ROLES]
    if bad:
        raise ValueError(f"calibration negative kind {bad[0]!r}: use {', '.join(NEGATIVE_ROLES)}")
    rng = random.Random(f"ezreal-calibration-negatives/{seed}")
    out, k = [], 0
    for item in plan:
        if not item.get("negative") or not roles:
            out.append({**item, "role": "target" if not item.get("negative") else "turned"})
            continue
        role = roles[k % len(roles)]
        k += 1
        b = round(rng.uniform(-half_fov_deg, half_fov_deg), 2)
        if role == "other":
            others = [t for t in kinds if t != item["kind"]]
            item = {**item, "shown": others[k % len(others)], "bearing": b}
        elif role == "distractor":
            item = {**item, "distractor_m": round(rng.uniform(4.0, 40.0), 2), "bearing": b}
        elif role == "gate":
            item = {**item, "seed": item["seed"] + GATE_SEED_OFFSET, "scenario": ("short", "long", "mixed")[k % 3],
                    "along": 0.5, "before_gate_m": round(rng.uniform(2.0, 15.0), 2), "distance": None,
                    "bearing": round(rng.uniform(40.0, 75.0) * rng.choice((-1, 1)), 2)}
        out.append({**item, "role": role})
    return out


def json5_snippet(kind: str, report: dict[str, Any]) -> str:
    def num(v: float) -> str:
        return "Infinity" if v == math.inf else str(v)

    items = ", ".join(f"{{r: {num(lv['r'])}, sigma: {num(lv['sigma'])}}}" for lv in report["levels"])
    return f"{kind}: [{items}],"
