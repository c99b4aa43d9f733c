"""The published target estimate (triangulate.estimate): the crossing of the keyframe rays with its
covariance C = A^-1 (sum_i w_i^2 r_i^2 sigma^2 P_i) A^-1 + s_a^2 A^-1 and the 1-sigma range from the robot."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from services.memory.config import TargetEstimateParams
from services.memory.triangulate import estimate
from services.planner.config import FsmParams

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
    params = TargetEstimateParams(bearing_sigma_deg=0.5, aim_sigma_m=0.0)  # bearing noise only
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


def _arrival_floor(params: TargetEstimateParams, pos: np.ndarray, aims: np.ndarray, robot: np.ndarray) -> float:
    """The planner's rule-4 floor (fsm.py): range - k sigma - margin, from the estimate of these rays."""
    d = aims - pos[:, :2]
    e = estimate(pos, np.concatenate([d / np.linalg.norm(d, axis=1)[:, None], np.zeros((len(d), 1))], axis=1),
                 np.ones(len(d)), params)
    assert e is not None
    rng, sigma = e.range_from(robot)
    f = FsmParams()
    return rng - f.arrival_range_sigma_k * sigma - f.arrival_range_margin_m


def test_an_aim_sliding_along_a_facade_does_not_reject_the_real_arrival():
    """Issue 12, nav seed short-14: the rays of an approach to a building aimed at parts of its facade
    that slid as the view changed; the nearly parallel rays then crossed 54 m away with a bearing-only
    sigma of 15 m, and the real arrival 4 m from the wall was rejected as 'something in front'.
    Here: a 28 m facade at x = 0, the robot driving from (60, 30) to (10, 0), its aim sliding from
    y = 14 to y = 0; then it stands 4 m from the wall."""
    ts = np.linspace(0.0, 1.0, 12)
    pos = np.stack([60.0 - 50.0 * ts, 30.0 - 30.0 * ts, np.zeros(12)], axis=1)
    aims = np.stack([np.zeros(12), 14.0 - 14.0 * ts], axis=1)
    robot = np.array([4.0, 0.0])
    assert _arrival_floor(TargetEstimateParams(aim_sigma_m=0.0), pos, aims, robot) > 4.0  # the old rejection
    assert _arrival_floor(P, pos, aims, robot) < 4.0


def test_rays_crossing_at_a_wide_angle_still_reject_a_near_reading():
    """The aim term must not blind the geometry test: rays from a 40 m baseline at a point 40 m away
    still say a 4 m reading is something in front."""
    pos = at((0.0, 0.0), (20.0, 0.0), (40.0, 0.0))
    aims = np.tile(np.array([20.0, 40.0]), (3, 1))
    assert _arrival_floor(P, pos, aims, np.array([20.0, 0.0])) > 4.0 + 5.0
