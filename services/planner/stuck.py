"""Stuck detection and recovery: no progress for a while although we asked to move -> back up, rotate.

Stuck = over the last `stuck_window_s` the robot moved less than `stuck_min_progress_m` while the mean
commanded |v| was at least `stuck_min_command` (so scanning in place is never "stuck"). Recovery is
a fixed open-loop manoeuvre: back up for `recovery_backup_s`, then rotate for `recovery_rotate_s`,
alternating the turn direction between recoveries so a robot wedged in a corner tries both ways.
Backing up is blind (the camera looks forward); it is short and slow for that reason.
"""

from __future__ import annotations

import math
from collections import deque

from services.planner.config import FollowerParams
from shared.geometry import SE2


class StuckMonitor:
    def __init__(self, p: FollowerParams) -> None:
        self.p = p
        self._hist: deque[tuple[float, float, float, float]] = deque()  # (t, x, y, |v_cmd|)
        self._recovery_start: float | None = None
        self._turn_sign = 1.0
        self.recoveries = 0

    def reset(self) -> None:
        self._hist.clear()
        self._recovery_start = None

    @property
    def recovering(self) -> bool:
        return self._recovery_start is not None

    def observe(self, now: float, pose: SE2, v_cmd: float) -> bool:
        """Record one cycle; True when a recovery has just been started."""
        if self.recovering:
            return False
        self._hist.append((now, pose.x, pose.y, abs(v_cmd)))
        while self._hist and now - self._hist[0][0] > self.p.stuck_window_s:
            self._hist.popleft()
        t0, x0, y0, _ = self._hist[0]
        if now - t0 < 0.9 * self.p.stuck_window_s:
            return False
        moved = math.hypot(pose.x - x0, pose.y - y0)
        mean_cmd = sum(h[3] for h in self._hist) / len(self._hist)
        if moved < self.p.stuck_min_progress_m and mean_cmd >= self.p.stuck_min_command:
            self._recovery_start = now
            self.recoveries += 1
            return True
        return False

    def command(self, now: float) -> tuple[float, float] | None:
        """The recovery command for this cycle, or None when not (or no longer) recovering."""
        if self._recovery_start is None:
            return None
        t = now - self._recovery_start
        p = self.p
        if t < p.recovery_backup_s:
            return -p.recovery_backup_speed, 0.0
        if t < p.recovery_backup_s + p.recovery_rotate_s:
            return 0.0, self._turn_sign * p.recovery_rotate_speed
        self._recovery_start = None
        self._turn_sign = -self._turn_sign
        self._hist.clear()
        return None
