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
