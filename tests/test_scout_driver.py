"""The driver core on an in-memory bus with a fake clock: every safety rule, frame by frame."""

from __future__ import annotations

import itertools
import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import ScoutConfig
from services.base_driver.scout.driver import FrameClock, LinkState, ScoutDriverCore
from services.base_driver.scout.testing import FlakyBusFactory

PROTO = p.ScoutProtocol()
PERIOD = 0.02


class Harness:
    """Core + flaky fake bus + a fake clock; `base()` plays the base's side by hand."""

    def __init__(self, cfg: ScoutConfig | None = None) -> None:
        self.cfg = cfg or ScoutConfig()
        self.factory = FlakyBusFactory()
        self.core = ScoutDriverCore(self.cfg, self.factory, PROTO, sleep=lambda s: None)
        self.t = 0.0
        self.mode = p.ControlMode.STANDBY
        self.vehicle = p.VehicleState.NORMAL
        self.error = 0
        self.talk = True  # the base sends anything at all
        self.talk_system = True  # 0x211 (system state)
        self.talk_motion = True  # 0x221 (motion state), at rest: what a base on a stand reports

    def base(self) -> None:
        if self.talk and self.factory.opened:
            if self.talk_system:
                self.factory.bus.inject(PROTO.encode_system_state(self.vehicle, self.mode, 26.4, self.error, 0))
            if self.talk_motion:
                self.factory.bus.inject(PROTO.encode_motion_state(0.0, 0.0))

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.base()
            self.core.tick(self.t)
            self.t = round(self.t + PERIOD, 9)

    def sent(self) -> list[can.Message]:
        return [m for b in self.factory.opened for m in b.sent]

    def last_motion(self) -> tuple[float, float]:
        f = PROTO.decode([m for m in self.sent() if m.arbitration_id == 0x111][-1])
        return (f.linear, f.angular)

    def clear(self) -> None:
        for b in self.factory.opened:
            b.sent.clear()

    def activate(self) -> None:
        self.tick()
        self.mode = p.ControlMode.CAN
        self.tick()
        assert self.core.state is LinkState.ACTIVE

    def cmd(self, linear: float, angular: float = 0.0) -> bool:
        return self.core.submit_command(linear, angular, self.t)

    def drive(self, linear: float, n: int, angular: float = 0.0) -> None:
        """A planner publishing at the tick rate for n ticks."""
        for _ in range(n):
            self.cmd(linear, angular)
            self.tick()


@pytest.fixture
def h():
    harness = Harness()
    yield harness
    harness.core.shutdown()
    for b in harness.factory.opened:
        b.shutdown()


def test_handshake_comes_first_and_motion_waits_for_can_mode(h):
    h.cmd(0.5)
    h.tick()
    first = h.sent()
    assert first[0].arbitration_id == 0x421 and bytes(first[0].data) == bytes.fromhex("0100000000000000")
    h.tick(10)  # base stays in standby: 0x421 repeats every handshake_retry_s, 0x111 stays zero
    h.cmd(0.5)
    h.tick(5)
    handshakes = [m for m in h.sent() if m.arbitration_id == 0x421]
    assert len(handshakes) >= 2
    assert all(PROTO.decode(m).linear == 0.0 for m in h.sent() if m.arbitration_id == 0x111)
    h.mode = p.ControlMode.CAN
    h.tick()
    assert h.core.state is LinkState.ACTIVE
    assert h.last_motion() == (0.0, 0.0)  # the command sent during the handshake is not replayed
    for _ in range(40):
        h.cmd(0.5)
        h.tick()
    assert h.last_motion()[0] == 0.5
    assert not [m for m in h.sent()[-10:] if m.arbitration_id == 0x421]  # no 0x421 once in CAN mode


def test_streams_at_50_hz_even_without_commands(h):
    h.activate()
    h.clear()
    h.tick(50)
    assert len([m for m in h.sent() if m.arbitration_id == 0x111]) == 50


def test_watchdog_zeroes_within_timeout_plus_one_period(h):
    h.activate()
    for _ in range(30):
        h.cmd(0.4, 0.2)
        h.tick()
    t_last = h.t - PERIOD  # the last command and the tick that consumed it happened at this time
    assert h.last_motion() == (0.4, 0.2)
    zero_at = None
    for _ in range(30):
        t = h.t
        h.tick()
        if h.last_motion() == (0.0, 0.0):
            zero_at = t
            break
    assert zero_at is not None
    latency = zero_at - t_last
    assert latency <= h.core.failsafe.cmd_timeout_s + PERIOD + 1e-9
    assert latency > h.core.failsafe.cmd_timeout_s - PERIOD  # and not early either
    assert h.core.counters.watchdog_stops == 1


