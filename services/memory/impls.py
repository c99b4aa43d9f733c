"""The memory role's implementations behind one interface: fused (EZREAL), latest, fixed-heading.

`MemoryCore.observe(obs)` is the whole per-frame contract: it takes one perception/target message,
follows the current track, maybe records a keyframe, and returns the Heading that answers it.
`MemoryCore.reid(request)` is the other: verdicts of §7 against a frozen reference, and, for a settle
query, the fate of a provisional track. What differs between implementations is only the heading
while the target is not visible, and whether re-ID exists:

    fused          §6 weighted fusion of the committed keyframes' directions (heading_fusion.fuse);
                   re-ID on.
    latest         the newest committed keyframe's direction only: the paper's "w/o direction
                   fusion" ablation; re-ID on (only the fusion is ablated).
    fixed-heading  the last direction observed while visible (every visible frame, not just
                   keyframes), held forever; no fusion and no re-ID: its re-ID queryable answers
                   every candidate "not target" and never settles anything (an explicit answer beats
                   an empty one, which a planner cannot tell from a missing service). Having no way
                   to verify, it trusts every track (each is committed at once, as before tracks
                   existed) and publishes no target estimate. Its direction is persisted with the
                   window on every visible frame, so a restart resumes it exactly.

Tracks and provisional keyframes (tracks.py). A track is a run of visible observations. The first
track while memory holds no committed keyframe with a descriptor (nothing to verify against: the
episode's first sighting) is committed directly. Keyframes admitted during any later track are
provisional: kept aside, not in the fused heading, the fallback pose (newest_keyframe_pose / _age,
keyframe_count) or the re-ID reference, until the track is
  committed  by a settle query that accepts it, or by memory itself (tracks.self_verify) when a newly
             admitted provisional keyframe re-identifies against the committed keyframes stamped
             before the track began (the same reid.verdicts as the queryable);
  dropped    by a settle query that rejects it (the track is then "rejected": its later candidates
             are not admitted), or when a new track begins while it is still unverified
             (tracks.drop_unverified_on_new_track).
The committed window is a separate deque from the provisional keyframes, so a dropped track leaves
the window, the fused heading, the reference bearing and the fallback pose exactly as they were.
The anti-flooding gate (keyframes.gate) compares a candidate with the newest keyframe of either
kind, so the keyframe rate is the same whether a track is provisional or not; after a drop the
newest is the newest committed one again.

Every Heading also carries what the committed keyframes alone say, also while the target is
visible: reference_bearing_world (the impl's own held estimate over committed keyframes: §6 fusion
for fused, the newest committed direction for latest, the last seen direction for fixed-heading)
and the triangulated target point with its range uncertainty (triangulate.estimate, config
target_estimate), plus the current track's start, whether it is provisional, and how many
provisional keyframes memory holds.

Common to all: keyframes are gated and windowed the same way (keyframes.py), so keyframe_count and
the newest keyframe's pose (the fallback's return point) mean the same thing whichever runs, and a
hot-swap between implementations can share one persisted window. When the target is visible the
live direction passes through (optionally smoothed, fusion.live_smoothing). `partial` visibility
follows fusion.partial_policy: "fused" treats it as occluded but falls back to the live direction
(at partial_live_confidence) when memory has nothing; "live" always passes it through at that
confidence. With nothing at all the heading is the robot's own forward direction, source "none",
confidence 0.

A "partial" observation may seed a memory that holds nothing (keyframes.partial_seed, on by
default): it becomes the first committed keyframe without starting a track, and the next visible
sighting is then a provisional track verified against it.

The window belongs to one target: a new prompt, a new episode (goal stream) or the message clock
jumping back by more than time_reset_tolerance_s (a new simulated episode restarting at t = 0)
clears it, provisional keyframes and the track included. Pure: messages in, messages out; no Zenoh,
no files. Thread-safe: observe(), set_goal(), state() and reid() hold one lock (the re-ID queryable
runs on a Zenoh thread, and a settle changes the state observe() reads); each is a few hundred
microseconds of numpy, so the queryable never waits long.
"""

from __future__ import annotations

