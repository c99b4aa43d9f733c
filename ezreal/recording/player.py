"""The Zenoh side of replay: publish recorded payloads, timed or in lockstep with a live system.

Every stream is published with blocking congestion control at one priority (DATA), whatever its
live QoS: a replay must deliver every recorded message, in recorded order (the live per-stream
priorities would let odom and clock overtake the camera frame they followed, and DROP would lose
images on a busy link). The bytes are the recorded ones, never re-encoded.

Lockstep: publish a frame, then wait for the live answer on `answer_stream` (cmd_vel) whose seq is
the frame's; while waiting, re-send the frame every `resend_s` together with the newest message of
each state stream sent so far (the goal, the camera model: a subscriber that joined late gets
them); after `timeout_s` count a timeout and go on. Only a remote session's sample is an answer:
a plan that carries the answer stream (a recording's own cmd_vel) would otherwise answer every
frame with the player's own publication, and lockstep would be lost without a word. A seq is
forgotten as answered when its frame goes out, so a seq restart (a second episode in one file)
waits for the live system again.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from ezreal.recording.envelope import look
from ezreal.recording.reader import Recorded
from ezreal.recording.schedule import LockstepPlan, Planned
from shared import keys
from shared.streams import STREAMS, QoS

WAIT_SLICE_S = 3600.0  # the longest single wait of a timed replay (see Player.play_timed)


@dataclass
class PlayStats:
    published: int = 0
    frames: int = 0
    answered: int = 0
    timeouts: int = 0
    resends: int = 0
    answer_s: list[float] = field(default_factory=list)


class Player:
    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session = session
        self.robot = robot
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.stats = PlayStats()

    def _pub(self, stream: str) -> zenoh.Publisher:
        pub = self._pubs.get(stream)
        if pub is None:
            pub = self.session.declare_publisher(keys.stream(self.robot, stream),
                                                 congestion_control=zenoh.CongestionControl.BLOCK,
                                                 priority=zenoh.Priority.DATA)
            self._pubs[stream] = pub
        return pub

    def declare(self, streams: set[str]) -> None:
        for s in sorted(streams):
            self._pub(s)

    def wait_subscribers(self, streams: set[str], timeout_s: float) -> list[str]:
        """Wait until each stream has a subscriber; the streams still without one."""
        self.declare(streams)
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [s for s in sorted(streams) if not self._pubs[s].matching_status.matching]
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)

    def put(self, m: Recorded) -> None:
        self._pub(m.stream).put(m.data)
        self.stats.published += 1

    def play_timed(self, plan: list[Planned], stop: threading.Event) -> None:
        """Each message at its planned offset. The wait goes in slices of at most WAIT_SLICE_S: a
        gap of a slow --rate can exceed what threading's waits take (OverflowError)."""
        start = time.monotonic()
        for p in plan:
            while (delay := start + p.at_s - time.monotonic()) > 0:
                if stop.wait(min(delay, WAIT_SLICE_S)):
                    return
            if stop.is_set():
                return
            self.put(p.message)

    def play_lockstep(self, plan: LockstepPlan, stop: threading.Event, *, answer_stream: str = "cmd_vel",
                      timeout_s: float = 20.0, resend_s: float = 1.0, lead_s: float = 0.5,
                      progress: Callable[[int, int], None] | None = None) -> None:
        answered: set[int] = set()
        cond = threading.Condition()

        def on_answer(sample: zenoh.Sample) -> None:
            seq = look(answer_stream, sample.payload.to_bytes()).seq
            if seq is not None:
                with cond:
                    answered.add(seq)
                    cond.notify_all()

        # REMOTE: never this session's own publications (see the module's docstring)
        sub = self.session.declare_subscriber(keys.stream(self.robot, answer_stream), on_answer,
                                              allowed_origin=zenoh.Locality.REMOTE)
        latched: dict[str, Recorded] = {}

        def send(msgs: list[Recorded]) -> None:
            for m in msgs:
                self.put(m)
                spec = STREAMS.get(m.stream)
                if spec is not None and spec.qos is QoS.STATE:
                    latched[m.stream] = m

        try:
            send(plan.prelude)
            if plan.prelude and stop.wait(lead_s):
                return
            for i, frame in enumerate(plan.frames):
                if stop.is_set():
                    return
                if frame.seq is not None:
                    with cond:  # an answer to the same seq of an earlier episode is not this frame's
                        answered.discard(frame.seq)
                send(frame.messages)
                self.stats.frames += 1
                if frame.seq is None:
                    continue
                t0 = last = time.monotonic()
                with cond:
                    while frame.seq not in answered and not stop.is_set():
                        now = time.monotonic()
                        if now - t0 >= timeout_s:
                            self.stats.timeouts += 1
                            break
                        if now - last >= resend_s:
                            cond.release()
                            try:
                                in_frame = {m.stream for m in frame.messages}
                                send([m for s, m in latched.items() if s not in in_frame] + frame.messages)
                            finally:
                                cond.acquire()
                            self.stats.resends += 1
                            last = now
                        cond.wait(min(0.1, resend_s))
                    else:
                        if frame.seq in answered:
                            self.stats.answered += 1
                            self.stats.answer_s.append(time.monotonic() - t0)
                if progress is not None:
                    progress(i + 1, len(plan.frames))
        finally:
            sub.undeclare()

    def close(self) -> None:
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._pubs.clear()
