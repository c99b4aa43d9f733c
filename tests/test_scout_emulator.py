"""Driver core and emulated Scout-Mini on one python-can `virtual` channel, on a fake clock.

These are the issue's must-shows at the protocol level: no motion before the handshake, motion
after, the watchdog's zero within 300 ms, recovery after a base restart; plus the emulator's own
vendor behaviour (it ignores 0x111 before 0x421 and stops 500 ms after the last one).
"""

from __future__ import annotations

import math

import can
import pytest

from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import EmulatorConfig, ScoutConfig
from services.base_driver.scout.driver import LinkState
from services.base_driver.scout.emulator import ScoutEmulator
from services.base_driver.scout.testing import Rig, unique_channel


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


class Host:
    """A bare host on the emulator's channel, to poke the emulator without the driver's safety."""

    def __init__(self) -> None:
        ch = unique_channel()
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.emu = ScoutEmulator(can.Bus(interface="virtual", channel=ch, preserve_timestamps=True),
                                 EmulatorConfig())
        self.proto = p.ScoutProtocol()
        self.t = 0.0

    def run(self, seconds: float, send: can.Message | None = None) -> list[can.Message]:
        got = []
        end = self.t + seconds
        while self.t < end - 1e-9:
            if send is not None:
                self.bus.send(send)
            self.emu.tick(self.t)
            while (m := self.bus.recv(0.0)) is not None:
                got.append(m)
            self.t = round(self.t + 0.01, 9)
        return got

    def close(self) -> None:
        self.bus.shutdown()
        self.emu.bus.shutdown()


@pytest.fixture
def host():
    h = Host()
    yield h
    h.close()


def test_emulator_ignores_motion_until_handshake_then_stops_500ms_after_last(host):
    go = host.proto.encode_motion(0.5, 0.0)
    host.run(1.0, send=go)
    assert host.emu.v == 0.0 and host.emu.ignored_commands > 0 and host.emu.control_mode == p.ControlMode.STANDBY
    host.bus.send(host.proto.encode_control_mode(p.ControlMode.CAN, dlc=1))  # DLC 1 accepted too
    host.run(1.0, send=go)
    assert host.emu.control_mode == p.ControlMode.CAN and host.emu.v == pytest.approx(0.5)
    host.run(0.45)  # no more 0x111: still moving before the 500 ms protection
    assert host.emu.v > 0.0
    host.run(1.0)
    assert host.emu.v == 0.0


def test_emulator_reports_at_documented_rates(host):
    frames = host.run(1.0)
    ids = [m.arbitration_id for m in frames]
    assert ids.count(0x211) == 10
    for fid in (0x221, 0x231, 0x311, 0x251, 0x254, 0x261, 0x264):
        assert ids.count(fid) == 50, hex(fid)
    st = host.proto.decode(next(m for m in frames if m.arbitration_id == 0x211))
    assert st.battery_voltage == 26.4 and st.control_mode == p.ControlMode.STANDBY


def test_no_motion_before_handshake_motion_after(rig):
    rig.emu.set_rc_override(True)  # the RC holds the base: the driver cannot get CAN mode
    rig.drive(0.5, 0.0, 1.0)
    assert rig.emu.v == 0.0 and rig.core.state is LinkState.OVERRIDDEN
    assert all(f.linear == 0.0 for _, f in rig.motion_frames())
    assert rig.core.status().rc_override
    rig.emu.set_rc_override(False)  # SWB back up: base in standby, driver hands-shakes
    rig.drive(0.5, 0.0, 1.5)
    assert rig.core.state is LinkState.ACTIVE
    assert rig.emu.v == pytest.approx(0.5)
    handshake_t = next(s.t for s in reversed(rig.sent) if s.id == p.FrameId.CONTROL_MODE)
    assert all(f.linear == 0.0 for t, f in rig.motion_frames() if t <= handshake_t)


def test_watchdog_zero_within_300ms_of_last_command(rig):
    rig.drive(0.5, 0.3, 2.0)
    last_cmd_t = rig.t - 1.0 / 20.0
    rig.run(0.5)
    moving = [(t, f) for t, f in rig.motion_frames(last_cmd_t) if f.linear != 0.0]
    first_zero = next(t for t, f in rig.motion_frames(last_cmd_t) if f.linear == 0.0 and f.angular == 0.0)
    latency = first_zero - last_cmd_t
    assert latency <= rig.failsafe.cmd_timeout_s + rig.cfg.control.period_s + 1e-9 < 0.3
    assert moving and max(t for t, _ in moving) < first_zero
    rig.run(0.6)
    assert rig.emu.v == 0.0  # and the base itself came to rest


