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

from ezreal.recording.envelope import SeqLess, look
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
    """Frames by seq, not by arrival position: odom and clock travel at a higher priority than the
    camera image, so the clock of frame k+1 can reach the recorder before image k+1 does; cut at the
    image, it would tell the replayed services the time of the next frame while they answer this
    one. A message that carries a seq (odom, depth, clock's step, ...) joins the frame of that seq;
    one without (camera/info, goal, or a stream that leaves seq at its default 0: the Scout
    driver's odometry, see envelope.SeqLess) joins the frame it arrived in."""
    plan = LockstepPlan([], [])
    seqless = SeqLess()
    pending: dict[int, list[Recorded]] = {}  # seq-bearing messages that arrived before their image
    current: list[Recorded] = plan.prelude
    recent: dict[int, Frame] = {}  # the frames of the last few seqs (a seq restart starts over)

    def join(frame: Frame, m: Recorded) -> None:
        if any(x.stream == m.stream and x.data == m.data for x in frame.messages):
            plan.resent_left_out += 1  # the same payload again: the simulator re-sending the frame
        else:
            frame.messages.append(m)

    for m in messages:
        seen = look(m.stream, m.data)
        seq = seqless.seq(m.stream, seen.seq, seen.stamp_ns)
        if m.stream == frame_stream:
            if plan.frames and seq is not None and plan.frames[-1].seq == seq:
                plan.resent_left_out += 1
                continue
            if seq is not None and plan.frames and plan.frames[-1].seq is not None and seq < plan.frames[-1].seq:
                recent.clear()  # the camera's sequence restarted (a new episode)
            frame = Frame(seq, [m])
            for x in pending.pop(seq, []) if seq is not None else []:
                join(frame, x)
            plan.frames.append(frame)
            if seq is not None:
                recent[seq] = frame
            current = frame.messages
        elif seq is None:
            current.append(m)
        elif seq in recent:
            join(recent[seq], m)
        elif not plan.frames or (plan.frames[-1].seq is not None and seq > plan.frames[-1].seq):
            pending.setdefault(seq, []).append(m)
        else:
            current.append(m)
    for seq in sorted(pending):  # no image ever came for these: after the last frame
        (plan.frames[-1].messages if plan.frames else plan.prelude).extend(pending[seq])
    return plan
