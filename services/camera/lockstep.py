"""Lockstep pacing for the camera service: the simulated driver's protocol, for a folder of frames.

Why: the simulated driver renders frame k+1 only after the cmd_vel answering frame k (seq == k)
arrived, so an episode does not depend on how fast perception, memory and the planner run. A folder
of that episode's renderings played by the camera service must keep the same contract to drive the
same episode: frame k+1 is handed out only once frame k was answered. While waiting, frame k is
re-sent every `republish_s` (a consumer that joined late still gets it, as the simulator does);
after `timeout_s` the service stops waiting, counts a timeout and goes on.

Two pieces, no Zenoh here:
- `Pacer`: the decisions (pure: times are passed in), driven by the node loop;
- `Gate`: the permit the capture thread takes before each read, granted by the node.
"""

from __future__ import annotations

import threading
from enum import Enum


class Action(Enum):
    WAIT = "wait"          # nothing to do yet
    RELEASE = "release"    # frame answered: let the next one come
    RESEND = "resend"      # still unanswered: publish frame k again
    TIMEOUT = "timeout"    # unanswered for timeout_s: give up on it, let the next one come


class Pacer:
    """Which frame awaits its answer, and what the node should do about it at time `now`."""

    def __init__(self, timeout_s: float, republish_s: float) -> None:
        self.timeout_s = timeout_s
        self.republish_s = republish_s
        self.awaiting: int | None = None   # seq of the published, unanswered frame
        self.answered = -1                 # highest cmd_vel seq seen
        self._sent_at = 0.0
        self._last_send = 0.0
        self.timeouts = 0
        self.resends = 0

    def sent(self, seq: int, now: float) -> None:
        """Frame `seq` was published (first time) at `now`."""
        self.awaiting, self._sent_at, self._last_send = seq, now, now

    def answer(self, seq: int | None) -> None:
        """A cmd_vel with `seq` arrived (None: a command that answers no frame, e.g. a stop)."""
        if seq is not None and seq > self.answered:
            self.answered = seq

    def tick(self, now: float) -> Action:
        if self.awaiting is None:
            return Action.WAIT
        if self.answered >= self.awaiting:
            self.awaiting = None
            return Action.RELEASE
        if now - self._sent_at >= self.timeout_s:
            self.awaiting = None
            self.timeouts += 1
            return Action.TIMEOUT
        if now - self._last_send >= self.republish_s:
            self._last_send = now
            self.resends += 1
            return Action.RESEND
        return Action.WAIT


class Gate:
    """One permit per frame: the capture thread takes it before reading, the node grants it. Starts
    granted (frame 0 needs no answer)."""

    def __init__(self) -> None:
        self._permit = threading.Event()
        self._permit.set()

    def grant(self) -> None:
        self._permit.set()

    def take(self, timeout_s: float) -> bool:
        """True (and the permit used up) if granted within timeout_s."""
        if not self._permit.wait(timeout_s):
            return False
        self._permit.clear()
        return True
