"""Every transition of the behaviour state machine (services/planner/fsm.py), table-driven."""

from __future__ import annotations

import math

import pytest

from services.planner.config import FsmParams
from services.planner.fsm import BehaviourFSM, FsmInput, HeadingView, TargetView
from shared.geometry import SE2

KF = (-5.0, 0.0)


def inp(t, x=0.0, y=0.0, yaw=0.0, vis="occluded", bearing=0.0, depth=None, fills=False, reid=None, kf=KF,
        heading=0.0, source="fused", target=True, **memory):
    """One FSM input; `memory` are HeadingView's reference/triangulation/track fields."""
    tv = TargetView(vis, bearing, depth, fills) if target else None
    return FsmInput(now=t, pose=SE2(x, y, yaw), target=tv, heading=HeadingView(heading, source, kf, **memory),
                    reid=reid)


def fsm(**kw) -> BehaviourFSM:
    return BehaviourFSM(FsmParams(**kw))


def to_search(f: BehaviourFSM, t: float = 0.0) -> float:
    """IDLE -> MAINTAIN -> (frontier at 5 m reached) -> ACTIVE_SEARCH; returns the time."""
    f.update(inp(t))
    assert f.state == "MAINTAIN"
    f.commit_goal((5.0, 0.0), t, SE2())
    f.update(inp(t + 1, x=4.0))
    assert f.state == "ACTIVE_SEARCH"
    return t + 1


def finish_scan(f: BehaviourFSM, t: float, x: float = 4.0) -> float:
    """Hold each scan view (+30, -30, 0 deg around heading 0) for longer than the dwell."""
    for yaw in (30.0, -30.0, 0.0):
        for _ in range(3):
            t += 0.3
            f.update(inp(t, x=x, yaw=math.radians(yaw)))
            if f.state != "ACTIVE_SEARCH":
                return t
    return t


# (name, steps, expected final state, expected reason fragment)
def _idle_visible(f):
    f.update(inp(0, vis="visible"))


def _idle_occluded(f):
    f.update(inp(0))


def _idle_no_obs(f):
    f.update(inp(0, target=False))


def _pursue_grace(f):
    f.update(inp(0, vis="visible"))
    f.update(inp(0.2))


def _pursue_to_maintain(f):
    f.update(inp(0, vis="visible"))
    f.update(inp(0.2))
    f.update(inp(0.5))


def _partial_stays_pursue(f):
    f.update(inp(0, vis="visible"))
    f.update(inp(1.0, vis="partial"))


def _maintain_to_pursue(f):
    f.update(inp(0))
    f.update(inp(1, vis="visible"))


def _maintain_reach(f):
    f.update(inp(0))
    f.commit_goal((5.0, 0.0), 0, SE2())
    f.update(inp(1, x=4.0))


def _maintain_travel_lock(f):
    f.update(inp(0))
    f.commit_goal((10.0, 0.0), 0, SE2())
    for i in range(1, 11):  # drives 10 m sideways: never near the frontier, but its distance is driven
        f.update(inp(i, y=float(i)))


def _maintain_timeout(f):
    f.update(inp(0))
    f.commit_goal((10.0, 0.0), 0, SE2())
    f.update(inp(31.0))


def _search_reid_true(f):
    t = to_search(f)
    f.update(inp(t + 0.1, x=4.0, vis="visible", reid=True))


def _search_reid_false(f):
    t = to_search(f)
    f.update(inp(t + 0.1, x=4.0, vis="visible", reid=False))


def _search_reid_none_accepted(f):
    t = to_search(f)
    f.update(inp(t + 0.1, x=4.0, vis="visible", reid=None))


def _search_scan_done(f):
    finish_scan(f, to_search(f))


def _search_timeout(f):
    t = to_search(f)
    f.update(inp(t + 16, x=4.0, yaw=2.0))


def _search_to_fallback(f):
    t = 0.0
    for i in range(3):
        if i == 0:
            t = to_search(f, t)
        else:
            f.commit_goal((5.0 + 10 * i, 0.0), t, SE2(4.0 + 10 * (i - 1), 0.0))
            t += 1
            f.update(inp(t, x=4.0 + 10 * i))
            assert f.state == "ACTIVE_SEARCH"
        t = finish_scan(f, t, x=4.0 + 10 * i)


