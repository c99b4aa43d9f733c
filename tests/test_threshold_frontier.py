"""The threshold frontier: what visibility thresholds alone could buy (a diagnostic on the test views)."""

from __future__ import annotations

import numpy as np
import pytest

from ezreal.eval.threshold_frontier import frontier

DISTS = (10.0, 150.0)


def _views(far_pos: list[float], neg_10: list[float], neg_150: list[float]) -> tuple[np.ndarray, ...]:
    """One level; sigma per view: far targets, target-absent views at 10 m and at 150 m."""
    sigma = np.array(far_pos + neg_10 + neg_150)[:, None]
    negative = np.array([False] * len(far_pos) + [True] * (len(neg_10) + len(neg_150)))
    distance = np.array([150.0] * len(far_pos) + [10.0] * len(neg_10) + [150.0] * len(neg_150))
    return np.ones_like(sigma), sigma, negative, distance


def test_a_higher_threshold_buys_the_cap_at_the_cost_of_far_detection():
    # 10 far targets at sigma 1..10; 10 absent views at 10 m, two of them strong (sigma 4 and 6)
    r, s, neg, dist = _views([float(i) for i in range(1, 11)], [0.1] * 8 + [4.0, 6.0], [0.1] * 10)
    found = frontier(r, s, [(0.0, 1.0)], neg, dist, 150.0, caps=(0.05, 0.10), scales=[1.0, 2.0, 4.5, 6.5])
    calibrated, five, ten = found
    assert calibrated["cap"] is None and calibrated["detection_far"] == pytest.approx(0.9)  # sigma > 1: 2..10
    assert calibrated["false_rate_by_distance"] == {10.0: 0.2, 150.0: 0.0}
    # <= 10 %: the 6.0 view must go, threshold 4.5 -> far targets 5..10 detected
    assert ten["thresholds"] == [(0.0, 4.5)] and ten["detection_far"] == pytest.approx(0.6)
    # <= 5 %: both strong views must go, threshold 6.5 -> 7..10
    assert five["thresholds"] == [(0.0, 6.5)] and five["detection_far"] == pytest.approx(0.4)
    assert max(five["false_rate_by_distance"].values()) <= 0.05


def test_no_scaling_within_the_cap_is_said_so():
    # an absent view stronger than anything the scales can reach
    r, s, neg, dist = _views([2.0] * 4, [100.0] * 2, [0.0] * 2)
    found = frontier(r, s, [(0.0, 1.0)], neg, dist, 150.0, caps=(0.05,), scales=[1.0, 2.0])
    assert found[1] == {"cap": 0.05, "thresholds": None, "detection_far": None, "false_rate_by_distance": None}


def test_some_level_passing_is_a_detection_and_w_r_is_kept():
    """Two levels; a view is detected when either passes (the paper's rule), and the r test stays."""
    sigma = np.array([[0.5, 0.0], [0.0, 0.5], [0.0, 0.0], [0.0, 0.0]])
    r = np.array([[2.0, 2.0], [2.0, 0.5], [2.0, 2.0], [2.0, 2.0]])  # view 2's second level fails on r
    neg = np.array([False, False, True, True])
    dist = np.array([150.0, 150.0, 10.0, 150.0])
    found = frontier(r, sigma, [(1.0, 0.1), (1.0, 0.1)], neg, dist, 150.0, caps=(0.05,), scales=[1.0])
    assert found[0]["detection_far"] == pytest.approx(0.5)


def test_views_missing_a_distance_are_an_error():
    # a target view at 10 m but no target-absent view there: its false-detection rate is unknown
    s = np.array([[1.0], [1.0], [0.0]])
    neg, dist = np.array([False, False, True]), np.array([150.0, 10.0, 150.0])
    with pytest.raises(ValueError, match="target-absent views at every distance"):
        frontier(np.ones_like(s), s, [(0.0, 0.5)], neg, dist, 150.0)
