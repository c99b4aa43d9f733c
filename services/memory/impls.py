"""The memory role's implementations behind one interface: fused (EZREAL), latest, fixed-heading.

`MemoryCore.observe(obs)` is the whole per-frame contract: it takes one perception/target message,
maybe records a keyframe, and returns the Heading that answers it. What differs between
implementations is only the heading while the target is not visible, and whether re-ID exists:

    fused          §6 weighted fusion of the window's directions (heading_fusion.fuse); re-ID on.
    latest         the newest keyframe's direction only: the paper's "w/o direction fusion" ablation;
                   re-ID on (only the fusion is ablated).
    fixed-heading  the last direction observed while visible (every visible frame, not just
                   keyframes), held forever; no fusion and no re-ID: its re-ID queryable answers
                   every candidate "not target" (an explicit answer beats an empty one, which a
                   planner cannot tell from a missing service). That direction is persisted with
                   the window on every visible frame, so a restart resumes it exactly.

Common to all: keyframes are gated and windowed the same way (keyframes.py), so keyframe_count and
the newest keyframe's pose (the fallback's return point) mean the same thing whichever runs, and a
hot-swap between implementations can share one persisted window. When the target is visible the
live direction passes through (optionally smoothed, fusion.live_smoothing). `partial` visibility
follows fusion.partial_policy: "fused" treats it as occluded but falls back to the live direction
(at partial_live_confidence) when memory has nothing; "live" always passes it through at that
confidence. With nothing at all the heading is the robot's own forward direction, source "none",
confidence 0.

The window belongs to one target: a new prompt, a new episode (goal stream) or the message clock
jumping back by more than time_reset_tolerance_s (a new simulated episode restarting at t = 0)
clears it. Pure: messages in, messages out; no Zenoh, no files.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from services.memory import heading_fusion, reid
from services.memory.config import MemoryConfig
from services.memory.keyframes import KeyframeWindow, gate, keyframe_from_observation
from services.memory.store import WindowState
from services.memory.triangulate import direction_to_point, triangulate
from shared.geometry import wrap_angle
from shared.messages import Heading, ReidReply, ReidRequest, TargetObservation


@dataclass(frozen=True)
class Outcome:
    """What one observation did: the heading to publish and whether the window changed."""

    heading: Heading
    admitted: bool
    reason: str
    reset: str | None = None
    dirty: bool = False  # the persisted state changed (new keyframe, reset, or impl state)


@dataclass(frozen=True, eq=False)
class Estimate:
    direction: np.ndarray
    confidence: float


def _unit(v: np.ndarray | tuple) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _forward(obs: TargetObservation) -> np.ndarray:
    """The robot's forward axis in the world frame (the heading when memory knows nothing)."""
    return _unit(obs.robot_pose.to_se3().R[:, 0])


