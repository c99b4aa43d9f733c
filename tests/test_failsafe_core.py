"""The fail-safe contract's pure parts: the command gate, the braking model, the wall-clock sim drive,
the probe's transition tracer. No Zenoh, fake clocks only."""

from __future__ import annotations

import pytest

from services.base_driver.config import FailsafeConfig, load_failsafe_config
from services.base_driver.failsafe import CommandGate, Event, StopCause
from services.base_driver.failsafe_probe import MotionTracer
from services.base_driver.motion import braking_distance, braking_time, ramp, stop_envelope
from services.base_driver.sim.config import RobotConfig
from services.base_driver.sim.robot import KinematicBase
from services.base_driver.sim.wall import WallDrive
from shared.config import ConfigError, load_config
from shared.geometry import SE2

FS = FailsafeConfig()


def test_defaults_are_the_documented_contract():
    fs = load_failsafe_config(load_config())
    assert fs == FS
    assert fs.cmd_timeout_s == 0.25 and fs.commander_role == "planner" and fs.stop_on_bus_loss
    assert fs.stop_decel == (2.5, 5.0)
    # from 1 m/s: 0.4 s and 0.2 m; with the whole 250 ms watchdog on top, still under 0.65 s
    assert braking_time(1.0, fs.stop_decel_mps2) == pytest.approx(0.4)
    assert braking_distance(1.0, fs.stop_decel_mps2) == pytest.approx(0.2)


@pytest.mark.parametrize("override", ["base_driver.failsafe.cmd_timeout_s=0.5",
                                      "base_driver.failsafe.stop_decel_mps2=0",
                                      "base_driver.failsafe.commander_role=plan/ner", "base_driver.failsafe.typo=1"])
def test_bad_failsafe_values_name_the_field(override):
    with pytest.raises(ConfigError, match=r"base_driver\.failsafe\."):
        load_failsafe_config(load_config(overrides=[override]))


def test_watchdog_drops_the_command_after_the_timeout():
    g = CommandGate(FS)
    v = g.verdict(0.0)
    assert v.command is None and v.cause is StopCause.NO_COMMAND
    assert g.command(0.5, 0.1, 1.0) is None
    assert g.verdict(1.25).command == (0.5, 0.1)
    v = g.verdict(1.2501)
    assert v.command is None and v.cause is StopCause.CMD_TIMEOUT
    assert g.stops == {"cmd_timeout": 1}
    assert g.verdict(1.26).command is None  # dropped, not revived
    assert g.command(0.5, 0.0, 2.0) is None and g.verdict(2.0).command == (0.5, 0.0)


def test_commander_loss_stops_at_once_and_refuses_its_late_commands():
    g = CommandGate(FS)
    g.commander(True, 0.0)
    g.command(1.0, 0.0, 0.10, source="planner")
    assert g.commander(False, 0.11) is True  # a motion was stopped
    v = g.verdict(0.11)
    assert v.command is None and v.cause is StopCause.COMMANDER_LOST  # not 250 ms later: now
    # the dead planner's last message, delivered late on another thread, must not restart it
    assert g.command(1.0, 0.0, 0.12, source="planner") is not None
    assert g.verdict(0.12).command is None
    assert [f.split(":")[0] for f in g.faults()] == ["commander_lost"]
    # an operator's hand command (ezreal topic pub: no source) still drives
    assert g.command(0.2, 0.0, 0.5, source="") is None and g.verdict(0.5).command == (0.2, 0.0)
    # a planner back (token PUT): its commands drive again
    g.commander(True, 1.0)
    assert g.command(0.7, 0.0, 1.1, source="planner") is None and g.verdict(1.1).command == (0.7, 0.0)
    assert g.stops == {"commander_lost": 1} and g.faults() == []


def test_absence_is_not_loss():
    """A hand-driven robot has no planner token and maybe no link events: it must still drive."""
    g = CommandGate(FS)
    assert g.command(0.3, 0.0, 0.0, source="planner") is None
    assert g.verdict(0.1).command == (0.3, 0.0)
    assert g.commander(False, 0.1) is False and g.verdict(0.1).command == (0.3, 0.0)


def test_estop_latches_and_clearing_never_resumes():
    g = CommandGate(FS)
    g.command(0.5, 0.0, 0.0)
    assert g.estop(True, "operator", 0.1) is True
    assert g.verdict(0.1).cause is StopCause.ESTOP and g.command(0.5, 0.0, 0.2) == "emergency stop latched"
    assert g.faults() == ["estop_latched: operator"]
    g.estop(False, "clear", 0.3)
    assert g.verdict(0.3).command is None  # nothing held from before the clear
    assert g.command(0.5, 0.0, 0.4) is None and g.verdict(0.4).command == (0.5, 0.0)


def test_estop_clear_with_nothing_latched_changes_nothing():
    """Found in review: a clear dropped the held command even with no e-stop latched, so the sim
    driver stopped on a spurious clear (an operator heartbeat) where the Scout driver drove on."""
    g = CommandGate(FS)
    g.command(0.5, 0.0, 0.0)
    assert g.estop(False, "operator heartbeat: not engaged", 0.05) is False
    assert g.verdict(0.06).command == (0.5, 0.0) and g.stops == {}
    d = WallDrive(CommandGate(FS), 0.02, 1.0)
    d.start(0.0)
    steps = d.advance(0.14, [Event(0.0, "cmd", linear=1.0), Event(0.05, "cmd", linear=1.0),
                             Event(0.07, "estop", flag=False, reason="not engaged"),
                             Event(0.10, "cmd", linear=1.0)])
    assert len(steps) == 7 and not any(s.stop for s in steps)


