"""Saving a report's picture without risking its figures.

A benchmark's numbers are written (and printed) before its picture; a plotting error (matplotlib
missing, a value it rejects, a full disk) then costs only the picture, reported as a warning that
names the file, never the hours of episodes behind the table.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path


def save_figure(draw: Callable[[Path], None], path: Path, warn: Callable[[str], None] | None = None) -> bool:
    """Run draw(path); on any error warn (stderr by default) and return False."""
    try:
        draw(path)
    except Exception as exc:
        (warn or (lambda s: print(s, file=sys.stderr, flush=True)))(
            f"warning: could not write {path}: {type(exc).__name__}: {exc}")
        return False
    return True


def error_bars(value: float | None, lo: float | None, hi: float | None, scale: float = 1.0) -> tuple[float, float]:
    """(below, above) for a bar at value: never negative, zero where a bound is missing."""
    if value is None:
        return 0.0, 0.0
    below = 0.0 if lo is None else max(0.0, value - lo) * scale
    above = 0.0 if hi is None else max(0.0, hi - value) * scale
    return below, above
