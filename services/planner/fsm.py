"""The behaviour state machine: one state per method step (§7–8), every transition with its reason.

    IDLE ──first observation──> PURSUE (visible) | MAINTAIN (occluded)
    PURSUE ──occluded longer than occluded_grace_s──> MAINTAIN   (not while merely out of view)
    MAINTAIN ──visible again──> PURSUE    ("visible" everywhere: not pointing at a rejected arrival's spot)
    MAINTAIN ──at the committed frontier (or its timeout)──> ACTIVE_SEARCH
    MAINTAIN ──no goal committed for frontier_timeout_s (active search on)──> ACTIVE_SEARCH
    ACTIVE_SEARCH ──visible AND re-identified by memory──> PURSUE
    ACTIVE_SEARCH ──scan of +-30 deg done, < K frontiers searched──> MAINTAIN (next frontier)
    ACTIVE_SEARCH ──scan done, K frontiers searched──> FALLBACK (newest keyframe pose, then 360 deg)
    FALLBACK ──visible AND re-identified──> PURSUE
    FALLBACK ──look-around done──> MAINTAIN (search counter reset)
    every transition into PURSUE resets the search counter (the next occlusion is a new search)
    PURSUE ──own estimate within the success radius, "visible", at the end of one approach,
             sighting rays and range agree with memory, re-identified──> ARRIVED    (terminal)
    PURSUE ──own estimate near, but the sighting rays, the triangulated range or re-ID
             disagree──> MAINTAIN (the spot is suppressed for rejected_suppress_s)
    any ──target lost right after a close verified reading, odometry within the
             success radius of where it put the target──> ARRIVED                 (terminal)
    any ──time budget spent──> TIMEOUT                                   (terminal)

Pure: inputs are the observation, memory's heading, the pose and the time; the output is a
`Directive` (what kind of motion the navigation core should produce). The core tells the FSM which
frontier it chose (`commit_goal`) and when a goal proved unreachable (`goal_failed`).

Decisions the method leaves open (all in config, section planner.fsm):
- "partial" visibility counts as visible (`partial_is_visible`): partial evidence still gives a live
  bearing that is better than a fused one.
- a target whose last bearing lies outside the camera's field of view (the robot turned away to get
  round an obstacle) is out of view, not occluded: PURSUE keeps that bearing for up to
  `out_of_view_max_s` instead of starting the occlusion machinery (which would turn the robot back,
  see the target, turn away again: a limit cycle seen in simulation).
- a frontier counts as reached within `frontier_reach_m`, or once the robot has driven the distance
  it was away when committed (EZREAL's travel-distance lock): outdoors the frontier recedes as the
  robot drives, so the distance test alone would never fire.
- re-identification gates re-acquisition in ACTIVE_SEARCH and FALLBACK (where the method puts it),
  and in MAINTAIN only with `reid_in_maintain`; with `accept_without_reid`, an unanswered re-ID query
  (memory down, timeout) accepts the visible observation rather than ignoring the target forever.
- the scan visits heading+30, heading-30, then the heading (around memory's fused heading, where the
  target should be), dwelling `scan_dwell_s` at each so perception gets a still view.
- ablations: `visibility_detection=False` treats every observation as visible (always trust the
  current direction, for arrival too); `active_search=False` skips ACTIVE_SEARCH/FALLBACK and keeps
  following the fused heading from frontier to frontier.

Arrival, the rules in order (`_arrival_check`, then re-ID): most failed episodes ended with a false
ARRIVED 13-63 m short of the target, in front of a gate, a wall or a passage.
1. only a "visible" observation ends an approach: "partial" steers PURSUE but is weak evidence;
2. the robot's own estimate: the target depth (`TargetView.depth`, the planner's reading in the
   target's pixels, target_depth.py) below success_radius_m - arrival_margin_m, or the target filling
   the view within fills_view_max_depth_m, at the end of one continuous depth track (`_same_approach`)
   holding a reading at least arrival_min_approach_m farther FROM WHICH the drive can have brought
   the target this close (`_approached`: what one spurious near reading let through, issue 12) and,
   with arrival_approach_test "position", that put the target where the close reading puts it;
   failing this is no rejection, PURSUE goes on;
3. bearing (`_bearing_test`): the candidate point (robot + depth along its bearing) within
   arrival_ray_extent_m of the committed sighting rays, measured at their origins (sighting_rays.py:
   free of parallax, so verified sightings are tested too); or, with arrival_bearing_test "reference",
   the old form: the bearing within arrival_reference_bearing_deg of memory's reference_bearing_world,
   unverified sightings only. Skipped (and said so) where there is nothing to compare with;
4. range: not nearer than target_range_m - arrival_range_sigma_k x sigma - arrival_range_margin_m
   where memory triangulated the target, else skipped (the depth tests above are all there is);
5. re-ID: memory's verdict on the candidate, asked only when 1-4 pass (the query settles memory's
   provisional track, so it must not be spent on a candidate the planner rejects anyway).
6. the blind last metres (`_handover_arrival`, within arrival_handover_max_m, 5.5 m; 0 is off): a target
   lost from view right after close readings
   (arrival_confirm_frames in a row) that passed 1-4 on a verified sighting is arrived at where the
   last of them put it, by odometry.
A failure of 3-5 is a rejected arrival: back to MAINTAIN with the reason, and the spot (robot
position + depth along the bearing) is suppressed for rejected_suppress_s (`_suppressed`): a visible
observation pointing at it with a depth matching its distance counts as not visible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from services.planner.config import FsmParams
from services.planner.sighting_rays import candidate_point, ray_agreement
from shared.geometry import SE2, wrap_angle

State = Literal["IDLE", "PURSUE", "MAINTAIN", "ACTIVE_SEARCH", "FALLBACK", "ARRIVED", "TIMEOUT"]
Mode = Literal["stop", "bearing", "frontier", "scan", "goto", "spin"]
TERMINAL = ("ARRIVED", "TIMEOUT")


@dataclass(frozen=True)
class TargetView:
    """What the FSM uses of a perception/target message."""

    visibility: str  # "visible" | "partial" | "occluded"
    bearing: float
    # The target's depth (m): the planner's own depth frame read in the target's tiles
    # (target_depth.py), perception's depth_at_anchor where the planner has no depth frame.
    depth: float | None = None
    fills_view: bool = False


@dataclass(frozen=True)
class HeadingView:
    """What the FSM uses of a memory/heading message."""

    bearing: float
    source: str = "fused"  # "live" | "fused" | "none"
    keyframe_xy: tuple[float, float] | None = None
    reference_bearing: float | None = None  # fused over keyframes committed before the current track
    target_xy: tuple[float, float] | None = None  # triangulated target, where well posed
    target_range_m: float | None = None  # ... its range from the robot
    target_range_sigma_m: float | None = None  # ... and that range's 1-sigma uncertainty
    track_start: float | None = None  # stamp where memory's current visible track began
    track_provisional: bool = False  # that track still awaits re-ID (memory keeps its keyframes aside)
    # Committed keyframes' sighting rays (x, y, bearing_world): the parallax-free form of the reference.
    rays: tuple[tuple[float, float, float], ...] = ()

    @property
    def verified(self) -> bool:
        """Memory holds the current sighting as the target (the episode's first, or re-identified)."""
        return self.track_start is not None and not self.track_provisional


@dataclass(frozen=True)
class FsmInput:
    now: float
    pose: SE2
    target: TargetView | None = None
    heading: HeadingView | None = None
    reid: bool | None = None  # memory's verdict on this frame's candidate; None = not asked / no answer
    hfov: float | None = None  # camera horizontal field of view (rad); None = unknown


@dataclass(frozen=True)
class Directive:
    mode: Mode
    bearing: float | None = None  # heading to make progress along (bearing / frontier modes)
    goal: tuple[float, float] | None = None  # committed frontier or keyframe position
    yaw: float | None = None  # scan: the yaw to turn to
    spin_sign: float = 1.0


@dataclass(frozen=True)
class Transition:
    t: float
    src: State
    dst: State
    reason: str
    rejected_by: str | None = None  # a rejected arrival: "reid" | "bearing" | "geometry"


@dataclass(frozen=True)
class ReidQuery:
    """What the node sends with this frame's re-ID query: compare only with keyframes committed
    before `reference_before` (the track being verified) and let the verdict settle that track."""

    reference_before: float
    settle: bool
    purpose: str  # "arrival" | "handover" | "reacquire"
    reject: bool = False  # the planner rejected the track itself: memory drops it whatever it finds


@dataclass(frozen=True)
class ArrivalCheck:
    """Rules 1-4 of an arrival on one frame (the module docstring); re-ID comes on top."""

    candidate: bool  # rules 1-2: visible, near or filling, at the end of one approach
    near: bool = False
    filling: bool = False
    depth: float | None = None
    failure: tuple[str, str] | None = None  # (rejected_by, reason) of rules 3-4
    notes: tuple[str, ...] = ()  # what was checked or skipped, for the ARRIVED reason


# A depth reading of the arrival track: (t, depth at the target, world bearing, odometer, robot x, y).
Reading = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class _Rejected:
    xy: tuple[float, float]
    t: float


@dataclass(frozen=True)
class _Handover:
    """The last close reading that passed rules 1-4 on a verified sighting: where the target was."""

    xy: tuple[float, float]
    t: float
    odometer: float
    depth: float
    notes: tuple[str, ...]


@dataclass
class _Goal:
    xy: tuple[float, float]
    since: float
    odometer0: float
    distance0: float


@dataclass
class BehaviourFSM:
    p: FsmParams
    state: State = "IDLE"
    reason: str = "waiting for the first target observation"
    since: float = 0.0
    transitions: list[Transition] = field(default_factory=list)
    visited: list[tuple[float, float]] = field(default_factory=list)
    frontiers_searched: int = 0
    start_time: float | None = None
    goal: _Goal | None = None
    _last_visible: float = -math.inf
    _live_bearing: float | None = None
    _arrive_count: int = 0
    # One continuous approach to what the anchor is on: (t, depth at anchor, bearing, odometer, x, y).
    _depth_track: list[Reading] = field(default_factory=list)
    _odometer: float = 0.0
    _last_pose: SE2 | None = None
    _scan: list[float] = field(default_factory=list)
    _scan_i: int = 0
    _dwell_since: float | None = None
    _fallback_xy: tuple[float, float] | None = None
    _spin_accum: float = 0.0
    _spin_yaw: float | None = None
    _phase_since: float = 0.0
    _goal_held_t: float = 0.0  # the last cycle MAINTAIN held a committed goal (or entered a state)
    _rejected: list[_Rejected] = field(default_factory=list)
    _handover: _Handover | None = None
    _handover_streak: int = 0
    rejections: dict[str, int] = field(default_factory=lambda: {"reid": 0, "bearing": 0, "geometry": 0})
    suppressed: int = 0  # visible observations counted as not visible (a rejected spot)

    # --- queries ----------------------------------------------------------------------------

    def is_visible(self, t: TargetView | None) -> bool:
        if t is None:
            return False
        if not self.p.visibility_detection:
            return True
        return t.visibility == "visible" or (t.visibility == "partial" and self.p.partial_is_visible)

    def _suppressed(self, t: TargetView, pose: SE2, now: float) -> bool:
        """Does this observation point at a spot where an arrival was rejected lately, at that
        spot's distance? A depth far beyond the spot (or none: nothing near along the bearing) is
        something else, e.g. the real target seen through the rejected gate."""
        p = self.p
        if t.depth is None:
            return False
        c, s = math.cos(t.bearing), math.sin(t.bearing)
        for r in self._rejected:
            if now - r.t > p.rejected_suppress_s:
                continue
            dx, dy = r.xy[0] - pose.x, r.xy[1] - pose.y
            dist = math.hypot(dx, dy)
            along = dx * c + dy * s
            off = abs(-dx * s + dy * c) if along > 0 else dist  # the spot's distance from the ray
            if off <= p.rejected_radius_m and abs(t.depth - dist) <= p.rejected_depth_tolerance_m:
                return True
        return False

    def sees(self, t: TargetView | None, pose: SE2 | None = None, now: float | None = None) -> bool:
        """Visible (is_visible) and not pointing at a rejected arrival's spot."""
        if not self.is_visible(t):
            return False
        assert t is not None
        return pose is None or now is None or not self._suppressed(t, pose, now)

    def needs_reid(self, t: TargetView | None, *, heading: HeadingView | None = None, pose: SE2 | None = None,
                   now: float | None = None) -> bool:
        """Should the node ask memory to re-identify this frame's candidate before update()?"""
        return self.reid_query(t, heading=heading, pose=pose, now=now) is not None

    def reid_query(self, t: TargetView | None, *, heading: HeadingView | None = None, pose: SE2 | None = None,
                   now: float | None = None) -> ReidQuery | None:
        """The re-ID query this frame needs (None: none). Re-acquisition in ACTIVE_SEARCH/FALLBACK
        (and MAINTAIN with reid_in_maintain); arrival in PURSUE (or MAINTAIN about to resume it) once
        the planner's own rules 1-4 hold. The reference is memory's start of the current track (its
        keyframes are the candidate's own: they must not vouch for it); without one, the start of
        the FSM's depth track (arrival) or this frame's time (re-acquisition)."""
        if not (self.p.visibility_detection and self.p.active_search) or not self.sees(t, pose, now):
            return None
        assert t is not None
        ts = heading.track_start if heading is not None else None
        if self.state in ("ACTIVE_SEARCH", "FALLBACK") or (self.state == "MAINTAIN" and self.p.reid_in_maintain):
            ref = ts if ts is not None else (now if now is not None else self.since)
            return ReidQuery(reference_before=max(float(ref), 0.0), settle=True, purpose="reacquire")
        if self.state not in ("PURSUE", "MAINTAIN") or not self._arrival_reid_due(heading):
            return None
        t_now = now if now is not None else self.since
        track = self._next_track(t, t_now, self._odometer_at(pose), pose)
        check = self._arrival_check(t, heading, track, pose)
        purpose = "arrival"
        if not check.candidate and self.p.arrival_handover_reid and self.p.arrival_handover_max_m > 0:
            # The handover acts on verified sightings only; a close-in approach memory never
            # verified (a statue whose far views score below self-verification) is lost from view
            # at 4-5 m, before the 4 m arrival would have asked: ask at the handover's range.
            check = self._arrival_check(t, heading, track, pose, within=self.p.arrival_handover_max_m)
            purpose = "handover"
        if not check.candidate or check.failure is not None:
            return None
        ref = ts if ts is not None else (track[0][0] if track else self.since)
        return ReidQuery(reference_before=max(float(ref), 0.0), settle=True, purpose=purpose)

    def _arrival_reid_due(self, heading: HeadingView | None) -> bool:
        """Does an arrival candidate get a re-ID query? reid_query asks and update() waits for the
        verdict (accept_without_reid off) on this one rule, so they cannot disagree: update() waited
        for a verdict on a sighting memory had verified, which is never asked, so that robot could
        never arrive (found in review)."""
        p = self.p
        if not (p.reid_on_arrival and p.visibility_detection and p.active_search):
            return False
        # Memory already holds this sighting as the target (the episode's first, or verified by
        # re-ID): asking again would only compare it with older, farther views of itself.
        return not (heading is not None and heading.verified)

    def _odometer_at(self, pose: SE2 | None) -> float:
        """The odometer as update() will have it for `pose` (it adds the step from the last pose)."""
        if pose is None or self._last_pose is None:
            return self._odometer
        return self._odometer + math.hypot(pose.x - self._last_pose.x, pose.y - self._last_pose.y)

    def _next_track(self, t: TargetView, now: float, odometer: float, pose: SE2 | None) -> list[Reading]:
        """The depth track with this reading added (a new track if it cannot be the same approach),
        readings older than arrival_history_s dropped. Pure: update() stores it, reid_query peeks."""
        track = list(self._depth_track)
        if t.depth is not None:
            x, y = (pose.x, pose.y) if pose is not None else (math.nan, math.nan)
            reading = (now, t.depth, t.bearing, odometer, x, y)
            if track and not self._same_approach(track, reading):
                track = []
            track.append(reading)
        return [r for r in track if now - r[0] <= self.p.arrival_history_s]

    def _arrival_candidate(self, t: TargetView | None) -> tuple[bool, bool]:
        """(near by depth, filling the view close up): the robot's own estimate that it is there."""
        p = self.p
        if t is None:
            return False, False
        depth = t.depth
        near = depth is not None and depth < p.success_radius_m - p.arrival_margin_m
        # A big target (a library) fills the view from tens of metres: filling alone is no arrival,
        # only together with a depth that is at least close.
        filling = t.fills_view and depth is not None and depth <= p.fills_view_max_depth_m
        return near, filling

    def _arrival_check(self, t: TargetView, heading: HeadingView | None,
                       track: list[Reading], pose: SE2 | None = None,
                       within: float | None = None) -> ArrivalCheck:
        """Rules 1-4 of the module docstring on this frame's observation and depth track. With
        `within`, rule 2's "near" is a depth below `within` instead (the handover's close reading)."""
        p = self.p
        # 1. "partial" is evidence enough to steer by, not to stop: only "visible" ends an approach
        # (with visibility detection ablated every observation counts, as everywhere else).
        if p.visibility_detection and t.visibility != "visible":
            return ArrivalCheck(False)
        # 2. The target is approached, not stumbled upon: a close reading must end one continuous
        # depth track that began at least arrival_min_approach_m farther (a pole of a gate that
        # jumps into the anchor tile, or a false detection close by, starts a new track).
        near, filling = self._arrival_candidate(t)
        depth = t.depth
        if within is not None:
            near, filling = depth is not None and depth < within, False
        if not (near or filling) or depth is None or not track:
            return ArrivalCheck(False)
        if not self._approached(track, depth, t.bearing, pose):
            return ArrivalCheck(False)
        notes: list[str] = []
        failure = self._bearing_test(t, depth, heading, pose, notes)
        if failure is not None:
            return ArrivalCheck(True, near, filling, depth, failure)
        # 4. Where memory triangulated the target, the reading must not be far nearer than that.
        rng = heading.target_range_m if heading is not None else None
        sig = heading.target_range_sigma_m if heading is not None else None
        if rng is None or sig is None:
            notes.append("no triangulated range (geometry test skipped)")
        else:
            floor = rng - p.arrival_range_sigma_k * sig - p.arrival_range_margin_m
            if depth < floor:
                return ArrivalCheck(True, near, filling, depth, (
                    "geometry", f"arrival rejected (geometry): the reading at {depth:.1f} m is nearer than the "
                    f"triangulated target at {rng:.1f} +- {sig:.1f} m allows ({floor:.1f} m): something in front; "
                    f"{notes[0]}; following the fused heading"))
            notes.append(f"triangulated range {rng:.1f} +- {sig:.1f} m agrees")
        return ArrivalCheck(True, near, filling, depth, None, tuple(notes))

    def _note_handover(self, t: TargetView, inp: FsmInput, track: list[Reading]) -> None:
        """Remember where the target is while closing in (`_handover_arrival`): the latest of
        arrival_confirm_frames readings in a row within arrival_handover_max_m that pass rules 1-4
        on a sighting memory verified (or re-identified on that frame). One close reading and then
        nothing is a flicker, not a target lost close up (a false positive at 0.9 m, one frame, then
        gone, was "arrived at" 23 m short before the streak was asked for). Only "visible" readings
        are looked at, so a lost target keeps the last point; a failing one ends the streak only."""
        p, h = self.p, inp.heading
        if p.arrival_handover_max_m <= 0:
            return
        verified = h is not None and h.verified
        check = self._arrival_check(t, h, track, inp.pose, within=p.arrival_handover_max_m)
        if not (verified or inp.reid is True) or not check.candidate or check.failure is not None \
                or t.depth is None:
            self._handover_streak = 0
            return
        self._handover_streak += 1
        if self._handover_streak >= p.arrival_confirm_frames:
            self._handover = _Handover(candidate_point((inp.pose.x, inp.pose.y), t.bearing, t.depth), inp.now,
                                       self._odometer, t.depth, check.notes)

    def _handover_arrival(self, inp: FsmInput) -> bool:
        """The blind last metres: close up, a target that fills the camera is often not recognised
        any more (a statue seen at 4.1 m, "occluded" at 3.6 m, passed at 1.0 m: issue 12's time
        budgets). While the target is not visible, the robot arrives where the last close reading
        put it: within success_radius_m - arrival_margin_m of that point by odometry, within
        arrival_handover_window_s of the reading, and without having driven more than its depth +
        success_radius_m since (a robot that wandered off is not closing in)."""
        p, hv = self.p, self._handover
        if hv is None:
            return False
        driven = self._odometer - hv.odometer
        if inp.now - hv.t > p.arrival_handover_window_s or driven > hv.depth + p.success_radius_m:
            self._handover = None
            return False
        dist = math.hypot(hv.xy[0] - inp.pose.x, hv.xy[1] - inp.pose.y)
        if dist > p.success_radius_m - p.arrival_margin_m:
            return False
        self._go("ARRIVED", "; ".join([
            f"target lost from view {inp.now - hv.t:.1f} s after a reading at {hv.depth:.1f} m; "
            f"{dist:.1f} m from where that reading put it (< {p.success_radius_m - p.arrival_margin_m:.1f} m, "
            "by odometry)", *hv.notes]), inp.now)
        return True

    def _bearing_test(self, t: TargetView, depth: float, heading: HeadingView | None, pose: SE2 | None,
                      notes: list[str]) -> tuple[str, str] | None:
        """Rule 3: does the candidate lie where the sightings before this track pointed? Either at
        the rays' origins (`arrival_bearing_test` "rays", sighting_rays.py: parallax-free, so it
        holds for verified sightings and big targets too) or, as before, the candidate's bearing
        from the robot against memory's fused reference bearing ("reference": skipped for a
        sighting memory verified, since close to a big target its wall spans far more than any
        bound around a bearing recorded from afar). The rays' figure is noted either way."""
        p = self.p
        agreement = None
        if heading is not None and heading.rays and pose is not None:
            c_xy = candidate_point((pose.x, pose.y), t.bearing, depth)
            agreement = ray_agreement(np.asarray(heading.rays), c_xy, noise_deg=p.arrival_ray_noise_deg,
                                      min_range_m=p.arrival_ray_min_range_m)
        if agreement is None:
            ray_note = "no sighting ray far enough (ray test skipped)"
        else:
            count = f"{agreement.rays} ray{'s' * (agreement.rays != 1)}, {agreement.behind} behind"
            ray_note = (f"within the sighting rays' cone ({count})" if agreement.excess_m <= 0 else
                        f"{agreement.excess_m:.1f} m beside the sighting rays ({count})")
        notes.append(ray_note)
        if p.arrival_bearing_test == "rays":
            if agreement is not None and agreement.excess_m > p.arrival_ray_extent_m:
                return ("bearing", f"arrival rejected (bearing): the reading at {depth:.1f} m lies "
                        f"{agreement.excess_m:.1f} m beside the rays memory saw the target along "
                        f"(> {p.arrival_ray_extent_m:.1f} m; {count}): not the target seen before; "
                        "following the fused heading")
            return None
        ref = heading.reference_bearing if heading is not None else None
        verified = heading is not None and heading.verified
        if ref is None:
            notes.append("no reference bearing (bearing test skipped)")
        elif verified and p.arrival_bearing_test_unverified_only:
            notes.append("a sighting memory verified (bearing test skipped)")
        else:
            off = math.degrees(abs(float(wrap_angle(t.bearing - ref))))
            if off > p.arrival_reference_bearing_deg:
                return ("bearing", f"arrival rejected (bearing): the reading at {depth:.1f} m lies {off:.0f} deg off "
                        f"memory's reference bearing (> {p.arrival_reference_bearing_deg:.0f} deg): not the target "
                        f"seen before this track; {ray_note}; following the fused heading")
            notes.append(f"{off:.0f} deg off the reference bearing")
        return None

    def _approached(self, track: list[Reading], depth: float, bearing: float | None = None,
                    pose: SE2 | None = None) -> bool:
        """Rule 2's approach: some reading of the track lies at least arrival_min_approach_m farther
        AND the drive since it can have brought that object to `depth` (driving s m brings it at most
        s m closer, less the same tolerance as `_same_approach`). The track's farthest reading alone is
        not enough: the track admits farther readings (the anchor sliding onto the background) and is
        floored by its nearest, so a single near reading of a wall in front of a far target (3.9 m
        among 49 m ones) let the wall's 2.0 m, two metres of driving later, count as the end of a
        47 m approach to the target (a false ARRIVED 43 m short, seen in simulation).

        With arrival_approach_test "position" the far reading must also have been of the same place:
        the point it put the object at (robot + depth along its bearing) within the jump tolerance
        (arrival_jump_m + arrival_jump_fraction x its depth) of the point the close reading puts it
        at. Why: the odometer bound is loose where the drive was not toward the object; a robot that
        drove 26 m while a library came only 6 m closer took a gate wall's 4.2 m reading, 24 m short
        of the library, for the end of its approach (mixed seed 2)."""
        p = self.p
        odo_now = track[-1][3]
        far = [(d, b, x, y) for _, d, b, odo, x, y in track
               if d - depth >= p.arrival_min_approach_m
               and depth >= d * (1.0 - p.arrival_jump_fraction) - max(odo_now - odo, 0.0) - p.arrival_jump_m]
        if p.arrival_approach_test != "position" or pose is None or bearing is None:
            return bool(far)
        here = candidate_point((pose.x, pose.y), bearing, depth)
        return any(math.dist(candidate_point((x, y), b, d), here) <= p.arrival_jump_m + p.arrival_jump_fraction * d
                   for d, b, x, y in far if math.isfinite(x))

    def _same_approach(self, track: list[Reading], new: Reading) -> bool:
        """Can `new` be the thing the track was on? Driving s metres brings an object at most s
        closer, so a reading far nearer than every earlier one allows (less a tolerance: a tile's low
        percentile is noisy far away) is something that jumped in front. Farther readings are fine
        (the anchor tile slid onto the background). The bearing may swing by up to a camera width
        plus the drive's parallax between readings; a detection behind the robot is not the same."""
        p = self.p
        floor = min(d * (1.0 - p.arrival_jump_fraction) - max(new[3] - odo, 0.0) for _, d, _, odo, _, _ in track)
        if new[1] < floor - p.arrival_jump_m:
            return False
        prev = track[-1]
        driven = max(new[3] - prev[3], 0.0)
        turn = abs(float(wrap_angle(new[2] - prev[2])))
        return turn <= math.radians(p.arrival_bearing_jump_deg) + driven / max(new[1], 1.0)

    @property
    def committed(self) -> tuple[float, float] | None:
        return self.goal.xy if self.goal else None

    # --- feedback from the navigation core ----------------------------------------------------

    def commit_goal(self, xy: tuple[float, float], now: float, pose: SE2) -> None:
        self.goal = _Goal(xy=(float(xy[0]), float(xy[1])), since=now, odometer0=self._odometer,
                          distance0=math.hypot(xy[0] - pose.x, xy[1] - pose.y))

    def goal_failed(self) -> None:
        """The committed frontier is unreachable: never pick it again, choose another."""
        if self.goal is not None:
            self.visited.append(self.goal.xy)
            self.goal = None

    # --- the machine --------------------------------------------------------------------------

    def _go(self, dst: State, reason: str, now: float, rejected_by: str | None = None) -> None:
        self.transitions.append(Transition(now, self.state, dst, reason, rejected_by))
        self.state, self.reason, self.since = dst, reason, now
        self._phase_since = now
        self.goal = None  # MAINTAIN picks a fresh frontier for the current heading
        self._goal_held_t = now  # MAINTAIN's no-goal clock starts at its entry
        self._arrive_count = 0
        if dst == "PURSUE":
            # The target is back: the next occlusion is a new search, and "after several frontiers"
            # (method §8) counts that search's frontiers only. Reset only after the look-around,
            # a re-acquisition left the count in place and the next search fell back to the keyframe
            # after its first frontier (found in review).
            self.frontiers_searched = 0

    def _reject(self, failure: tuple[str, str], t: TargetView, depth: float | None, pose: SE2, now: float) -> None:
        """A failed arrival check: remember the spot (so the same thing does not pull the robot
        straight back), end the depth track, and go back to following memory's heading."""
        kind, reason = failure
        d = depth if depth is not None else 0.0
        self._rejected.append(_Rejected(candidate_point((pose.x, pose.y), t.bearing, d), now))
        self.rejections[kind] = self.rejections.get(kind, 0) + 1
        self._depth_track = []
        # The handover point came from the readings that led to the rejected one: left in place,
        # the next frame without the target (the spot is suppressed) arrived at what was rejected.
        self._handover, self._handover_streak = None, 0
        self._go("MAINTAIN", reason, now, rejected_by=kind)

    def _arrival_reason(self, check: ArrivalCheck, reid: bool | None) -> str:
        p, depth = self.p, check.depth
        assert depth is not None
        what = (f"target fills the view at {depth:.1f} m (<= {p.fills_view_max_depth_m:.1f} m)"
                if check.filling and not check.near
                else f"target depth {depth:.1f} m (< {p.success_radius_m - p.arrival_margin_m:.1f} m)")
        who = {True: "re-identified", False: "", None: "no re-ID verdict"}[reid]
        return "; ".join([what, *check.notes, *([who] if who else [])])

    def _out_of_view(self, inp: FsmInput) -> bool:
        """Is the last live bearing outside the camera's field of view? Then not seeing the target
        says nothing about occlusion (the robot turned away, e.g. to go around an obstacle)."""
        if inp.hfov is None or self._live_bearing is None:
            return False
        off = abs(float(wrap_angle(self._live_bearing - inp.pose.yaw)))
        return off > inp.hfov / 2 - math.radians(self.p.fov_margin_deg)

    def _smooth_bearing(self, bearing: float, now: float) -> float:
        """Exponential smoothing of the live bearing on the unit circle (time constant
        bearing_smoothing_s). The anchor is a coarse tile, so the raw bearing jumps by a tile width
        (about 25 deg for 2x3 tiles over 75 deg) as the robot turns; the average of those jumps is a
        better heading than any one of them. Restarts from the raw value after a gap."""
        tau = self.p.bearing_smoothing_s
        prev = self._live_bearing
        if tau <= 0 or prev is None or now - self._last_visible > max(self.p.occluded_grace_s, 2 * tau):
            return bearing
        a = 1.0 - math.exp(-max(now - self._last_visible, 0.0) / tau)
        x = (1 - a) * math.cos(prev) + a * math.cos(bearing)
        y = (1 - a) * math.sin(prev) + a * math.sin(bearing)
        return math.atan2(y, x) if x * x + y * y > 1e-12 else bearing

    def _heading(self, inp: FsmInput) -> float:
        h = inp.heading
        if h is not None and h.source != "none":
            return h.bearing
        if self._live_bearing is not None:
            return self._live_bearing
        return inp.pose.yaw

    def _reacquired(self, visible: bool, inp: FsmInput, gated: bool) -> bool:
        if not visible:
            return False
        if not gated:
            return True
        return inp.reid is True or (inp.reid is None and self.p.accept_without_reid)

    def _start_scan(self, inp: FsmInput, reason: str) -> None:
        h = self._heading(inp)
        a = math.radians(self.p.scan_half_angle_deg)
        self._scan = [float(wrap_angle(h + a)), float(wrap_angle(h - a)), float(wrap_angle(h))]
        self._scan_i, self._dwell_since = 0, None
        self._go("ACTIVE_SEARCH", reason, inp.now)

    def _goalless_too_long(self, now: float) -> bool:
        """MAINTAIN without a committed goal for frontier_timeout_s (no frontier in the band, the
        heading blocked within virtual_goal_min_m): none of its goal exits can fire, and the robot
        stood still forever (found in review). With active search a scan, and the search after it,
        gets it out; the baselines without active search have no recovery by design."""
        p = self.p
        return p.active_search and p.visibility_detection and now - self._goal_held_t > p.frontier_timeout_s

    def _after_search(self, inp: FsmInput, why: str) -> None:
        self.frontiers_searched += 1
        self.visited.append((inp.pose.x, inp.pose.y))
        n, k = self.frontiers_searched, self.p.fallback_after_frontiers
        kf = inp.heading.keyframe_xy if inp.heading is not None else None
        if n >= k:
            self._fallback_xy = kf
            self._spin_accum, self._spin_yaw = 0.0, None
            where = f"newest keyframe at ({kf[0]:.1f}, {kf[1]:.1f})" if kf else "here (no keyframe pose)"
            self._go("FALLBACK", f"{why}; {n} frontiers searched without re-identification: return to {where} "
                     "and look around 360 deg", inp.now)
        else:
            self._go("MAINTAIN", f"{why}; {n}/{k} frontiers searched, next frontier along the fused heading", inp.now)

    def update(self, inp: FsmInput) -> Directive:
        p, now, pose = self.p, inp.now, inp.pose
        if self._last_pose is not None:
            self._odometer += math.hypot(pose.x - self._last_pose.x, pose.y - self._last_pose.y)
        self._last_pose = pose
        if self.state in TERMINAL:
            return Directive("stop")
        if self.start_time is None:
            if inp.target is None:
                return Directive("stop")
            self.start_time = now
        if now - self.start_time > p.max_time_s:
            self._go("TIMEOUT", f"time budget of {p.max_time_s:.0f} s spent", now)
            return Directive("stop")
        self._rejected = [r for r in self._rejected if now - r.t <= p.rejected_suppress_s]
        visible = self.is_visible(inp.target)
        if visible and inp.target is not None and self._suppressed(inp.target, pose, now):
            visible = False  # pointing at a rejected arrival's spot: not the target
            self.suppressed += 1
        if visible:
            assert inp.target is not None
            self._live_bearing = self._smooth_bearing(inp.target.bearing, now)
            self._last_visible = now
        gated = p.visibility_detection and p.active_search

        s = self.state
        if s == "IDLE":
            if visible:
                self._go("PURSUE", "target visible at the start", now)
            else:
                self._go("MAINTAIN", "target not visible at the start: following memory's heading", now)
        elif s == "PURSUE":
            if not visible and now - self._last_visible > p.occluded_grace_s:
                if self._out_of_view(inp) and now - self._last_visible <= p.out_of_view_max_s:
                    self.reason = "target out of the camera's view (not occluded): keeping its last bearing"
                else:
                    self._go("MAINTAIN", f"target occluded for more than {p.occluded_grace_s:.1f} s: "
                             "following the fused heading", now)
        elif s == "MAINTAIN":
            if self._reacquired(visible, inp, gated and p.reid_in_maintain):
                self._go("PURSUE", "target visible again" + (" and re-identified" if inp.reid else ""), now)
            elif self.goal is not None:
                self._goal_held_t = now
                g = self.goal
                dist = math.hypot(g.xy[0] - pose.x, g.xy[1] - pose.y)
                travelled = self._odometer - g.odometer0
                why = None
                if dist <= p.frontier_reach_m:
                    why = f"reached the frontier ({dist:.1f} m)"
                elif travelled >= g.distance0 and g.distance0 > p.frontier_reach_m:
                    why = f"drove the frontier's distance ({travelled:.1f} m)"
                elif now - g.since > p.frontier_timeout_s:
                    why = f"frontier not reached within {p.frontier_timeout_s:.0f} s"
                if why is not None:
                    if p.active_search and p.visibility_detection:
                        self._start_scan(inp, f"{why}: scanning +-{p.scan_half_angle_deg:.0f} deg")
                    else:
                        self.visited.append(g.xy)
                        self.goal = None
                        self.reason = f"{why}: next frontier along the fused heading (no active search)"
            elif self._goalless_too_long(now):
                self._start_scan(inp, f"no frontier or open heading to commit to for {p.frontier_timeout_s:.0f} s: "
                                 f"scanning +-{p.scan_half_angle_deg:.0f} deg")
        elif s == "ACTIVE_SEARCH":
            if self._reacquired(visible, inp, gated):
                self._go("PURSUE", "target re-identified during active search", now)
            elif now - self._phase_since > p.scan_timeout_s:
                self._after_search(inp, f"scan timed out after {p.scan_timeout_s:.0f} s")
            else:
                yaw = self._scan[self._scan_i]
                if abs(float(wrap_angle(yaw - pose.yaw))) <= math.radians(p.scan_yaw_tolerance_deg):
                    if self._dwell_since is None:
                        self._dwell_since = now
                    if now - self._dwell_since >= p.scan_dwell_s:
                        self._scan_i += 1
                        self._dwell_since = None
                        if self._scan_i >= len(self._scan):
                            self._after_search(inp, "scan finished without re-identifying the target")
        elif s == "FALLBACK":
            if self._reacquired(visible, inp, gated):
                self._go("PURSUE", "target re-identified during the fallback", now)
            elif self._fallback_xy is not None:
                d = math.hypot(self._fallback_xy[0] - pose.x, self._fallback_xy[1] - pose.y)
                if d <= p.keyframe_reach_m or now - self._phase_since > p.fallback_goto_timeout_s:
                    self._fallback_xy = None
                    self._phase_since = now
                    self._spin_yaw = pose.yaw
                    self.reason = "at the newest keyframe pose: looking around 360 deg" if d <= p.keyframe_reach_m \
                        else "keyframe pose not reached in time: looking around 360 deg here"
            else:
                if self._spin_yaw is None:
                    self._spin_yaw = pose.yaw
                self._spin_accum += abs(float(wrap_angle(pose.yaw - self._spin_yaw)))
                self._spin_yaw = pose.yaw
                if self._spin_accum >= 2 * math.pi or now - self._phase_since > p.spin_timeout_s:
                    self.frontiers_searched = 0
                    self._go("MAINTAIN", "look-around finished without the target: resuming along the fused "
                             "heading", now)

        if not visible and self._handover_arrival(inp):
            return Directive("stop")
        if self.state == "PURSUE" and visible:
            t = inp.target
            assert t is not None
            self._depth_track = self._next_track(t, now, self._odometer, pose)
            self._note_handover(t, inp, self._depth_track)
            check = self._arrival_check(t, inp.heading, self._depth_track, pose)
            failure = check.failure
            if check.candidate and failure is None and inp.reid is False:
                # Something close in front that memory does not recognise (a gate on the approach).
                failure = ("reid", f"arrival rejected (re-ID): memory does not recognise what is {check.depth:.1f} m "
                           f"in front as the target; {check.notes[0]}; following the fused heading")
            # Wait for a verdict only where reid_query asked for one (not for a verified sighting).
            waiting = inp.reid is None and not p.accept_without_reid and self._arrival_reid_due(inp.heading)
            if check.candidate and failure is not None:
                self._reject(failure, t, check.depth, pose, now)
            elif check.candidate and not waiting:
                self._arrive_count += 1
                if self._arrive_count >= p.arrival_confirm_frames:
                    self._go("ARRIVED", self._arrival_reason(check, inp.reid), now)
            else:
                self._arrive_count = 0
        return self.directive(inp)

    def directive(self, inp: FsmInput) -> Directive:
        s = self.state
        if s == "PURSUE":
            b = self._live_bearing if self._live_bearing is not None else self._heading(inp)
            return Directive("bearing", bearing=b)
        if s == "MAINTAIN":
            return Directive("frontier", bearing=self._heading(inp), goal=self.committed)
        if s == "ACTIVE_SEARCH":
            return Directive("scan", yaw=self._scan[min(self._scan_i, len(self._scan) - 1)])
        if s == "FALLBACK":
            if self._fallback_xy is not None:
                return Directive("goto", goal=self._fallback_xy)
            return Directive("spin", spin_sign=1.0)
        return Directive("stop")
