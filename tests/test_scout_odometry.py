"""Pose integration from the Scout's wheel counters (0x311) and motion state (0x221)."""

from __future__ import annotations

import math

import pytest

from services.base_driver.scout.config import OdometryConfig
from services.base_driver.scout.odometry import OdometryIntegrator

DT = 0.02


def feed_wheels(odo: OdometryIntegrator, left_mm_per_step: float, right_mm_per_step: float, steps: int,
                start: tuple[float, float] = (0.0, 0.0), t0: float = 0.0) -> tuple[float, float]:
    left, right = start
    for i in range(steps + 1):
        odo.on_wheels(round(left), round(right), t0 + i * DT)
        left += left_mm_per_step
        right += right_mm_per_step
    return left, right


def test_straight_line():
    odo = OdometryIntegrator(OdometryConfig())
    feed_wheels(odo, 10, 10, 100)  # 0.5 m/s for 2 s
    e = odo.estimate()
    assert (e.x, e.y, e.yaw) == pytest.approx((1.0, 0.0, 0.0), abs=1e-9) and e.source == "wheel"


def test_turn_in_place_uses_track_width():
    cfg = OdometryConfig(track_width_m=0.5)
    odo = OdometryIntegrator(cfg)
    feed_wheels(odo, -5, 5, 100)  # each side 0.5 m the other way: 1.0 m / 0.5 m = 2 rad
    e = odo.estimate()
    assert e.yaw == pytest.approx(2.0, abs=1e-6) and math.hypot(e.x, e.y) < 1e-9


def test_arc_closes_a_circle():
    odo = OdometryIntegrator(OdometryConfig(track_width_m=0.5))
    # v = 0.5 m/s, w = 0.5 rad/s: left 0.375, right 0.625 m/s; a full circle takes 4*pi s
    steps = round(4 * math.pi / DT)
    left = right = 0.0
    for i in range(steps + 1):
        odo.on_wheels(round(left), round(right), i * DT)
        left += 0.375 * DT * 1000
        right += 0.625 * DT * 1000
    e = odo.estimate()
    assert math.hypot(e.x, e.y) < 0.02 and abs(math.sin(e.yaw)) < 0.01


def test_int32_wraparound_is_motion_not_a_jump():
    odo = OdometryIntegrator(OdometryConfig())
    start = 2**31 - 55
    left = right = float(start)
    for i in range(11):
        wrapped = (round(left) + 2**31) % 2**32 - 2**31
        odo.on_wheels(wrapped, wrapped, i * DT)
        left += 10
        right += 10
    assert odo.estimate().x == pytest.approx(0.1, abs=1e-9) and odo.jumps_skipped == 0


def test_counter_reset_is_skipped_not_integrated():
    odo = OdometryIntegrator(OdometryConfig())
    end = feed_wheels(odo, 10, 10, 50, start=(5000, 5000))
    x_before = odo.estimate().x
    # the base restarted: counters back near zero, right away (a big jump) ...
    odo.on_wheels(0, 0, 50 * DT + DT)
    assert odo.estimate().x == x_before and odo.jumps_skipped == 1
    # ... or a small value after a silence (a plausible-looking step, still not motion)
    odo2 = OdometryIntegrator(OdometryConfig())
    feed_wheels(odo2, 10, 10, 10, start=(300, 300))
    odo2.on_wheels(0, 0, 10 * DT + 1.0)
    assert odo2.estimate().x == pytest.approx(0.1) and odo2.jumps_skipped == 1
    assert end[0] > 0


def test_motion_state_integration_and_auto_fallback():
    odo = OdometryIntegrator(OdometryConfig(source="auto"))
    for i in range(101):
        odo.on_motion_state(0.5, 0.0, i * DT)
    e = odo.estimate()
    assert e.x == pytest.approx(1.0, abs=1e-9) and e.source == "motion_state"
    # once 0x311 arrives, auto prefers it and stops double-counting 0x221
    t = 101 * DT
    for i in range(51):
        odo.on_wheels(i * 10, i * 10, t + i * DT)
        odo.on_motion_state(0.5, 0.0, t + i * DT)
    assert odo.estimate().x == pytest.approx(1.5, abs=1e-6) and odo.estimate().source == "wheel"


def test_motion_state_gap_is_not_integrated():
    odo = OdometryIntegrator(OdometryConfig(source="motion_state"))
    odo.on_motion_state(1.0, 0.0, 0.0)
    odo.on_motion_state(1.0, 0.0, 5.0)  # 5 s of silence: no 5 m of invented motion
    assert odo.estimate().x == 0.0


@pytest.mark.parametrize("gap", [0.1, 0.3, 0.45, 1.0])
def test_auto_loses_no_travel_while_0x311_is_missing(gap):
    """Found in review: after a 0x311 gap longer than gap_reset_s the next frame is a new baseline,
    but the 0x221 fallback began only after wheel_stale_s, so up to 0.5 s of travel was lost. The
    0x221 motion since the last 0x311 now covers whatever the counters cannot (gap 0.1: they can)."""
    cfg = OdometryConfig()
    odo, ref = OdometryIntegrator(cfg), OdometryIntegrator(cfg)  # ref: the same drive, no 0x311 lost
    v, w = 1.0, 0.5
    left = right = 0.0
    for i in range(1, 101):  # 2 s on an arc
        t = round(i * DT, 6)
        left += (v - 0.5 * w * cfg.track_width_m) * DT * 1000
        right += (v + 0.5 * w * cfg.track_width_m) * DT * 1000
        for o in (odo, ref):
            o.on_motion_state(v, w, t)
        ref.on_wheels(round(left), round(right), t)
        if not 0.5 < t <= 0.5 + gap:
            odo.on_wheels(round(left), round(right), t)
    assert (odo.x, odo.y, odo.yaw) == pytest.approx((ref.x, ref.y, ref.yaw), abs=0.01)
    assert odo.estimate().source == "wheel"
