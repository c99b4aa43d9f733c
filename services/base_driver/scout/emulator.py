"""A protocol-level Scout-Mini on a python-can bus, for running the driver without hardware.

It behaves as the vendor documents the base (docs/base_driver.md), including the parts a driver
gets wrong: it starts in standby and ignores 0x111 until it receives 0x421 (CAN mode); it stops on
its own 500 ms after the last 0x111 (communication protection); with the RC transmitter in control
it ignores the host. It reports 0x211 every 100 ms and 0x221, 0x231, 0x251-0x254, 0x261-0x264 and
0x311 every 20 ms, with wheel odometry integrated from its own (accel-limited) motion. It speeds up
at `max_linear_accel` and brakes at the stop deceleration of base_driver.failsafe, the model the
simulated base uses for a fail-safe stop too (services/base_driver/motion.py).

Faults are injected by method: `restart()` (a power cycle: silent for a moment, back in standby,
counters at zero), `set_battery()`/`battery_fault()`, `set_rc_override()`, `set_vehicle_state()`,
`set_silent()`, and `protocol_v1=True` for an old base that sends 0x151.

Like the driver core it takes `now` from its caller; `EmulatorLoop` runs it on the wall clock. Its
frames carry `now` as their timestamp, so on a `virtual` bus opened with preserve_timestamps=True
the driver integrates odometry in the emulator's time, fake or real.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import can

from services.base_driver.config import FailsafeConfig
from services.base_driver.motion import ramp
from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import EmulatorConfig

log = logging.getLogger("ezreal.base_driver.scout.emulator")

WHEEL_RADIUS_M = 0.08  # only for plausible rpm / pulse readings in the actuator frames
PULSES_PER_REV = 4096


class ScoutEmulator:
    def __init__(self, bus: can.BusABC, cfg: EmulatorConfig, protocol: p.ScoutProtocol | None = None,
                 protocol_v1: bool = False, stop_decel: tuple[float, float] | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.stop_decel = stop_decel or FailsafeConfig().stop_decel  # (m/s^2, rad/s^2) when slowing down
        # Called after every tick with (now, emulator): the fail-safe bench's probe watches the base through it.
        self.observer: Callable[[float, ScoutEmulator], None] | None = None
        self.proto = protocol or p.ScoutProtocol()
        self.protocol_v1 = protocol_v1
        self.control_mode = p.ControlMode.RC if cfg.start_in_rc else p.ControlMode.STANDBY
        self.vehicle_state = p.VehicleState.NORMAL
        self.battery_voltage = cfg.battery_voltage
        self.error_code = 0
        self._lock = threading.RLock()
        self._reset_motion()
        self.x = self.y = self.yaw = 0.0  # ground-truth pose (tests compare the driver's odom to it)
        self.frames_rx = 0
        self.ignored_commands = 0
        self.handshakes = 0
        self.restarts = 0
        self._silent_until = -math.inf
        self._next_fast = -math.inf
        self._next_slow = -math.inf
        self._last_tick: float | None = None
        self._count = 0

    def _reset_motion(self) -> None:
        self.cmd = (0.0, 0.0)
        self._last_cmd_time = -math.inf
        self.v = 0.0
        self.w = 0.0
        self.left_m = 0.0
        self.right_m = 0.0

    # --- fault injection (any thread) -------------------------------------------------------

    def restart(self, now: float) -> None:
        """A base power cycle: motion and counters gone, silent while it boots, then standby."""
        with self._lock:
            self._reset_motion()
            self.control_mode = p.ControlMode.RC if self.cfg.start_in_rc else p.ControlMode.STANDBY
            self._silent_until = now + self.cfg.restart_silence_s
            self.restarts += 1

    def set_battery(self, volts: float) -> None:
        with self._lock:
            self.battery_voltage = volts

    def battery_fault(self, on: bool = True) -> None:
        """Under-voltage: the SDK's fault bit 0x0001 and a voltage below the 22 V protection level."""
        with self._lock:
            if on:
                self.error_code |= 0x0001
                self.battery_voltage = 21.8
            else:
                self.error_code &= ~0x0001
                self.battery_voltage = self.cfg.battery_voltage

    def set_error_code(self, code: int) -> None:
        with self._lock:
            self.error_code = code & 0xFFFF

    def set_rc_override(self, on: bool) -> None:
        """RC takes over (mode 3). Handing back leaves the base in standby until the host's 0x421."""
        with self._lock:
            self.control_mode = p.ControlMode.RC if on else p.ControlMode.STANDBY
            self.cmd = (0.0, 0.0)

    def set_vehicle_state(self, state: int) -> None:
        with self._lock:
            self.vehicle_state = p.VehicleState(state)
            if state != p.VehicleState.NORMAL:
                self.cmd = (0.0, 0.0)

    def set_silent(self, until: float) -> None:
        """Send nothing until `until` (a cable pulled, a base that hangs)."""
        with self._lock:
            self._silent_until = until

    # --- the step ---------------------------------------------------------------------------

    def tick(self, now: float) -> None:
        with self._lock:
            dt = 0.0 if self._last_tick is None else min(max(now - self._last_tick, 0.0), 0.1)
            self._last_tick = now
            silent = now < self._silent_until
            self._receive(now, deaf=silent)
            if now - self._last_cmd_time > self.cfg.cmd_timeout_s:
                self.cmd = (0.0, 0.0)  # communication protection
            self._move(dt)
            if self.observer is not None:
                self.observer(now, self)
            if silent:
                return
            if now >= self._next_fast - 1e-9:
                self._next_fast = _next_slot(self._next_fast, self.cfg.fast_period_s, now)
                self._send_fast(now)
            if now >= self._next_slow - 1e-9:
                self._next_slow = _next_slot(self._next_slow, self.cfg.system_state_period_s, now)
                self._send_system_state(now)

    def _receive(self, now: float, deaf: bool) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self.frames_rx += 1
            if deaf or self.protocol_v1:
                continue
            try:
                frame = self.proto.decode(msg)
            except p.FrameError:
                continue
            if isinstance(frame, p.ControlModeRequest):
                if self.control_mode != p.ControlMode.RC and frame.mode in (p.ControlMode.STANDBY, p.ControlMode.CAN):
                    if frame.mode == p.ControlMode.CAN and self.control_mode != p.ControlMode.CAN:
                        self.handshakes += 1
                    self.control_mode = p.ControlMode(frame.mode)
            elif isinstance(frame, p.MotionCommand):
                if self.control_mode == p.ControlMode.CAN and self.vehicle_state == p.VehicleState.NORMAL:
                    self.cmd = (frame.linear, frame.angular)
                    self._last_cmd_time = now
                else:
                    self.ignored_commands += 1

    def _move(self, dt: float) -> None:
        if self.control_mode != p.ControlMode.CAN or self.vehicle_state != p.VehicleState.NORMAL:
            target = (0.0, 0.0)
        else:
            target = self.cmd
        self.v = ramp(self.v, target[0], self.cfg.max_linear_accel, self.stop_decel[0], dt)
        self.w = ramp(self.w, target[1], self.cfg.max_angular_accel, self.stop_decel[1], dt)
        half = 0.5 * self.cfg.track_width_m
        self.left_m += (self.v - self.w * half) * dt
        self.right_m += (self.v + self.w * half) * dt
        mid = self.yaw + 0.5 * self.w * dt
        self.x += self.v * dt * math.cos(mid)
        self.y += self.v * dt * math.sin(mid)
        self.yaw = math.atan2(math.sin(self.yaw + self.w * dt), math.cos(self.yaw + self.w * dt))

    def _put(self, msg: can.Message, now: float) -> None:
        msg.timestamp = now
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            log.debug("emulator send failed: %r", exc)

    def _send_fast(self, now: float) -> None:
        if self.protocol_v1:
            return
        self._put(self.proto.encode_motion_state(self.v, self.w), now)
        self._put(self.proto.encode_light_state(False, count=self._count), now)
        self._put(self.proto.encode_odometry(_int32(round(self.left_m * 1000)), _int32(round(self.right_m * 1000))),
                  now)
        half = 0.5 * self.cfg.track_width_m
        for motor in range(1, 5):
            side_v = (self.v - self.w * half) if motor in (2, 3) else (self.v + self.w * half)
            rpm = round(side_v / (2 * math.pi * WHEEL_RADIUS_M) * 60)
            dist = self.left_m if motor in (2, 3) else self.right_m
            pulses = _int32(round(dist / (2 * math.pi * WHEEL_RADIUS_M) * PULSES_PER_REV))
            self._put(self.proto.encode_actuator_hs(motor, rpm, 0.5 + abs(side_v), pulses), now)
            self._put(self.proto.encode_actuator_ls(motor, self.battery_voltage, 30, 28, 0), now)

    def _send_system_state(self, now: float) -> None:
        self._count = (self._count + 1) % 256
        if self.protocol_v1:
            # V1 0x151: [0] state, [1] mode, [2-3] battery /10, [4-5] error, [6] count, [7] checksum
            mv = round(self.battery_voltage * 10)
            data = [self.vehicle_state, 0x00, mv >> 8, mv & 0xFF, 0, 0, self._count]
            data.append((0x51 + 0x01 + 8 + sum(data)) & 0xFF)
            self._put(can.Message(arbitration_id=p.V1_SYSTEM_STATE_ID, data=data, is_extended_id=False), now)
            return
        self._put(self.proto.encode_system_state(self.vehicle_state, self.control_mode, self.battery_voltage,
                                                 self.error_code, self._count), now)


def _next_slot(previous: float, period: float, now: float) -> float:
    """Fixed-rate schedule that never bursts to catch up after a stall."""
    nxt = previous + period
    return nxt if nxt > now else now + period


def _int32(v: int) -> int:
    """Wrap like the base's int32 counters do."""
    return (v + (1 << 31)) % (1 << 32) - (1 << 31)


class EmulatorLoop:
    """Runs an emulator on the wall clock in a daemon thread (`--emulate`)."""

    def __init__(self, emulator: ScoutEmulator, period_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.emulator = emulator
        self.period_s = period_s
        self.clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="scout-emulator", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.emulator.tick(self.clock())
            except Exception:
                log.exception("emulator tick failed")
            self._stop.wait(self.period_s)

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
