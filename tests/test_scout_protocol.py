"""The DBC + cantools codec against hand-derived frames.

Two sets of vectors: the research note's §10 list, and a second, independent set worked out by
hand from the field tables (§3: byte positions, big-endian, scaling) without running the encoder.
Both must decode to their documented values and encode back to the same bytes.
"""

from __future__ import annotations

import subprocess
import sys

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.base_driver.scout import protocol as p


@pytest.fixture(scope="module")
def proto() -> p.ScoutProtocol:
    return p.ScoutProtocol()


def frame(fid: int, hexdata: str) -> can.Message:
    return can.Message(arbitration_id=fid, data=bytes.fromhex(hexdata), is_extended_id=False)


# --- the research note's §10 vectors -------------------------------------------------------------

@pytest.mark.parametrize(("linear", "angular", "hexdata"), [
    (0.15, 0.0, "0096000000000000"),
    (0.0, 0.05, "0000003200000000"),
    (-0.5, 0.3, "FE0C012C00000000"),
])
def test_motion_command_vectors(proto, linear, angular, hexdata):
    msg = proto.encode_motion(linear, angular)
    assert msg.arbitration_id == 0x111 and not msg.is_extended_id and msg.dlc == 8
    assert bytes(msg.data) == bytes.fromhex(hexdata)
    back = proto.decode(msg)
    assert isinstance(back, p.MotionCommand) and (back.linear, back.angular) == (linear, angular)


def test_control_mode_vector(proto):
    assert bytes(proto.encode_control_mode(p.ControlMode.CAN).data) == bytes.fromhex("0100000000000000")
    short = proto.encode_control_mode(p.ControlMode.CAN, dlc=1)
    assert short.dlc == 1 and bytes(short.data) == b"\x01"
    assert proto.decode(short) == p.ControlModeRequest(mode=1)


def test_odometry_vector(proto):
    assert proto.decode(frame(0x311, "00003039FFFFCFC7")) == p.WheelOdometry(left_mm=12345, right_mm=-12345)
    assert bytes(proto.encode_odometry(12345, -12345).data) == bytes.fromhex("00003039FFFFCFC7")


# --- an independent set, derived by hand from the §3 field tables --------------------------------
# Each comment shows the arithmetic, so a reader can check the bytes without running anything.

def test_system_state_battery_26v4(proto):
    # normal, CAN mode, 26.4 V = 264 = 0x0108, no error, count 5
    s = proto.decode(frame(0x211, "0001010800000005"))
    assert s == p.SystemState(vehicle_state=0, control_mode=1, battery_voltage=26.4, error_code=0, count=5)


def test_system_state_estop_rc_faults(proto):
    # e-stop (1), RC mode (3), 23.4 V = 234 = 0x00EA, error 0x0005 (bytes 4 hi, 5 lo), count 255
    s = proto.decode(frame(0x211, "010300EA000500FF"))
    assert s == p.SystemState(vehicle_state=1, control_mode=3, battery_voltage=23.4, error_code=5, count=255)
    assert p.bit_names(s.error_code, p.ERROR_BITS) == ["battery_undervoltage_fault", "rc_signal_loss"]
    # error word high byte: 0x0100 must come from byte 4, not byte 5 (big-endian)
    hi = proto.decode(frame(0x211, "0001010801000000"))
    assert hi.error_code == 0x0100 and p.bit_names(hi.error_code, p.ERROR_BITS) == ["motor_driver_fault"]
    assert p.bit_names(0x8000, p.ERROR_BITS) == ["bit15"]  # unnamed bits are not hidden


@pytest.mark.parametrize(("hexdata", "linear", "angular"), [
    ("01F4FED400000000", 0.5, -0.3),      # 500 = 0x01F4; -300 = 0x10000-300 = 0xFED4
    ("FB2E031100000000", -1.234, 0.785),  # -1234 = 0xFB2E; 785 = 0x0311
    ("7FFF800000000000", 32.767, -32.768),  # int16 extremes decode, sign intact
])
def test_motion_state_frames(proto, hexdata, linear, angular):
    s = proto.decode(frame(0x221, hexdata))
    assert isinstance(s, p.MotionState)
    assert (s.linear, s.angular, s.lateral, s.steering) == (linear, angular, 0.0, 0.0)


def test_actuator_low_speed_frame(proto):
    # 0x261 motor 1: 26.4 V = 0x0108; driver 35 degC = 0x0023; motor -5 degC = 0xFB; state 0x40
    s = proto.decode(frame(0x261, "01080023FB400000"))
    assert s == p.ActuatorLowSpeed(motor=1, driver_voltage=26.4, driver_temp=35, motor_temp=-5, driver_state=0x40)
    assert proto.decode(frame(0x264, "01080023FB400000")).motor == 4
    assert p.bit_names(0x21, p.DRIVER_STATE_BITS, 8) == ["input_voltage_low", "driver_fault"]


def test_actuator_high_speed_frame(proto):
    # 0x252 motor 2: -1500 rpm = 0xFA24; 12.5 A = 125 = 0x007D; 100000 pulses = 0x000186A0
    s = proto.decode(frame(0x252, "FA24007D000186A0"))
    assert s == p.ActuatorHighSpeed(motor=2, rpm=-1500, current=12.5, pulse_count=100000)


def test_odometry_large_and_negative(proto):
    # left 1 000 000 mm = 0x000F4240, right -1 mm = 0xFFFFFFFF
    assert proto.decode(frame(0x311, "000F4240FFFFFFFF")) == p.WheelOdometry(left_mm=1_000_000, right_mm=-1)


