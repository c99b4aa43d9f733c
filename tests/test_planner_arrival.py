"""The arrival rules of the behaviour FSM (issue 12): "visible" only, the reference bearing, the
triangulated range, re-ID with a frozen reference, and the rejection path back to MAINTAIN with the
rejected spot suppressed."""

from __future__ import annotations

import math

from services.planner.config import FsmParams
from services.planner.fsm import BehaviourFSM, FsmInput, HeadingView, TargetView
from shared.geometry import SE2


def step(f: BehaviourFSM, t: float, x: float, depth: float | None, *, vis: str = "visible", bearing: float = 0.0,
         reid: bool | None = None, **memory) -> FsmInput:
    i = FsmInput(now=t, pose=SE2(x, 0.0), target=TargetView(vis, bearing, depth), reid=reid,
                 heading=HeadingView(0.0, "fused", None, **memory))
    f.update(i)
    return i


def approach(f: BehaviourFSM, start_m: float = 20.0, end_m: float = 6.0, bearing: float = 0.0, **memory
             ) -> tuple[float, float]:
    """Drive along +x toward a target ahead, one visible reading per metre; returns (t, x)."""
    n = round(start_m - end_m)
    for i in range(n + 1):
        step(f, 0.5 * i, float(i), start_m - i, bearing=bearing, **memory)
    return 0.5 * n, float(n)


def why(f: BehaviourFSM) -> list[tuple[str, str, str]]:
    return [(t.src, t.dst, t.reason) for t in f.transitions]


def test_partial_never_ends_an_approach():
    f = BehaviourFSM(FsmParams())
    t, x = approach(f, 20.0, 6.0)
    for i in range(1, 6):  # partial evidence right in front: keeps pursuing (partial_is_visible) but never arrives
        step(f, t + 0.1 * i, x + 0.5 * i, 3.0, vis="partial")
    assert f.state == "PURSUE", why(f)
    step(f, t + 1.0, x + 3.0, 3.0)
    step(f, t + 1.1, x + 3.0, 3.0)
    assert f.state == "ARRIVED", why(f)


def test_bearing_off_the_reference_is_rejected():
    """The anchor slid onto something 27 deg off what memory saw before the track: not the target.
    (The robot drives along +x while reading the 27 deg bearing: rule 2's position test would stop
    these readings first, so it is off here to isolate rule 3.)"""
    f = BehaviourFSM(FsmParams(arrival_bearing_test="reference", arrival_approach_test="odometer"))
    off = math.radians(-27.1)
    t, x = approach(f, 20.0, 6.0, bearing=off, reference_bearing=0.0)
    step(f, t + 0.5, x + 3.0, 3.0, bearing=off, reference_bearing=0.0)
    assert f.state == "MAINTAIN", why(f)
    assert "arrival rejected (bearing)" in f.reason and "27 deg" in f.reason
    assert f.transitions[-1].rejected_by == "bearing" and f.rejections["bearing"] == 1


def test_bearing_near_the_reference_arrives_and_a_missing_reference_is_said():
    f = BehaviourFSM(FsmParams(arrival_bearing_test="reference"))
    b = math.radians(0.1)
    t, x = approach(f, 20.0, 6.0, bearing=b, reference_bearing=math.radians(5.0))
    for i in (1, 2):
        step(f, t + 0.1 * i, x + 3.0, 3.0, bearing=b, reference_bearing=math.radians(5.0))
    assert f.state == "ARRIVED" and "5 deg off the reference bearing" in f.reason, why(f)
    g = BehaviourFSM(FsmParams(arrival_bearing_test="reference"))
    t, x = approach(g, 20.0, 6.0)
    for i in (1, 2):
        step(g, t + 0.1 * i, x + 3.0, 3.0)
    assert g.state == "ARRIVED" and "bearing test skipped" in g.reason and "geometry test skipped" in g.reason


