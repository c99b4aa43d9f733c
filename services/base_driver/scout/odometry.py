"""Planar pose of base_link in the odom frame, from the Scout's wheel counters or its motion state.

Two sources, because each fails differently:
- 0x311 carries cumulative per-side distances (int32 mm). Integrating their *deltas* loses nothing
  when frames are dropped, but the yaw depends on the (skid-steer, slipping) effective track width.
- 0x221 carries the base's own v and omega. Integrating them over time uses the vendor's calibration
  for yaw, but every dropped frame is lost motion. It is what the vendor ROS drivers use.
`auto` uses 0x311 while it keeps arriving and falls back to 0x221 otherwise. It also holds the 0x221
motion since the last 0x311 aside, so whenever the wheel counters cannot account for an interval (the
next 0x311 after a gap is a new baseline, or a jump), 0x221 does: no travel is lost in a gap.

Counter discontinuities are expected: int32 wrap-around (handled), and a reset to ~0 when the base
restarts (after a silence longer than `gap_reset_s`, or a step larger than `max_jump_m`, the next
frame is a new baseline; the pose is kept). The pose itself never
resets while the driver runs, so downstream maps stay consistent across a base restart.

Times are monotonic seconds (the driver places the CAN receive stamps on its monotonic clock):
a dt here is trusted as elapsed time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.base_driver.scout.config import OdometryConfig

_INT32 = 1 << 32


def _wrap_delta(new: int, old: int) -> int:
    """Signed difference of two int32 counters, across wrap-around."""
    d = (new - old) % _INT32
    return d - _INT32 if d >= _INT32 // 2 else d


def _wrap_angle(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class _Segment:
    """Motion relative to where it started (x forward, yaw from the start heading): the 0x221 travel
    since the last 0x311, kept until it is known whether the wheel counters account for it."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def add(self, ds: float, dyaw: float) -> None:
        mid = self.yaw + 0.5 * dyaw  # the same midpoint rule as the pose, so replaying it is exact
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw += dyaw

    @property
    def empty(self) -> bool:
        return self.x == 0.0 and self.y == 0.0 and self.yaw == 0.0


@dataclass(frozen=True)
class PoseEstimate:
    x: float
    y: float
    yaw: float
    linear: float
    angular: float
    source: str
    updates: int


class OdometryIntegrator:
    """Feed it decoded frames with their receive time; read `estimate()`. Not thread-safe by itself
    (the driver core holds its lock around every call)."""

    def __init__(self, cfg: OdometryConfig) -> None:
        self.cfg = cfg
        self.x = 0.0
        self.y = 0.0
        self.yaw = 0.0
        self.linear = 0.0
        self.angular = 0.0
        self.source = "none"
        self.updates = 0
        self.jumps_skipped = 0
        self._last_wheels: tuple[int, int] | None = None
        self._last_wheel_time: float | None = None
        self._last_motion_time: float | None = None
        self._held = _Segment()  # auto: 0x221 travel since the last 0x311
        self._fell_back = False  # auto: 0x221 drove the pose since the last 0x311

    def _advance(self, ds: float, dyaw: float) -> None:
        # Midpoint integration: exact for constant-curvature arcs to second order.
        mid = self.yaw + 0.5 * dyaw
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw = _wrap_angle(self.yaw + dyaw)
        self.updates += 1

    def _commit_held(self) -> None:
        """Put the held 0x221 travel into the pose: the wheel counters cannot account for it."""
        seg, self._held = self._held, _Segment()
        if seg.empty:
            return
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        self.x += c * seg.x - s * seg.y
        self.y += s * seg.x + c * seg.y
        self.yaw = _wrap_angle(self.yaw + seg.yaw)
        self.source = "motion_state"
        self.updates += 1

    def _fresh_wheel_time(self, now: float) -> float | None:
        """When the last 0x311 arrived, if that is recent enough for auto to keep preferring 0x311."""
        t = self._last_wheel_time
        return t if t is not None and now - t <= self.cfg.wheel_stale_s else None

    def reset_baseline(self) -> None:
        """Forget the last counters (after a reconnect or base restart); the pose is kept."""
        self._last_wheels = None
        self._last_motion_time = None

    def on_wheels(self, left_mm: int, right_mm: int, now: float) -> None:
        if self.cfg.source == "motion_state":
            return
        prev = self._last_wheels
        gap = None if self._last_wheel_time is None else now - self._last_wheel_time
        self._last_wheels = (left_mm, right_mm)
        self._last_wheel_time = now
        fell_back, self._fell_back = self._fell_back, False
        if prev is None:
            self._commit_held()
            return
        if fell_back or (gap is not None and gap > self.cfg.gap_reset_s):
            # A long silence is a reboot or a reconnect: the counters may have restarted anywhere
            # (even within max_jump_m of the old value), so this frame is a new baseline, not motion.
            # Found in review: the travel in the gap was lost (up to wheel_stale_s of it, before the
            # fallback began); 0x221 accounts for it now. After a fallback 0x221 already has.
            self.jumps_skipped += 1
            self._commit_held()
            return
        dl = _wrap_delta(left_mm, prev[0]) / 1000.0
        dr = _wrap_delta(right_mm, prev[1]) / 1000.0
        if max(abs(dl), abs(dr)) > self.cfg.max_jump_m:
            self.jumps_skipped += 1  # counter reset (base restart) or garbage: not motion
            self._commit_held()
            return
        self._held = _Segment()  # the counters account for this interval themselves
        self.source = "wheel"
        self._advance(0.5 * (dl + dr), (dr - dl) / self.cfg.track_width_m)

    def on_motion_state(self, linear: float, angular: float, now: float) -> None:
        self.linear = linear
        self.angular = angular
        prev = self._last_motion_time
        self._last_motion_time = now
        if self.cfg.source == "wheel" or prev is None:
            return
        dt = now - prev
        if not 0.0 < dt <= self.cfg.wheel_stale_s:
            return  # a gap: integrating across it would invent motion
        wheel_t = self._fresh_wheel_time(now) if self.cfg.source == "auto" else None
        if wheel_t is not None:
            self._hold(linear, angular, now - max(prev, wheel_t))
            return
        self._commit_held()
        self._fell_back = self.cfg.source == "auto"
        self.source = "motion_state"
        self._advance(linear * dt, angular * dt)

    def _hold(self, linear: float, angular: float, dt: float) -> None:
        """auto, 0x311 still fresh: keep the part of this 0x221 period after the last 0x311 aside."""
        if dt > 0.0:
            self._held.add(linear * dt, angular * dt)

    def estimate(self) -> PoseEstimate:
        return PoseEstimate(self.x, self.y, self.yaw, self.linear, self.angular, self.source, self.updates)