def test_speed_limits_clamp_and_count(h):
    h.activate()
    for _ in range(200):
        h.cmd(2.5, -2.0)
        h.tick()
    assert h.last_motion() == (h.cfg.limits.max_linear_mps, -h.cfg.limits.max_angular_rps)
    assert h.core.counters.commands_clamped == 200


def test_acceleration_limit_ramps_but_stops_are_immediate(h):
    h.activate()
    h.clear()
    speeds = []
    for _ in range(30):
        h.cmd(1.0)
        h.tick()
        speeds.append(h.last_motion()[0])
    steps = [b - a for a, b in itertools.pairwise([0.0, *speeds])]
    assert max(steps) <= h.cfg.limits.max_linear_accel * PERIOD + 0.0011  # one wire unit of rounding
    assert speeds[-1] == pytest.approx(0.6, abs=0.002)  # 30 ticks x 0.02 m/s, still ramping
    h.core.set_estop(True, "test", h.t)
    h.tick()
    assert h.last_motion() == (0.0, 0.0)  # no ramp down for a safety stop


def test_commanded_slowdown_uses_the_decel_limit(h):
    h.activate()
    for _ in range(100):
        h.cmd(1.0)
        h.tick()
    assert h.last_motion()[0] == 1.0
    h.cmd(0.0)
    h.tick()
    assert h.last_motion()[0] == pytest.approx(1.0 - h.cfg.limits.max_linear_decel * PERIOD, abs=0.001)
    h.cmd(-1.0)  # reversing brakes at the decel rate, through zero
    h.tick(1)
    assert h.last_motion()[0] == pytest.approx(1.0 - 2 * h.cfg.limits.max_linear_decel * PERIOD, abs=0.001)


@pytest.mark.parametrize(("linear", "angular"), [
    (math.nan, 0.0), (0.0, math.inf), (-math.inf, 0.0), (3.5, 0.0), (0.0, -2.6),
])
def test_invalid_commands_are_rejected_counted_and_stop(h, linear, angular):
    h.activate()
    for _ in range(20):
        h.cmd(0.3)
        h.tick()
    assert h.last_motion()[0] == 0.3
    assert h.cmd(linear, angular) is False
    h.tick()
    assert h.last_motion() == (0.0, 0.0)
    assert h.core.counters.commands_rejected == 1
    assert any(f.startswith("command_rejected") for f in h.core.faults())


def test_estop_latches_until_cleared_and_never_resumes_old_command(h):
    h.activate()
    h.cmd(0.3)
    h.tick(2)
    h.core.set_estop(True, "operator", h.t)
    for _ in range(10):
        h.cmd(0.3)  # the planner keeps publishing: still refused
        h.tick()
        assert h.last_motion() == (0.0, 0.0)
    st = h.core.status()
    assert st.estop and any(f.startswith("estop_latched: operator") for f in st.faults)
    h.cmd(0.3)
    h.core.set_estop(False, "cleared", h.t)
    h.tick(3)
    assert h.last_motion() == (0.0, 0.0)  # the command from before the clear is gone
    h.drive(0.3, 30)
    assert h.last_motion()[0] == 0.3


def test_motion_refused_while_vehicle_state_is_not_normal(h):
    h.activate()
    h.vehicle = p.VehicleState.ESTOP
    for _ in range(10):
        h.cmd(0.3)
        h.tick()
        assert h.last_motion() == (0.0, 0.0)
    st = h.core.status()
    assert st.estop and any(f.startswith("base_estop") for f in st.faults)
    h.vehicle = p.VehicleState.EXCEPTION
    h.tick()
    assert any(f.startswith("base_exception") for f in h.core.faults())
    h.vehicle = p.VehicleState.NORMAL
    h.tick()
    h.drive(0.3, 30)
    assert h.last_motion()[0] == 0.3


