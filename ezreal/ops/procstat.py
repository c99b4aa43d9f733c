"""Two measurements the process benchmarks share (bench record, bench ros2): a process's CPU time
from /proc, and a nearest-rank percentile that needs no numpy and keeps a real sample as its value."""

from __future__ import annotations

import os


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process `pid` so far (Linux /proc; the command name may hold
    spaces and parentheses, so the fields are read after its last ')')."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def nearest_rank(xs: list[float], q: float) -> float:
    """The q-quantile (0..1) as the sample at rank floor(q n) of the sorted values; NaN for none."""
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]
