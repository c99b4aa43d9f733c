"""Scout-Mini CAN protocol V2: frames <-> typed values, through cantools and scout_mini_v2.dbc.

The DBC file is the single description of the wire format (IDs, byte order, scaling, ranges, enum
names); this module only adds what a DBC cannot say:

- encoding rounds to the nearest wire unit, half away from zero (0.251 m/s -> 251 mm/s, -0.0005 ->
  -1), whatever the installed cantools version does with floats (older releases truncated);
- a frame that cannot be decoded raises one of three `FrameError`s that the driver counts and drops:
  `UnknownFrame` (an ID, extended ID or remote frame we do not use), `MalformedFrame` (wrong length),
  and `ProtocolV1Detected` (0x151: an older base we refuse rather than misread, since V1 reuses
  0x211 for something else);
- the 16-bit fault word is kept raw and also decoded into names, because the sources disagree on
  what the bits mean (docs/base_driver.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from pathlib import Path

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

DBC_PATH = Path(__file__).with_name("scout_mini_v2.dbc")


class FrameId(IntEnum):
    CONTROL_MODE = 0x421
    MOTION_COMMAND = 0x111
    LIGHT_COMMAND = 0x121
    SYSTEM_STATE = 0x211
    MOTION_STATE = 0x221
    LIGHT_STATE = 0x231
    ACTUATOR_HS_1 = 0x251
    ACTUATOR_HS_4 = 0x254
    ACTUATOR_LS_1 = 0x261
    ACTUATOR_LS_4 = 0x264
    ODOMETRY = 0x311


V1_SYSTEM_STATE_ID = 0x151
"""Only protocol V1 bases send 0x151 (their system state); V2 never does (SDK protocol_detector)."""

V1_REFUSAL = (
    "this Scout speaks CAN protocol V1 (frame 0x151 seen); the EZREAL driver supports protocol V2 "
    "only. Upgrade the base firmware to protocol V2 (AgileX service) or use a V1-capable driver."
)


class VehicleState(IntEnum):
    NORMAL = 0
    ESTOP = 1
    EXCEPTION = 2


class ControlMode(IntEnum):
    STANDBY = 0
    CAN = 1
    UART = 2
    RC = 3


# 0x211 fault word. The SDK's masks (agilex_message.h), which the Tracer-Mini V2 manual matches;
# other sources disagree (docs/base_driver.md), so the raw value is always reported beside these names.
ERROR_BITS: dict[int, str] = {
    0x0001: "battery_undervoltage_fault",
    0x0002: "battery_undervoltage_warning",
    0x0004: "rc_signal_loss",
    0x0008: "motor1_comm_fault",
    0x0010: "motor2_comm_fault",
    0x0020: "motor3_comm_fault",
    0x0040: "motor4_comm_fault",
    0x0080: "steer_encoder_fault",
    0x0100: "motor_driver_fault",
    0x0200: "host_comm_fault",
}

# 0x261-0x264 byte 5 (SDK names; UNCONFIRMED for Scout-Mini).
DRIVER_STATE_BITS: dict[int, str] = {
    0x01: "input_voltage_low",
    0x02: "motor_over_temperature",
    0x04: "driver_overload",
    0x08: "driver_over_temperature",
    0x10: "sensor_fault",
    0x20: "driver_fault",
    0x40: "driver_enable_flag",
    0x80: "driver_reset",
}


def bit_names(value: int, table: dict[int, str], width: int = 16) -> list[str]:
    """Names of the set bits; a bit no source names comes out as bitN so nothing is hidden."""
    return [table.get(1 << i, f"bit{i}") for i in range(width) if value & (1 << i)]


def round_half_away(x: float) -> int:
    """Nearest integer, halves away from zero: symmetric for forward and reverse commands."""
    return math.floor(abs(x) + 0.5) * (1 if x >= 0 else -1)


def _outside(x: float, lo: float | None, hi: float | None, eps: float) -> bool:
    return (lo is not None and x < lo - eps) or (hi is not None and x > hi + eps)


# --- decoded frames -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SystemState:
    vehicle_state: int
    control_mode: int
    battery_voltage: float
    error_code: int
    count: int


@dataclass(frozen=True)
class MotionState:
    linear: float
    angular: float
    lateral: float
    steering: float


@dataclass(frozen=True)
class WheelOdometry:
    left_mm: int
    right_mm: int


@dataclass(frozen=True)
class ActuatorHighSpeed:
    motor: int
    rpm: int
    current: float
    pulse_count: int


@dataclass(frozen=True)
class ActuatorLowSpeed:
    motor: int
    driver_voltage: float
    driver_temp: int
    motor_temp: int
    driver_state: int


@dataclass(frozen=True)
class LightState:
    enabled: bool
    front_mode: int
    front_custom: int
    rear_mode: int
    rear_custom: int


@dataclass(frozen=True)
class ControlModeRequest:
    """0x421 as the base sees it (the emulator decodes host frames with the same module)."""

    mode: int


@dataclass(frozen=True)
class MotionCommand:
    linear: float
    angular: float
    lateral: float
    steering: float


Frame = (SystemState | MotionState | WheelOdometry | ActuatorHighSpeed | ActuatorLowSpeed | LightState
         | ControlModeRequest | MotionCommand)


class FrameError(ValueError):
    """A CAN frame the driver will not act on; `reason` is short enough for a counter key."""

    reason = "frame error"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class UnknownFrame(FrameError):
    reason = "unknown"


class MalformedFrame(FrameError):
    reason = "malformed"


class ProtocolV1Detected(FrameError):
    reason = "protocol_v1"


class EncodeRangeError(ValueError):
    """A value outside the DBC signal's range: never silently wrapped or saturated on the wire."""


