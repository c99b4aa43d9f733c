"""Pure pursuit within limits, stuck detection and recovery (follower.py, stuck.py)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.planner.config import FollowerParams
from services.planner.follower import Follower
from services.planner.stuck import StuckMonitor
from shared.geometry import SE2

P = FollowerParams()


def line(x0=0.0, x1=10.0, y=0.0):
    xs = np.linspace(x0, x1, 50)
    return np.stack([xs, np.full_like(xs, y)], axis=-1)


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(-math.pi, math.pi),
    gy=st.floats(-10, 10),
    gx=st.floats(-10, 10),
    dt=st.floats(0.01, 0.5),
)
def test_commands_respect_speed_and_accel_limits(yaw, gx, gy, dt):
    f = Follower(P)
    path = np.array([[0.0, 0.0], [gx, gy]])
    v_prev = w_prev = 0.0
    for _ in range(20):
        v, w, _ = f.follow(path, SE2(0.0, 0.0, yaw), dt)
        assert abs(v) <= P.max_linear + 1e-9 and abs(w) <= P.max_angular + 1e-9
        assert abs(v - v_prev) <= P.max_linear_accel * dt + 1e-9
        assert abs(w - w_prev) <= P.max_angular_accel * dt + 1e-9
        v_prev, w_prev = v, w


def test_straight_path_full_speed_and_goal_reached():
    f = Follower(P)
    for _ in range(30):
        v, w, _ = f.follow(line(), SE2(), 0.1)
    assert math.isclose(v, P.max_linear) and abs(w) < 1e-6
    v, w, reached = f.follow(line(), SE2(9.8, 0.0, 0.0), 0.1)
    assert reached


def test_turns_in_place_when_heading_error_large():
    f = Follower(P)
    for _ in range(20):
        v, w, _ = f.follow(line(0, -10), SE2(0.0, 0.0, 0.0), 0.1)  # path behind the robot
    assert v == 0.0 and abs(w) == P.max_angular


def test_curves_toward_path_on_the_left():
    f = Follower(P)
    for _ in range(20):
        v, w, _ = f.follow(line(y=1.0), SE2(0.0, 0.0, 0.0), 0.1)
    assert v > 0 and w > 0


def test_empty_path_decelerates_to_zero():
    f = Follower(P)
    for _ in range(20):
        f.follow(line(), SE2(), 0.1)
    v, w, _ = f.follow(np.zeros((0, 2)), SE2(), 0.1)
    assert 0 < v < P.max_linear
    for _ in range(20):
        v, w, _ = f.follow(np.zeros((0, 2)), SE2(), 0.1)
    assert v == 0.0 and w == 0.0


def test_stuck_detected_then_backup_then_rotate():
    s = StuckMonitor(P)
    t, started = 0.0, False
    while t < 10 and not started:
        started = s.observe(t, SE2(), 0.8)  # asks to drive, never moves
        t += 0.1
    assert started and s.recovering and s.recoveries == 1
    v, w = s.command(t)
    assert v < 0 and w == 0
    v, w = s.command(t + P.recovery_backup_s + 0.1)
    assert v == 0 and w != 0
    assert s.command(t + P.recovery_backup_s + P.recovery_rotate_s + 0.1) is None
    assert not s.recovering


def test_not_stuck_when_moving_or_turning_in_place():
    s = StuckMonitor(P)
    for i in range(100):
        assert not s.observe(i * 0.1, SE2(i * 0.05, 0.0, 0.0), 0.5)
    s = StuckMonitor(P)
    for i in range(100):
        assert not s.observe(i * 0.1, SE2(0.0, 0.0, i * 0.05), 0.0)