import bisect
import math
import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from services.memory import heading_fusion, reid, tracks
from services.memory.config import MemoryConfig
from services.memory.keyframes import Keyframe, KeyframeWindow, gate, keyframe_from_observation
from services.memory.store import WindowState
from services.memory.tracks import Track
from services.memory.triangulate import direction_to_point, estimate, triangulate
from shared.geometry import wrap_angle
from shared.messages import MAX_KEYFRAME_RAYS, Heading, ReidReply, ReidRequest, TargetObservation

Settled = Literal["commit", "drop"]


@dataclass(frozen=True)
class Outcome:
    """What one observation did: the heading to publish and whether the persisted state changed."""

    heading: Heading
    admitted: bool  # a keyframe was admitted (to the window, or provisional)
    reason: str
    reset: str | None = None
    dirty: bool = False  # the persisted state changed (keyframe, reset, track start/verdict, impl state)
    provisional: bool = False  # the admitted keyframe is provisional
    track_started: bool = False  # this observation began a new track
    verified: int = 0  # provisional keyframes committed by self-verification
    dropped: int = 0  # provisional keyframes of an unverified track dropped as a new one began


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


def _bearing(d: np.ndarray) -> float:
    return float(wrap_angle(math.atan2(float(d[1]), float(d[0]))))