def _geometry(range_m: float, sigma_m: float) -> BehaviourFSM:
    f = BehaviourFSM(FsmParams(arrival_margin_m=0.5))  # 4 m is inside 5 - 0.5
    t, x = approach(f, 20.0, 6.0)
    for i in (1, 2):
        step(f, t + 0.5 * i, x + 1.0, 4.0, target_xy=(x + 1.0 + range_m, 0.0), target_range_m=range_m,
             target_range_sigma_m=sigma_m)
    return f


def test_depth_far_nearer_than_the_triangulated_range_is_rejected():
    f = _geometry(40.0, 8.0)  # 4 m in front while the target is 40 +- 8 m away
    assert f.state == "MAINTAIN", why(f)
    assert "arrival rejected (geometry)" in f.reason and "40.0 +- 8.0" in f.reason
    assert f.rejections == {"reid": 0, "bearing": 0, "geometry": 1}
    g = _geometry(5.0, 2.0)  # 4 m while 5 +- 2: that is it
    assert g.state == "ARRIVED" and "triangulated range 5.0 +- 2.0 m agrees" in g.reason, why(g)


def test_reid_rejection_goes_back_to_maintain():
    f = BehaviourFSM(FsmParams())
    t, x = approach(f, 20.0, 6.0)
    step(f, t + 0.5, x + 3.0, 3.0, reid=False)
    assert f.state == "MAINTAIN" and "arrival rejected (re-ID)" in f.reason, why(f)
    assert f.transitions[-1].rejected_by == "reid"


def _rejected_gate() -> tuple[BehaviourFSM, float, float]:
    """Rejected (geometry) at x = 17 with a gate 3 m ahead: the spot is (20, 0)."""
    f = BehaviourFSM(FsmParams())
    t, x = approach(f, 20.0, 6.0)
    step(f, t + 0.5, x + 3.0, 3.0, target_range_m=40.0, target_range_sigma_m=5.0)
    assert f.state == "MAINTAIN" and f.rejections["geometry"] == 1, why(f)
    return f, t + 0.5, x + 3.0


def test_rejected_spot_is_suppressed_but_not_a_target_beyond_it():
    f, t, x = _rejected_gate()
    for i in range(1, 4):  # the gate again, a little to the side and a bit nearer: not visible
        step(f, t + 0.1 * i, x + 0.2 * i, 3.0 - 0.2 * i, bearing=0.05)
    assert f.state == "MAINTAIN" and f.suppressed == 3, why(f)
    # the real target seen through the gate along the same bearing: a far reading is not suppressed
    step(f, t + 0.5, x + 0.6, 37.0, bearing=0.0)
    assert f.state == "PURSUE" and f.suppressed == 3, why(f)


def test_rejected_spot_does_not_hide_an_observation_without_depth():
    f, t, x = _rejected_gate()
    step(f, t + 0.1, x, None, bearing=0.0)
    assert f.state == "PURSUE" and f.suppressed == 0


def test_suppression_ends_after_rejected_suppress_s():
    f, t, x = _rejected_gate()
    step(f, t + 1.0, x, 3.0)
    assert f.state == "MAINTAIN"
    step(f, t + f.p.rejected_suppress_s + 1.0, x, 3.0)
    assert f.state == "PURSUE"


