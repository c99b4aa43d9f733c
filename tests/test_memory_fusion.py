"""§6 heading fusion, pure: weights normalise and decay, wrap-safety, confidence, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.memory.config import FusionParams
from services.memory.heading_fusion import decay, fuse, fusion_weights, saliency, smooth_live
from shared.geometry import unit_from_yaw

P = FusionParams()


def dirs(*deg: float) -> np.ndarray:
    return np.array([unit_from_yaw(math.radians(d)) for d in deg])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.5, 5.0), st.floats(0.0, 0.2), st.floats(0.0, 100.0)), min_size=1, max_size=30))
def test_weights_normalise_to_one(rows):
    r, s, age = (np.array(c) for c in zip(*rows, strict=True))
    w = fusion_weights(r, s, age, P)
    assert w.shape == r.shape
    assert (w >= 0).all()
    assert w.sum() == pytest.approx(1.0)


def test_weights_decay_with_age_by_the_half_life():
    w = fusion_weights(np.ones(2), np.full(2, 0.05), np.array([0.0, P.half_life_s]), P)
    assert w[0] / w[1] == pytest.approx(2.0)
    g = decay(np.array([0.0, 5.0, 10.0, P.max_age_s + 1]), P)
    assert g[:3] == pytest.approx([1.0, 0.5, 0.25]) and g[3] == 0.0


def test_weights_follow_saliency():
    w = fusion_weights(np.array([2.0, 1.0]), np.array([0.1, 0.05]), np.zeros(2), P)
    assert w[0] / w[1] == pytest.approx(4.0)  # r * sigma: (2 * 0.1) / (1 * 0.05)
    flat = FusionParams(r_exponent=0.0, sigma_exponent=0.0)
    assert fusion_weights(np.array([2.0, 1.0]), np.array([0.1, 0.05]), np.zeros(2), flat) == pytest.approx([0.5, 0.5])
    assert saliency(np.array([1.0]), np.array([0.0]), P)[0] == P.saliency_floor


def test_a_huge_but_finite_saliency_keeps_the_window_fused():
    """r = sigma = 1e200 are finite (the schema's test), but r * sigma overflowed to inf: the
    weights' sum was not finite, every weight became 0 and the window had no heading (found in
    review). Capped, the keyframe dominates and the others still count where it has aged out."""
    r, s = np.array([2.0, 1e200, 1.0]), np.array([0.1, 1e200, 0.05])
    with np.errstate(all="raise"):
        w = fusion_weights(r, s, np.zeros(3), P)
        assert np.isfinite(w).all() and w.sum() == pytest.approx(1.0) and w[1] == pytest.approx(1.0)
        aged = fusion_weights(r, s, np.array([0.0, P.max_age_s + 1, 0.0]), P)
        assert aged[1] == 0.0 and aged[0] / aged[2] == pytest.approx(4.0)
        f = fuse(dirs(10.0, 80.0, 10.0), np.array([0.0, -(P.max_age_s + 1), 0.0]), r, s, 0.0, P)
    assert f is not None and math.degrees(f.bearing) == pytest.approx(10.0)
    assert saliency(np.array([0.0]), np.array([1e200]), P)[0] == P.saliency_floor  # 0 x inf: no sparsity


def test_wrap_around_179_and_minus_179_fuse_to_180_not_0():
    f = fuse(dirs(179.0, -179.0), np.zeros(2), np.ones(2), np.full(2, 0.05), 0.0, P)
    assert abs(abs(math.degrees(f.bearing)) - 180.0) < 1e-6
    assert f.resultant == pytest.approx(math.cos(math.radians(1.0)))


def test_fused_direction_is_the_weighted_vector_mean():
    d = dirs(10.0, 30.0, 20.0)
    stamps = np.array([0.0, 1.0, 2.0])
    r, s = np.array([1.2, 1.8, 1.5]), np.array([0.04, 0.07, 0.05])
    f = fuse(d, stamps, r, s, 3.0, P)
    w = r * s * 2.0 ** (-(3.0 - stamps) / P.half_life_s)
    w = w / w.sum()
    m = (w[:, None] * d).sum(0)
    assert f.weights == pytest.approx(w)
    assert f.direction == pytest.approx(m / np.linalg.norm(m))
    assert f.confidence == pytest.approx(np.linalg.norm(m) * 2.0 ** (-1.0 / P.confidence_half_life_s))


def test_fused_heading_holds_still_while_confidence_falls():
    d, stamps = dirs(10.0, 40.0), np.array([0.0, 2.0])
    a = fuse(d, stamps, np.ones(2), np.full(2, 0.05), 3.0, P)
    b = fuse(d, stamps, np.ones(2), np.full(2, 0.05), 11.0, P)
    assert a.bearing == pytest.approx(b.bearing)
    assert b.confidence < a.confidence


def test_no_usable_keyframe_gives_none():
    assert fuse(np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0), 0.0, P) is None
    assert fuse(dirs(5.0), np.zeros(1), np.ones(1), np.ones(1), P.max_age_s + 1.0, P) is None


def test_cancelling_directions_fall_back_to_the_newest_with_zero_confidence():
    f = fuse(dirs(0.0, 180.0), np.array([0.0, 0.0]), np.ones(2), np.ones(2), 0.0, P)
    assert f.confidence == 0.0
    assert abs(abs(math.degrees(f.bearing)) - 180.0) < 1e-6  # the newest (last) one


def test_3d_directions_keep_their_bearing():
    up = np.array([[math.cos(0.3), 0.0, math.sin(0.3)], [math.cos(0.3) * math.cos(0.2), math.cos(0.3) *
                   math.sin(0.2), math.sin(0.3)]])
    f = fuse(up, np.zeros(2), np.ones(2), np.ones(2), 0.0, P)
    assert math.degrees(f.bearing) == pytest.approx(math.degrees(0.1), abs=0.05)
    assert np.linalg.norm(f.direction) == pytest.approx(1.0)


def test_live_smoothing():
    live, prev = unit_from_yaw(0.0), unit_from_yaw(math.radians(90))
    assert smooth_live(live, prev, 0.0) == pytest.approx(live)
    half = smooth_live(live, prev, 0.5)
    assert math.degrees(math.atan2(half[1], half[0])) == pytest.approx(45.0)
    assert smooth_live(live, -live, 0.5) == pytest.approx(live)


@settings(max_examples=80, deadline=None)
@given(st.floats(-math.pi, math.pi), st.lists(st.floats(-0.3, 0.3), min_size=1, max_size=20),
       st.floats(0.0, 50.0))
def test_fusion_is_rotation_equivariant_and_wrap_safe_everywhere(base, offsets, spread_s):
    """Rotating every sighting by an angle rotates the fused bearing by the same angle, so a cluster
    around any base bearing (including +-180 deg) fuses inside the cluster."""
    n = len(offsets)
    stamps = np.linspace(0.0, spread_s, n)
    r, s = np.linspace(1.1, 2.0, n), np.linspace(0.02, 0.09, n)
    ref = fuse(np.array([unit_from_yaw(o) for o in offsets]), stamps, r, s, spread_s + 1.0, P)
    rot = fuse(np.array([unit_from_yaw(base + o) for o in offsets]), stamps, r, s, spread_s + 1.0, P)
    d = math.remainder(rot.bearing - (base + ref.bearing), 2 * math.pi)
    assert abs(d) < 1e-9
    assert min(offsets) - 1e-9 <= ref.bearing <= max(offsets) + 1e-9
    assert rot.confidence == pytest.approx(ref.confidence)