@lru_cache(maxsize=4)
def load_database(path: str = str(DBC_PATH)) -> Database:
    """Parsed once per process: loading the DBC costs milliseconds, the 50 Hz loop must not."""
    return cantools.database.load_file(path, strict=True)


class ScoutProtocol:
    """Encoders for every frame either side sends, and one decoder for every frame either side reads."""

    def __init__(self, dbc_path: str | Path = DBC_PATH) -> None:
        self.db = load_database(str(dbc_path))
        self._by_id: dict[int, DbcMessage] = {m.frame_id: m for m in self.db.messages}

    # --- helpers ----------------------------------------------------------------------------

    def message(self, frame_id: int) -> DbcMessage:
        return self._by_id[frame_id]

    def signal_range(self, frame_id: int, signal: str) -> tuple[float, float]:
        """(minimum, maximum) of a signal as the DBC states it, in physical units."""
        s = self._by_id[frame_id].get_signal_by_name(signal)
        return float(s.minimum), float(s.maximum)

    def _encode(self, frame_id: int, values: dict[str, float], *, dlc: int | None = None) -> can.Message:
        """Quantize every value to its signal's unit (nearest, half away), check the DBC range,
        then let cantools pack the raw integers."""
        msg = self._by_id[frame_id]
        raw: dict[str, int] = {}
        for sig in msg.signals:
            value = float(values.get(sig.name, 0.0))
            if not math.isfinite(value):
                raise EncodeRangeError(f"{msg.name}.{sig.name} = {value} is not finite")
            q = round_half_away((value - sig.offset) / sig.scale)
            lo, hi = sig.minimum, sig.maximum
            eps = abs(sig.scale) * 1e-6
            if _outside(q * sig.scale + sig.offset, lo, hi, eps):
                if _outside(value, lo, hi, eps):
                    raise EncodeRangeError(f"{msg.name}.{sig.name} = {value} outside [{lo}, {hi}] {sig.unit or ''}")
                # A DBC limit need not be a whole number of units (the Scout's 2.5235 rad/s at
                # 0.001): rounding a value inside the range then stepped outside it, and the base
                # must still get a frame. The unit on the value's other side is inside, as it is.
                exact = (value - sig.offset) / sig.scale
                q = math.floor(exact) if q > exact else math.ceil(exact)
            raw[sig.name] = q
        data = msg.encode(raw, scaling=False, strict=False)
        if dlc is not None:
            data = data[:dlc]
        return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)

    # --- host -> base -----------------------------------------------------------------------

    def encode_control_mode(self, mode: int = ControlMode.CAN, dlc: int = 8) -> can.Message:
        """0x421. DLC 8 zero-padded is what the SDK sends; DLC 1 is what the vendor table says."""
        if dlc not in (1, 8):
            raise ValueError(f"0x421 DLC must be 1 or 8, got {dlc}")
        return self._encode(FrameId.CONTROL_MODE, {"control_mode": int(mode)}, dlc=dlc)

    def encode_motion(self, linear: float, angular: float, lateral: float = 0.0,
                      steering: float = 0.0) -> can.Message:
        return self._encode(FrameId.MOTION_COMMAND, {"linear_velocity": linear, "angular_velocity": angular,
                                                     "lateral_velocity": lateral, "steering_angle": steering})

    def encode_light(self, enabled: bool, front_mode: int = 0, front_custom: int = 0, rear_mode: int = 0,
                     rear_custom: int = 0, count: int = 0) -> can.Message:
        return self._encode(FrameId.LIGHT_COMMAND, {
            "light_ctrl_enable": int(enabled), "front_mode": front_mode, "front_custom": front_custom,
            "rear_mode": rear_mode, "rear_custom": rear_custom, "count": count % 256})

    # --- base -> host (the emulator's side) -------------------------------------------------

    def encode_system_state(self, vehicle_state: int, control_mode: int, battery_voltage: float,
                            error_code: int, count: int) -> can.Message:
        return self._encode(FrameId.SYSTEM_STATE, {
            "vehicle_state": vehicle_state, "control_mode": control_mode, "battery_voltage": battery_voltage,
            "error_code": error_code, "count": count % 256})

    def encode_motion_state(self, linear: float, angular: float, lateral: float = 0.0,
                            steering: float = 0.0) -> can.Message:
        return self._encode(FrameId.MOTION_STATE, {"linear_velocity": linear, "angular_velocity": angular,
                                                   "lateral_velocity": lateral, "steering_angle": steering})

    def encode_odometry(self, left_mm: int, right_mm: int) -> can.Message:
        return self._encode(FrameId.ODOMETRY, {"left_wheel": left_mm / 1000.0, "right_wheel": right_mm / 1000.0})

    def encode_actuator_hs(self, motor: int, rpm: int, current: float, pulse_count: int) -> can.Message:
        if not 1 <= motor <= 4:
            raise ValueError(f"motor index {motor} not in 1..4")
        return self._encode(FrameId.ACTUATOR_HS_1 + motor - 1,
                            {"rpm": rpm, "current": current, "pulse_count": pulse_count})

    def encode_actuator_ls(self, motor: int, driver_voltage: float, driver_temp: int, motor_temp: int,
                           driver_state: int) -> can.Message:
        if not 1 <= motor <= 4:
            raise ValueError(f"motor index {motor} not in 1..4")
        return self._encode(FrameId.ACTUATOR_LS_1 + motor - 1, {
            "driver_voltage": driver_voltage, "driver_temp": driver_temp, "motor_temp": motor_temp,
            "driver_state": driver_state})

    def encode_light_state(self, enabled: bool, front_mode: int = 0, front_custom: int = 0, rear_mode: int = 0,
                           rear_custom: int = 0, count: int = 0) -> can.Message:
        return self._encode(FrameId.LIGHT_STATE, {
            "light_ctrl_enable": int(enabled), "front_mode": front_mode, "front_custom": front_custom,
            "rear_mode": rear_mode, "rear_custom": rear_custom, "count": count % 256})

    # --- decoding ---------------------------------------------------------------------------

    def decode(self, frame: can.Message) -> Frame:
        """One frame -> one typed value, or a FrameError saying why not."""
        fid = frame.arbitration_id
        if frame.is_error_frame:
            raise UnknownFrame("error frame")
        if frame.is_extended_id:
            raise UnknownFrame(f"extended id 0x{fid:08X}")
        if frame.is_remote_frame:
            raise UnknownFrame(f"remote frame 0x{fid:03X}")
        if fid == V1_SYSTEM_STATE_ID:
            raise ProtocolV1Detected(V1_REFUSAL)
        if fid == FrameId.CONTROL_MODE and len(frame.data) >= 1:
            # Accepted at DLC 1 (vendor table) or 8 (SDK): decode byte 0 only.
            return ControlModeRequest(mode=frame.data[0])
        msg = self._by_id.get(fid)
        if msg is None:
            raise UnknownFrame(f"id 0x{fid:03X}")
        if len(frame.data) != msg.length:
            raise MalformedFrame(f"0x{fid:03X} has {len(frame.data)} data bytes, expected {msg.length}")
        try:
            v = msg.decode(bytes(frame.data), decode_choices=False, scaling=False)
        except Exception as exc:  # cantools raises several types; all mean the same to us
            raise MalformedFrame(f"0x{fid:03X}: {exc}") from None
        return self._typed(fid, msg, v)

    @staticmethod
    def _phys(msg: DbcMessage, v: dict, name: str) -> float:
        sig = msg.get_signal_by_name(name)
        return v[name] * sig.scale + sig.offset

    def _typed(self, fid: int, msg: DbcMessage, v: dict) -> Frame:
        p = lambda name: self._phys(msg, v, name)  # noqa: E731
        if fid == FrameId.SYSTEM_STATE:
            return SystemState(vehicle_state=v["vehicle_state"], control_mode=v["control_mode"],
                               battery_voltage=round(p("battery_voltage"), 1), error_code=v["error_code"],
                               count=v["count"])
        if fid in (FrameId.MOTION_STATE, FrameId.MOTION_COMMAND):
            cls = MotionState if fid == FrameId.MOTION_STATE else MotionCommand
            return cls(linear=round(p("linear_velocity"), 3), angular=round(p("angular_velocity"), 3),
                       lateral=round(p("lateral_velocity"), 3), steering=round(p("steering_angle"), 3))
        if fid == FrameId.ODOMETRY:
            return WheelOdometry(left_mm=v["left_wheel"], right_mm=v["right_wheel"])
        if FrameId.ACTUATOR_HS_1 <= fid <= FrameId.ACTUATOR_HS_4:
            return ActuatorHighSpeed(motor=fid - FrameId.ACTUATOR_HS_1 + 1, rpm=v["rpm"],
                                     current=round(p("current"), 1), pulse_count=v["pulse_count"])
        if FrameId.ACTUATOR_LS_1 <= fid <= FrameId.ACTUATOR_LS_4:
            return ActuatorLowSpeed(motor=fid - FrameId.ACTUATOR_LS_1 + 1,
                                    driver_voltage=round(p("driver_voltage"), 1), driver_temp=v["driver_temp"],
                                    motor_temp=v["motor_temp"], driver_state=v["driver_state"])
        if fid in (FrameId.LIGHT_STATE, FrameId.LIGHT_COMMAND):
            return LightState(enabled=bool(v["light_ctrl_enable"]), front_mode=v["front_mode"],
                              front_custom=v["front_custom"], rear_mode=v["rear_mode"],
                              rear_custom=v["rear_custom"])
        raise UnknownFrame(f"id 0x{fid:03X} has no decoder")


def mode_name(mode: int | None) -> str:
    """The DBC's name for a 0x211 control mode ("standby", "can_command", ...)."""
    if mode is None:
        return "unknown"
    choices = load_database(str(DBC_PATH)).get_message_by_frame_id(FrameId.SYSTEM_STATE) \
        .get_signal_by_name("control_mode").choices or {}
    return str(choices.get(mode, f"mode_{mode}"))


def vehicle_state_name(state: int | None) -> str:
    if state is None:
        return "unknown"
    choices = load_database(str(DBC_PATH)).get_message_by_frame_id(FrameId.SYSTEM_STATE) \
        .get_signal_by_name("vehicle_state").choices or {}
    return str(choices.get(state, f"state_{state}"))