def test_reid_query_at_arrival_uses_memory_track_start_and_settles():
    f = BehaviourFSM(FsmParams(arrival_bearing_test="reference"))
    t, x = approach(f, 20.0, 6.0)
    close = TargetView("visible", 0.0, 3.0)
    pose = SE2(x + 3.0, 0.0)
    q = f.reid_query(close, heading=HeadingView(0.0, track_start=1.5, track_provisional=True), pose=pose, now=t + 0.5)
    assert q is not None and q.purpose == "arrival" and q.reference_before == 1.5 and q.settle
    # a sighting memory already holds as the target (its first, or verified) needs no second opinion
    assert f.reid_query(close, heading=HeadingView(0.0, track_start=1.5), pose=pose, now=t + 0.5) is None
    q = f.reid_query(close, heading=HeadingView(0.0), pose=pose, now=t + 0.5)
    assert q is not None and q.reference_before == 0.0  # no track start from memory: the FSM's depth track's
    # a candidate the planner rejects itself (bearing) is not sent: re-ID would settle memory's track
    assert f.reid_query(close, heading=HeadingView(0.0, reference_bearing=0.6), pose=pose, now=t + 0.5) is None
    # nor is a partial one, nor a far reading
    assert f.reid_query(TargetView("partial", 0.0, 3.0), heading=HeadingView(0.0), pose=pose, now=t + 0.5) is None
    assert f.reid_query(TargetView("visible", 0.0, 9.0), heading=HeadingView(0.0), pose=pose, now=t + 0.5) is None


def test_reid_query_in_active_search_uses_track_start():
    f = BehaviourFSM(FsmParams())
    f.update(FsmInput(now=0.0, pose=SE2(), target=TargetView("occluded", 0.0), heading=HeadingView(0.0)))
    f.commit_goal((5.0, 0.0), 0.0, SE2())
    f.update(FsmInput(now=1.0, pose=SE2(4.0, 0.0), target=TargetView("occluded", 0.0), heading=HeadingView(0.0)))
    assert f.state == "ACTIVE_SEARCH"
    vis = TargetView("visible", 0.0)
    q = f.reid_query(vis, heading=HeadingView(0.0, track_start=1.2), pose=SE2(4.0, 0.0), now=1.3)
    assert q is not None and q.purpose == "reacquire" and q.reference_before == 1.2 and q.settle
    q = f.reid_query(vis, heading=HeadingView(0.0), pose=SE2(4.0, 0.0), now=1.3)
    assert q is not None and q.reference_before == 1.3  # memory sees no track yet: this frame


def test_the_bearing_test_guards_unverified_sightings_only():
    """Close to a big target (the library, 28 m wide, at 4 m) a real arrival lies 25-33 deg off the
    bearing recorded from afar; a sighting memory has verified is not held to it."""
    for provisional, arrived in ((True, False), (False, True)):
        f = BehaviourFSM(FsmParams(arrival_bearing_test="reference"))
        t, x = approach(f, 20.0, 6.0)
        h = HeadingView(0.0, reference_bearing=math.radians(30), track_start=1.0, track_provisional=provisional)
        for k in range(4):
            f.update(FsmInput(now=t + 0.1 * (k + 1), pose=SE2(x + 3.0, 0.0), target=TargetView("visible", 0.0, 3.0),
                              heading=h))
        assert (f.state == "ARRIVED") is arrived, (provisional, f.state, f.reason)


def test_one_near_reading_of_a_wall_does_not_turn_the_wall_into_the_end_of_the_approach():
    """Seen in simulation (long scenario, seed 6): the water tower read at 49-60 m over its own
    pixels, one frame reading the wall of the arch in front (3.9 m), the tower again, then the wall
    at 2.0 m two metres of driving later. The track admits farther readings and is floored by its
    nearest, so the wall's 2.0 m counted as the end of a 47 m approach: ARRIVED 43 m short."""
    f = BehaviourFSM(FsmParams())
    t, x = 0.0, 0.0
    for i in range(12):  # the tower, 60 -> 49 m, one reading per metre
        step(f, t, x, 60.0 - i)
        t, x = t + 0.5, x + 1.0
    step(f, t, x, 3.9)  # the wall in front, for one frame
    for _ in range(2):  # the tower again
        t, x = t + 0.5, x + 1.0
        step(f, t, x, 47.0)
    for _ in range(4):  # the wall, from 2.0 m on, the robot creeping
        t, x = t + 0.1, x + 0.1
        step(f, t, x, 2.0)
    assert f.state == "PURSUE", why(f)
    assert all(dst != "ARRIVED" for _, dst, _ in why(f))


