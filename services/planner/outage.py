"""The perception outage policy: drive normally, crawl on the stored heading, or hold still.

Why: when the target is not visible the FSM keeps the robot on memory's stored heading. That is
right while perception answers and the target is hidden (an occlusion), and wrong while perception
says nothing at all (its process died, a remote host's link is cut): the robot then drove at full
speed on a direction nobody confirmed for perception_lost_stop_s (5 s: 4.9-6.0 m, issue 13) before
it held still. The depth map still sees obstacles, but nothing sees the target or whether the stored
heading still points at it. So, counted from the last fresh perception output (a new
perception/target that passes the freshness rule):
- after `crawl_after_frames` camera frames without one, at most `crawl_speed_mps` (the heading is
  kept, the speed is not);
- after `hold_after_s`, a zero command until perception is back (min with the older
  node.perception_lost_stop_s, which stays an upper bound).

Pure: frame numbers and the cycle's time in, a verdict out; in lockstep the time is the frame's
stamp (sim time), so an episode still depends on its seed only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from services.planner.config import OutageParams


@dataclass(frozen=True)
class OutageState:
    """What the policy remembers between cycles."""

    fresh_t: float | None = None   # time of the last cycle that brought a fresh output (or the first cycle)
    fresh_seq: int | None = None   # the frame that cycle answered
    target_seq: int | None = None  # seq of the newest perception output seen


@dataclass(frozen=True)
class OutageVerdict:
    mode: Literal["normal", "crawl", "hold"]
    lost_frames: int
    lost_s: float
    max_linear: float | None = None  # the crawl's speed cap (m/s)

    def reason(self) -> str:
        if self.mode == "crawl":
            return (f"perception silent for {self.lost_frames} frames ({self.lost_s:.1f} s): crawling at "
                    f"{self.max_linear:.2f} m/s on the stored heading")
        if self.mode == "hold":
            return f"perception lost for {self.lost_s:.1f} s: holding still until it is back"
        return ""


def is_fresh(stamp: float, target_seq: int, now: float, seq: int, timeout_s: float, max_seq_lag: int) -> bool:
    """A perception output may still steer: recent by its stamp and at most max_seq_lag frames behind."""
    return (now - stamp) <= timeout_s and (seq - target_seq) <= max_seq_lag


def assess(state: OutageState, now: float, seq: int, target_seq: int | None, fresh: bool, p: OutageParams,
           stop_s: float) -> tuple[OutageState, OutageVerdict]:
    """One cycle answering frame `seq` at `now` with the newest output `target_seq` (None: none yet),
    `fresh` by is_fresh(). A fresh output counts only once: a re-used old one brings nothing new."""
    new = target_seq is not None and (state.target_seq is None or target_seq > state.target_seq)
    if (fresh and new) or state.fresh_t is None:  # (the loss clock starts at the first cycle)
        state = OutageState(fresh_t=now, fresh_seq=seq, target_seq=target_seq)
    elif new:
        state = OutageState(fresh_t=state.fresh_t, fresh_seq=state.fresh_seq, target_seq=target_seq)
    assert state.fresh_t is not None and state.fresh_seq is not None
    lost_s = max(0.0, now - state.fresh_t)
    lost_frames = max(0, seq - state.fresh_seq)
    if lost_s > min(p.hold_after_s, stop_s):
        return state, OutageVerdict("hold", lost_frames, lost_s)
    if lost_frames >= p.crawl_after_frames:
        return state, OutageVerdict("crawl", lost_frames, lost_s, p.crawl_speed_mps)
    return state, OutageVerdict("normal", lost_frames, lost_s)


def crawl(linear: float, angular: float, max_linear: float) -> tuple[float, float]:
    """Cap |linear| at max_linear, scaling angular with it so the path's curvature is kept (an in-place
    turn stays as it is)."""
    if abs(linear) <= max_linear:
        return linear, angular
    k = max_linear / abs(linear)
    return math.copysign(max_linear, linear), angular * k