class MemoryCore(ABC):
    name: ClassVar[str]

    def __init__(self, cfg: MemoryConfig, state: WindowState | None = None) -> None:
        self.cfg = cfg
        state = state or WindowState()
        self.window = KeyframeWindow(cfg.keyframes.window_size, state.keyframes[-cfg.keyframes.window_size:])
        self.prompt = state.prompt
        self.episode_id = state.episode_id
        self._last_live: np.ndarray | None = None
        self._index = reid.ReidIndex.empty()
        self._rebuild_index()

    # --- state --------------------------------------------------------------------------------

    def state(self) -> WindowState:
        return WindowState(prompt=self.prompt, episode_id=self.episode_id, keyframes=self.window.keyframes(),
                           last_seen=self._last_seen_state())

    def _last_seen_state(self) -> tuple[np.ndarray, float] | None:
        """Implementation state that must survive a restart besides the window (none by default)."""
        return None

    def _reset(self, reason: str) -> str:
        self.window.clear()
        self._last_live = None
        self._on_reset()
        self._rebuild_index()
        return reason

    def _on_reset(self) -> None:
        """Implementation-specific state to forget with the window."""

    def set_goal(self, prompt: str, episode_id: str) -> str | None:
        """A goal message: a different target or episode clears the window. Returns the reset reason,
        or None when the window stays (the prompt and episode are adopted either way)."""
        reason = None
        if self.prompt and prompt != self.prompt:
            reason = f"new prompt {prompt!r} (was {self.prompt!r})"
        elif self.episode_id and episode_id and episode_id != self.episode_id:
            reason = f"new episode {episode_id!r} (was {self.episode_id!r})"
        self.prompt = prompt
        if episode_id:
            self.episode_id = episode_id
        return self._reset(reason) if reason else None

    def _check_reset(self, obs: TargetObservation) -> str | None:
        if self.prompt and obs.prompt != self.prompt:
            reason = f"prompt changed to {obs.prompt!r} (was {self.prompt!r})"
            self.prompt = obs.prompt
            return self._reset(reason)
        self.prompt = obs.prompt
        newest = self.window.newest
        if newest is not None and obs.stamp < newest.stamp - self.cfg.keyframes.time_reset_tolerance_s:
            return self._reset(f"clock went back to {obs.stamp:.3f} s (newest keyframe {newest.stamp:.3f} s)")
        return None

    # --- per frame ----------------------------------------------------------------------------

    def observe(self, obs: TargetObservation) -> Outcome:
        reset = self._check_reset(obs)
        admitted = False
        cand, reason = keyframe_from_observation(obs, self.cfg.keyframes)
        if cand is not None:
            admitted, reason = gate(cand, self.window.newest, self.cfg.keyframes)
            if admitted:
                self.window.add(cand)
                self._rebuild_index()
        dirty = admitted or reset is not None
        if obs.visibility == "visible":
            dirty = self._on_visible(obs) or dirty
        return Outcome(self._heading(obs), admitted, reason, reset, dirty)

    def _on_visible(self, obs: TargetObservation) -> bool:
        """Implementation hook: every visible frame, keyframe or not. True if state to persist changed."""
        return False

    def _live(self, obs: TargetObservation, confidence: float) -> tuple[str, Estimate]:
        d = heading_fusion.smooth_live(np.asarray(obs.direction_world), self._last_live,
                                       self.cfg.fusion.live_smoothing)
        self._last_live = d
        return "live", Estimate(d, confidence)

    def _heading(self, obs: TargetObservation) -> Heading:
        f = self.cfg.fusion
        if obs.visibility == "visible":
            source, est = self._live(obs, f.live_confidence)
        elif obs.visibility == "partial" and f.partial_policy == "live":
            source, est = self._live(obs, f.partial_live_confidence)
        else:
            self._last_live = None
            got = self.occluded(obs)
            if got is not None:
                source, est = "fused", got
            elif obs.visibility == "partial":
                source, est = self._live(obs, f.partial_live_confidence)
            else:
                source, est = "none", Estimate(_forward(obs), 0.0)
        newest = self.window.newest
        d = est.direction
        return Heading(
            stamp=obs.stamp,
            frame_id=obs.frame_id,
            seq=obs.seq,
            source=source,
            direction_world=(float(d[0]), float(d[1]), float(d[2])),
            bearing_world=float(wrap_angle(math.atan2(d[1], d[0]))),
            confidence=float(np.clip(est.confidence, 0.0, 1.0)),
            keyframe_count=len(self.window),
            newest_keyframe_age=None if newest is None else max(obs.stamp - newest.stamp, 0.0),
            newest_keyframe_pose=None if newest is None else newest.pose,
            impl=self.name,
        )

    @abstractmethod
    def occluded(self, obs: TargetObservation) -> Estimate | None:
        """The heading while the target is not visible, or None when this memory has none."""

    def _freshness(self, age: float) -> float:
        return 2.0 ** (-max(age, 0.0) / self.cfg.fusion.confidence_half_life_s)

    # --- re-identification --------------------------------------------------------------------

    def _rebuild_index(self) -> None:
        kfs = self.window.keyframes()
        if kfs:
            enc = kfs[-1].encoder
            kfs = [k for k in kfs if k.encoder == enc]  # descriptors of one encoder only
        sal = heading_fusion.saliency(np.array([k.r for k in kfs]), np.array([k.sigma for k in kfs]),
                                      self.cfg.fusion) if kfs else None
        index = reid.ReidIndex.from_keyframes(kfs, sal)
        self._index = dataclasses.replace(index, keyframe_count=len(self.window))

    def reid(self, request: ReidRequest) -> ReidReply:
        """Verdicts for a request; safe to call from another thread (reads one immutable snapshot).
        Raises reid.ReidError for a request this window cannot score."""
        index = self._index
        v = reid.verdicts(index, request.embeddings, request.prompt_scores, self.cfg.reid)
        return ReidReply(verdicts=v, keyframe_count=index.keyframe_count)