def test_an_approach_of_the_target_itself_still_arrives_with_far_mode_flicker():
    """The same rule keeps real approaches: 30 m to 3 m with the reading jumping to the background
    and back (farther readings stay on the track) ends in ARRIVED."""
    f = BehaviourFSM(FsmParams())
    for i in range(29):
        depth = 30.0 - i if i % 5 else 45.0  # every fifth frame reads the background behind
        step(f, 0.5 * i, float(i), depth)
    assert f.state == "ARRIVED", why(f)


def _drive_past_then_wall(params: FsmParams, *, turn_to_target: bool) -> BehaviourFSM:
    """A library at (20, 20) read all along while the robot drives along +x from (0, 0) to (20, 0):
    20 m of driving bring it only 8 m closer (28.3 -> 20 m). Then either a gate wall enters the
    target's tiles, the reading sliding 16 -> 3.5 m while the robot creeps on (mixed seed 2: ARRIVED
    24 m short), or the robot turns and drives at the library to 3.5 m of it."""
    f = BehaviourFSM(params)
    tx, ty = 20.0, 20.0

    def read(t: float, x: float, y: float, depth: float | None = None) -> None:
        bearing = math.atan2(ty - y, tx - x)
        depth = math.hypot(tx - x, ty - y) if depth is None else depth
        f.update(FsmInput(now=t, pose=SE2(x, y), target=TargetView("visible", bearing, depth),
                          heading=HeadingView(0.0, "fused", None)))

    t = 0.0
    for i in range(21):
        read(t, float(i), 0.0)
        t += 0.5
    if turn_to_target:
        for k in range(1, 19):  # to 3.5 m of it, two readings there
            read(t, 20.0, min(float(k), 16.5))
            t += 0.5
    else:
        for k, depth in enumerate((16.0, 12.5, 9.5, 7.0, 5.0, 3.5, 3.5, 3.5), 1):
            read(t, 20.0 + 0.2 * k, 0.0, depth)
            t += 0.5
    return f


def test_the_position_test_keeps_a_wall_read_after_a_drive_past_the_target_from_ending_the_approach():
    """Fails on the code before (the odometer rule): 21 m of odometer 'cover' the 28.3 m reading, so
    the wall's 3.5 m ends a 25 m approach to a library 16.5 m away (mixed seed 2 at ea9cc78)."""
    assert _drive_past_then_wall(FsmParams(arrival_approach_test="odometer"), turn_to_target=False).state == "ARRIVED"
    f = _drive_past_then_wall(FsmParams(), turn_to_target=False)
    assert f.state == "PURSUE", why(f)


def test_the_position_test_still_arrives_after_a_roundabout_approach_of_the_target_itself():
    f = _drive_past_then_wall(FsmParams(), turn_to_target=True)
    assert f.state == "ARRIVED", why(f)


HANDOVER = FsmParams(arrival_handover_max_m=8.0)


def _close_in_then_lose(params: FsmParams, *, provisional: bool = False, drive_to: float = 19.0,
                        wait_s: float = 0.0, nearest_m: float = 5.0,
                        asked: list[tuple[float, str]] | None = None) -> BehaviourFSM:
    """A verified approach of a statue 22 m ahead down to `nearest_m` (never below the 4 m arrival
    depth), then perception calls it occluded while the robot drives on to x = drive_to (the statue
    at x = 22; issue 12: a statue seen at 4.1 m, "occluded" at 3.6 m, passed at 1.0 m). With
    `asked`, every re-ID query the FSM asks on the way is answered "the target" and noted there as
    (depth, purpose)."""
    f = BehaviourFSM(params)
    memory = dict(track_start=0.0, track_provisional=provisional)
    last = round(4 * (22 - nearest_m))
    for i in range(last + 1):  # x 0..22 - nearest_m in 0.25 m steps at 2 m/s: readings 22..nearest_m m
        t, x, d = 0.125 * i, 0.25 * i, 22.0 - 0.25 * i
        q = None
        if asked is not None:
            q = f.reid_query(TargetView("visible", 0.0, d), heading=HeadingView(0.0, "fused", None, **memory),
                             pose=SE2(x, 0.0), now=t)
            if q is not None:
                asked.append((d, q.purpose))
        step(f, t, x, d, reid=True if q is not None else None, **memory)
    assert f.state == "PURSUE", why(f)
    t, x = 0.125 * last + wait_s, 0.25 * last
    n = 6
    for k in range(1, n + 1):
        step(f, t + 0.2 * k, x + (drive_to - x) * k / n, None, vis="occluded", **memory)
    return f


