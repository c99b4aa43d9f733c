"""Faults of the simulated driver found in review (config validation, node start-up, lockstep
cmd_vel accounting, sim time). Each test failed on the code before its fix."""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path
from typing import Any

import pytest

from services.base_driver.sim import TARGET_KINDS, SimConfig, Simulator, snapshot_world
from services.base_driver.sim.config import load_sim_config
from shared import messages as m
from shared.bus import Bus
from shared.config import ConfigError, section
from shared.health import HealthCounters
from shared.testing import wait_for

REPO = Path(__file__).resolve().parent.parent
EMPTY_WORLD = {"n_buildings": 0, "n_trees": 0, "n_shrubs": 0, "n_billboards": 0, "n_distractors": 0,
               "other_targets": False}
SMALL = {"camera": {"width": 64, "height": 48}, "node": {"truth_pixels": False},
         "world": {"n_buildings": 2, "n_trees": 2, "n_shrubs": 0, "n_billboards": 0, "n_distractors": 0}}


# --- 1. invalid configs fail at load, naming the field ------------------------------------------

BAD_CONFIGS = [
    ({"camera": {"sky_top_rgb": [300, -5, 1000]}}, "sim.camera.sky_top_rgb"),
    ({"camera": {"sky_horizon_rgb": [0, 0, 256]}}, "sim.camera.sky_horizon_rgb"),
    ({"camera": {"near_m": 500.0, "far_m": 300.0}}, "sim.camera.far_m"),
    ({"camera": {"near_m": 300.0}}, "sim.camera.far_m"),               # the default far_m, too
    ({"robot": {"ground_clearance_m": 0.3}}, "sim.robot.ground_clearance_m"),
    ({"robot": {"height_m": 0.04}}, "sim.robot.ground_clearance_m"),   # the default clearance, too
    ({"world": {"building_half_extent_m": [-3.0, 12.0]}}, "sim.world.building_half_extent_m"),
    ({"world": {"building_height_m": [0.0, 26.0]}}, "sim.world.building_height_m"),
    ({"scenario": {"gantry_width_m": [-1.0, 16.0]}}, "sim.scenario.gantry_width_m"),
    ({"scenario": {"short_goal_s": [0.0, 3.0]}}, "sim.scenario.short_goal_s"),
    ({"scenario": {"long_range_s": [-1.0, 10.0]}}, "sim.scenario.long_range_s"),
    ({"camera": {"width": 16, "height": 4096, "hfov_deg": 90.0}}, "sim.camera.hfov_deg"),
    ({"camera": {"width": 4096, "height": 16, "hfov_deg": 90.0}}, "sim.camera.hfov_deg"),  # vfov < 1 deg
    ({"scenario": {"passage_width_m": [0.2, 0.3]}}, "passage_width_m"),
    ({"scenario": {"passage_height_m": [0.1, 0.2]}}, "passage_height_m"),
    ({"robot": {"width_m": 2.0}}, "passage_width_m"),                  # the default passage, too
    ({"world": {"start_distance_m": [5.0, 10.0]}}, "sim.world.start_distance_m"),
    ({"world": {"start_distance_m": [50.0, 80.0]}}, "sim.world.start_distance_m"),
    # 3. the dead knobs are gone: an old config naming them fails as an unknown key
    ({"scenario": {"top_fraction": [0.12, 0.5]}}, "sim.scenario.top_fraction"),
    ({"scenario": {"search_positions": 6}}, "sim.scenario.search_positions"),
]


@pytest.mark.parametrize(("raw", "field"), BAD_CONFIGS, ids=[f for _, f in BAD_CONFIGS])
def test_invalid_sim_config_fails_at_load_naming_the_field(raw: dict[str, Any], field: str) -> None:
    """Found in review: each was accepted, and failed later (MuJoCo "size must be positive", a
    camera model refused at Simulator()) or silently did something else (a wrapped sky colour,
    garbage depth, a blocked passage), or was a documented knob nothing reads."""
    with pytest.raises(ConfigError) as err:
        section({"sim": raw}, "sim", SimConfig)
    assert field in str(err.value)


def test_passage_error_names_section_and_robot_field() -> None:
    """The passage is checked against the robot, which lives in another section: both are named."""
    with pytest.raises(ConfigError) as err:
        section({"sim": {"scenario": {"passage_width_m": [0.2, 0.3]}}}, "sim", SimConfig)
    assert "sim.scenario" in str(err.value) and "robot.width_m" in str(err.value)


