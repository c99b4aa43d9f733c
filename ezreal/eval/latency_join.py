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
    in seq order, and counts of what did not join: a heading of a frame whose target was never seen,
    a target without heading, a heading with no command after it, and a frame superseded (a newer
    heading arrived before any command did: the planner acts on the newest, so that frame never
    reached a command).

    A heading is only published after memory received its target, yet the observer may stamp the
    target later than the heading (its callback waited for the interpreter lock): the target's
    arrival is then taken as the heading's (memory hop 0) and the frame counted as "reordered"."""
    targets: dict[int, Event] = {}
    headings: dict[int, float] = {}
    cmds: list[float] = []
    counts = {"targets": 0, "headings_without_target": 0, "duplicate_messages": 0, "superseded": 0,
              "reordered": 0, "headings_without_command": 0}
    for ev in sorted(events, key=lambda e: e.at):
        if ev.kind == "cmd":
            cmds.append(ev.at)
        elif ev.seq is None:
            continue
        elif (ev.seq in targets) if ev.kind == "target" else (ev.seq in headings):
            counts["duplicate_messages"] += 1
        elif ev.kind == "target":
            targets[ev.seq] = ev
        elif ev.kind == "heading":
            headings[ev.seq] = ev.at
    counts["targets"] = len(targets)
    order = sorted((at, seq) for seq, at in headings.items() if seq in targets)
    counts["headings_without_target"] = len(headings) - len(order)
    counts["targets_without_heading"] = sum(1 for seq in targets if seq not in headings)
    done: list[FrameLatency] = []
    for i, (h, seq) in enumerate(order):
        j = int(np.searchsorted(cmds, h, side="left"))
        if j == len(cmds):
            counts["headings_without_command"] += 1
            continue
        c = cmds[j]
        if i + 1 < len(order) and order[i + 1][0] < c:
            counts["superseded"] += 1
            continue
        t = targets[seq]
        t_at = t.at
        if t_at > h:
            counts["reordered"] += 1
            t_at = h
        done.append(FrameLatency(seq=seq, total_ms=(c - t.stamp) * 1e3,
                                 to_perception_ms=(t_at - t.stamp) * 1e3 - t.latency_ms,
                                 perception_ms=t.latency_ms, memory_ms=(h - t_at) * 1e3, planner_ms=(c - h) * 1e3))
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
