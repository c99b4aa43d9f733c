"""The parallax-free bearing test (services/planner/sighting_rays.py) and arrival rule 3 in its
"rays" form: a close candidate is checked where the sightings were taken, not from the robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.config import FsmParams
from services.planner.fsm import BehaviourFSM, FsmInput, HeadingView, TargetView
from services.planner.sighting_rays import candidate_point, ray_agreement
from shared.geometry import SE2


def test_candidate_point_is_robot_plus_depth_along_the_bearing():
    x, y = candidate_point((1.0, 2.0), math.pi / 2, 3.0)
    assert x == pytest.approx(1.0) and y == pytest.approx(5.0)


def test_a_point_on_the_ray_has_no_excess_and_one_beside_it_has_the_offset_beyond_the_cone():
    rays = np.array([[0.0, 0.0, 0.0]])
    on = ray_agreement(rays, (50.0, 0.0), noise_deg=5.0, min_range_m=10.0)
    assert on is not None and on.rays == 1 and on.behind == 0
    assert on.excess_m == pytest.approx(-50.0 * math.tan(math.radians(5.0)))
    beside = ray_agreement(rays, (50.0, 12.0), noise_deg=5.0, min_range_m=10.0)
    assert beside is not None and beside.excess_m == pytest.approx(12.0 - 50.0 * math.tan(math.radians(5.0)))


def test_a_candidate_behind_the_rays_origin_is_its_whole_distance_off():
    got = ray_agreement(np.array([[0.0, 0.0, 0.0]]), (-20.0, 1.0), noise_deg=5.0, min_range_m=10.0)
    assert got is not None and got.behind == 1 and got.excess_m == pytest.approx(math.hypot(20.0, 1.0))


def test_rays_too_close_to_the_candidate_have_no_say_and_the_median_ignores_one_stray_ray():
    assert ray_agreement(np.array([[45.0, 0.0, 0.0]]), (50.0, 0.0), noise_deg=5.0, min_range_m=10.0) is None
    assert ray_agreement(np.zeros((0, 3)), (50.0, 0.0), noise_deg=5.0, min_range_m=10.0) is None
    rays = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, math.radians(60.0)]])
    got = ray_agreement(rays, (50.0, 0.0), noise_deg=0.0, min_range_m=10.0)
    assert got is not None and got.rays == 3 and got.excess_m == pytest.approx(1.0)


# Sightings from 40 and 30 m back along the x axis toward a big target (a library) whose near wall
# is at x = 20; the robot came in 3.5 m to the side of that line and turned to the wall.
RAYS = ((-40.0, 0.0, 0.0), (-30.0, 0.5, 0.0), (-20.0, 0.0, 0.0))


def _arrive_beside_the_line(params: FsmParams, wall_bearing: float, *, verified: bool = False,
                            side: float = 3.5) -> BehaviourFSM:
    """An unverified (or verified) track from 24 m to 3 m at a wall, the robot `side` m beside the rays."""
    f = BehaviourFSM(params)
    memory = dict(reference_bearing=0.0, rays=RAYS, track_start=0.0, track_provisional=not verified)
    for i in range(23):
        x = -4.0 + float(i) * 0.9
        depth = 24.0 - i
        f.update(FsmInput(now=0.5 * i, pose=SE2(x, side, wall_bearing), reid=True,
                          target=TargetView("visible", wall_bearing if depth < 10 else -0.1, depth),
                          heading=HeadingView(0.0, "live", None, **memory)))
    for k in (1, 2):
        f.update(FsmInput(now=12.0 + 0.1 * k, pose=SE2(16.0, side, wall_bearing), reid=True,
                          target=TargetView("visible", wall_bearing, 3.0),
                          heading=HeadingView(0.0, "live", None, **memory)))
    return f


def test_a_real_arrival_beside_the_line_of_sight_passes_the_rays_test_where_the_reference_test_rejected_it():
    """The parallax the reference-bearing test cannot see: 40 deg off the bearing recorded from afar,
    yet the wall point lies 1.6 m beside the rays (issue 12's wrong bearing rejections)."""
    wall = math.radians(-40.0)
    old = _arrive_beside_the_line(FsmParams(arrival_bearing_test="reference"), wall)
    assert old.state == "MAINTAIN" and old.transitions[-1].rejected_by == "bearing"
    new = _arrive_beside_the_line(FsmParams(), wall)  # "rays" is the default
    assert new.state == "ARRIVED", [t.reason for t in new.transitions]
    assert "within the sighting rays' cone (3 rays, 0 behind)" in new.reason


def test_the_rays_test_rejects_a_candidate_far_beside_the_rays_even_for_a_verified_sighting():
    """Something 3 m to the left of a robot that came in 12 m beside the line of sight: about 10 m
    beside every ray. The reference test skipped it (a verified sighting) and arrived; the rays test
    rejects it."""
    left = math.radians(80.0)
    old = _arrive_beside_the_line(FsmParams(arrival_bearing_test="reference"), left, verified=True, side=12.0)
    assert old.state == "ARRIVED"
    f = _arrive_beside_the_line(FsmParams(arrival_bearing_test="rays"), left, verified=True, side=12.0)
    assert f.state == "MAINTAIN" and f.transitions[-1].rejected_by == "bearing"
    assert "beside the rays memory saw the target along (> 8.0 m; 3 rays, 0 behind)" in f.reason
