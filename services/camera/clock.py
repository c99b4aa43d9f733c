"""Device clock -> host clock, so a frame's stamp is comparable with odometry's.

A camera stamps its exposures with its own clock (the RealSense's hardware_clock: ms since the
device booted, drifting against the host by tens of ppm). What the host knows is when each frame
*arrived*: arrival = exposure + transport latency, and the latency is never negative. So every frame
gives an upper bound on the offset host - device, `arrival - device_time`, and the smallest bound
over a recent window is the best estimate (the frame that came through fastest). The window keeps
the estimate following drift; a device clock that runs backwards or jumps (a reset, a re-plug)
starts the estimate again rather than averaging two unrelated clocks.

Pure: numbers in, numbers out; the caller passes the host time it read.
"""

from __future__ import annotations

from collections import deque


class DeviceClockMap:
    """Maps device seconds to host seconds with a sliding-window minimum of arrival - device."""

    def __init__(self, window_s: float = 10.0, jump_s: float = 1.0) -> None:
        if window_s <= 0 or jump_s <= 0:
            raise ValueError(f"window_s ({window_s}) and jump_s ({jump_s}) must be positive")
        self.window_s = window_s
        self.jump_s = jump_s
        self._samples: deque[tuple[float, float]] = deque()  # (device_s, arrival - device_s)
        self._last_device: float | None = None
        self._last_arrival: float | None = None
        self.resets = 0

    def _reset(self) -> None:
        self._samples.clear()
        self.resets += 1

    def update(self, device_s: float, arrival_s: float) -> float:
        """Record one frame (device stamp, host arrival) and return its host-clock stamp."""
        if self._last_device is not None and self._last_arrival is not None:
            d_dev = device_s - self._last_device
            d_host = arrival_s - self._last_arrival
            if d_dev < 0 or abs(d_dev - d_host) > self.jump_s:
                self._reset()
        self._last_device, self._last_arrival = device_s, arrival_s
        bound = arrival_s - device_s
        # Monotonic deque of minima: drop bounds that this one beats, then the ones too old.
        while self._samples and self._samples[-1][1] >= bound:
            self._samples.pop()
        self._samples.append((device_s, bound))
        while self._samples[0][0] < device_s - self.window_s:
            self._samples.popleft()
        return device_s + self._samples[0][1]

    @property
    def offset(self) -> float | None:
        """The current host - device estimate (s), or None before the first frame."""
        return self._samples[0][1] if self._samples else None