@pytest.mark.parametrize("raw", [
    {},
    {"world": {"start_distance_m": [50.5, 80.0]}},
    {"scenario": {"short_range_s": [0.0, 4.5]}},
    {"camera": {"hfov_deg": 90.0}},
    {"camera": {"width": 320, "height": 480, "pitch_deg": -8.0}},
    {"camera": {"near_m": 0.5, "far_m": 2.0}},
    {"robot": {"width_m": 1.2}},
])
def test_valid_sim_configs_still_load(raw: dict[str, Any]) -> None:
    section({"sim": raw}, "sim", SimConfig)


def test_defaults_validate_and_are_unchanged() -> None:
    """The stored benchmark episodes used the defaults: they load as before and mean the same."""
    c = load_sim_config()
    assert c == SimConfig()
    assert c.camera.effective_vfov_deg == 60.0 and c.camera.hfov_deg is None
    assert c.world.start_distance_m == (60.0, 80.0) and c.world.building_half_extent_m == (3.0, 12.0)
    assert c.scenario.passage_width_m == (1.6, 2.4) and c.scenario.passage_height_m == (1.0, 1.6)
    assert c.camera.sky_top_rgb == (110, 150, 215) and c.robot.ground_clearance_m == 0.05


def test_dead_knobs_are_gone_from_model_and_defaults() -> None:
    """Found in review: scenario.top_fraction and search_positions were documented but never read."""
    from services.base_driver.sim.config import ScenarioConfig

    text = (REPO / "config" / "defaults" / "sim.json5").read_text()
    for name in ("top_fraction", "search_positions"):
        assert name not in ScenarioConfig.model_fields
        assert name not in text


# --- 2. node start-up and --goal-prompt ---------------------------------------------------------

def _parse(*argv: str) -> argparse.Namespace:
    from services.base_driver.sim.node import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p.add_argument_group())
    return p.parse_args(["--seed", "1", "--target", "statue", *argv])


def test_goal_prompt_longer_than_the_goal_message_fails_in_build_node() -> None:
    """Found in review: a 330-character --goal-prompt was accepted and the node failed in its loop."""
    from services.base_driver.sim.node import build_node

    with pytest.raises(ConfigError, match="--goal-prompt"):
        build_node(_parse("--lockstep", "--goal-prompt", "the statue " * 30), {"sim": SMALL})
    limit = m.Goal.model_fields["prompt"].metadata
    assert any(getattr(x, "max_length", None) == 200 for x in limit)
    build_node(_parse("--lockstep", "--goal-prompt", "x" * 200), {"sim": SMALL})   # at the limit: fine
    build_node(_parse("--lockstep", "--goal-prompt", "auto"), {"sim": SMALL})
    assert all(len(p) <= 200 for k in TARGET_KINDS.values() for p in k.prompts)  # what 'auto' picks


class _Started:
    """A SimDriverNode set up on a real bus, stepped by the test (no runner thread)."""

    def __init__(self, graph: Any, *argv: str, cfg: dict[str, Any] | None = None) -> None:
        from services.base_driver.sim.node import build_node
        from shared.runner import NodeContext, make_node_clock

        self.node = build_node(_parse(*argv), {"sim": cfg or SMALL})
        self.bus = Bus(graph.session(), "rvw", HealthCounters(self.node.role, self.node.impl))
        self.ctx = NodeContext(bus=self.bus, clock=make_node_clock("wall", self.bus, False),
                               health=self.bus.health, log=logging.getLogger("test.sim_review"),
                               robot="rvw", stop=threading.Event())
        self.node.setup(self.ctx)
        self.tester = Bus(graph.session(), "rvw", HealthCounters("test", "x"))
        self.cmd = self.tester.publisher("cmd_vel")

    def step_until(self, pred: Any, timeout: float = 10.0) -> bool:
        def go() -> bool:
            self.node.step()
            return bool(pred())

        return wait_for(go, timeout, 0.01)

    def close(self) -> None:
        self.node.teardown()
        self.tester.close()
        self.bus.close()


@pytest.mark.timeout(120)
def test_a_failed_first_frame_is_retried_not_left_half_started(graph, monkeypatch) -> None:
    """Found in review: self.sim was set before frame 0 went out; when publishing it raised, every
    later step() died on AttributeError 'frame_wall'. Now the next step() sends frame 0 again (from
    the same world: it is built once) and lockstep proceeds."""
    import services.base_driver.sim.worlds as worlds

    builds = []
    real = worlds.generate_world
    monkeypatch.setattr(worlds, "generate_world", lambda *a, **k: builds.append(1) or real(*a, **k))
    s = _Started(graph, "--lockstep")
    try:
        odom = s.node.pub["odom"]
        real_put = odom.put
        puts = []

        def flaky_put(msg: Any) -> None:
            puts.append(msg.seq)
            if len(puts) == 1:
                raise RuntimeError("bus hiccup on the first frame")
            real_put(msg)

        monkeypatch.setattr(odom, "put", flaky_put)
        with pytest.raises(RuntimeError, match="hiccup"):
            s.node.step()
        s.node.step()                                   # the retry: frame 0 goes out
        assert s.node.sim is not None and s.node.k == 0
        s.cmd.put(m.Twist(linear=0.5, angular=0.0, seq=0))
        assert s.step_until(lambda: s.node.k == 1), "lockstep did not advance after the retried start"
        assert len(builds) == 1 and puts == [0, 0, 1]
    finally:
        s.close()


