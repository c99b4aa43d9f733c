"""Recorded times -> a publish plan (pure: no bus, no clock).

Timed: each message at its original receive-time offset from the first one, divided by `rate`.
Lockstep: the recording cut into frames. A frame starts at each message of `frame_stream` (the
camera image) and holds everything received until the next one (depth, odometry, clock, camera
model, the goal re-sent...), in file order; what came before the first image is the prelude (the
goal). The player publishes frame k+1 only after the live system answered frame k. A frame with
the same seq as the frame before it is the simulator re-sending while it waited: left out (the
player re-sends by itself while it waits).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from ezreal.recording.envelope import look
from ezreal.recording.reader import Recorded


def select(messages: Iterable[Recorded], only: Iterable[str] | None = None,
           exclude: Iterable[str] | None = None) -> list[Recorded]:
    """The messages of the chosen streams, in file order."""
    keep = set(only) if only else None
    drop = set(exclude or ())
    return [m for m in messages if (keep is None or m.stream in keep) and m.stream not in drop]


@dataclass(frozen=True)
class Planned:
    at_s: float  # seconds after the start of playback
    message: Recorded


def timed_plan(messages: list[Recorded], rate: float = 1.0) -> list[Planned]:
    """Original gaps (receive times), `rate` times faster; file order kept even where two receive
    times tie or step back (a wall clock adjusted during the recording)."""
    if rate <= 0:
        raise ValueError(f"rate {rate} must be > 0")
    if not messages:
        return []
    t0 = messages[0].log_time_ns
    plan, last = [], 0.0
    for m in messages:
        at = max(last, (m.log_time_ns - t0) / 1e9 / rate)
        plan.append(Planned(at, m))
        last = at
    return plan


@dataclass
class Frame:
    seq: int | None  # the frame message's seq (None: its payload has none)
    messages: list[Recorded] = field(default_factory=list)


@dataclass
class LockstepPlan:
    prelude: list[Recorded]
    frames: list[Frame]
    resent_left_out: int = 0  # messages of frames the simulator had re-sent


def lockstep_plan(messages: list[Recorded], frame_stream: str = "camera/rgb") -> LockstepPlan:
    plan = LockstepPlan([], [])
    current: list[Recorded] = plan.prelude
    skipping = False
    for m in messages:
        if m.stream == frame_stream:
            seq = look(frame_stream, m.data).seq
            skipping = bool(plan.frames) and seq is not None and plan.frames[-1].seq == seq
            if not skipping:
                plan.frames.append(Frame(seq))
                current = plan.frames[-1].messages
        if skipping:
            plan.resent_left_out += 1
            continue
        current.append(m)
    return plan
