"""Pure core of `ezreal bench latency`: join what an observer saw on the bus into per-frame
capture-to-command latencies, and summarise them. No I/O, no bus: the benchmark feeds it events.

What the messages carry to join on (shared/messages.py): the simulator stamps camera frame k with
its wall clock (`Image.stamp`, seq k); perception answers with a TargetObservation of the same seq
and stamp, carrying its own compute time (`latency_ms`, from taking the frame to publishing);
memory answers that with a Heading of the same seq. The wall-clock planner runs at control_rate_hz on
the newest target and heading, and its cmd_vel carries the seq of the newest DEPTH frame, not of the
target it used, so the cmd_vel that answers frame k is the first one that arrives after heading k
did: the first command computed with frame k's heading in hand.

The hops of one frame add up to its total by construction:
  total      = cmd arrival - capture stamp
  to_perception = target arrival - capture - perception   (frame transfer, perception's queue wait,
                                                          the target's own bus hop)
  perception = the node's compute time (latency_ms)
  memory     = heading arrival - target arrival          (memory's step + compute + bus hop)
  planner    = cmd arrival - heading arrival             (the wait for the next control cycle +
                                                          compute + the command's bus hop)
The observer is a subscriber on the same router as the base driver, so "arrival" is when a
command reaches a client of the router, i.e. what the base driver sees, not when the wheels move.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

HOPS = ("to_perception_ms", "perception_ms", "memory_ms", "planner_ms")


@dataclass(frozen=True)
class Event:
    """One message as the observer saw it: `at` is its arrival time on the observer's wall clock."""

    kind: str                    # "target", "heading" or "cmd"
    at: float
    seq: int | None = None
    stamp: float = 0.0           # target: the frame's capture stamp
    latency_ms: float = 0.0      # target: perception's own compute time


@dataclass(frozen=True)
class FrameLatency:
    seq: int
    total_ms: float
    to_perception_ms: float
    perception_ms: float
    memory_ms: float
    planner_ms: float


def join(events: list[Event]) -> tuple[list[FrameLatency], dict[str, int]]:
    """Per-frame latencies of every frame whose target, heading and answering command were all seen,
    in seq order, and counts of what did not join (a target without heading, a heading without a
    later command, a heading of a frame whose target was not seen, a frame superseded by a newer
    heading before any command went out)."""
    targets: dict[int, Event] = {}
    headed: dict[int, float] = {}
    waiting: list[int] = []          # the frame whose heading arrived, waiting for the next command
    done: list[FrameLatency] = []
    counts = {"targets": 0, "headings_without_target": 0, "duplicate_messages": 0, "superseded": 0}
    for ev in sorted(events, key=lambda e: e.at):
        if ev.kind == "target" and ev.seq is not None:
            if ev.seq in targets:
                counts["duplicate_messages"] += 1
                continue
            targets[ev.seq] = ev
            counts["targets"] += 1
        elif ev.kind == "heading" and ev.seq is not None:
            if ev.seq not in targets:
                counts["headings_without_target"] += 1
            elif ev.seq in headed:
                counts["duplicate_messages"] += 1
            else:
                headed[ev.seq] = ev.at
                # A newer heading before any command: the older frame never reached a command
                # (the planner acts on the newest), so it is superseded, not answered.
                counts["superseded"] += len(waiting)
                waiting = [ev.seq]
        elif ev.kind == "cmd":
            for seq in waiting:
                t, h = targets[seq], headed[seq]
                to_perc = (t.at - t.stamp) * 1e3 - t.latency_ms
                done.append(FrameLatency(seq=seq, total_ms=(ev.at - t.stamp) * 1e3, to_perception_ms=to_perc,
                                         perception_ms=t.latency_ms, memory_ms=(h - t.at) * 1e3,
                                         planner_ms=(ev.at - h) * 1e3))
            waiting = []
    counts["targets_without_heading"] = counts["targets"] - len(headed)
    counts["headings_without_command"] = len(waiting)
    return sorted(done, key=lambda f: f.seq), counts


def percentiles(values: list[float]) -> dict[str, float]:
    """p50 / p99 / max / mean of a list of milliseconds (NaN for an empty list)."""
    if not values:
        return dict.fromkeys(("p50", "p99", "max", "mean"), float("nan"))
    a = np.asarray(values, dtype=np.float64)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "mean": float(a.mean())}


def summarise(frames: list[FrameLatency]) -> dict:
    """{"total_ms": {p50, p99, max, mean}, "hops": {hop: {...}}, "frames": n}: every field over the
    same frames, so the hops' means add up to the total's mean."""
    rows = [asdict(f) for f in frames]
    return {"frames": len(frames), "total_ms": percentiles([r["total_ms"] for r in rows]),
            "hops": {h: percentiles([r[h] for r in rows]) for h in HOPS}}
