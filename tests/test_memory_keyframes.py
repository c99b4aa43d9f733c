"""§5 keyframes, pure: what becomes a candidate, the anti-flooding gate, the sliding window."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_memory_support import obs

from services.memory.config import KeyframeParams
from services.memory.keyframes import KeyframeWindow, gate, keyframe_from_observation

P = KeyframeParams()


def kf(seq, stamp, bearing_deg=30.0, position=(0.0, 0.0, 0.0), **kw):
    k, why = keyframe_from_observation(obs(seq, stamp, math.radians(bearing_deg), position=position, **kw), P)
    assert k is not None, why
    return k


def test_candidate_holds_the_section5_fields():
    o = obs(42, 12.5, math.radians(30.0), position=(1.0, 2.0, 0.0), r=1.7, sigma=0.06, score=0.31)
    k, _ = keyframe_from_observation(o, P)
    assert (k.seq, k.stamp, k.score, k.r, k.sigma, k.mu, k.level) == (42, 12.5, 0.31, 1.7, 0.06, 0.2, 2)
    assert k.direction == pytest.approx(np.array(o.direction_world))
    assert k.position == pytest.approx([1.0, 2.0, 0.0])
    assert k.pose.orientation == pytest.approx(o.robot_pose.orientation)
    assert np.array_equal(k.descriptor, o.descriptor)
    assert math.degrees(k.bearing) == pytest.approx(30.0)


def test_only_visible_frames_with_a_passing_anchor_score_are_candidates():
    for vis in ("occluded", "partial"):
        assert keyframe_from_observation(obs(0, 0.0, 0.0, visibility=vis), P)[0] is None
    strict = KeyframeParams(min_anchor_score=0.5)
    k, why = keyframe_from_observation(obs(0, 0.0, 0.0, score=0.3), strict)
    assert k is None and "anchor score" in why
    assert keyframe_from_observation(obs(0, 0.0, 0.0, score=0.6), strict)[0] is not None


def test_anchor_level_stats_default_to_the_coarsest_level():
    k, _ = keyframe_from_observation(obs(0, 0.0, 0.0, r=1.9, sigma=0.07), KeyframeParams(anchor_level=0))
    assert k.level == 0 and k.r == pytest.approx(1.1)
    assert keyframe_from_observation(obs(0, 0.0, 0.0), KeyframeParams(anchor_level=5))[0] is None


def test_gate_rejects_near_identical_frames():
    first = kf(0, 0.0)
    assert gate(first, None, P)[0]
    assert not gate(kf(1, 0.1, position=(5.0, 0.0, 0.0)), first, P)[0]  # too soon, however far
    ok, why = gate(kf(2, 1.0), first, P)
    assert not ok and "near-identical" in why  # same place, same direction, not yet a refresh


def test_gate_admits_on_motion_turn_or_refresh():
    first = kf(0, 0.0)
    assert gate(kf(1, 0.6, position=(1.2, 0.0, 0.0)), first, P) == (True, "moved 1.20 m")
    ok, why = gate(kf(2, 0.6, bearing_deg=34.0), first, P)
    assert ok and "direction" in why
    ok, why = gate(kf(3, P.refresh_interval_s), first, P)
    assert ok and "refresh" in why


def test_gate_bounds_a_stationary_stare_at_10hz():
    window = KeyframeWindow(P.window_size)
    for i in range(100):  # 10 s staring at 10 Hz from one spot
        k = kf(i, i / 10.0, bearing_deg=30.0 + 0.1 * math.sin(i))
        if gate(k, window.newest, P)[0]:
            window.add(k)
    assert len(window) == 5  # t = 0, 2, 4, 6, 8 s: one per refresh_interval_s
    assert [k.seq for k in window] == [0, 20, 40, 60, 80]


def test_window_slides():
    window = KeyframeWindow(3)
    for i in range(5):
        window.add(kf(i, float(i)))
    assert [k.seq for k in window] == [2, 3, 4]
    assert window.newest.seq == 4
    assert window.directions().shape == (3, 3) and window.stamps().tolist() == [2.0, 3.0, 4.0]


def test_invalid_config_is_rejected():
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        KeyframeParams(min_interval_s=3.0, refresh_interval_s=1.0)
    with pytest.raises(ValidationError):
        KeyframeParams(window_size=0)