def test_rc_override_is_reported_and_zeroes(h):
    h.activate()
    h.mode = p.ControlMode.RC
    for _ in range(5):
        h.cmd(0.3)
        h.tick()
    st = h.core.status()
    assert st.rc_override and st.control_mode == "remote_control" and st.state == "overridden"
    assert h.last_motion() == (0.0, 0.0)
    assert not [m for m in h.sent()[-5:] if m.arbitration_id == 0x421]  # no fighting the RC
    h.mode = p.ControlMode.STANDBY  # RC hands back: standby, handshake again
    h.clear()
    h.tick()
    assert [m for m in h.sent() if m.arbitration_id == 0x421]


def test_reentry_after_base_restart(h):
    h.activate()
    for _ in range(20):
        h.cmd(0.3)
        h.tick()
    h.mode = p.ControlMode.STANDBY  # the base power-cycled
    h.clear()
    h.cmd(0.3)
    h.tick()
    assert h.core.state is LinkState.HANDSHAKE and h.core.counters.reentries == 1
    assert next(m.arbitration_id for m in h.sent()) == 0x421  # re-sent at once
    assert h.last_motion() == (0.0, 0.0)
    h.mode = p.ControlMode.CAN
    h.tick()
    assert h.last_motion() == (0.0, 0.0)  # not the pre-restart command
    h.drive(0.3, 20)
    assert h.last_motion()[0] == 0.3


def test_base_silence_is_a_fault_and_stops(h):
    h.activate()
    h.cmd(0.3)
    h.tick(20)
    h.talk = False
    for _ in range(40):
        h.cmd(0.3)
        h.tick()
    assert h.last_motion() == (0.0, 0.0)
    assert any(f.startswith("base_silent") for f in h.core.faults())
    assert h.core.state is LinkState.HANDSHAKE
    h.talk = True
    h.tick(2)
    assert h.core.state is LinkState.ACTIVE and not any(f.startswith("base_silent") for f in h.core.faults())


@pytest.mark.parametrize("silent", ["system", "motion"])
def test_one_silent_stream_stops_motion_though_the_other_flows(h, silent):
    """scout_can.md §4 step 6: the link is lost if 0x221 OR 0x211 is silent. Both refreshed one
    timestamp, so with 0x221 flowing the driver drove on a system state (vehicle state, control
    mode: the e-stop and RC takeover) of any age (found in review)."""
    h.activate()
    h.drive(0.5, 25)
    setattr(h, f"talk_{silent}", False)
    for _ in range(int(h.cfg.control.link_timeout_s / PERIOD) + 3):
        h.cmd(0.5)
        h.tick()
    assert h.last_motion() == (0.0, 0.0)
    assert any(f.startswith("base_stream_silent") for f in h.core.faults())
    h.drive(0.5, 100)  # a planner that keeps asking does not move it while the stream is silent
    assert h.last_motion() == (0.0, 0.0)
    setattr(h, f"talk_{silent}", True)
    h.tick(2)
    assert h.last_motion() == (0.0, 0.0)  # the stream back does not resume the old command
    assert not any(f.startswith("base_stream_silent") for f in h.core.faults())
    h.drive(0.5, 30)
    assert h.last_motion()[0] == 0.5


def test_the_configured_maximum_turn_rate_keeps_the_0x111_stream(h):
    """max_angular_rps may be the DBC's 2.5235, half a unit: every tick used to raise in encoding
    (found in review), so no 0x111 went out while the planner turned at the limit."""
    h2 = Harness(ScoutConfig.model_validate({"limits": {"max_angular_rps": 2.5235}}))
    try:
        h2.activate()
        h2.clear()
        h2.drive(0.0, 150, angular=2.5235)
        frames = [m for m in h2.sent() if m.arbitration_id == 0x111]
        assert len(frames) == 150
        assert h2.last_motion() == (0.0, 2.523)
    finally:
        h2.core.shutdown()


def test_malformed_and_unknown_frames_are_counted_and_ignored(h):
    h.activate()
    bus = h.factory.bus
    bus.inject(can.Message(arbitration_id=0x211, data=b"\x00\x00", is_extended_id=False))
    bus.inject(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))
    bus.inject(can.Message(arbitration_id=0x18FF0011, data=bytes(8), is_extended_id=True))
    bus.inject(can.Message(arbitration_id=0x221, data=bytes(3), is_extended_id=False))
    h.drive(0.2, 20)
    c = h.core.counters
    assert c.malformed_frames == 2 and c.unknown_frames == 2
    assert h.core.state is LinkState.ACTIVE and h.last_motion()[0] == 0.2


