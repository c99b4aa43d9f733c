"""Threshold calibration on synthetic labelled statistics."""

from __future__ import annotations

import numpy as np

from services.perception import calibration


def test_calibration_separates_synthetic_visible_and_occluded_frames():
    rng = np.random.default_rng(0)
    samples = []
    for i in range(200):
        vis = i % 2 == 0
        sig = [rng.uniform(0.2, 0.5) if vis else rng.uniform(0.0, 0.1) for _ in range(3)]
        r = [rng.uniform(3, 6) if vis else rng.uniform(1, 2.5) for _ in range(3)]
        samples.append(calibration.Sample(r, sig, vis, {}))
    rep = calibration.calibrate(samples)
    assert rep["n_visible"] == 100 and rep["n_occluded"] == 100
    for k, v in rep.items():
        if k.startswith("rule_"):
            assert v["precision"] == 1.0 and v["recall"] == 1.0
    snippet = calibration.json5_snippet("compact", rep)
    assert snippet.startswith("compact: [{r: ") and snippet.count("sigma") == 3


def test_prf_counts():
    m = calibration.prf(np.array([True, True, False, False]), np.array([True, False, True, False]))
    assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (1, 1, 1, 1) and m["precision"] == 0.5


def _coarse_collapse_samples():
    """Fine (and middle) level: all visible frames pass, plus 10 % of the occluded ones. Coarse
    level: 85 % of the visible frames and a different 15 % of the occluded ones. The OR of both adds
    the coarse level's FPs, so an unconstrained ascent for the OR's F1 shuts the coarse level off."""
    rng = np.random.default_rng(3)
    samples = []
    for i in range(400):
        vis = i % 2 == 0
        j = i // 2
        fine_hi = vis or j % 10 == 0
        coarse_hi = (vis and j % 20 >= 3) or (not vis and j % 20 in (5, 9, 13))
        fine = rng.uniform(0.3, 1.0) if fine_hi else rng.uniform(0.0, 0.25)
        sig = [fine, fine, rng.uniform(0.3, 1.0) if coarse_hi else rng.uniform(0.0, 0.25)]
        samples.append(calibration.Sample([5.0, 5.0, 5.0], sig, vis, {}))
    return samples


def test_unconstrained_ascent_collapses_the_coarse_level():
    rep = calibration.calibrate(_coarse_collapse_samples(), level_f1_slack=float("inf"))
    coarse = rep["levels"][-1]
    assert coarse["own_best_f1"] > 0.8
    assert coarse["recall"] < 0.5  # the failure the constraint exists for


def test_each_level_keeps_its_own_f1():
    samples = _coarse_collapse_samples()
    rep = calibration.calibrate(samples, level_f1_slack=0.05)
    assert rep["objective"]["feasible"]
    for lv in rep["levels"]:
        assert lv["f1"] >= lv["own_best_f1"] - 0.05 - 1e-9, lv
    assert rep["levels"][-1]["recall"] > 0.7  # not the 0.05 of the unconstrained ascent


def test_false_rate_cap_is_honoured_when_feasible():
    samples = _coarse_collapse_samples()
    free = calibration.calibrate(samples, level_f1_slack=0.05)
    capped = calibration.calibrate(samples, level_f1_slack=0.3, max_false_rate=0.2)
    assert capped["objective"]["feasible"]
    assert capped["objective"]["false_rate_any_level"] <= 0.2
    assert capped["objective"]["false_rate_any_level"] < free["objective"]["false_rate_any_level"]


def test_hard_negative_plan_cycles_the_kinds_and_keeps_positives():
    plan = [{"seed": 200_000 + i, "kind": "statue", "distance": 80.0, "bearing": 100.0 if i % 2 else 3.0,
             "negative": bool(i % 2)} for i in range(16)]
    kinds = ["library", "radio_mast", "statue", "water_tower"]
    out = calibration.hard_negative_plan(plan, calibration.NEGATIVE_ROLES, kinds, 33.6, 0)
    assert out == calibration.hard_negative_plan(plan, calibration.NEGATIVE_ROLES, kinds, 33.6, 0)
    assert [o["role"] for o in out[0::2]] == ["target"] * 8
    assert all(o == {**p, "role": "target"} for o, p in zip(out[0::2], plan[0::2], strict=True))
    negs = out[1::2]
    assert [o["role"] for o in negs] == list(calibration.NEGATIVE_ROLES) * 2
    for o in negs:
        assert o["kind"] == "statue"                       # the prompt stays the statue's
        if o["role"] == "other":
            assert o["shown"] != "statue" and abs(o["bearing"]) <= 33.6
        if o["role"] == "distractor":
            assert 4.0 <= o["distractor_m"] <= 40.0
        if o["role"] == "gate":
            assert o["scenario"] in ("short", "long", "mixed") and 2.0 <= o["before_gate_m"] <= 15.0
            assert 40.0 <= abs(o["bearing"]) <= 75.0
            assert o["seed"] >= 250_000
    turned_only = calibration.hard_negative_plan(plan, ["turned"], kinds, 33.6, 0)
    assert [{k: v for k, v in o.items() if k != "role"} for o in turned_only] == plan  # the shipped frames
