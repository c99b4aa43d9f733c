"""Health counters every service keeps and `ezreal status` shows."""

from __future__ import annotations

import os
import threading
import time
from collections import deque

from shared.messages import Health


class _Rate:
    """Arrival rate over the last few seconds (wall clock: it measures the process, not the sim)."""

    def __init__(self, window_s: float = 5.0) -> None:
        self._times: deque[float] = deque(maxlen=512)
        self._window = window_s

    def tick(self, now: float) -> None:
        self._times.append(now)

    def hz(self, now: float) -> float:
        while self._times and now - self._times[0] > self._window:
            self._times.popleft()
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], 1e-6)
        return (len(self._times) - 1) / span


class HealthCounters:
    """Thread-safe: subscriber callbacks and the node loop update it concurrently."""

    def __init__(self, role: str, impl: str) -> None:
        self.role, self.impl = role, impl
        self._lock = threading.Lock()
        self._start = time.monotonic()
        self.msgs_in = 0
        self.msgs_out = 0
        self.drops = 0
        self.decode_errors = 0
        self.step_errors = 0
        self.loop_period_ms = 0.0
        self.latency_ms = 0.0
        self._rates: dict[str, _Rate] = {}
        self.errors_by_reason: dict[str, int] = {}
        self.extra: dict[str, object] = {}

    def _rate(self, name: str) -> _Rate:
        r = self._rates.get(name)
        if r is None:
            r = self._rates[name] = _Rate()
        return r

    def received(self, stream: str) -> None:
        with self._lock:
            self.msgs_in += 1
            self._rate("in:" + stream).tick(time.monotonic())

    def sent(self, stream: str) -> None:
        with self._lock:
            self.msgs_out += 1
            self._rate("out:" + stream).tick(time.monotonic())

    def dropped(self, n: int = 1) -> None:
        with self._lock:
            self.drops += n

    def decode_error(self, stream: str, reason: str) -> None:
        with self._lock:
            self.decode_errors += 1
            key = f"{stream}: {reason[:80]}"
            if len(self.errors_by_reason) < 50 or key in self.errors_by_reason:
                self.errors_by_reason[key] = self.errors_by_reason.get(key, 0) + 1

    def loop(self, period_s: float) -> None:
        with self._lock:
            ms = period_s * 1000.0
            self.loop_period_ms = ms if self.loop_period_ms == 0 else 0.9 * self.loop_period_ms + 0.1 * ms

    def latency(self, ms: float) -> None:
        with self._lock:
            self.latency_ms = ms if self.latency_ms == 0 else 0.8 * self.latency_ms + 0.2 * ms

    def snapshot(self, stamp: float) -> Health:
        now = time.monotonic()
        with self._lock:
            extra = dict(self.extra)
            extra["step_errors"] = self.step_errors
            if self.errors_by_reason:
                extra["decode_errors_by_reason"] = dict(self.errors_by_reason)
            return Health(
                stamp=max(stamp, 0.0),
                role=self.role,
                impl=self.impl,
                pid=os.getpid(),
                uptime_s=now - self._start,
                msgs_in=self.msgs_in,
                msgs_out=self.msgs_out,
                drops=self.drops,
                decode_errors=self.decode_errors,
                loop_period_ms=self.loop_period_ms,
                latency_ms=self.latency_ms,
                rates_hz={k: round(r.hz(now), 2) for k, r in self._rates.items()},
                extra=extra,
            )
