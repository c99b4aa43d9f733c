"""Occlusion scenarios: the measured intervals, checked against rendering and a straight drive."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from services.base_driver.sim import TARGET_KINDS, SimConfig, Simulator, generate_world
from shared.geometry import SE2

CFG = SimConfig()
SEED = 1


@cache
def world(scenario: str):
    return generate_world(SEED, scenario)


def durations(spec) -> list[float]:
    return [b - a for a, b in spec.occlusion_intervals]


def test_open_has_no_occlusion():
    spec = world("open")
    assert spec.occlusion_intervals == [] and spec.gates == []


def test_short_has_one_short_interval():
    d = durations(world("short"))
    assert len(d) == 1 and 2.0 <= d[0] <= 4.5


def test_long_has_one_long_interval():
    d = durations(world("long"))
    assert len(d) == 1 and 6.0 <= d[0] <= 10.0


def test_mixed_has_short_and_long():
    d = durations(world("mixed"))
    assert len(d) >= 2
    assert any(2.0 <= x <= 4.5 for x in d) and any(6.0 <= x <= 10.0 for x in d)


@pytest.mark.parametrize("scenario", ["short", "long", "mixed"])
def test_intervals_are_what_the_camera_sees(scenario):
    """At each interval's middle the rendered target covers a fraction of what it covers with the
    scenario's gates removed; before the first interval it is in plain view."""
    spec = world(scenario)
    assert spec.start_distance_m > 50.0
    bare = replace(spec, primitives=[p for p in spec.primitives if p.role != "gate"], gates=[])
    s = spec.start_pose
    v = CFG.scenario.cruise_speed_mps
    label = TARGET_KINDS[spec.target_kind].label

    def px(sp, t: float) -> int:
        with Simulator(sp, CFG) as sim:
            sim.teleport(SE2(s.x + v * t * math.cos(s.yaw), s.y + v * t * math.sin(s.yaw), s.yaw))
            return int(np.count_nonzero(sim.render(segmentation=True).labels == label))

    for a, b in spec.occlusion_intervals:
        mid = 0.5 * (a + b)
        seen, unoccluded = px(spec, mid), px(bare, mid)
        assert unoccluded > 200
        assert seen < 0.35 * unoccluded, (scenario, mid, seen, unoccluded)
    first = spec.occlusion_intervals[0][0]
    assert first >= CFG.scenario.min_clear_start_s
    # (the lowest part may already hide behind the gate: visibility counts the upper 70 %)
    assert px(spec, 0.5 * first) > CFG.scenario.occluded_below_fraction * px(bare, 0.5 * first)


@pytest.mark.parametrize("scenario", ["short", "long", "mixed"])
def test_straight_approach_is_drivable(scenario):
    """Driving the straight line at cruise speed passes every gate without touching it."""
    spec = world(scenario)
    with Simulator(spec, CFG) as sim:
        dt = 0.1
        while sim.time * v_of(CFG) < spec.approach_length_m:
            sim.step(CFG.scenario.cruise_speed_mps, 0.0, dt)
        assert sim.collisions == 0
        assert sim.truth().target_distance < spec.target_radius_m + CFG.scenario.stop_short_m + 3.0


def v_of(cfg: SimConfig) -> float:
    return cfg.scenario.cruise_speed_mps


def test_generation_is_deterministic_with_gates():
    a = world("mixed")
    b = generate_world(SEED, "mixed")
    assert a.digest() == b.digest() and a.occlusion_intervals == b.occlusion_intervals