def _fallback_to_pursue(f):
    _search_to_fallback(f)
    f.update(inp(100, x=20.0, vis="visible", reid=True))


def _fallback_done(f):
    _search_to_fallback(f)
    assert f.state == "FALLBACK"
    f.update(inp(100, x=KF[0] + 0.5, y=KF[1]))  # at the keyframe: start the look-around
    yaw = 0.0
    for i in range(1, 15):
        yaw += 0.5
        f.update(inp(100 + i, x=KF[0] + 0.5, y=KF[1], yaw=float(math.remainder(yaw, 2 * math.pi))))


def _approach(f, start_m=20.0, end_m=3.0, step_m=1.0, fills_from_m=None, bearing=0.0, t0=0.0, x0=0.0):
    """Drive along +x from x0 toward a target straight ahead, one visible reading per step_m."""
    n = round((start_m - end_m) / step_m)
    for i in range(n + 1):
        d = start_m - i * step_m
        f.update(inp(t0 + 0.5 * i, x=x0 + i * step_m, vis="visible", depth=d, bearing=bearing,
                     fills=fills_from_m is not None and d <= fills_from_m))
    return t0 + 0.5 * n, n * step_m


def _arrived_depth(f):
    t, x = _approach(f, 20.0, 3.0)
    f.update(inp(t + 0.1, x=x, vis="visible", depth=3.0))


def _pole_jumps_into_the_anchor_tile(f):
    # tracked from 20 m down to 14 m, then a pole 3 m ahead enters the anchor tile: a new track
    t, x = _approach(f, 20.0, 14.0)
    for i in range(3):
        f.update(inp(t + 0.1 * (i + 1), x=x, vis="visible", depth=3.0))


def _false_detection_off_the_track(f):
    # a long approach, then a detection close by but 155 deg away from the tracked bearing
    t, x = _approach(f, 30.0, 10.0)
    for i in range(3):
        f.update(inp(t + 0.1 * (i + 1), x=x, vis="visible", depth=3.0, bearing=2.7))


def _big_target_close_up_keeps_the_track(f):
    # close to a library the coarse anchor tile slides: farther readings (background) and 40 deg
    # swings of its bearing are the same approach
    t, x = _approach(f, 20.0, 6.0)
    for i, (d, b) in enumerate([(12.0, 0.7), (5.5, 0.0), (14.0, -0.7), (4.8, 0.0), (4.4, 0.6)]):
        f.update(inp(t + 0.5 * (i + 1), x=x + 0.3 * (i + 1), vis="visible", depth=d, bearing=b, fills=d < 5.0))
    f.update(inp(t + 3.5, x=x + 1.8, vis="visible", depth=4.4, bearing=0.6, fills=True))


def _reacquired_after_occlusion_continues_the_track(f):
    # tracked to 18 m, hidden behind a gate while driving 10 m, seen again at 8 m: same approach
    t, x = _approach(f, 26.0, 18.0)
    for i in range(10):
        f.update(inp(t + 0.5 * (i + 1), x=x + i + 1, vis="occluded"))
    _approach(f, 8.0, 3.0, t0=t + 6.0, x0=x + 10.0)
    f.update(inp(t + 9.0, x=x + 15.0, vis="visible", depth=3.0))


def _close_reading_without_approach(f):
    # a pole pops up 2.6 m ahead with no depth track before it: not the target
    f.update(inp(0, vis="visible", depth=None))
    f.update(inp(0.1, vis="visible", depth=2.6))
    f.update(inp(0.2, vis="visible", depth=2.6))


def _arrived_one_frame_only(f):
    f.update(inp(0, vis="visible", depth=3.0))
    f.update(inp(0.1, vis="visible", depth=None))


def _arrived_fills_view(f):
    t, x = _approach(f, 20.0, 4.4, step_m=0.8, fills_from_m=5.0)
    f.update(inp(t + 0.1, x=x, vis="visible", fills=True, depth=4.4))


def _arrival_vetoed_by_reid(f):
    # a gate right in front on the approach: close, "visible", but memory says it is not the target
    f.update(inp(0, vis="visible", depth=2.6, reid=False))
    f.update(inp(0.1, vis="visible", depth=2.6, reid=False))
    f.update(inp(0.2, vis="visible", depth=2.6, reid=False))