class MemoryCore(ABC):
    name: ClassVar[str]
    # Has re-ID: tracks after the first are provisional until verified. Without it every track is trusted.
    verifies: ClassVar[bool] = True
    # Publishes the triangulated target estimate (target_xy, target_range_m, target_range_sigma_m).
    estimates_target: ClassVar[bool] = True

    def __init__(self, cfg: MemoryConfig, state: WindowState | None = None) -> None:
        self.cfg = cfg
        state = state or WindowState()
        n = cfg.keyframes.window_size
        self.window = KeyframeWindow(n, state.keyframes[-n:])
        self._pending: deque[tuple[float, Keyframe]] = deque(state.provisional[-n:], maxlen=n)
        self.track: Track | None = state.track
        # Starts of the tracks that ended (newest last, not persisted): a late settle naming one of
        # them must find it, not the next track that began within settle_tolerance_s (_settle).
        self._ended: deque[float] = deque(maxlen=n)
        self.prompt = state.prompt
        self.episode_id = state.episode_id
        self._last_live: np.ndarray | None = None
        self._lock = threading.Lock()
        self._index = reid.ReidIndex.empty()
        self._rebuild_index()

    # --- state --------------------------------------------------------------------------------

    def state(self) -> WindowState:
        with self._lock:
            return WindowState(prompt=self.prompt, episode_id=self.episode_id, keyframes=self.window.keyframes(),
                               last_seen=self._last_seen_state(), provisional=list(self._pending), track=self.track)

    @property
    def provisional(self) -> list[Keyframe]:
        """The provisional keyframes, oldest first (a copy)."""
        with self._lock:
            return [k for _, k in self._pending]

    def counts(self) -> tuple[int, int]:
        """(committed, provisional) keyframes, read together (a settle may be changing both)."""
        with self._lock:
            return len(self.window), len(self._pending)

    def _last_seen_state(self) -> tuple[np.ndarray, float] | None:
        """Implementation state that must survive a restart besides the window (none by default)."""
        return None

    def _reset(self, reason: str) -> str:
        self.window.clear()
        self._pending.clear()
        self._ended.clear()
        self.track = None
        self._last_live = None
        self._on_reset()
        self._rebuild_index()
        return reason

    def _on_reset(self) -> None:
        """Implementation-specific state to forget with the window."""

    def set_goal(self, prompt: str, episode_id: str) -> str | None:
        """A goal message: a different target or episode clears the window. Returns the reset reason,
        or None when the window stays (the prompt and episode are adopted either way)."""
        with self._lock:
            reason = None
            if self.prompt and prompt != self.prompt:
                reason = f"new prompt {prompt!r} (was {self.prompt!r})"
            elif self.episode_id and episode_id and episode_id != self.episode_id:
                reason = f"new episode {episode_id!r} (was {self.episode_id!r})"
            self.prompt = prompt
            if episode_id:
                self.episode_id = episode_id
            return self._reset(reason) if reason else None

    def _newest_stamp(self) -> float | None:
        """The newest thing memory holds: committed or provisional keyframe, or the track's last frame."""
        stamps = [k.stamp for k in (self.window.newest, self._newest_any()) if k is not None]
        if self.track is not None:
            stamps.append(self.track.last_stamp)
        return max(stamps) if stamps else None

    def _check_reset(self, obs: TargetObservation) -> str | None:
        if self.prompt and obs.prompt != self.prompt:
            reason = f"prompt changed to {obs.prompt!r} (was {self.prompt!r})"
            self.prompt = obs.prompt
            return self._reset(reason)
        self.prompt = obs.prompt
        newest = self._newest_stamp()
        if newest is not None and obs.stamp < newest - self.cfg.keyframes.time_reset_tolerance_s:
            return self._reset(f"clock went back to {obs.stamp:.3f} s (newest in memory {newest:.3f} s)")
        return None

    # --- tracks and provisional keyframes ------------------------------------------------------

    def _newest_any(self) -> Keyframe | None:
        """The gate's "newest": the newest keyframe, committed or provisional."""
        newest = self.window.newest
        if self._pending and (newest is None or self._pending[-1][1].stamp >= newest.stamp):
            return self._pending[-1][1]
        return newest

    def _follow_track(self, obs: TargetObservation) -> tuple[bool, int]:
        """Track rule of tracks.py for one observation: (a new track began, provisional keyframes dropped)."""
        if obs.visibility != "visible":
            return False, 0
        if tracks.breaks(self.track, obs.stamp, obs.bearing_world, self.cfg.tracks) is None:
            self.track = tracks.extend(self.track, obs.stamp, obs.bearing_world)
            return False, 0
        dropped = 0
        if (self.track is not None and self.track.status == "provisional"
                and self.cfg.tracks.drop_unverified_on_new_track):
            dropped = self._drop(self.track.start)
        # Nothing committed to verify against (the episode's first sighting, or only another
        # encoder's descriptors after `ezreal swap perception`, which this one's cannot be compared
        # with): trust it, as the first sighting of its encoder.
        verifiable = self._index.dim > 0 and self._index.encoder == obs.encoder
        status = "provisional" if self.verifies and verifiable else "committed"
        if self.track is not None:
            self._ended.append(self.track.start)
        self.track = tracks.start(obs.stamp, obs.bearing_world, status)
        return True, dropped

    def _admit(self, cand: Keyframe) -> tuple[bool, str, bool, int]:
        """Gate a candidate of the current track: (admitted, reason, provisional, committed by self-verify)."""
        track = self.track
        assert track is not None  # a candidate is visible, so _follow_track set the track
        if track.status == "rejected":
            return False, f"track of {track.start:.3f} s was rejected by re-ID", False, 0
        if cand.stamp < track.start:
            return False, self._before_track(cand, track), False, 0
        admitted, reason = gate(cand, self._newest_any(), self.cfg.keyframes)
        if not admitted:
            return False, reason, False, 0
        if track.verified:
            self.window.add(cand)
            self._rebuild_index()
            return True, reason, False, 0
        self._pending.append((track.start, cand))
        if self.cfg.tracks.self_verify and self._reidentifies(cand, track.start):
            n = self._commit(track.start)
            self.track = tracks.with_status(track, "committed")
            return True, f"{reason}; track self-verified", False, n
        return True, f"{reason} (provisional)", True, 0

    @staticmethod
    def _before_track(cand: Keyframe, track: Track) -> str:
        """Why a candidate stamped before its track's start is refused. The track rule lets stamps go
        back by up to time_reset_tolerance_s, so such a candidate used to be admitted provisional; the
        store rejects a provisional keyframe older than its track, so the next load quarantined the
        whole file and the committed window was lost on restart (found in review). Writer and reader
        now agree: a keyframe of a track is never older than the track."""
        return f"stamp {cand.stamp:.3f} s is before its track's start {track.start:.3f} s"

    def _empty(self) -> bool:
        """Memory holds nothing a partial seed could contradict: no keyframe of either kind, no track."""
        return len(self.window) == 0 and not self._pending and self.track is None

    def _seed(self, cand: Keyframe) -> tuple[bool, str]:
        """A partial observation seeds the empty memory (keyframes.py, "Partial seed"): committed
        directly, as the episode's first visible sighting would be, without starting a track."""
        self.window.add(cand)
        self._rebuild_index()
        return True, "first keyframe: partial seed"

    def _reidentifies(self, kf: Keyframe, before: float) -> bool:
        """Self-verification: the keyframe's descriptor against the frozen reference, as a query would."""
        index = self._reference_index(before)
        if index.dim == 0:
            return False
        strict = self.cfg.tracks.self_verify_min_consistency.get(kf.encoder.split(":", 1)[0])
        params = self.cfg.reid if strict is None else self.cfg.reid.model_copy(
            update={"min_consistency": strict, "min_consistency_by_encoder": {}})
        try:
            v = reid.verdicts(index, kf.descriptor[None, :], [kf.score], params)
        except reid.ReidError:  # a descriptor of another size (encoder change): cannot verify
            return False
        return bool(v[0].is_target)

    def _commit(self, start: float) -> int:
        """Move the provisional keyframes of the track that began at `start` into the window."""
        mine = [k for s, k in self._pending if s == start]
        if mine:
            rest = [(s, k) for s, k in self._pending if s != start]
            self._pending.clear()
            self._pending.extend(rest)
            merged = sorted(self.window.keyframes() + mine, key=lambda k: k.stamp)  # stable: committed first
            self.window.replace(merged)
            self._rebuild_index()
        return len(mine)

    def _drop(self, start: float) -> int:
        """Forget the provisional keyframes of the track that began at `start`."""
        rest = [(s, k) for s, k in self._pending if s != start]
        n = len(self._pending) - len(rest)
        if n:
            self._pending.clear()
            self._pending.extend(rest)
        return n

    # --- per frame ----------------------------------------------------------------------------

    def observe(self, obs: TargetObservation) -> Outcome:
        with self._lock:
            reset = self._check_reset(obs)
            started, dropped = self._follow_track(obs)
            admitted, provisional, verified = False, False, 0
            cand, reason = keyframe_from_observation(obs, self.cfg.keyframes, seeding=self._empty())
            if cand is not None and obs.visibility != "visible":
                admitted, reason = self._seed(cand)
            elif cand is not None:
                admitted, reason, provisional, verified = self._admit(cand)
            dirty = admitted or reset is not None or started or dropped > 0
            if obs.visibility == "visible":
                dirty = self._on_visible(obs) or dirty
            return Outcome(self._heading(obs), admitted, reason, reset, dirty, provisional, started, verified, dropped)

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
        ref = self.reference(obs)
        target = self._target(obs)
        track = self.track if obs.visibility == "visible" else None
        return Heading(
            stamp=obs.stamp,
            frame_id=obs.frame_id,
            seq=obs.seq,
            source=source,
            direction_world=(float(d[0]), float(d[1]), float(d[2])),
            bearing_world=_bearing(d),
            confidence=float(np.clip(est.confidence, 0.0, 1.0)),
            keyframe_count=len(self.window),
            newest_keyframe_age=None if newest is None else max(obs.stamp - newest.stamp, 0.0),
            newest_keyframe_pose=None if newest is None else newest.pose,
            impl=self.name,
            reference_bearing_world=None if ref is None else _bearing(ref.direction),
            target_xy=None if target is None else target[0],
            target_range_m=None if target is None else target[1],
            target_range_sigma_m=None if target is None else target[2],
            track_start=None if track is None else track.start,
            track_provisional=track is not None and not track.verified,
            provisional_count=len(self._pending),
            keyframe_rays=self._keyframe_rays(),
        )

    def _keyframe_rays(self) -> np.ndarray:
        """(x, y, bearing_world, committed) per keyframe, committed ones first (Heading.keyframe_rays)."""
        rows = [(k, 1.0) for k in self.window.keyframes()] + [(k, 0.0) for _, k in self._pending]
        rows = rows[-MAX_KEYFRAME_RAYS:]
        out = np.zeros((len(rows), 4), np.float64)
        for i, (k, committed) in enumerate(rows):
            out[i] = (k.position[0], k.position[1], _bearing(k.direction), committed)
        # A pose beyond float32's range (an odometry of 1e300 m, tests/test_fuzz_bus.py) cannot be
        # drawn: its row is left out rather than the heading failing validation.
        with np.errstate(over="ignore"):
            out32 = out.astype(np.float32)
        return out32[np.isfinite(out32).all(axis=1)]

    @abstractmethod
    def occluded(self, obs: TargetObservation) -> Estimate | None:
        """The heading while the target is not visible (committed keyframes only), or None."""

    def reference(self, obs: TargetObservation) -> Estimate | None:
        """What the committed memory says, whatever the visibility (reference_bearing_world)."""
        return self.occluded(obs)

    def _target(self, obs: TargetObservation) -> tuple[tuple[float, float], float, float] | None:
        """((x, y), range, 1-sigma range) of the committed keyframes' ray crossing, or None.

        Weights: the §6 saliency s_i without the age decay: a ray stays true from its own origin
        however old it is (the target does not move), unlike a direction taken as the heading from here."""
        p = self.cfg.target_estimate
        w = self.window
        if not (p.enabled and self.estimates_target) or len(w) < 2:
            return None
        sal = heading_fusion.saliency(w.ratios(), w.sigmas(), self.cfg.fusion)
        est = estimate(w.positions(), w.directions(), sal, p)
        if est is None:
            return None
        rng, sigma = est.range_from(np.asarray(obs.robot_pose.position))
        if not (math.isfinite(rng) and math.isfinite(sigma)):
            return None
        return (float(est.xy[0]), float(est.xy[1])), rng, sigma

    def _freshness(self, age: float) -> float:
        return 2.0 ** (-max(age, 0.0) / self.cfg.fusion.confidence_half_life_s)

    # --- re-identification --------------------------------------------------------------------

    def _build_index(self, kfs: list[Keyframe]) -> reid.ReidIndex:
        n = len(kfs)
        if kfs:
            enc = kfs[-1].encoder
            kfs = [k for k in kfs if k.encoder == enc]  # descriptors of one encoder only
        sal = heading_fusion.saliency(np.array([k.r for k in kfs]), np.array([k.sigma for k in kfs]),
                                      self.cfg.fusion) if kfs else None
        index = reid.ReidIndex.from_keyframes(kfs, sal)
        return reid.ReidIndex(index.descriptors, index.weights, n, index.score_ref, index.encoder)

    def _rebuild_index(self) -> None:
        self._index = self._build_index(self.window.keyframes())

    def _reference_index(self, before: float | None) -> reid.ReidIndex:
        """The frozen reference: committed keyframes stamped strictly before `before` (None: all)."""
        if before is None:
            return self._index
        kfs = self.window.keyframes()
        k = bisect.bisect_left([x.stamp for x in kfs], before)  # the window is in time order
        return self._index if k == len(kfs) else self._build_index(kfs[:k])

    def reid(self, request: ReidRequest) -> ReidReply:
        """Verdicts for a request (and its settle, if asked). Raises reid.ReidError for a request
        this window cannot score."""
        return self.reid_settle(request)[0]

    def reid_settle(self, request: ReidRequest,
                    on_settled: Callable[[Settled], None] | None = None) -> tuple[ReidReply, Settled | None]:
        """Verdicts against the frozen reference, then, for a settle query, the first verdict decides
        the provisional track that began at reference_before. Returns the reply and what the settle
        did to the persisted state ("commit", "drop", or None: nothing changed).

        on_settled(settled) is called when the settle changed the state, still under the lock. Why:
        the node raises its persist flag there; raised after the lock was released, an observe() on
        the loop thread could see the settle but not the flag, and publish a heading reflecting a
        settle that was not saved yet (found in review)."""
        with self._lock:
            index = self._reference_index(request.reference_before)
            v = reid.verdicts(index, request.embeddings, request.prompt_scores, self.cfg.reid)
            settled, committed, dropped = None, 0, 0
            if request.settle and v:
                accepted = v[0].is_target and not request.reject
                settled, committed, dropped = self._settle(request.reference_before, accepted)
            if settled is not None and on_settled is not None:
                on_settled(settled)
            reply = ReidReply(verdicts=v, keyframe_count=len(self.window),
                              reference_count=int(index.descriptors.shape[0]), committed=committed, dropped=dropped)
            return reply, settled

    def _settle(self, before: float | None, accepted: bool) -> tuple[Settled | None, int, int]:
        """Decide the track named by `before` (None: the current one if unverified). A decided track
        is final, committed or rejected: the planner names the same track on every frame it sees the
        candidate, and a look-alike that scores near the threshold must not be rejected on one frame
        and committed on the next. An unknown start, or one of an ended track without provisional
        keyframes (a dropped one), settles nothing."""
        t = self.track
        start = self._named_start(before)
        if start is None:
            return None, 0, 0
        current = t is not None and t.start == start
        if current and t.status != "provisional":
            return None, 0, 0
        if accepted:
            n = self._commit(start)
            if current:
                self.track = tracks.with_status(t, "committed")
            return ("commit" if n or current else None), n, 0
        n = self._drop(start)
        changed = n > 0 or current
        if current:
            self.track = tracks.with_status(t, "rejected")
        return ("drop" if changed else None), 0, n

    def _named_start(self, before: float | None) -> float | None:
        """The start of the track a settle's reference_before names (None: the current track if
        unverified): the nearest among the current track, the provisional ones and those that ended,
        within settle_tolerance_s (ties: the current track, then the provisional ones). Why: the
        current track used to be matched first, so with a tolerance wider than the time between two
        tracks a late settle for a dropped track decided the next track instead (found in review)."""
        if before is None:
            t = self.track
            return t.start if t is not None and not t.verified else None
        tol = self.cfg.tracks.settle_tolerance_s
        known = ([] if self.track is None else [self.track.start]) + [s for s, _ in self._pending] + list(self._ended)
        near = [s for s in known if tracks.same_start(before, s, tol)]
        return min(near, key=lambda s: abs(before - s)) if near else None


