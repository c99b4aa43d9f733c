"""The one progress bar of every long command (bench nav/range, demo, train, calibrate).

tqdm on stderr, so stdout keeps only the result (JSON, tables) a script may parse. On a terminal
it redraws in place; into a file or a CI log it writes a fresh line at most every `log_every_s`
seconds (and at the end), so a four-hour benchmark's log stays short and readable.
"""

from __future__ import annotations

import sys
from typing import Any

LOG_EVERY_S = 30.0


class _Lines:
    """A file for tqdm that turns each in-place redraw ("\\r" + bar) into a line of its own."""

    def __init__(self, out: Any) -> None:
        self.out = out

    def write(self, s: str) -> None:
        s = s.replace("\r", "").rstrip()
        if s:
            self.out.write(s + "\n")

    def flush(self) -> None:
        self.out.flush()


def bar(total: float | None, desc: str, unit: str = "it", disable: bool = False,
        log_every_s: float = LOG_EVERY_S, **kw: Any) -> Any:
    """A tqdm bar for `total` steps of `unit`; `disable` (e.g. --json) turns it off."""
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr if tty else _Lines(sys.stderr),
                disable=disable, dynamic_ncols=tty, ascii=not tty, mininterval=0.2 if tty else log_every_s,
                maxinterval=log_every_s, leave=True, **kw)


def each(items: Any, desc: str, unit: str = "it", disable: bool = False, **kw: Any) -> Any:
    """`items`, iterated under a bar (its length is the bar's total where it has one)."""
    total = len(items) if hasattr(items, "__len__") else None
    return bar(total, desc, unit, disable, iterable=items, **kw)
