"""The planner's thin Zenoh node: buffers inputs, runs one PlannerCore cycle, publishes the results.

Inputs: odom, camera/depth, camera/info, perception/target, memory/heading, goal.
Outputs: cmd_vel (Twist, seq = the camera frame it answers, source "planner"), planner/state (on every
change and at state_rate_hz), planner/grid (a window around the robot at grid_rate_hz).
Query: memory's re-ID queryable (keys.reid) when the FSM wants a candidate confirmed.

Two timing modes, the same core:
- lockstep (`--clock sim`): the simulated driver publishes depth k and odom k and waits for the
  cmd_vel with seq k. The node answers frame k exactly once, as soon as depth k, odom k, target k and
  heading k are all in; if some are still missing `lockstep_input_timeout_s` (wall seconds) after
  depth k arrived, it answers with what it has (the newest older target/heading) and counts it in
  health. A newer complete frame supersedes older incomplete ones. A re-sent frame k (the driver
  republishes while it waits) gets the same command again; an older seq means a restarted driver.
  The cycle's time is the frame's stamp (simulated), so an episode depends on its seed, not on this
  machine's speed.
- wall clock: it runs at control_rate_hz on the newest inputs, and (cycle_on_heading, the default)
  at once when a new heading arrives (unless the last heading-begun cycle was less than half a
  period ago: at most twice the control rate), the periodic tick restarting from there: a frame's
  answer does not wait up to a control period for the next tick, and with headings at the control
  rate the cycles stay at that rate (they lock onto the headings). The command carries the seq of
  the newest depth frame. A stale odom (older than odom_timeout_s) gives a zero command, and so does
  a camera loss: depth frames came, and none has for camera_lost_stop_s (wall s; an unplugged or
  stalled camera would otherwise leave the robot driving on a frozen map until the perception outage
  policy holds it, 2.4 s measured), and so does no depth frame yet (require_depth, the default; false
  for an RGB-only camera, which drives without an obstacle map as before).
Per-seq buffers hold at most `seq_buffer` frames; older ones are dropped.

Arrival depth: the planner reads the target's depth itself, in its own depth frame (frame k in
lockstep; in wall-clock mode the buffered frame of the observation's seq, else the newest) inside the
observation's target_boxes (target_depth.py), so arrival works with a remote perception that gets no
depth; only without a depth frame or boxes does perception's depth_at_anchor stand in.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from services.planner import frontiers, outage, target_depth
from services.planner.config import PlannerConfig, TargetDepthParams
from services.planner.core import CycleOutput, PlannerCore
from services.planner.fsm import FsmInput, HeadingView, ReidQuery, TargetView
from shared import keys
from shared import messages as m
from shared.codec import decode, encode
from shared.geometry import SE3, CameraIntrinsics
from shared.runner import Node, NodeContext

INPUTS = ("depth", "odom", "target", "heading")


def arrival_depth(obs: m.TargetObservation, frame: np.ndarray | None, p: TargetDepthParams) -> float | None:
    """The target's depth for the FSM: the planner's own depth frame read in the target's tiles where
    it has both; perception's depth_at_anchor only where it has no frame or perception sent no tiles
    (never as a fallback for a None reading: that is the very reading this replaces)."""
    if frame is None or obs.target_boxes.shape[0] == 0 or obs.image_size is None:
        return obs.depth_at_anchor
    return target_depth.target_depth(frame, obs.target_boxes, obs.target_box_scores, obs.image_size, p)


def target_view(obs: m.TargetObservation | None, depth: float | None = None) -> TargetView | None:
    if obs is None:
        return None
    return TargetView(visibility=obs.visibility, bearing=obs.bearing_world, depth=depth, fills_view=obs.fills_view)


def heading_view(h: m.Heading | None) -> HeadingView | None:
    if h is None:
        return None
    kf = h.newest_keyframe_pose
    return HeadingView(bearing=h.bearing_world, source=h.source,
                       keyframe_xy=(kf.position[0], kf.position[1]) if kf is not None else None,
                       reference_bearing=h.reference_bearing_world, target_xy=h.target_xy,
                       target_range_m=h.target_range_m, target_range_sigma_m=h.target_range_sigma_m,
                       track_start=h.track_start, track_provisional=h.track_provisional,
                       rays=tuple((float(x), float(y), float(b)) for x, y, b, c in h.keyframe_rays if c > 0.5))


class PlannerNode(Node):
    role = "planner"
    impl = "default"

    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.core = PlannerCore(cfg)
        self.period_s = 1.0 / cfg.node.control_rate_hz
        self._lock = threading.Lock()
        self._bufs: dict[str, dict[int, Any]] = {k: {} for k in INPUTS}
        self._arrival: dict[int, float] = {}
        self._depth_mono = 0.0  # when the newest depth frame arrived (monotonic)
        self._latest: dict[str, Any] = {k: None for k in INPUTS}
        self._answered = -1
        self._outage = outage.OutageState()  # the perception outage policy's memory (outage.py)
        self._last_cycle = -math.inf
        self._cycled_heading_seq: int | None = None  # the heading the last wall-clock cycle used
        self._last_heading_cycle = -math.inf  # monotonic start of the last cycle a new heading began
        self._last_grid = -math.inf
        self._last_state = -math.inf
        self._last_state_key: tuple | None = None
        self._episode: str | None = None
        self._resend = False
        self._restart = False
        self._last_cmd: m.Twist | None = None
        self.lockstep = False
        self.stats = {"cycles": 0, "lockstep_timeouts": 0, "lockstep_missing": {}, "skipped_frames": 0,
                      "stale_odom_stops": 0, "camera_lost_stops": 0, "no_depth_stops": 0, "no_camera_info": 0,
                      "reid_queries": 0, "reid_unanswered": 0,
                      "reid_no_reference": 0, "reid_rejected": 0, "stuck_recoveries": 0, "seq_restarts": 0,
                      "resent_commands": 0,
                      "stale_targets": 0, "stale_headings": 0, "perception_lost_stops": 0,
                      "perception_crawl_cycles": 0, "cycle_ms": 0.0,
                      "arrival_rejected_by": {"reid": 0, "bearing": 0, "geometry": 0}, "suppressed_observations": 0,
                      "target_depth_own": 0}

    # --- wiring -------------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        self.lockstep = ctx.clock.kind == "sim"
        if self.lockstep:
            self.period_s = min(0.02, self.cfg.node.lockstep_input_timeout_s / 4)
        bus = ctx.bus
        for stream, name in (("camera/depth", "depth"), ("odom", "odom"), ("perception/target", "target"),
                             ("memory/heading", "heading")):
            bus.subscribe(stream, depth=1, on_message=self._store(name))
        self.info = bus.subscribe("camera/info", depth=1)
        self.goal = bus.subscribe("goal", depth=4)
        self.pub_cmd = bus.publisher("cmd_vel")
        self.pub_state = bus.publisher("planner/state")
        self.pub_grid = bus.publisher("planner/grid")

    def _store(self, name: str):
        keep = self.cfg.node.seq_buffer

        def on_message(msg: Any) -> None:
            seq = int(getattr(msg, "seq", 0) or 0)
            with self._lock:
                if name == "depth" and seq == self._answered and self.lockstep:
                    # The driver re-sent the frame we answered (it republishes while it waits): our
                    # command was lost or late. Send the same command again; never recompute it.
                    self._resend = True
                    return
                if name == "depth" and seq < self._answered:
                    # An older frame than the one answered: the camera's sequence restarted (a new
                    # driver, a new episode). Drop the old episode's frames (those numbered above
                    # this one; odom k may already be in), answer from this one on, reset the core.
                    for buf in self._bufs.values():
                        for s in [s for s in buf if s > seq]:
                            del buf[s]
                    self._arrival = {s: a for s, a in self._arrival.items() if s <= seq}
                    self._answered = -1
                    self._restart = True
                    self.stats["seq_restarts"] += 1
                self._latest[name] = msg
                buf = self._bufs[name]
                buf[seq] = msg
                if name == "depth":
                    self._arrival.setdefault(seq, time.monotonic())
                    self._depth_mono = time.monotonic()  # the camera-loss clock (wall-clock mode)
                while len(buf) > keep:
                    old = min(buf)
                    del buf[old]
                    if name == "depth":
                        self._arrival.pop(old, None)
        return on_message

    # --- the loop -----------------------------------------------------------------------------

    def step(self) -> None:
        self._check_goal()
        if self.lockstep:
            self._step_lockstep()
        else:
            self._step_wall()
        self.ctx.health.extra.update({k: (dict(v) if isinstance(v, dict) else v) for k, v in self.stats.items()})
        self.ctx.health.extra["state"] = self.core.fsm.state

    def _check_goal(self) -> None:
        for g in self.goal.drain():
            key = g.episode_id or g.prompt
            if self._episode is not None and key != self._episode:
                self.ctx.log.info("new goal %r (episode %s): resetting map and behaviour", g.prompt, g.episode_id)
                self._reset_episode()
            self._episode = key
            self.ctx.health.extra["goal"] = key  # the episode runner starts the simulator once all hold it

    def _reset_episode(self) -> None:
        """A new episode: the map, the behaviour, the outage policy, and the publish clocks. Why the
        clocks: in lockstep they run on the stamps, which start again at 0, so the old episode's
        last grid time held planner/grid back for as long as that episode had lasted (found in review)."""
        self.core.reset()
        self._outage = outage.OutageState()
        self._last_grid = self._last_state = -math.inf
        self._last_state_key = None

    def _step_lockstep(self) -> None:
        with self._lock:
            resend, self._resend = self._resend, False
            restart, self._restart = self._restart, False
        if restart:
            self.ctx.log.info("camera sequence restarted: new episode, resetting map and behaviour")
            self._reset_episode()
        if resend and self._last_cmd is not None:
            self.stats["resent_commands"] += 1
            self.pub_cmd.put(self._last_cmd)
        with self._lock:
            pending = sorted(k for k in self._bufs["depth"] if k > self._answered)
            if not pending:
                return
            # camera/info too: answering frame 0 before the camera model arrived (a zero command)
            # or after it (a real one) would make the episode depend on message timing.
            have_info = self.info.latest() is not None
            complete = [k for k in pending if have_info and all(k in self._bufs[n] for n in INPUTS)]
            if complete:
                k = complete[-1]
                timed_out = False
            else:
                k = pending[0]
                if time.monotonic() - self._arrival.get(k, time.monotonic()) < self.cfg.node.lockstep_input_timeout_s:
                    return
                timed_out = True
            got = {n: self._bufs[n].get(k) for n in INPUTS}
            for n in ("odom", "target", "heading"):  # fall back to the newest older message
                if got[n] is None:
                    older = [s for s in self._bufs[n] if s < k]
                    latest = self._latest[n]
                    got[n] = (self._bufs[n][max(older)] if older
                              else latest if latest is not None and latest.seq < k else None)
            skipped = sum(1 for s in pending if s < k)
            absent = [n for n in INPUTS if k not in self._bufs[n]]
            for buf in self._bufs.values():
                for s in [s for s in buf if s < k]:
                    if buf is self._bufs["depth"]:
                        self._arrival.pop(s, None)
                    del buf[s]
            self._answered = k
        self.stats["skipped_frames"] += skipped
        if timed_out:
            self.stats["lockstep_timeouts"] += 1
            missing = self.stats["lockstep_missing"]
            for n in absent:
                missing[n] = missing.get(n, 0) + 1
        depth: m.DepthImage = got["depth"]
        # The frame's own (simulated) time: deterministic, and it restarts with a restarted driver,
        # which the monotonic SimClock does not. A driver that does not stamp falls back to the clock.
        now = depth.stamp if depth.stamp > 0 else self.ctx.clock.now()
        odom: m.Odometry | None = got["odom"]
        fresh = odom is not None and abs(now - odom.stamp) <= self.cfg.node.odom_timeout_s
        self._cycle(k, now, depth, odom if fresh else None, got["target"], got["heading"])

    def _step_wall(self) -> None:
        mono = time.monotonic()
        with self._lock:
            newest = self._latest["heading"]
        since = mono - self._last_cycle
        # A new heading is answered at once, but heading-begun cycles come at most every half
        # period: a 30 Hz camera must not make the planner cycle at 30 Hz. The spacing is counted
        # from the last HEADING cycle, not from the tick: a heading a little late (perception's
        # jitter) lands just after a tick, and counting from the tick made it wait up to half a
        # period (the planner hop's p99 of 76-82 ms at 10 Hz, `ezreal bench latency`).
        new_heading = (self.cfg.node.cycle_on_heading and newest is not None
                       and newest.seq != self._cycled_heading_seq
                       and mono - self._last_heading_cycle >= self.period_s / 2)
        if not new_heading and since < self.period_s * 0.95:
            return
        self._last_cycle = mono
        if new_heading:
            self._last_heading_cycle = mono
        now = self.ctx.clock.now()
        with self._lock:
            depth = self._latest["depth"]
            new_depth = depth is not None and depth.seq > self._answered
            odom = self._latest["odom"]
            odom_for_depth = self._bufs["odom"][depth.seq] if new_depth and depth.seq in self._bufs["odom"] else odom
            target, heading = self._latest["target"], self._latest["heading"]
            self._cycled_heading_seq = heading.seq if heading is not None else None
            # The depth frame the target's tiles were cut from, while it is buffered; else the newest.
            view = self._bufs["depth"].get(target.seq, depth) if target is not None else depth
        fresh = odom is not None and now - odom.stamp <= self.cfg.node.odom_timeout_s
        stop = self._wall_stop(fresh, depth, mono)
        if stop is not None:
            self.stats[stop] += 1
            if stop == "no_depth_stops" and self.stats[stop] == 1:
                self.ctx.log.warning("no camera/depth frame yet: holding still until one arrives "
                                     "(planner.node.require_depth=false for an RGB-only camera)")
            self.core.hold(now)
            self.pub_cmd.put(m.Twist(stamp=now, frame_id="base_link", linear=0.0, angular=0.0,
                                     seq=depth.seq if depth is not None else None, source="planner"))
            return
        if new_depth:
            with self._lock:
                self._answered = depth.seq
            self._integrate(depth, odom_for_depth)
        seq = depth.seq if depth is not None else 0
        self._cycle(seq, now, None, odom, target, heading, view=view)

    def _wall_stop(self, fresh: bool, depth: m.DepthImage | None, mono: float) -> str | None:
        """Why this wall-clock cycle sends a zero command (its stats counter); None: it may drive.
        Stale odometry; a camera loss (depth frames came, none for camera_lost_stop_s); or, with
        require_depth, no depth frame yet: the camera-loss rule arms itself on the first frame, so a
        depth source dead from start-up left the robot driving at full speed on an all-unknown map
        (found in review). Lockstep never gets here: its cycles are frames, each with its depth."""
        nc = self.cfg.node
        if not fresh:
            return "stale_odom_stops"
        if depth is None:
            return "no_depth_stops" if nc.require_depth else None
        if mono - self._depth_mono > nc.camera_lost_stop_s:
            return "camera_lost_stops"
        return None

    # --- one cycle ----------------------------------------------------------------------------

    def _integrate(self, depth: m.DepthImage, odom: m.Odometry | None) -> None:
        info = self.info.latest()
        if info is None or odom is None:
            return
        K = CameraIntrinsics.from_matrix(np.array(info.K).reshape(3, 3), info.width, info.height)
        self.core.integrate(depth.depth, K, info.T_base_camera.to_se3(), odom.pose.to_se3())

    def _hfov(self) -> float | None:
        info = self.info.latest()
        if info is None:
            return None
        return CameraIntrinsics.from_matrix(np.array(info.K).reshape(3, 3), info.width, info.height).hfov

    def _reid(self, obs: m.TargetObservation, query: ReidQuery | None = None) -> bool | None:
        """Ask memory whether this frame's candidate is the target seen in the keyframes recorded
        before the track being verified (query.reference_before), settling that track by the verdict."""
        if obs.descriptor.size == 0:
            return None
        self.stats["reid_queries"] += 1
        req = m.ReidRequest(embeddings=obs.descriptor.reshape(1, -1), prompt_scores=[obs.anchor_score],
                            reference_before=query.reference_before if query is not None else None,
                            settle=query.settle if query is not None else False,
                            reject=query.reject if query is not None else False)
        try:
            # In lockstep nothing waits on the wall clock, so the query may take its time: an answer
            # that depended on machine load would make the episode depend on it too.
            timeout = self.cfg.node.lockstep_reid_timeout_s if self.lockstep else self.cfg.node.reid_timeout_s
            replies = self.ctx.bus.session.get(keys.reid(self.ctx.robot), payload=encode(req), timeout=timeout)
            for reply in replies:
                if reply.ok is None:
                    continue
                rep = decode(reply.ok.payload.to_bytes(), m.ReidReply)
                if rep.verdicts and rep.reference_count == 0 and not rep.verdicts[0].is_target:
                    # Nothing committed before the track to compare with: no verdict either way
                    # (a not-target here would only mean "memory knew nothing older").
                    self.stats["reid_no_reference"] += 1
                    return None
                if rep.verdicts:
                    ok = bool(rep.verdicts[0].is_target)
                    self.stats["reid_rejected"] += not ok
                    return ok
        except Exception as exc:  # memory down or a bad reply: no verdict, never a dead node
            self.ctx.log.debug("re-ID query failed: %r", exc)
        self.stats["reid_unanswered"] += 1
        return None

    def _cycle(self, seq: int, now: float, depth: m.DepthImage | None, odom: m.Odometry | None,
               target: m.TargetObservation | None, heading: m.Heading | None,
               view: m.DepthImage | None = None) -> None:
        """One control cycle. `depth` is integrated into the map (lockstep: frame k); the target's
        depth is read in `view` (wall clock), else in `depth`."""
        t0 = time.perf_counter()
        if odom is None or self.info.latest() is None:
            # No fresh pose, or no camera model yet (so no obstacle map): never move blind.
            self.stats["stale_odom_stops" if odom is None else "no_camera_info"] += 1
            self.core.hold(now)
            self._send(m.Twist(stamp=now, frame_id="base_link", seq=seq, source="planner"))
            return
        if depth is not None:
            self._integrate(depth, odom)
        pose3: SE3 = odom.pose.to_se3()
        pose = pose3.to_se2()
        target, heading, lost = self._freshen(seq, now, target, heading)
        if lost.mode == "hold":
            self.core.hold(now)
            self._send(m.Twist(stamp=now, frame_id="base_link", seq=seq, source="planner"))
            fsm = self.core.fsm
            self.pub_state.put(m.PlannerState(stamp=now, frame_id="odom", seq=seq, state=fsm.state,
                                              reason=lost.reason(), frontiers_searched=fsm.frontiers_searched))
            return
        frame = view if view is not None else depth
        tdepth = None
        if target is not None:
            tdepth = arrival_depth(target, frame.depth if frame is not None else None, self.cfg.target_depth)
            self.stats["target_depth_own"] += frame is not None and target.target_boxes.shape[0] > 0
        tv = target_view(target, tdepth)
        hv = heading_view(heading)
        fsm = self.core.fsm
        query = fsm.reid_query(tv, heading=hv, pose=pose, now=now) if target is not None else None
        reid = self._reid(target, query) if (target is not None and query is not None) else None
        suppressed = fsm.suppressed
        out = self.core.step(FsmInput(now=now, pose=pose, target=tv, heading=hv, reid=reid, hfov=self._hfov()))
        self.stats["suppressed_observations"] += fsm.suppressed - suppressed
        if lost.mode == "crawl" and lost.max_linear is not None:
            out.linear, out.angular = outage.crawl(out.linear, out.angular, lost.max_linear)
            # The follower ramps from what was sent, so the speed comes back gently with perception.
            self.core.follower.v, self.core.follower.w = out.linear, out.angular
            out.reason = f"{out.reason}; {lost.reason()}" if out.reason else lost.reason()
            self.stats["perception_crawl_cycles"] += 1
        self._send(m.Twist(stamp=now, frame_id="base_link", linear=float(out.linear),
                           angular=float(out.angular), seq=seq, source="planner"))
        for tr in out.transitions:
            self.ctx.log.info("%s -> %s at t=%.1f: %s", tr.src, tr.dst, tr.t, tr.reason)
            if tr.rejected_by is not None:
                by = self.stats["arrival_rejected_by"]
                by[tr.rejected_by] = by.get(tr.rejected_by, 0) + 1
                if tr.rejected_by != "reid" and target is not None and hv is not None and hv.track_provisional:
                    # The planner's own evidence rejected what memory keeps aside as unverified:
                    # tell memory to drop that sighting (a re-ID reject already did so itself).
                    self._reid(target, ReidQuery(reference_before=max(float(hv.track_start or now), 0.0),
                                                 settle=True, purpose="arrival", reject=True))
        self.stats["cycles"] += 1
        self.stats["stuck_recoveries"] = self.core.stuck.recoveries
        self._publish_state(seq, now, out)
        self._publish_grid(seq, now, (pose.x, pose.y))
        ms = (time.perf_counter() - t0) * 1e3
        self.stats["cycle_ms"] = round(ms, 2)
        self.ctx.health.latency(ms)

    def _freshen(self, seq: int, now: float, target: m.TargetObservation | None, heading: m.Heading | None
                 ) -> tuple[m.TargetObservation | None, m.Heading | None, outage.OutageVerdict]:
        """Stale inputs lose their authority: an old target counts as not visible (the FSM falls back
        to memory's heading), an old heading as none; and the outage policy (outage.py) says whether
        the silence of perception means crawling or holding still."""
        nc = self.cfg.node
        fresh = target is not None and outage.is_fresh(target.stamp, target.seq, now, seq, nc.target_timeout_s,
                                                       nc.target_max_seq_lag)
        if target is not None and not fresh:
            self.stats["stale_targets"] += 1
            target = target.model_copy(update={"visibility": "occluded", "depth_at_anchor": None,
                                               "fills_view": False, "target_boxes": np.zeros((0, 4), np.int32),
                                               "target_box_scores": np.zeros(0, np.float32)})
        if heading is not None and now - heading.stamp > nc.heading_timeout_s:
            self.stats["stale_headings"] += 1
            heading = None
        self._outage, verdict = outage.assess(self._outage, now, seq, target.seq if target is not None else None,
                                              fresh, self.cfg.outage, nc.perception_lost_stop_s)
        if verdict.mode == "hold":
            self.stats["perception_lost_stops"] += 1
        return target, heading, verdict

    def _send(self, cmd: m.Twist) -> None:
        self._last_cmd = cmd
        self.pub_cmd.put(cmd)

    def _publish_state(self, seq: int, now: float, out: CycleOutput) -> None:
        fsm = self.core.fsm
        key = (out.state, out.reason, out.frontier, fsm.frontiers_searched)
        if key == self._last_state_key and now - self._last_state < 1.0 / self.cfg.node.state_rate_hz:
            return
        self._last_state_key, self._last_state = key, now
        path = None
        if out.path is not None and len(out.path) >= 2:
            n = self.cfg.node.publish_path_points
            idx = np.unique(np.linspace(0, len(out.path) - 1, min(n, len(out.path))).round().astype(int))
            with np.errstate(over="ignore"):
                path = out.path[idx].astype(np.float32)
            if not np.isfinite(path).all():
                # a goal out of float32's range (an input at 1e300 m, tests/test_fuzz_bus.py): the state
                # still goes out, without the path, rather than failing the step
                self.stats["unpublishable_paths"] = self.stats.get("unpublishable_paths", 0) + 1
                path = None
        self.pub_state.put(m.PlannerState(
            stamp=now, frame_id="odom", seq=seq, state=out.state, reason=out.reason[:300],
            frontier=out.frontier, goal=out.goal, path=path, frontiers_searched=fsm.frontiers_searched,
            frontiers=frontiers.as_points(out.frontiers, self.cfg.node.publish_frontiers)))

    def _publish_grid(self, seq: int, now: float, xy: tuple[float, float]) -> None:
        if now - self._last_grid < 1.0 / self.cfg.node.grid_rate_hz or self.core.map.origin is None:
            return
        self._last_grid = now
        win = self.core.map.window(xy, self.cfg.node.grid_publish_window_m)
        self.pub_grid.put(m.OccupancyGrid(stamp=now, frame_id="odom", seq=seq, resolution=win.resolution,
                                          origin=win.origin, cells=win.to_int8()))

    def teardown(self) -> None:
        try:
            self.pub_cmd.put(m.Twist(stamp=self.ctx.clock.now(), frame_id="base_link", source="planner"))
        except Exception:
            pass