def test_light_state_frame(proto):
    # enabled, front custom (3) at 50 % = 0x32, rear const off, count 7
    s = proto.decode(frame(0x231, "0103320000000007"))
    assert s == p.LightState(enabled=True, front_mode=3, front_custom=50, rear_mode=0, rear_custom=0)
    assert bytes(proto.encode_light(True, front_mode=3, front_custom=50, count=7).data) == \
        bytes.fromhex("0103320000000007")


def test_encoder_round_trips_hand_vectors(proto):
    assert bytes(proto.encode_system_state(1, 3, 23.4, 5, 255).data) == bytes.fromhex("010300EA000500FF")
    assert bytes(proto.encode_motion_state(-1.234, 0.785).data) == bytes.fromhex("FB2E031100000000")
    assert bytes(proto.encode_actuator_ls(1, 26.4, 35, -5, 0x40).data) == bytes.fromhex("01080023FB400000")
    assert bytes(proto.encode_actuator_hs(2, -1500, 12.5, 100000).data) == bytes.fromhex("FA24007D000186A0")
    assert proto.encode_actuator_hs(2, 0, 0, 0).arbitration_id == 0x252


# --- rounding, ranges, refusal -------------------------------------------------------------------

@pytest.mark.parametrize(("value", "raw"), [
    (0.251, 251), (0.2509, 251), (0.2504, 250), (0.0005, 1), (-0.0005, -1), (0.0015, 2), (0.0025, 3),
    (-0.2509, -251), (0.1, 100), (2.9999, 3000),
])
def test_encoding_rounds_to_nearest_never_truncates(proto, value, raw):
    data = bytes(proto.encode_motion(value, 0.0).data)
    assert int.from_bytes(data[0:2], "big", signed=True) == raw


@given(st.floats(min_value=-3.0, max_value=3.0, allow_nan=False))
def test_linear_encoding_is_nearest_unit(value):
    data = bytes(p.ScoutProtocol().encode_motion(value, 0.0).data)
    raw = int.from_bytes(data[0:2], "big", signed=True)
    assert abs(raw - value * 1000) <= 0.5 + 1e-9


@pytest.mark.parametrize(("linear", "angular"), [(3.2, 0.0), (-3.001, 0.0), (0.0, 2.6), (float("nan"), 0.0),
                                                 (0.0, float("inf"))])
def test_encoding_refuses_out_of_range(proto, linear, angular):
    with pytest.raises(p.EncodeRangeError):
        proto.encode_motion(linear, angular)


@pytest.mark.parametrize("angular", [2.5235, -2.5235, 2.5234999, -2.5234999])
def test_a_value_inside_the_dbc_range_encodes_even_where_rounding_leaves_it(proto, angular):
    """The angular limit 2.5235 rad/s is half a unit: rounding gives 2524 (2.524), outside the range.
    It was refused, so a planner asking for the configured maximum turn made every tick raise and
    the 0x111 stream stopped (found in review). Inside the range means the nearest unit inside."""
    data = bytes(proto.encode_motion(0.0, angular).data)
    raw = int.from_bytes(data[2:4], "big", signed=True)
    assert raw == (2523 if angular > 0 else -2523)


def test_protocol_v1_frame_is_refused_with_a_clear_message(proto):
    with pytest.raises(p.ProtocolV1Detected) as exc:
        proto.decode(frame(0x151, "0001010800000044"))
    assert "protocol V1" in str(exc.value) and "0x151" in str(exc.value)


@pytest.mark.parametrize("msg", [
    frame(0x123, "00"),
    can.Message(arbitration_id=0x211, data=bytes(8), is_extended_id=True),
    can.Message(arbitration_id=0x211, is_remote_frame=True, dlc=8, is_extended_id=False),
    can.Message(arbitration_id=0x20000020, is_error_frame=True),
])
def test_unknown_frames(proto, msg):
    with pytest.raises(p.UnknownFrame):
        proto.decode(msg)


@pytest.mark.parametrize("msg", [frame(0x211, "0001"), frame(0x311, "00003039FFFFCF"), frame(0x221, "")])
def test_malformed_frames(proto, msg):
    with pytest.raises(p.MalformedFrame):
        proto.decode(msg)


def test_names_come_from_the_dbc():
    assert p.mode_name(0) == "standby" and p.mode_name(3) == "remote_control" and p.mode_name(9) == "mode_9"
    assert p.vehicle_state_name(1) == "estop" and p.mode_name(None) == "unknown"


def test_cantools_cli_decodes_a_candump_log(tmp_path):
    """What a user does with a log from the robot: `candump -l can0` then `cantools decode`."""
    log = tmp_path / "scout.log"
    log.write_text("(1700000000.000000) can0 211#0001010800000005\n"
                   "(1700000000.020000) can0 221#01F4FED400000000\n"
                   "(1700000000.020100) can0 311#00003039FFFFCFC7\n")
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(p.DBC_PATH)],
                         input=log.read_text(), capture_output=True, text=True, timeout=60, check=True).stdout
    assert "SystemState(" in out and "battery_voltage: 26.4" in out and "control_mode: can_command" in out
    assert "linear_velocity: 0.5 m/s" in out and "angular_velocity: -0.3 rad/s" in out
    assert "left_wheel: 12.345 m" in out and "right_wheel: -12.345 m" in out
