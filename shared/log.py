"""Logging set-up shared by every service, plus a rate limiter for per-message warnings."""

from __future__ import annotations

import logging
import os
import sys
import time


def setup_logging(name: str, level: str | None = None) -> logging.Logger:
    level = (level or os.environ.get("EZREAL_LOG", "INFO")).upper()
    root = logging.getLogger()
    if not root.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname).1s %(name)s: %(message)s", "%H:%M:%S"))
        root.addHandler(handler)
    root.setLevel(level)
    return logging.getLogger(name)


class RateLimitedLog:
    """At most one line per `period_s` per key: a flood of bad messages must not flood the log."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0) -> None:
        self._log = logger
        self._period = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warning(self, key: str, msg: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self._period:
            n = self._suppressed.pop(key, 0)
            suffix = f" (+{n} similar suppressed)" if n else ""
            self._log.warning(msg + suffix, *args)
            self._last[key] = now
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