def test_a_target_lost_close_up_is_arrived_at_where_the_last_close_reading_put_it():
    """Fails on the code before the handover: the robot went to MAINTAIN and drove past."""
    f = _close_in_then_lose(HANDOVER)
    assert f.state == "ARRIVED", why(f)
    assert "target lost from view" in f.reason and "after a reading at 5.0 m" in f.reason
    assert "by odometry" in f.reason


def test_a_rejected_arrival_takes_its_handover_point_with_it():
    """A failed arrival check must send the robot back to MAINTAIN, not let the handover point
    recorded on the frames just before the rejected reading end the episode one frame later at the
    spot just rejected (found in review: geometry rejected 3.9 m, then ARRIVED "lost from view")."""
    f = BehaviourFSM(FsmParams())
    tx = 41.0  # memory's triangulated target; the thing approached is at x = 30

    def heading(x: float, sigma: float) -> HeadingView:
        return HeadingView(bearing=0.0, source="live", track_start=0.0, track_provisional=False,
                           target_xy=(tx, 0.0), target_range_m=tx - x, target_range_sigma_m=sigma)

    for t, x, d, sig in [(0.0, 0.0, 30.0, 0.5), (1.0, 10.0, 20.0, 0.5), (2.0, 20.0, 10.0, 0.5),
                         (3.0, 24.6, 5.4, 0.5), (4.0, 24.8, 5.2, 0.5), (5.0, 26.1, 3.9, 0.1)]:
        f.update(FsmInput(now=t, pose=SE2(x=x), target=TargetView("visible", 0.0, depth=d), heading=heading(x, sig)))
    assert f.state == "MAINTAIN" and f.transitions[-1].rejected_by == "geometry"
    for t, x in [(6.0, 26.4), (7.0, 26.7), (8.0, 27.0)]:  # the rejected spot, suppressed: not visible
        f.update(FsmInput(now=t, pose=SE2(x=x), target=TargetView("visible", 0.0, depth=3.6), heading=heading(x, 0.1)))
        assert f.state != "ARRIVED", f.reason


def test_the_handover_needs_a_verified_sighting_and_the_robot_closing_in_soon():
    assert _close_in_then_lose(FsmParams(arrival_handover_max_m=0.0)).state != "ARRIVED"  # 0: off
    assert _close_in_then_lose(HANDOVER, provisional=True).state != "ARRIVED"  # unverified: re-ID must speak
    assert _close_in_then_lose(HANDOVER, wait_s=20.0).state != "ARRIVED"  # too late
    assert _close_in_then_lose(HANDOVER, drive_to=18.2).state == "ARRIVED"  # 3.8 m from it
    assert _close_in_then_lose(HANDOVER, drive_to=17.8).state != "ARRIVED"  # still 4.2 m from it