class FusedMemory(MemoryCore):
    """EZREAL §6: saliency- and age-weighted fusion of the window's unit directions."""

    name = "fused"

    def occluded(self, obs: TargetObservation) -> Estimate | None:
        f = self.cfg.fusion
        w = self.window
        fused = heading_fusion.fuse(w.directions(), w.stamps(), w.ratios(), w.sigmas(), obs.stamp, f)
        if fused is None:
            return None
        if f.target_point.enabled:
            x = triangulate(w.positions(), w.directions(), fused.weights, f.target_point)
            if x is not None:
                d = direction_to_point(np.asarray(obs.robot_pose.position), x)
                if d is not None:
                    return Estimate(d, fused.confidence)
        return Estimate(fused.direction, fused.confidence)


class LatestMemory(MemoryCore):
    """Ablation "w/o direction fusion": the newest keyframe's direction, nothing else."""

    name = "latest"

    def occluded(self, obs: TargetObservation) -> Estimate | None:
        newest = self.window.newest
        if newest is None:
            return None
        age = obs.stamp - newest.stamp
        if age > self.cfg.fusion.max_age_s:
            return None
        return Estimate(newest.direction, self._freshness(age))


class FixedHeadingMemory(MemoryCore):
    """Baseline Fixed-Heading: keep the last observed direction; no fusion, no re-ID."""

    name = "fixed-heading"

    def __init__(self, cfg: MemoryConfig, state: WindowState | None = None) -> None:
        super().__init__(cfg, state)
        newest = self.window.newest
        self._seen: tuple[np.ndarray, float] | None = None
        if state is not None and state.last_seen is not None:
            self._seen = state.last_seen
        elif newest is not None:  # a window written by another impl: its newest sighting
            self._seen = (newest.direction, newest.stamp)

    def _on_reset(self) -> None:
        self._seen = None

    def _on_visible(self, obs: TargetObservation) -> bool:
        self._seen = (_unit(obs.direction_world), obs.stamp)
        return True  # persisted every visible frame: the baseline's whole memory is this one direction

    def _last_seen_state(self) -> tuple[np.ndarray, float] | None:
        return self._seen

    def occluded(self, obs: TargetObservation) -> Estimate | None:
        if self._seen is None:
            return None
        d, t = self._seen
        return Estimate(d, self._freshness(obs.stamp - t))

    def reid(self, request: ReidRequest) -> ReidReply:
        return ReidReply(
            verdicts=reid.not_target_verdicts(request.prompt_scores, "fixed-heading baseline: no re-identification"),
            keyframe_count=len(self.window),
        )


IMPLS: dict[str, type[MemoryCore]] = {c.name: c for c in (FusedMemory, LatestMemory, FixedHeadingMemory)}


def make_core(name: str, cfg: MemoryConfig, state: WindowState | None = None) -> MemoryCore:
    try:
        return IMPLS[name](cfg, state)
    except KeyError:
        raise ValueError(f"unknown memory impl {name!r}; known: {', '.join(IMPLS)}") from None
