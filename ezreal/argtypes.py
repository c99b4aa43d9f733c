"""argparse types of the numbers commands take: a bad one is argparse's one-line error naming the
option (`ezreal status: argument --timeout: '-1' must be > 0`), never a traceback further on.

float() accepts 'inf', 'nan' and '1e20': passed on, a timeout of inf is an OverflowError in
threading's waits and zenoh's get (after `ezreal record` had opened its file, which it then left
unfinished), nan compares false with every bound, and a negative one is a ValueError of zenoh. So a
number here is finite, and a duration is at most MAX_SECONDS: far above any real wait (11.6 days),
far below threading.TIMEOUT_MAX (about 292 years) and what zenoh turns into a Duration.

Here rather than in ezreal/commands/: every module there is a command (ezreal.cli imports each
one and calls its register()).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

MAX_SECONDS = 1e6


def finite(value: str) -> float:
    """Any finite number (the others build on it: 'inf' and 'nan' are refused by name)."""
    try:
        x = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"{value!r} is not a finite number")
    return x


def non_negative(value: str) -> float:
    """A finite number >= 0: a strength where 0 means off (bench range --lighting)."""
    x = finite(value)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be >= 0")
    return x


def fraction(value: str) -> float:
    """A share or a rate of events: a finite number in [0, 1] (bench range --min-visible-fraction)."""
    x = finite(value)
    if not 0 <= x <= 1:
        raise argparse.ArgumentTypeError(f"{value!r} must be between 0 and 1")
    return x


def positive(value: str) -> float:
    """A finite number > 0: a factor (replay --rate)."""
    x = finite(value)
    if not x > 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be > 0")
    return x


def seconds(value: str) -> float:
    """A duration or timeout in seconds: > 0 and at most MAX_SECONDS."""
    x = positive(value)
    if x > MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{value!r} must be at most {MAX_SECONDS:g} seconds")
    return x


def _zero_or_more(value: str, zero_means: str) -> float:
    """0, or a number > 0 for the caller to bound; a negative one names what 0 would mean."""
    x = finite(value)
    if x < 0:
        raise argparse.ArgumentTypeError(f"{value!r} must be >= 0 (0: {zero_means})")
    return x


def seconds_or_zero(value: str) -> float:
    """A duration where 0 means "off" (never give up, do not wait, until Ctrl-C): 0 or `seconds`."""
    return 0.0 if _zero_or_more(value, "off") == 0 else seconds(value)


def seconds_or_auto(value: str) -> float:
    """A timeout where 0 means "the command's own budget" (bench latency --timeout): 0 or `seconds`."""
    return 0.0 if _zero_or_more(value, "automatic") == 0 else seconds(value)


def hertz_or_zero(value: str) -> float:
    """A rate in Hz where 0 means "once": 0, or a rate whose period is at most MAX_SECONDS."""
    x = _zero_or_more(value, "once")
    if x == 0:
        return 0.0
    if 1.0 / x > MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{value!r} Hz: a period over {MAX_SECONDS:g} seconds")
    return x


def integer_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= low (a count of seeds, jobs or repeats; a first seed)."""
    def parse(value: str) -> int:
        try:
            n = int(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r} is not an integer") from None
        if n < low:
            raise argparse.ArgumentTypeError(f"{value!r} must be at least {low}")
        return n

    parse.__name__ = f"integer >= {low}"  # what argparse calls the type in its messages
    return parse