# --- 4. lockstep: a cmd_vel for a future frame is counted ---------------------------------------

@pytest.mark.timeout(120)
def test_lockstep_counts_cmd_vel_for_a_frame_not_published_yet(graph, caplog) -> None:
    """Found in review: a cmd_vel with seq > k was dropped without a trace (seq < k and seq=None
    are counted in stale_cmds). Now health.extra.future_cmds counts it, with a rate-limited warning."""
    s = _Started(graph, "--lockstep")
    try:
        s.node.step()
        assert s.node.sim is not None and s.node.k == 0
        extra = s.ctx.health.extra
        with caplog.at_level(logging.WARNING, logger="test.sim_review"):
            s.cmd.put(m.Twist(linear=0.5, angular=0.0, seq=7))
            s.cmd.put(m.Twist(linear=0.5, angular=0.0, seq=8))
            assert s.step_until(lambda: extra.get("future_cmds") == 2), extra
        assert s.node.k == 0 and extra["stale_cmds"] == 0              # dropped, not applied
        assert sum("not published yet" in r.getMessage() for r in caplog.records) == 1  # rate-limited
        s.cmd.put(m.Twist(linear=0.5, angular=0.0))                   # seq None: still stale
        assert s.step_until(lambda: extra["stale_cmds"] == 1)
        assert extra["future_cmds"] == 2
    finally:
        s.close()


# --- 5. sim time: an integer step count, not an accumulated sum ---------------------------------

def _empty_sim(physics_dt_s: float = 0.02) -> Simulator:
    c = SimConfig.model_validate({"world": EMPTY_WORLD, "robot": {"physics_dt_s": physics_dt_s}})
    return Simulator(snapshot_world(0, "statue", 60.0, cfg=c), c)


@pytest.mark.parametrize("hz", [12.0, 3.0])
def test_sim_time_ends_the_episode_at_the_exact_frame(hz: float) -> None:
    """Found in review: round(time + dt, 9) lost ~3e-10 s a step at 12 and 3 Hz, so the node's
    'end' (sim.time >= max_sim_time - 1e-9) came a frame late (frame 13 for 1 s at 12 Hz, 7201 for
    600 s)."""
    sim = _empty_sim()
    dt = 1.0 / hz
    ends: dict[float, int] = {}
    for k in range(1, int(600 * hz) + 1):
        sim.step(0.0, 0.0, dt)
        assert abs(sim.time - k / hz) < 1e-9, (k, sim.time)
        for T in (1.0, 2.0, 10.0, 600.0):
            if T not in ends and sim.time >= T - 1e-9:
                ends[T] = k
    assert ends == {T: round(T * hz) for T in (1.0, 2.0, 10.0, 600.0)}
    assert sim.time == 600.0


@pytest.mark.timeout(300)
def test_sim_time_at_10_hz_equals_the_old_accumulation() -> None:
    """The stored (10 Hz) episodes must keep their stamps bit for bit: for every k <= 200000 the
    new time equals what round(t + 0.1, 9) accumulated (physics_dt 0.1: one sub-step a frame,
    sub-stepping does not touch time)."""
    sim = _empty_sim(physics_dt_s=0.1)
    old = 0.0
    for k in range(1, 200001):
        sim.step(0.0, 0.0, 0.1)
        old = round(old + 0.1, 9)
        if sim.time != old:
            pytest.fail(f"step {k}: {sim.time!r} != old {old!r}")
    assert sim.steps == 200000


def test_sim_time_when_dt_changes_counts_on_from_the_time_reached() -> None:
    """dt may change between steps (the Simulator API takes it per call): the count restarts from
    the current time, so 10 steps of 0.1 s then 12 of 1/12 s end at exactly 2 s (the old sum:
    1.999999996)."""
    sim = _empty_sim()
    for _ in range(10):
        sim.step(0.0, 0.0, 0.1)
    assert sim.time == 1.0
    for _ in range(12):
        sim.step(0.0, 0.0, 1.0 / 12.0)
    assert sim.time == 2.0
    sim.step(0.0, 0.0, 0.0)                             # no time: not a step
    for _ in range(3):
        sim.step(0.0, 0.0, 1.0 / 3.0)
    assert sim.time == 3.0 and sim.steps == 25