def test_recovery_after_base_restart(rig):
    rig.drive(0.4, 0.0, 1.5)
    assert rig.emu.v == pytest.approx(0.4)
    pose_before = rig.core.pose()
    rig.emu.restart(rig.t)
    rig.drive(0.4, 0.0, 0.2)  # the planner keeps going while the base reboots
    assert rig.emu.v == 0.0
    rig.drive(0.4, 0.0, 1.5)
    assert rig.core.counters.reentries == 1 and rig.core.state is LinkState.ACTIVE
    assert rig.emu.v == pytest.approx(0.4)
    after = rig.core.pose()
    assert after.x > pose_before.x  # odometry continues, not reset and not jumped by the counter reset
    assert after.x == pytest.approx(rig.emu.x, abs=0.05)


def test_odometry_follows_the_emulated_base(rig):
    rig.drive(0.5, 0.4, 3.0)
    rig.run(1.0)  # watchdog stop; the base coasts to rest
    est = rig.core.pose()
    assert est.source == "wheel"
    assert est.x == pytest.approx(rig.emu.x, abs=0.01)
    assert est.y == pytest.approx(rig.emu.y, abs=0.01)
    assert est.yaw == pytest.approx(rig.emu.yaw, abs=0.01)
    assert math.hypot(est.x, est.y) > 0.8


def test_odometry_from_motion_state_matches_too():
    cfg = ScoutConfig.model_validate({"odometry": {"source": "motion_state"}})
    r = Rig(cfg)
    try:
        r.drive(0.5, 0.4, 3.0)
        r.run(1.0)
        est = r.core.pose()
        assert est.source == "motion_state"
        assert est.x == pytest.approx(r.emu.x, abs=0.03) and est.yaw == pytest.approx(r.emu.yaw, abs=0.03)
    finally:
        r.close()


def test_battery_fault_and_base_estop_reach_status(rig):
    rig.run(0.5)
    rig.emu.battery_fault(True)
    rig.run(0.3)
    st = rig.core.status()
    assert st.battery_voltage == 21.8 and "battery_undervoltage_fault" in st.error_bits
    rig.emu.set_vehicle_state(p.VehicleState.ESTOP)
    rig.drive(0.5, 0.0, 0.5)
    assert rig.emu.v == 0.0 and rig.core.status().estop
    assert all(f.linear == 0.0 for t, f in rig.motion_frames(rig.t - 0.3))


def test_link_loss_stops_and_recovers(rig):
    rig.drive(0.3, 0.0, 1.0)
    rig.emu.set_silent(rig.t + 1.0)
    rig.drive(0.3, 0.0, 0.8)
    assert any(f.startswith("base_silent") for f in rig.core.faults())
    assert rig.motion_frames(rig.t - 0.1)[-1][1].linear == 0.0
    rig.drive(0.3, 0.0, 1.0)
    assert rig.core.state is LinkState.ACTIVE and rig.emu.v == pytest.approx(0.3)


def test_v1_base_is_refused_and_never_commanded():
    r = Rig(protocol_v1=True)
    try:
        r.drive(0.3, 0.0, 1.0)
        assert r.core.state is LinkState.REFUSED
        assert any("protocol V1" in f for f in r.core.faults())
        # The first 0x151 after the driver opened its bus comes one 0x211 period in: nothing after it.
        assert max(s.t for s in r.sent) <= r.cfg.emulator.system_state_period_s + 1e-9
    finally:
        r.close()


def test_emulated_base_brakes_like_the_simulated_one():
    """One braking model (base_driver.failsafe.stop_decel_mps2): the emulated Scout-Mini and the
    simulated base lose speed at the same rate after a stop, 1 m/s to rest in 0.4 s."""
    from services.base_driver.config import FailsafeConfig
    from services.base_driver.sim.config import RobotConfig
    from services.base_driver.sim.robot import KinematicBase
    from shared.geometry import SE2

    fs = FailsafeConfig()
    r = Rig()
    try:
        r.drive(1.0, 0.0, 2.5)
        assert r.emu.v == pytest.approx(1.0)
        r.core.set_estop(True, "test", r.t)
        t0, emu = r.t, []
        while r.emu.v > 0.0 and r.t < t0 + 2.0:
            r.run(r.cfg.emulator.tick_period_s)
            emu.append((r.t - t0, r.emu.v))
    finally:
        r.close()
    base = KinematicBase(RobotConfig(), SE2(), linear=1.0)
    h = r.cfg.emulator.tick_period_s
    sim = []
    for i in range(len(emu)):
        base.linear, _ = base.limited(0.0, 0.0, h, fs.stop_decel)
        sim.append(((i + 1) * h, base.linear))
    assert emu[-1][0] == pytest.approx(1.0 / fs.stop_decel_mps2, abs=2 * h)  # at rest after v0/decel
    for (_, ve), (_, vs) in zip(emu[1:], sim, strict=False):  # (the emulator's first tick still sees the old command)
        assert ve == pytest.approx(vs, abs=fs.stop_decel_mps2 * h + 1e-9)