def _fills_view_far_is_no_arrival(f):
    # a 40 m library fills the view from 25 m: not an arrival
    f.update(inp(0, vis="visible", fills=True, depth=25.0))
    f.update(inp(0.1, vis="visible", fills=True, depth=None))


def _arrived_not_in_range(f):
    f.update(inp(0, vis="visible", depth=4.5))
    f.update(inp(0.1, vis="visible", depth=4.5))


def _timeout(f):
    f.update(inp(0, vis="visible"))
    f.update(inp(301, vis="visible"))


def _terminal_stays(f):
    _arrived_depth(f)
    f.update(inp(1, vis="occluded"))


CASES = [
    ("IDLE->PURSUE", _idle_visible, {}, "PURSUE", "visible at the start"),
    ("IDLE->MAINTAIN", _idle_occluded, {}, "MAINTAIN", "not visible at the start"),
    ("IDLE stays without observation", _idle_no_obs, {}, "IDLE", "waiting"),
    ("PURSUE within grace", _pursue_grace, {}, "PURSUE", "visible"),
    ("PURSUE->MAINTAIN", _pursue_to_maintain, {}, "MAINTAIN", "occluded"),
    ("partial counts as visible", _partial_stays_pursue, {}, "PURSUE", "visible"),
    ("partial not visible if configured", _partial_stays_pursue, {"partial_is_visible": False}, "MAINTAIN",
     "occluded"),
    ("MAINTAIN->PURSUE", _maintain_to_pursue, {}, "PURSUE", "visible again"),
    ("MAINTAIN->ACTIVE_SEARCH at frontier", _maintain_reach, {}, "ACTIVE_SEARCH", "reached the frontier"),
    ("MAINTAIN->ACTIVE_SEARCH travel lock", _maintain_travel_lock, {}, "ACTIVE_SEARCH", "drove the frontier"),
    ("MAINTAIN->ACTIVE_SEARCH timeout", _maintain_timeout, {}, "ACTIVE_SEARCH", "not reached within"),
    ("MAINTAIN re-ID gated", _maintain_to_pursue, {"reid_in_maintain": True, "accept_without_reid": False},
     "MAINTAIN", "not visible at the start"),
    ("ACTIVE_SEARCH->PURSUE re-ID", _search_reid_true, {}, "PURSUE", "re-identified during active search"),
    ("ACTIVE_SEARCH rejects candidate", _search_reid_false, {}, "ACTIVE_SEARCH", "scanning"),
    ("ACTIVE_SEARCH accepts unanswered", _search_reid_none_accepted, {}, "PURSUE", "re-identified"),
    ("ACTIVE_SEARCH ignores unanswered", _search_reid_none_accepted, {"accept_without_reid": False},
     "ACTIVE_SEARCH", "scanning"),
    ("ACTIVE_SEARCH->MAINTAIN scan done", _search_scan_done, {}, "MAINTAIN", "1/3 frontiers searched"),
    ("ACTIVE_SEARCH->MAINTAIN scan timeout", _search_timeout, {}, "MAINTAIN", "scan timed out"),
    ("ACTIVE_SEARCH->FALLBACK", _search_to_fallback, {}, "FALLBACK", "3 frontiers searched"),
    ("FALLBACK->PURSUE", _fallback_to_pursue, {}, "PURSUE", "re-identified during the fallback"),
    ("FALLBACK->MAINTAIN", _fallback_done, {}, "MAINTAIN", "look-around finished"),
    ("PURSUE->ARRIVED depth", _arrived_depth, {}, "ARRIVED", "target depth 3.0"),
    ("ARRIVED needs confirmation", _arrived_one_frame_only, {}, "PURSUE", "visible"),
    ("PURSUE->ARRIVED fills view", _arrived_fills_view, {}, "ARRIVED", "fills the view"),
    ("fills the view far away stays PURSUE", _fills_view_far_is_no_arrival, {}, "PURSUE", ""),
    ("arrival vetoed by re-ID stays PURSUE", _arrival_vetoed_by_reid, {}, "PURSUE", ""),
    ("close reading without an approach stays PURSUE", _close_reading_without_approach, {}, "PURSUE", ""),
    ("a pole entering the anchor tile is no arrival", _pole_jumps_into_the_anchor_tile, {}, "PURSUE", ""),
    ("a close detection off the tracked bearing is no arrival", _false_detection_off_the_track, {}, "PURSUE", ""),
    ("a big target's sliding anchor keeps the track", _big_target_close_up_keeps_the_track, {}, "ARRIVED",
     "fills the view at 4.4"),
    ("an occlusion on the approach keeps the track", _reacquired_after_occlusion_continues_the_track, {}, "ARRIVED",
     "target depth 3.0"),
    ("not ARRIVED outside radius-margin", _arrived_not_in_range, {}, "PURSUE", "visible"),
    ("any->TIMEOUT", _timeout, {}, "TIMEOUT", "time budget"),
    ("terminal states stay", _terminal_stays, {}, "ARRIVED", "target depth"),
    ("no visibility detection: occluded trusted", _pursue_to_maintain, {"visibility_detection": False}, "PURSUE",
     "visible"),
    ("no active search: frontier to frontier", _maintain_reach, {"active_search": False}, "MAINTAIN",
     "no active search"),
]