class FusedMemory(MemoryCore):
    """EZREAL §6: saliency- and age-weighted fusion of the committed keyframes' unit directions."""

    name = "fused"

    def _fuse(self, obs: TargetObservation) -> heading_fusion.FusedHeading | None:
        w = self.window
        return heading_fusion.fuse(w.directions(), w.stamps(), w.ratios(), w.sigmas(), obs.stamp, self.cfg.fusion)

    def reference(self, obs: TargetObservation) -> Estimate | None:
        fused = self._fuse(obs)  # the §6 direction itself, not the target point (that is target_xy)
        return None if fused is None else Estimate(fused.direction, fused.confidence)

    def occluded(self, obs: TargetObservation) -> Estimate | None:
        f = self.cfg.fusion
        fused = self._fuse(obs)
        if fused is None:
            return None
        if f.target_point.enabled:
            x = triangulate(self.window.positions(), self.window.directions(), fused.weights, f.target_point)
            if x is not None:
                d = direction_to_point(np.asarray(obs.robot_pose.position), x)
                if d is not None:
                    return Estimate(d, fused.confidence)
        return Estimate(fused.direction, fused.confidence)


class LatestMemory(MemoryCore):
    """Ablation "w/o direction fusion": the newest committed keyframe's direction, nothing else."""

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
    """Baseline Fixed-Heading: keep the last observed direction; no fusion, no re-ID, every track trusted."""

    name = "fixed-heading"
    verifies = False
    estimates_target = False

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

    def reid_settle(self, request: ReidRequest,
                    on_settled: Callable[[Settled], None] | None = None) -> tuple[ReidReply, Settled | None]:
        """Not-target for every candidate; settles nothing, so on_settled is never called."""
        reply = ReidReply(
            verdicts=reid.not_target_verdicts(request.prompt_scores, "fixed-heading baseline: no re-identification"),
            keyframe_count=len(self.window),
        )
        return reply, None


IMPLS: dict[str, type[MemoryCore]] = {c.name: c for c in (FusedMemory, LatestMemory, FixedHeadingMemory)}


def make_core(name: str, cfg: MemoryConfig, state: WindowState | None = None) -> MemoryCore:
    try:
        return IMPLS[name](cfg, state)
    except KeyError:
        raise ValueError(f"unknown memory impl {name!r}; known: {', '.join(IMPLS)}") from None