def test_protocol_v1_base_is_refused(h):
    h.tick()
    h.factory.bus.inject(can.Message(arbitration_id=0x151, data=bytes.fromhex("0001010800000044"),
                                     is_extended_id=False))
    h.tick()
    h.clear()
    h.cmd(0.3)
    h.tick(20)
    assert h.core.state is LinkState.REFUSED
    assert h.sent() == []  # nothing at all goes to a V1 base
    assert any("protocol V1" in f for f in h.core.faults())
    h.core.shutdown()
    assert h.sent() == []  # not even on shutdown: this driver never moved it


def test_v1_frame_while_driving_stops_the_base_before_going_silent(h):
    """Found in review: a 0x151 while moving made the driver go silent at once, leaving its last
    non-zero 0x111 as the last frame on the wire (the base drives on it until its own 500 ms timeout)
    while base/status said 0; shutdown sent nothing either. Now the zeros go out first."""
    h.activate()
    h.drive(0.5, 40)
    assert h.last_motion() == (0.5, 0.0)
    before = len(h.sent())
    h.factory.bus.inject(can.Message(arbitration_id=0x151, data=bytes(8), is_extended_id=False))
    h.drive(0.5, 1)
    assert h.core.state is LinkState.REFUSED
    assert h.last_motion() == (0.0, 0.0)  # the first zero in the very tick that read the 0x151
    h.drive(0.5, 30)
    after = h.sent()[before:]
    n = h.cfg.control.shutdown_zero_frames
    assert len(after) == n and all(m.arbitration_id == 0x111 and PROTO.decode(m).linear == 0.0 for m in after)
    assert h.core.status().commanded_linear == 0.0
    bus = h.factory.bus
    k = len(bus.sent)
    h.core.shutdown()  # a refused base this driver moved gets shutdown's zero frames too
    assert [PROTO.decode(m) for m in bus.sent[k:]] == [PROTO.decode(PROTO.encode_motion(0.0, 0.0))] * n


def test_a_wall_clock_step_in_the_frame_stamps_adds_no_distance(h):
    """Found in review: socketcan stamps frames with the wall clock (SO_TIMESTAMPNS) and odometry
    integrated over those stamps, so an NTP step of 0.45 s between two 0x221 frames added 0.225 m
    at 0.5 m/s. The stamps are now placed on the monotonic clock the driver ticks on."""
    h.talk_motion = False  # this test sends the 0x221 frames, stamped like socketcan's
    h.activate()
    epoch = 1.7e9
    for i in range(50):  # 1 s at 0.5 m/s: 0.49 m from the first frame to the last
        msg = PROTO.encode_motion_state(0.5, 0.0)
        msg.timestamp = epoch + h.t + (0.45 if i >= 25 else 0.0)  # the wall clock steps forward 0.45 s
        h.factory.bus.inject(msg)
        h.tick()
    assert h.core.pose().x == pytest.approx(0.49, abs=0.011)
    assert h.core.counters.clock_steps == 1


def test_foreign_host_on_the_bus_is_reported(h):
    h.activate()
    h.factory.bus.inject(PROTO.encode_motion(0.5, 0.0))
    h.tick()
    assert h.core.counters.foreign_host_frames == 1
    assert any(f.startswith("foreign_host_commands") for f in h.core.faults())


# --- CAN trouble ---------------------------------------------------------------------------------

def test_interface_missing_retries_with_backoff_and_no_crash(h):
    h.factory.fail_open = OSError(19, "No such device")
    attempts = []
    for _ in range(500):  # 10 s
        before = h.factory.open_attempts
        h.tick()
        if h.factory.open_attempts > before:
            attempts.append(h.t - PERIOD)
    gaps = [round(b - a, 2) for a, b in itertools.pairwise(attempts)]
    assert gaps[:4] == [0.5, 1.0, 2.0, 4.0] and max(gaps) <= h.cfg.recovery.backoff_max_s + PERIOD
    st = h.core.status()
    assert st.state == "opening" and any(f.startswith("can_open_failed") for f in st.faults)
    h.factory.fail_open = None
    h.tick(300)
    assert h.core.state in (LinkState.HANDSHAKE, LinkState.ACTIVE)
    assert not any(f.startswith("can_open_failed") for f in h.core.faults())