def test_the_handover_takes_no_reading_beyond_5_5_m_by_default():
    """Fails on the code before (8 m): every false handover measured read 6.5-7.7 m (a tree or a
    wall in front of the target, lost 4-5 s later), every true one 1.5-5.0 m (docs/results.md)."""
    assert _close_in_then_lose(FsmParams(), nearest_m=6.5).state != "ARRIVED"
    assert _close_in_then_lose(FsmParams(), nearest_m=6.0).state != "ARRIVED"
    assert _close_in_then_lose(HANDOVER, nearest_m=6.5).state == "ARRIVED"  # the cap is what stops it
    assert _close_in_then_lose(FsmParams(), nearest_m=5.0).state == "ARRIVED"


def test_the_handover_is_on_by_default():
    """Fails on the code before: off by default, the statue the robot had tracked in to 5 m and
    then lost was passed by (10 of 13 statue episodes reached with it, 5 without: docs/results.md)."""
    f = _close_in_then_lose(FsmParams())
    assert f.state == "ARRIVED" and "target lost from view" in f.reason, why(f)


def test_one_close_reading_then_nothing_is_a_flicker_not_a_handover():
    """A false positive read at 0.9 m for one frame after far readings, then gone: no arrival."""
    f = BehaviourFSM(HANDOVER)
    memory = dict(track_start=0.0, track_provisional=False)
    for i in range(10):  # 22..13 m: beyond the handover's 8 m
        step(f, 0.5 * i, float(i), 22.0 - i, **memory)
    step(f, 5.0, 10.0, 7.0, **memory)  # one reading within 8 m ...
    for k in range(1, 6):  # ... then the target is gone while the robot drives on to 1 m of that point
        step(f, 5.0 + 0.2 * k, 10.0 + 1.2 * k, None, vis="occluded", **memory)
    assert f.state != "ARRIVED", why(f)


def _unverified_close_in_with_reid(params: FsmParams) -> tuple[BehaviourFSM, list[tuple[float, str]]]:
    """The close-in of `_close_in_then_lose` on a track memory never verified (short seed 4's statue:
    17 provisional keyframes), every re-ID query answered "the target"; the queries asked."""
    asked: list[tuple[float, str]] = []
    return _close_in_then_lose(params, provisional=True, asked=asked), asked


def test_arrival_handover_reid_asks_memory_within_the_handover_range_and_an_accept_arms_it():
    """Fails on the code before (no such option): an unverified track is never asked about before
    the 4 m arrival, so a target lost at 4.3-5 m is passed by (short seed 4 at 4fb5028)."""
    f, asked = _unverified_close_in_with_reid(FsmParams(arrival_handover_reid=True))
    assert asked and {p for _, p in asked} == {"handover"} and min(d for d, _ in asked) == 5.0
    assert max(d for d, _ in asked) <= 5.5  # only within arrival_handover_max_m
    assert f.state == "ARRIVED" and "target lost from view" in f.reason, why(f)


def test_without_arrival_handover_reid_an_unverified_close_in_is_not_handed_over():
    f, asked = _unverified_close_in_with_reid(FsmParams())  # the default: off, as measured
    assert asked == [] and f.state != "ARRIVED", why(f)


def test_without_accept_without_reid_a_verified_sighting_still_arrives():
    """Found in review (fails on the code before): with accept_without_reid off, update() waited for
    a re-ID verdict on every candidate, but reid_query asks none for a sighting memory already
    verified, so that robot could never arrive. It waits only where a query is due: an unverified
    candidate with no verdict (memory down) still waits."""
    p = FsmParams(accept_without_reid=False)
    for verified in (True, False):
        memory = dict(track_start=0.0, track_provisional=not verified)
        f = BehaviourFSM(p)
        t, x = approach(f, 20.0, 6.0, **memory)
        last = [step(f, t + 0.1 * i, x + 3.0, 3.0, **memory) for i in (1, 2)][-1]
        if verified:
            assert f.state == "ARRIVED" and "no re-ID verdict" in f.reason, why(f)
        else:  # a query is due and goes unanswered: it waits
            assert f.state == "PURSUE", why(f)
            assert f.reid_query(last.target, heading=last.heading, pose=last.pose, now=last.now) is not None