@pytest.mark.parametrize(("name", "steps", "params", "state", "reason"), CASES, ids=[c[0] for c in CASES])
def test_transition(name, steps, params, state, reason):
    f = fsm(**params)
    steps(f)
    assert f.state == state, f"{name}: {[(t.src, t.dst, t.reason) for t in f.transitions]}"
    assert reason in f.reason
    for tr in f.transitions:  # every transition is recorded with a reason
        assert tr.reason and tr.src != tr.dst


def test_fallback_goes_to_newest_keyframe_then_spins():
    f = fsm()
    _search_to_fallback(f)
    d = f.update(inp(50, x=20.0))
    assert d.mode == "goto" and d.goal == KF
    d = f.update(inp(51, x=KF[0], y=KF[1]))
    assert d.mode == "spin"
    assert f.frontiers_searched == 3


def test_directives_per_state():
    f = fsm()
    d = f.update(inp(0, vis="visible", bearing=0.7))
    assert d.mode == "bearing" and d.bearing == pytest.approx(0.7)
    d = f.update(inp(1, heading=-0.4))
    assert d.mode == "frontier" and d.bearing == pytest.approx(-0.4) and d.goal is None
    f.commit_goal((3.0, 3.0), 1, SE2())
    assert f.directive(inp(1)).goal == (3.0, 3.0)
    f2 = fsm()
    to_search(f2)
    d = f2.directive(inp(2, x=4.0))
    assert d.mode == "scan" and d.yaw == pytest.approx(math.radians(30))


def test_needs_reid_only_in_search_states():
    f = fsm()
    vis = TargetView("visible", 0.0)
    f.update(inp(0))
    assert not f.needs_reid(vis)  # MAINTAIN
    to_search(f)
    assert f.needs_reid(vis) and not f.needs_reid(TargetView("occluded", 0.0))
    assert not fsm(active_search=False).needs_reid(vis)


def test_goal_failed_marks_visited():
    f = fsm()
    f.update(inp(0))
    f.commit_goal((5.0, 5.0), 0, SE2())
    f.goal_failed()
    assert f.committed is None and (5.0, 5.0) in f.visited


def test_heading_none_falls_back_to_last_live_bearing():
    f = fsm()
    f.update(inp(0, vis="visible", bearing=1.2))
    d = f.update(inp(1, source="none", heading=-2.0))
    assert f.state == "MAINTAIN" and d.bearing == pytest.approx(1.2)