def test_send_errors_reset_the_bus_and_no_stale_command_after_recovery(h):
    h.activate()
    for _ in range(30):
        h.cmd(0.4)
        h.tick()
    assert h.last_motion()[0] == 0.4
    h.factory.fail_send = can.CanOperationError("Transmit buffer full")  # no ACK: TX queue fills
    for _ in range(5):
        h.cmd(0.4)
        h.tick()
    assert h.core.state is LinkState.OPENING and h.core.counters.bus_resets == 1
    assert any(f.startswith("can_send_failed") for f in h.core.faults())
    h.factory.fail_send = None
    h.mode = p.ControlMode.CAN
    n_before = len(h.sent())
    for _ in range(60):  # backoff, reopen, handshake; no fresh command in this window
        h.tick()
    after = [PROTO.decode(m) for m in h.sent()[n_before:] if m.arbitration_id == 0x111]
    assert after and all(f.linear == 0.0 for f in after)  # the 0.4 from before the fault never returns
    assert len(h.factory.opened) == 2 and h.core.state is LinkState.ACTIVE
    h.cmd(0.4)
    h.tick(5)
    assert 0.0 < h.last_motion()[0] <= 0.4


def test_single_send_glitch_stops_without_bus_reset(h):
    h.activate()
    for _ in range(30):
        h.cmd(0.4)
        h.tick()
    h.factory.fail_send = can.CanOperationError("glitch")
    h.tick()
    h.factory.fail_send = None
    h.tick()
    assert h.core.counters.send_errors == 1 and h.core.counters.bus_resets == 0
    assert h.last_motion() == (0.0, 0.0)


def test_receive_error_and_bus_off_error_frame_recover(h):
    h.activate()
    h.factory.bus.fail_recv = can.CanOperationError("Network is down")
    h.tick()
    assert h.core.state is LinkState.OPENING and h.core.counters.receive_errors == 1
    h.tick(40)
    assert h.core.state is LinkState.ACTIVE
    # socketcan reports bus-off as an error frame with class 0x40
    h.factory.bus.inject(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
    h.tick()
    assert h.core.state is LinkState.OPENING and h.core.counters.error_frames == 1
    assert any("bus_off" in f for f in h.core.faults())


def test_no_ack_error_frames_are_reported_but_not_fatal(h):
    h.activate()
    h.factory.bus.inject(can.Message(arbitration_id=0x020, is_error_frame=True, data=bytes(8)))
    h.cmd(0.1)
    h.tick()
    assert h.core.state is LinkState.ACTIVE
    assert any(f == "can_error_frames: no_ack" for f in h.core.faults())
    h.tick(int(h.cfg.recovery.fault_hold_s / PERIOD) + 2)
    assert not any(f.startswith("can_error_frames") for f in h.core.faults())


def test_clean_shutdown_sends_zero_frames(h):
    h.activate()
    for _ in range(30):
        h.cmd(0.4)
        h.tick()
    h.clear()
    bus = h.factory.bus
    h.core.shutdown()
    zeros = [PROTO.decode(m) for m in bus.sent]
    assert len(zeros) == h.cfg.control.shutdown_zero_frames and all(z.linear == 0 for z in zeros)
    assert bus.closed
    h.tick(5)  # ticks after shutdown do nothing (no reopen)
    assert len(h.factory.opened) == 1 and bus.sent == h.sent()


def test_status_reports_battery_mode_and_error_bits(h):
    h.activate()
    h.error = 0x0003
    h.tick()
    st = h.core.status()
    assert st.battery_voltage == 26.4 and st.control_mode == "can_command" and st.error_code == 3
    assert st.error_bits == ["battery_undervoltage_fault", "battery_undervoltage_warning"]
    assert any(f.startswith("base_error_code: 0x0003") for f in st.faults)


def test_handshake_pending_and_missing_system_state_are_faults(h):
    h.tick(int(h.cfg.recovery.handshake_fault_after_s / PERIOD) + 5)  # base talks, stays in standby
    assert any(f.startswith("handshake_pending") for f in h.core.faults())
    h2 = Harness()
    h2.talk = False
    h2.tick()
    for _ in range(int(h2.cfg.recovery.handshake_fault_after_s / PERIOD) + 5):
        h2.factory.bus.inject(PROTO.encode_motion_state(0.0, 0.0))
        h2.tick()
    assert any(f.startswith("no_system_state") for f in h2.core.faults())
    h2.core.shutdown()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-4.0, 4.0), st.floats(-3.0, 3.0), st.integers(1, 20)), min_size=1, max_size=12))
