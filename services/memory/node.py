"""The memory service's thin Zenoh node: binds a MemoryCore to the bus, the store and the re-ID key.

- perception/target -> core.observe -> memory/heading, one Heading per observation, in order, with
  the observation's seq (a lockstep planner waits for the heading of frame k). The inbox is deep and
  drained every step, so a burst is queued, not collapsed to the newest message.
- Every change of the persisted state (a new keyframe, committed or provisional, a track's start,
  a self-verification or drop, a reset; for fixed-heading its last seen direction) is saved (atomic
  replace) BEFORE the heading that reflects it goes out, so a kill -9 at any moment loses at most the
  observation being processed (a track merely extended is not saved each frame: after a restart the
  next visible frame may begin a new track, verified like any other).
- On start the persisted window is restored; a corrupt file is quarantined, logged and counted
  (health extra `store_corrupt`), and the service starts empty instead of crashing.
- A repeated observation (the same seq, stamp and prompt as the one before: perception answering a
  frame the simulator re-sent in lockstep) is answered with the heading already published for it
  and counted (extra `duplicate_observations`); observing it again would move the smoothed live
  direction, so the heading would depend on how often a frame happened to be re-sent.
- goal: a new prompt or episode clears the window.
- Tracks (impls.py, tracks.py): keyframes of a track that began while committed ones exist are
  provisional until re-ID accepts them; health extra counts `tracks_started`, `tracks_self_verified`,
  `tracks_dropped_unverified`, `provisional_keyframes_added` and shows `keyframes` (committed) and
  `provisional_keyframes`.
- ezreal/<robot>/memory/reid: a callback queryable doing only quick work (a few hundred dot products
  under the core's lock, against the committed keyframes stamped before the request's
  reference_before). A settle query (settle=true) commits or drops the provisional track that began
  at reference_before (extra `reid_settled_commit`, `reid_settled_drop`). The callback does not write
  the file (an fsynced write is milliseconds to tens of them): it raises a flag (under the core's
  lock, together with the change), and the node loop persists at its next step (within period_s),
  in any case before the next heading reflecting the settle is published, and at a clean shutdown
  (teardown). A kill -9 in between loses the settle: the track is then provisional again and is
  verified again. A malformed query
  gets reply_err with the reason and is counted (decode_errors, extra `reid_errors`); nothing a query
  holds can kill the node.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import ClassVar

import zenoh

from services.memory.config import MemoryConfig
from services.memory.impls import MemoryCore, make_core
from services.memory.reid import ReidError
from services.memory.store import WindowStore
from shared import keys
from shared.codec import DecodeError, decode, encode
from shared.log import RateLimitedLog
from shared.messages import Goal, Heading, ReidRequest, TargetObservation
from shared.runner import Node, NodeContext


class MemoryNode(Node):
    role: ClassVar[str] = "memory"
    impl: ClassVar[str] = "fused"

    def __init__(self, cfg: MemoryConfig, state_dir: str | Path) -> None:
        self.cfg = cfg
        self.state_dir = Path(state_dir)
        self.period_s = cfg.node.period_s
        self._counts_lock = threading.Lock()
        self.core: MemoryCore | None = None
        self._queryable: zenoh.Queryable | None = None

    @property
    def state_file(self) -> Path:
        return self.state_dir / f"window-{self.ctx.robot}.msgpack"

    # --- counters shown by `ezreal status` (health extra) -----------------------------------------

    def _count(self, name: str, n: int = 1) -> None:
        with self._counts_lock:
            self.ctx.health.extra[name] = int(self.ctx.health.extra.get(name, 0)) + n

    def _set(self, name: str, value: object) -> None:
        with self._counts_lock:
            self.ctx.health.extra[name] = value

    # --- lifecycle ----------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        self._rlog = RateLimitedLog(ctx.log)
        for name in ("observations", "keyframes_added", "window_resets", "store_restored", "store_corrupt",
                     "store_write_errors", "observe_errors", "reid_queries", "reid_errors", "duplicate_observations",
                     "provisional_keyframes_added", "tracks_started", "tracks_self_verified",
                     "tracks_dropped_unverified", "reid_settled_commit", "reid_settled_drop"):
            self._set(name, 0)
        self._settled = threading.Event()  # a settle changed the state: persist at the next step
        self.store = WindowStore(self.state_file, fsync=self.cfg.store.fsync)
        self._set("state_file", str(self.state_file))
        stale = self.store.remove_stale_temps()
        if stale:
            ctx.log.info("removed %d temp file(s) a previous run left mid-write", stale)
        loaded = self.store.load()
        if loaded.status == "ok" and loaded.state is not None:
            self._count("store_restored")
            ctx.log.info("restored %d keyframe(s) for %r from %s", len(loaded.state.keyframes),
                         loaded.state.prompt, self.state_file)
        elif loaded.status == "corrupt":
            self._count("store_corrupt")
            self._set("store_quarantined", str(loaded.quarantined_to or ""))
            ctx.log.error("window file %s unusable (%s); moved to %s; starting empty", self.state_file,
                          loaded.reason, loaded.quarantined_to or "<could not move>")
        self.core = make_core(self.impl, self.cfg, loaded.state)
        self._last: tuple[tuple, Heading] | None = None  # (observation key, the heading that answered it)
        self._set_window_counts()
        self.targets = ctx.bus.subscribe("perception/target", depth=self.cfg.node.inbox_depth)
        self.goals = ctx.bus.subscribe("goal", depth=8)
        self.headings = ctx.bus.publisher("memory/heading")
        self._queryable = ctx.bus.session.declare_queryable(keys.reid(ctx.robot), self._on_reid)

    def teardown(self) -> None:
        """Undeclare the queryable first (no settle can land after), then save a settle still pending.
        Why: a settle in the last period before a clean shutdown was never persisted, so the track
        was provisional again after the restart (found in review). A failing save is logged and
        counted by _persist, never raised: the session must still close."""
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:
                pass
            self._queryable = None
        if self.core is not None:
            self._persist_settled()

    # --- per step -------------------------------------------------------------------------------

    def step(self) -> None:
        assert self.core is not None
        self._persist_settled()
        for goal in self.goals.drain():
            if isinstance(goal, Goal):
                self._on_goal(goal)
        for obs in self.targets.drain():
            if isinstance(obs, TargetObservation):
                self.headings.put(self._on_observation(obs))

    def _on_goal(self, goal: Goal) -> None:
        self.ctx.health.extra["goal"] = goal.episode_id or goal.prompt  # see ezreal.eval.episode_runner
        core = self.core
        before = (core.prompt, core.episode_id)
        reset = core.set_goal(goal.prompt, goal.episode_id)
        if reset:
            self._count("window_resets")
            self.ctx.log.info("window cleared: %s", reset)
        if (core.prompt, core.episode_id) != before:
            self._last = None  # a new episode's frame 0 is no repeat of the old one's
            self._persist()

    def _on_observation(self, obs: TargetObservation) -> Heading:
        key = (obs.seq, obs.stamp, obs.prompt)
        if self._last is not None and self._last[0] == key:
            self._count("duplicate_observations")
            return self._last[1]
        heading = self._observe(obs)
        self._last = (key, heading)
        return heading

    def _observe(self, obs: TargetObservation) -> Heading:
        t0 = time.perf_counter()
        self._count("observations")
        try:
            out = self.core.observe(obs)
        except Exception as exc:  # answer the frame anyway: a lockstep planner waits for it
            self._count("observe_errors")
            self._rlog.warning("observe", "observation seq %d failed: %r", obs.seq, exc)
            return Heading(stamp=obs.stamp, frame_id=obs.frame_id, seq=obs.seq, source="none", impl=self.impl)
        if out.reset:
            self._count("window_resets")
            self.ctx.log.info("window cleared: %s", out.reset)
        if out.track_started:
            self._count("tracks_started")
        if out.admitted:
            self._count("provisional_keyframes_added" if out.provisional else "keyframes_added")
            self.ctx.log.debug("keyframe from seq %d: %s", obs.seq, out.reason)
        if out.verified:
            self._count("tracks_self_verified")
            self.ctx.log.info("track self-verified at seq %d: %d keyframe(s) committed", obs.seq, out.verified)
        if out.dropped:
            self._count("tracks_dropped_unverified")
            self.ctx.log.info("unverified track dropped at seq %d (%d keyframe(s))", obs.seq, out.dropped)
        if self._take_settled() or out.dirty:
            self._persist()
            self._set_window_counts()
        self.ctx.health.latency((time.perf_counter() - t0) * 1000.0)
        return out.heading

    def _set_window_counts(self) -> None:
        committed, provisional = self.core.counts()
        self._set("keyframes", committed)
        self._set("provisional_keyframes", provisional)

    def _take_settled(self) -> bool:
        """Clear and return the settle flag (clear first: a settle landing meanwhile sets it again)."""
        if not self._settled.is_set():
            return False
        self._settled.clear()
        return True

    def _persist_settled(self) -> None:
        if self._take_settled():
            self._persist()
            self._set_window_counts()

    def _persist(self) -> None:
        try:
            self.store.save(self.core.state())
        except Exception as exc:  # disk full, read-only, ...: keep serving from memory
            self._count("store_write_errors")
            self._rlog.warning("store", "could not persist the window to %s: %r", self.state_file, exc)

    # --- re-identification queryable (its own thread: quick work only) --------------------------

    def _on_reid(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            if payload is None:
                raise DecodeError("query carries no payload", "ReidRequest")
            request = decode(payload.to_bytes(), ReidRequest)
            # The flag is raised under the core's lock (on_settled), so an observe() that sees the
            # settle also sees the flag and saves before its heading; the loop persists (quick callback).
            reply, settled = self.core.reid_settle(request, on_settled=lambda _: self._settled.set())
            if settled is not None:
                self._count(f"reid_settled_{settled}")
            query.reply(query.key_expr, encode(reply))
            self._count("reid_queries")
        except DecodeError as exc:
            self._reject(query, exc.reason)
        except ReidError as exc:
            self._reject(query, str(exc))
        except Exception as exc:
            self._reject(query, f"internal error: {exc!r}")

    def _reject(self, query: zenoh.Query, reason: str) -> None:
        self._count("reid_errors")
        self.ctx.health.decode_error("memory/reid", reason)
        self._rlog.warning("reid", "rejected a re-ID query: %s", reason)
        try:
            query.reply_err(reason.encode())
        except Exception as exc:
            self.ctx.log.debug("reply_err failed: %r", exc)


class FusedMemoryNode(MemoryNode):
    impl: ClassVar[str] = "fused"


class LatestMemoryNode(MemoryNode):
    impl: ClassVar[str] = "latest"


class FixedHeadingMemoryNode(MemoryNode):
    impl: ClassVar[str] = "fixed-heading"


NODES: dict[str, type[MemoryNode]] = {n.impl: n for n in (FusedMemoryNode, LatestMemoryNode, FixedHeadingMemoryNode)}