def test_out_of_view_is_not_occlusion():
    f = fsm()
    hfov = math.radians(75)
    f.update(FsmInput(now=0.0, pose=SE2(), target=TargetView("visible", 0.0), hfov=hfov))
    # The robot turned 60 deg away (around an obstacle): the target is behind the edge of the image.
    f.update(FsmInput(now=1.0, pose=SE2(0, 0, math.radians(60)), target=TargetView("occluded", 0.0), hfov=hfov))
    assert f.state == "PURSUE" and "out of the camera's view" in f.reason
    d = f.directive(FsmInput(now=1.0, pose=SE2(0, 0, math.radians(60))))
    assert d.bearing == pytest.approx(0.0)  # still heading for the last live bearing
    f.update(FsmInput(now=12.0, pose=SE2(0, 0, math.radians(60)), target=TargetView("occluded", 0.0), hfov=hfov))
    assert f.state == "MAINTAIN"  # not for ever: out_of_view_max_s
    g = fsm()  # facing the target, not seeing it: occluded
    g.update(FsmInput(now=0.0, pose=SE2(), target=TargetView("visible", 0.0), hfov=hfov))
    g.update(FsmInput(now=1.0, pose=SE2(), target=TargetView("occluded", 0.0), hfov=hfov))
    assert g.state == "MAINTAIN"


def test_live_bearing_smoothed():
    f = fsm(bearing_smoothing_s=0.5)
    f.update(inp(0.0, vis="visible", bearing=0.0))
    d = f.update(inp(0.1, vis="visible", bearing=math.radians(25)))
    assert 0 < d.bearing < math.radians(10)  # one jump of a coarse tile moves the heading a little
    for i in range(2, 40):
        d = f.update(inp(0.1 * i, vis="visible", bearing=math.radians(25)))
    assert d.bearing == pytest.approx(math.radians(25), abs=1e-3)
    raw = fsm(bearing_smoothing_s=0.0)
    raw.update(inp(0.0, vis="visible", bearing=0.0))
    assert raw.update(inp(0.1, vis="visible", bearing=0.5)).bearing == pytest.approx(0.5)


@pytest.mark.parametrize("active_search", [True, False])
def test_maintain_without_a_goal_for_frontier_timeout_starts_the_search(active_search):
    """Found in review (fails on the code before): no frontier in the band and the heading blocked,
    so the core never commits a goal; none of MAINTAIN's goal exits could fire and the robot stood
    still for the rest of the budget. With active search the no-goal clock (restarted by every
    cycle holding a goal) starts the scan after frontier_timeout_s; without it (the baselines:
    no recovery by design) MAINTAIN stays."""
    f = fsm(active_search=active_search)
    f.update(inp(0))
    assert f.state == "MAINTAIN"
    f.commit_goal((20.0, 0.0), 5.0, SE2())
    f.update(inp(10))  # held at t = 10 ...
    f.goal_failed()  # ... then unreachable: no goal from here on
    for t in (20.0, 39.9):
        f.update(inp(t))
        assert f.state == "MAINTAIN", (t, f.reason)
    f.update(inp(40.1))
    if active_search:
        assert f.state == "ACTIVE_SEARCH" and "no frontier or open heading to commit to for 30 s" in f.reason
        assert f.transitions[-1].src == "MAINTAIN"
    else:
        assert f.state == "MAINTAIN" and f.reason.startswith("target not visible at the start")


def test_reacquisition_resets_the_search_counter():
    """Found in review (fails on the code before): frontiers_searched was reset only after the
    FALLBACK look-around, so after two searches and a re-acquisition the next occlusion's first
    scan already fell back to the keyframe (3 of 3). Method §8 counts the current search's frontiers."""
    f = fsm(fallback_after_frontiers=3)
    t = finish_scan(f, to_search(f))  # two frontiers searched without the target
    t = finish_scan(f, _next_search(f, t))
    assert f.state == "MAINTAIN" and f.frontiers_searched == 2
    f.update(inp(t + 1, x=4.0, vis="visible"))  # MAINTAIN -> PURSUE: the target is back
    assert f.state == "PURSUE" and f.frontiers_searched == 0
    f.update(inp(t + 2, x=4.0))
    f.update(inp(t + 3, x=4.0))  # occluded past the grace: a new search
    assert f.state == "MAINTAIN"
    t = finish_scan(f, _next_search(f, t + 3))
    assert f.state == "MAINTAIN" and "1/3 frontiers searched" in f.reason, f.reason


def _next_search(f: BehaviourFSM, t: float) -> float:
    """MAINTAIN -> (a frontier at 5 m reached) -> ACTIVE_SEARCH; returns the time."""
    f.commit_goal((5.0, 0.0), t, SE2())
    f.update(inp(t + 1, x=4.0))
    assert f.state == "ACTIVE_SEARCH", f.reason
    return t + 1