def test_output_always_within_limits_and_ramp(seq):
    """Whatever a planner sends, every 0x111 is within the limits and within one ramp step of the last."""
    h = Harness()
    try:
        h.activate()
        lim = h.cfg.limits
        for linear, angular, n in seq:
            for _ in range(n):
                h.cmd(linear, angular)
                h.tick()
        frames = [PROTO.decode(m) for m in h.sent() if m.arbitration_id == 0x111]
        prev = None
        for f in frames:
            assert abs(f.linear) <= lim.max_linear_mps and abs(f.angular) <= lim.max_angular_rps
            if prev is not None and f.linear != 0.0:
                step = max(lim.max_linear_accel, lim.max_linear_decel) * PERIOD
                assert abs(f.linear - prev.linear) <= step + 0.0011
            prev = f
    finally:
        h.core.shutdown()


def test_commander_loss_zeroes_at_once_and_refuses_its_late_commands(h):
    """The planner's liveliness token vanishing (kill -9) stops the base now, not a watchdog later:
    the zero 0x111 goes out from the thread that reported it, before the next tick."""
    h.activate()
    h.core.set_commander(True, h.t)
    for _ in range(60):
        h.core.submit_command(0.5, 0.0, h.t, "planner")
        h.tick()
    assert h.last_motion() == (0.5, 0.0)
    h.core.set_commander(False, h.t)
    assert h.last_motion() == (0.0, 0.0)  # already on the bus, no tick in between
    assert h.core.counters.commander_stops == 1
    assert h.core.submit_command(0.5, 0.0, h.t, "planner") is False  # the dead planner's last message
    h.tick(3)
    assert h.last_motion() == (0.0, 0.0)
    assert any(f.startswith("commander_lost") for f in h.core.status().faults)
    assert h.core.submit_command(0.2, 0.0, h.t, "") is True  # an operator still drives
    h.core.set_commander(True, h.t)
    h.drive(0.3, 30)
    assert h.last_motion()[0] == 0.3


def test_bus_loss_zeroes_at_once_and_resumes_only_on_a_fresh_command(h):
    h.activate()
    h.core.set_bus(True, h.t)
    h.drive(0.4, 40)
    assert h.last_motion() == (0.4, 0.0)
    h.core.set_bus(False, h.t)
    assert h.last_motion() == (0.0, 0.0) and h.core.counters.bus_stops == 1
    assert h.cmd(0.4) is False
    h.core.set_bus(True, h.t)
    h.tick(5)
    assert h.last_motion() == (0.0, 0.0)  # nothing held across the loss
    h.drive(0.4, 40)
    assert h.last_motion() == (0.4, 0.0)


def test_brake_check_flags_a_base_slower_to_stop_than_the_stop_deceleration():
    from services.base_driver.scout.testing import Rig

    for decel, faulty in ((None, False), ((1.0, 3.0), True)):  # as configured; a base braking at 1 m/s^2
        rig = Rig(emulator_decel=decel)
        try:
            rig.drive(1.0, 0.0, 2.5)
            assert rig.emu.v == pytest.approx(1.0)
            rig.core.set_estop(True, "test", rig.t)
            rig.run(1.2)
            assert rig.emu.v == 0.0
            assert (rig.core.counters.brake_faults > 0) is faulty
            assert any(f.startswith("base_not_braking") for f in rig.core.faults()) is faulty
        finally:
            rig.close()


def test_a_first_frame_buffered_at_start_up_counts_no_clock_step():
    """Found in review: the first frame anchors the stamp offset on its read time, so a frame that
    waited 0.5 s in the socket buffer made the next, fresh frame look 0.49 s late, and every start
    after a backlog counted a clock step. A real step once the offset has settled still counts."""
    clock = FrameClock(step_s=0.04)
    assert clock.place(100.0, 1000.5) == (1000.5, 0.0)  # buffered 0.5 s: anchored late
    placed, step = clock.place(100.5, 1000.51)  # fresh: 10 ms after its stamp
    assert step == 0.0 and placed == pytest.approx(1000.51)
    placed, step = clock.place(100.52, 1000.535)  # inside the bounds: the offset has settled
    assert step == 0.0 and placed == pytest.approx(1000.53)
    placed, step = clock.place(105.54, 1000.55)  # the wall clock steps forward 5 s
    assert step == pytest.approx(5.0, abs=0.01) and placed == pytest.approx(1000.55)