def test_bus_loss_stops_and_motion_waits_for_a_fresh_command_after_it():
    g = CommandGate(FS)
    g.bus(True, 0.0)
    g.command(0.5, 0.0, 0.1)
    assert g.bus(False, 0.15) is True
    assert g.verdict(0.15).cause is StopCause.BUS_LOST and g.command(0.5, 0.0, 0.16) == "bus lost"
    g.bus(True, 0.5)
    assert g.verdict(0.5).command is None
    assert g.command(0.5, 0.0, 0.6) is None and g.verdict(0.6).command == (0.5, 0.0)
    off = CommandGate(FS.model_copy(update={"stop_on_bus_loss": False}))
    off.bus(True, 0.0)
    off.command(0.5, 0.0, 0.0)
    assert off.bus(False, 0.1) is False and off.verdict(0.1).command == (0.5, 0.0)


def test_ramp_and_stop_envelope():
    assert ramp(1.0, 0.0, 1.0, 2.5, 0.02) == pytest.approx(0.95)  # slowing: the decel rate
    assert ramp(0.0, 1.0, 1.0, 2.5, 0.02) == pytest.approx(0.02)  # speeding up: the accel rate
    assert ramp(0.5, -1.0, 1.0, 2.5, 0.1) == pytest.approx(0.25)  # a reversal brakes first
    assert ramp(0.01, 0.0, 1.0, 2.5, 0.02) == 0.0
    assert stop_envelope(1.0, -1.0, 2.5) == 1.0 and stop_envelope(-1.0, 0.2, 2.5) == pytest.approx(0.5)
    assert stop_envelope(1.0, 1.0, 2.5) == 0.0


def test_sim_base_brakes_at_the_stop_deceleration_only_in_a_stop():
    cfg = RobotConfig()
    base = KinematicBase(cfg, SE2())
    base.linear = 1.0
    assert base.limited(0.0, 0.0, 0.1) == pytest.approx((1.0 - cfg.max_linear_accel_mps2 * 0.1, 0.0))  # unchanged
    assert base.limited(0.0, 0.0, 0.1, FS.stop_decel) == pytest.approx((1.0 - FS.stop_decel_mps2 * 0.1, 0.0))
    assert base.limited(1.5, 0.0, 0.1, FS.stop_decel)[0] == pytest.approx(1.0 + cfg.max_linear_accel_mps2 * 0.1)


def test_wall_drive_applies_inputs_at_their_arrival_between_sub_steps():
    g = CommandGate(FS)
    d = WallDrive(g, 0.02, 0.5)
    d.start(10.0)
    steps = d.advance(10.1, [Event(10.0, "commander", flag=True)]
                      + [Event(10.0 + 0.05 * i, "cmd", linear=1.0, source="planner") for i in range(3)])
    assert len(steps) == 5 and all(not s.stop and s.linear == 1.0 for s in steps)
    # the node loop was busy (rendering) for 200 ms; the token vanished 37 ms into it
    steps = d.advance(10.3, [Event(10.137, "commander", flag=False), Event(10.15, "cmd", linear=1.0,
                                                                          source="planner")])
    first_stop = next(s for s in steps if s.stop)
    assert first_stop.t == pytest.approx(10.14) and first_stop.cause is StopCause.COMMANDER_LOST
    assert all(s.stop for s in steps if s.t >= 10.14) and not any(s.stop for s in steps if s.t < 10.137)


def test_wall_drive_watchdog_and_catch_up_limit():
    g = CommandGate(FS)
    d = WallDrive(g, 0.02, 0.5)
    d.start(0.0)
    steps = d.advance(0.3, [Event(0.0, "cmd", linear=1.0)]) + d.advance(0.6)
    moving = [s for s in steps if not s.stop]
    assert moving[-1].t == pytest.approx(0.24) and steps[len(moving)].cause is StopCause.CMD_TIMEOUT
    d.advance(5.0)  # a suspended process: not replayed
    assert d.skipped_s == pytest.approx(5.0 - 0.6 - 0.02, abs=0.03) and d.t == pytest.approx(5.0, abs=0.021)


def test_tracer_reports_start_state_and_transitions():
    out: list[dict] = []
    tr = MotionTracer(out.append, cruise_mps=0.98)
    tr.observe(0.0, (0.0, 0.0), 0.0, (0.0, 0.0))
    tr.observe(0.1, (1.0, 0.5), 0.12, (0.1, 0.0))
    tr.observe(1.0, (1.0, 0.5), 1.02, (1.0, 0.5))
    tr.observe(1.1, (0.0, 0.0), 1.12, (0.95, 0.4))
    tr.observe(1.5, (0.0, 0.0), 1.52, (0.0, 0.0))
    assert [e["ev"] for e in out] == ["zero", "still", "drive", "moving", "cruise", "zero", "still"]
    assert out[5]["v"] == 1.0  # the speed the zero command met, not the one after its first braking step
