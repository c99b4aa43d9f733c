"""The published target estimate (triangulate.estimate): the crossing of the keyframe rays with its
covariance C = A^-1 (sum_i w_i^2 r_i^2 sigma^2 P_i) A^-1 and the 1-sigma range from the robot."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from services.memory.config import TargetEstimateParams
from services.memory.triangulate import estimate

P = TargetEstimateParams()


def rays(positions: np.ndarray, target: np.ndarray, noise_rad: np.ndarray | None = None) -> np.ndarray:
    b = np.arctan2(target[1] - positions[:, 1], target[0] - positions[:, 0])
    if noise_rad is not None:
        b = b + noise_rad
    return np.stack([np.cos(b), np.sin(b), np.zeros_like(b)], axis=1)


def at(*xy: tuple[float, float]) -> np.ndarray:
    return np.array([[x, y, 0.0] for x, y in xy])


TWO = at((0.0, 0.0), (10.0, 0.0))
MID = np.array([5.0, 0.0])


def test_two_positions_10_m_apart_pin_a_target_40_m_away():
    target = np.array([5.0, 40.0])
    w = np.array([0.5, 0.5])
    exact = estimate(TWO, rays(TWO, target), w, P)
    assert exact is not None and np.linalg.norm(exact.xy - target) < 1e-6
    # each ray 0.25 deg off, in opposite senses (the worst case for the range): still within 2 m
    for sign in (1.0, -1.0):
        e = estimate(TWO, rays(TWO, target, np.radians([0.25 * sign, -0.25 * sign])), w, P)
        assert e is not None and np.linalg.norm(e.xy - target) < 2.0
    rng, sigma = exact.range_from(MID)
    assert rng == pytest.approx(40.0) and sigma > 0.0


def test_range_sigma_grows_with_range():
    w = np.array([0.5, 0.5])
    sigmas = []
    for d in (20.0, 40.0, 80.0):
        e = estimate(TWO, rays(TWO, np.array([5.0, d])), w, P)
        assert e is not None, d
        rng, sigma = e.range_from(MID)
        assert rng == pytest.approx(d)
        sigmas.append(sigma)
    assert all(b > 1.5 * a for a, b in itertools.pairwise(sigmas)), sigmas
    # and the sideways uncertainty is far smaller than the one along the range
    e = estimate(TWO, rays(TWO, np.array([5.0, 40.0])), w, P)
    assert math.sqrt(e.covariance[0, 0]) < 0.2 * math.sqrt(e.covariance[1, 1])


def test_a_far_target_over_a_short_baseline_is_not_estimated():
    target = np.array([0.5, 200.0])
    one_m = at((0.0, 0.0), (1.0, 0.0))
    assert estimate(one_m, rays(one_m, target), np.array([0.5, 0.5]), P) is None  # baseline < min_baseline_m
    far = np.array([2.0, 450.0])
    four_m = at((0.0, 0.0), (4.0, 0.0))
    assert estimate(four_m, rays(four_m, far), np.array([0.5, 0.5]), P) is None  # rays cross at 0.5 deg
    parallel = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    assert estimate(TWO, parallel, np.array([0.5, 0.5]), P) is None


def test_covariance_matches_the_spread_of_noisy_solutions():
    """First-order propagation checked by Monte Carlo (small noise: the linear regime)."""
    params = TargetEstimateParams(bearing_sigma_deg=0.5)
    pos = at((0.0, 0.0), (3.0, 1.0), (6.0, 0.5), (9.0, 2.0), (12.0, 1.0))
    w = np.array([1.0, 2.0, 1.0, 3.0, 1.5])
    target = np.array([8.0, 35.0])
    pred = estimate(pos, rays(pos, target), w, params)
    rng = np.random.default_rng(3)
    xs = []
    for _ in range(3000):
        e = estimate(pos, rays(pos, target, rng.normal(0.0, params.bearing_sigma_rad, len(pos))), w, params)
        assert e is not None
        xs.append(e.xy)
    emp = np.cov(np.array(xs).T)
    robot = np.array([10.0, 0.0])
    v = (target - robot) / np.linalg.norm(target - robot)
    assert math.sqrt(v @ emp @ v) == pytest.approx(pred.range_from(robot)[1], rel=0.1)
    assert np.allclose(emp, pred.covariance, rtol=0.15, atol=1e-3 * np.abs(pred.covariance).max())
    # weights scaled by a constant: the same covariance
    assert np.allclose(estimate(pos, rays(pos, target), 7.0 * w, params).covariance, pred.covariance)
