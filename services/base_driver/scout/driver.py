"""The Scout-Mini driver core: a state machine between cmd_vel and the CAN bus, with the safety in it.

Pure in the sense that matters for testing: no Zenoh, no threads, no clock of its own. The caller
passes `now` (monotonic seconds) to every method and hands in a factory for a python-can bus, so a
test drives it with a fake clock and a fake or virtual bus and gets the same frames every run.
`ControlLoop` is the only place that reads a real clock: a thread calling `tick()` every 20 ms.

States (`LinkState`):
  opening    no bus: opening one, or waiting out a backoff after CAN trouble
  handshake  bus open, base not in CAN mode yet: send 0x421 every handshake_retry_s, stream zeros
  active     base reports CAN mode: stream the (limited) latest command at 50 Hz
  overridden the RC transmitter (or UART) has control: stream zeros, report rc_override
  refused    a protocol V1 base (0x151 seen): say why and send nothing, ever, once the zero frames
             owed to a base this driver had moved are out (`shutdown_zero_frames`, one per period)

Safety rules, each of which a test pins down:
- the command is zero unless the state is active, the base reports vehicle_state normal and the
  fail-safe gate (services/base_driver/failsafe.py, the contract every driver keeps) holds a
  command: a valid cmd_vel within cmd_timeout_s, the e-stop clear, the commander's liveliness token
  not lost, the Zenoh bus not lost;
- a stop for the commander, the e-stop or the bus also puts a zero 0x111 on the bus at once, from
  the thread that reported it, instead of waiting up to a period for the next tick;
- after a safety stop the base must brake at least as hard as the stop deceleration
  (base_driver.failsafe.stop_decel_mps2, the model of services/base_driver/motion.py): a 0x221
  speed above that envelope is the fault `base_not_braking`;
- every interruption (restart, reconnect, fault, e-stop clear, RC handing back) drops the held
  command, so motion restarts from zero on the next fresh cmd_vel, never from a stale one;
- safety stops go to zero at once; only commanded changes are rate-limited;
- NaN/inf and commands outside the DBC range are rejected, counted, and stop the motion;
- CAN errors become faults and a backoff, never an exception out of tick().
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import can

from services.base_driver.config import FailsafeConfig
from services.base_driver.failsafe import CommandGate, StopCause
from services.base_driver.motion import ramp, stop_envelope
from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import ScoutConfig
from services.base_driver.scout.odometry import OdometryIntegrator, PoseEstimate
from shared.log import RateLimitedLog

BusFactory = Callable[[], can.BusABC]
log = logging.getLogger("ezreal.base_driver.scout")

# SocketCAN error-frame classes (linux/can/error.h), as python-can reports them in arbitration_id.
CAN_ERR_CLASSES = {
    0x001: "tx_timeout", 0x002: "lost_arbitration", 0x004: "controller_problem", 0x008: "protocol_violation",
    0x010: "transceiver_problem", 0x020: "no_ack", 0x040: "bus_off", 0x080: "bus_error", 0x100: "restarted",
}
CAN_ERR_BUSOFF = 0x040

# What to check first, per fault (docs/base_driver.md, troubleshooting).
FAULT_HINTS = {
    "can_open_failed": "is the interface up? `ip link set can0 up type can bitrate 500000`; "
                       "check --can-interface/--can-channel (Jetsons often name it can1/can2)",
    "can_send_failed": "nothing ACKs our frames: base off, CAN_H/CAN_L swapped or loose, wrong bitrate",
    "can_bus_off": "the controller went bus-off: wiring or bitrate; set `restart-ms 100` on the link",
}


class LinkState(StrEnum):
    OPENING = "opening"
    HANDSHAKE = "handshake"
    ACTIVE = "active"
    OVERRIDDEN = "overridden"
    REFUSED = "refused"


@dataclass
class DriverCounters:
    frames_rx: int = 0
    frames_tx: int = 0
    unknown_frames: int = 0
    malformed_frames: int = 0
    error_frames: int = 0
    foreign_host_frames: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    open_failures: int = 0
    bus_resets: int = 0
    handshakes_sent: int = 0
    reentries: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0
    commands_clamped: int = 0
    commands_refused: int = 0
    watchdog_stops: int = 0
    commander_stops: int = 0
    bus_stops: int = 0
    brake_faults: int = 0
    clock_steps: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class FrameClock:
    """Places CAN receive stamps on the monotonic clock that `tick(now)` runs on, for odometry.

    Found in review: socketcan stamps frames with CLOCK_REALTIME (SO_TIMESTAMPNS), so an NTP or
    timesyncd step of the wall clock became a dt of that size between two 0x221 frames, and the
    integrator added phantom distance. The stamps are still worth their spacing (two frames read in
    one tick, or a backlog after a stall, remain separate periods), so they are shifted by an offset
    onto the monotonic clock and held to two facts: a frame was not received after the read that
    returned it (<= now), nor before the frame read before it (>= the last placed). A stamp outside
    those bounds re-anchors the offset; a correction above `step_s` is reported as a clock step.

    The first offset is anchored on a read time, so it is late by however long that frame waited in
    the socket buffer (a backlog at start-up): until a frame lands inside the bounds, a correction
    toward earlier readings only settles the offset and is not a step (found in review: a first
    frame buffered 0.5 s counted a clock step at every start).
    """

    step_s: float
    _offset: float | None = None
    _last: float = -math.inf
    _settled: bool = False

    def place(self, stamp: float, now: float) -> tuple[float, float]:
        """(the frame's monotonic receive time, the clock step found: 0.0 when none)."""
        if stamp <= 0.0:  # no stamp at all (an in-memory bus): the read time is all there is
            self._last = max(self._last, now)
            return self._last, 0.0
        guess = now if self._offset is None else stamp + self._offset
        placed = min(max(guess, self._last), now)
        settling = not self._settled and guess > placed  # the first anchor's buffering, not the clock
        step = guess - placed if (self._offset is not None and not settling
                                  and abs(guess - placed) > self.step_s) else 0.0
        self._settled = self._settled or (self._offset is not None and guess == placed)
        self._offset = placed - stamp
        self._last = placed
        return placed, step


@dataclass(frozen=True)
class DriverStatus:
    state: str
    control_mode: str
    vehicle_state: str
    battery_voltage: float | None
    error_code: int
    error_bits: list[str]
    rc_override: bool
    estop: bool
    faults: list[str]
    commanded_linear: float
    commanded_angular: float
    counters: dict[str, int] = field(default_factory=dict)


class ScoutDriverCore:
    """See the module docstring. Thread-safe: cmd_vel/e-stop arrive on Zenoh threads, tick() on
    the control thread, status() on the node thread; one lock serialises them (all short)."""

    def __init__(self, cfg: ScoutConfig, bus_factory: BusFactory, protocol: p.ScoutProtocol | None = None,
                 sleep: Callable[[float], None] = time.sleep, failsafe: FailsafeConfig | None = None) -> None:
        self.cfg = cfg
        self.failsafe = failsafe or FailsafeConfig()
        self.gate = CommandGate(self.failsafe)
        self.proto = protocol or p.ScoutProtocol()
        self._bus_factory = bus_factory
        self._sleep = sleep
        self._lock = threading.RLock()
        self._rlog = RateLimitedLog(log)
        self.counters = DriverCounters()
        self.odom = OdometryIntegrator(cfg.odometry)
        self._frame_clock = FrameClock(step_s=2.0 * cfg.control.period_s)
        self._lin_range = self.proto.signal_range(p.FrameId.MOTION_COMMAND, "linear_velocity")
        self._ang_range = self.proto.signal_range(p.FrameId.MOTION_COMMAND, "angular_velocity")

        self.state = LinkState.OPENING
        self._bus: can.BusABC | None = None
        self._next_open_at = -math.inf
        self._backoff = cfg.recovery.backoff_initial_s
        self._last_bus_failure: float | None = None
        self._consecutive_send_errors = 0
        self._state_since = 0.0
        self._next_handshake_at = -math.inf
        self._last_tick: float | None = None

        self._out = (0.0, 0.0)
        self._brake: tuple[float, float] | None = None  # (start, base speed then) of that stop
        self._base_speed = 0.0  # the base's own linear speed (0x221)

        self._sys: p.SystemState | None = None
        self._last_sys_rx: float | None = None  # 0x211: the vehicle state and mode motion rests on
        self._last_motion_rx: float | None = None  # 0x221: the base's own speed (braking check, odometry)
        self._silent_streams: tuple[str, ...] = ()
        self._link_lost = False
        self._v1_seen = False
        self._moved_base = False  # a non-zero 0x111 went out: the base may still be executing one
        self._zeros_owed = 0  # zero 0x111 frames a V1 refusal still owes the base

        # transient faults: name -> (detail, time last seen)
        self._transient: dict[str, tuple[str, float]] = {}
        self._now = 0.0
        self._closed = False

    # --- inputs (any thread) ----------------------------------------------------------------

    def submit_command(self, linear: float, angular: float, now: float, source: str = "") -> bool:
        """A cmd_vel. Returns False if rejected (invalid: this also stops the motion) or refused by the
        fail-safe gate (e-stop latched, from a lost commander, bus lost)."""
        with self._lock:
            reason = self._reject_reason(linear, angular)
            if reason is not None:
                self.counters.commands_rejected += 1
                self._note_fault("command_rejected", reason, now)
                self._drop_command()
                self._rlog.warning("cmd_rejected", "cmd_vel rejected: %s", reason)
                return False
            lim = self.cfg.limits
            lin = max(-lim.max_linear_mps, min(lim.max_linear_mps, linear))
            ang = max(-lim.max_angular_rps, min(lim.max_angular_rps, angular))
            if (lin, ang) != (linear, angular):
                self.counters.commands_clamped += 1
            refused = self.gate.command(lin, ang, now, source)
            if refused is not None:
                self.counters.commands_refused += 1
                self._rlog.warning("cmd_refused", "cmd_vel refused: %s", refused)
                return False
            self.counters.commands_accepted += 1
            return True

    def _reject_reason(self, linear: float, angular: float) -> str | None:
        if not (math.isfinite(linear) and math.isfinite(angular)):
            return f"non-finite command linear={linear} angular={angular}"
        (llo, lhi), (alo, ahi) = self._lin_range, self._ang_range
        if not llo <= linear <= lhi:
            return f"linear {linear} m/s outside the protocol range [{llo}, {lhi}]"
        if not alo <= angular <= ahi:
            return f"angular {angular} rad/s outside the protocol range [{alo}, {ahi}]"
        return None

    def set_estop(self, engage: bool, reason: str, now: float) -> None:
        """Engage latches until an explicit clear; clearing never resumes the old command."""
        with self._lock:
            if engage:
                if not self.gate.estop_latched:
                    log.warning("emergency stop engaged: %s", reason or "(no reason given)")
                self.gate.estop(True, reason, now)
                self._stop_now(now)
            elif self.gate.estop_latched:
                log.warning("emergency stop cleared: %s", reason or "(no reason given)")
                self.gate.estop(False, reason, now)
                self._out = (0.0, 0.0)

    def set_commander(self, present: bool, now: float) -> None:
        """The commander's liveliness (services/base_driver/watch.py): its loss stops at once."""
        with self._lock:
            if self.gate.commander(present, now):
                self.counters.commander_stops += 1
                log.warning("commander %s gone (liveliness token deleted): stopping", self.failsafe.commander_role)
            if not present:
                self._stop_now(now)

    def set_bus(self, up: bool, now: float) -> None:
        """The Zenoh session's link state: losing the last link stops at once."""
        with self._lock:
            if self.gate.bus(up, now):
                self.counters.bus_stops += 1
                log.warning("Zenoh bus lost (no link to a router or peer): stopping")
            if not up and self.gate.bus_lost:
                self._stop_now(now)

    def _stop_now(self, now: float) -> None:
        """A safety stop from an input thread: zero in the core and on the bus now, not at the next tick."""
        moving = self._out != (0.0, 0.0)
        self._out = (0.0, 0.0)
        if moving and self._bus is not None and self.state is LinkState.ACTIVE:
            self._send_motion(0.0, 0.0, now)

    # --- the 50 Hz step ---------------------------------------------------------------------

    def tick(self, now: float) -> None:
        """Receive everything pending, update the state machine, send this period's frames."""
        with self._lock:
            if self._closed:
                return
            self._now = now
            dt = 0.0 if self._last_tick is None else min(max(now - self._last_tick, 0.0), 0.1)
            self._last_tick = now
            if self._bus is None and (now < self._next_open_at or not self._open(now)):
                return
            try:
                self._receive(now)
            except (can.CanError, OSError) as exc:
                self.counters.receive_errors += 1
                self._bus_failed("can_receive_failed", exc, now)
                return
            if self._bus is None:
                return  # a bus-off error frame closed the bus
            if self.state is LinkState.REFUSED:
                self._send_owed_zero(now)  # the base speaks V1 (or claims to): stop it, then silence
                return
            self._check_link(now)
            if self.state is LinkState.HANDSHAKE and now >= self._next_handshake_at:
                self._next_handshake_at = now + self.cfg.control.handshake_retry_s
                if not self._send(self.proto.encode_control_mode(p.ControlMode.CAN, self.cfg.control.control_mode_dlc),
                                  now):
                    return
                self.counters.handshakes_sent += 1
            self._out = self._next_output(now, dt)
            self._send_motion(*self._out, now)
            self._check_braking(now)

    def _send_motion(self, linear: float, angular: float, now: float) -> bool:
        """A 0x111, remembering whether the base was ever told to move (what a V1 refusal owes it)."""
        sent = self._send(self.proto.encode_motion(linear, angular), now)
        if sent and (linear, angular) != (0.0, 0.0):
            self._moved_base = True
        return sent

    def _send_owed_zero(self, now: float) -> None:
        """One of the zero frames a refusal owes a base this driver had moved, one per period."""
        if self._zeros_owed > 0 and self._send(self.proto.encode_motion(0.0, 0.0), now):
            self._zeros_owed -= 1

    def _next_output(self, now: float, dt: float) -> tuple[float, float]:
        target = self._target(now)
        if target is None:  # a safety stop: zero at once, no ramp
            return (0.0, 0.0)
        lim = self.cfg.limits
        lin = ramp(self._out[0], target[0], lim.max_linear_accel, lim.max_linear_decel, dt)
        ang = ramp(self._out[1], target[1], lim.max_angular_accel, lim.max_angular_decel, dt)
        return (lin, ang)

    def _target(self, now: float) -> tuple[float, float] | None:
        """The command to ramp toward, or None when motion is refused (a safety stop)."""
        held = self.gate.holding
        verdict = self.gate.verdict(now)
        if held and verdict.cause is StopCause.CMD_TIMEOUT:
            self.counters.watchdog_stops += 1
            log.info("cmd_vel watchdog: no command for %.0f ms, stopping", self.failsafe.cmd_timeout_s * 1000)
        if self.state is not LinkState.ACTIVE or self._link_lost or self._silent_streams:
            return None
        if self._sys is None or self._sys.vehicle_state != p.VehicleState.NORMAL:
            return None
        return verdict.command

    def _check_braking(self, now: float) -> None:
        """After a safety stop from motion, the base's own speed (0x221) must stay inside the braking
        envelope of the stop deceleration, after a lag for the frames in flight."""
        stopping = self._out == (0.0, 0.0) and not self.gate.holding
        if not stopping or self.state is not LinkState.ACTIVE:  # (an RC in control drives the base itself)
            self._brake = None
            return
        if self._brake is None:
            if abs(self._base_speed) > 0.0:
                self._brake = (now, self._base_speed)
            return
        t0, v0 = self._brake
        fs = self.failsafe
        allowed = stop_envelope(v0, now - t0 - fs.brake_check_lag_s, fs.stop_decel_mps2) + fs.brake_check_tolerance_mps
        if abs(self._base_speed) > allowed:
            self.counters.brake_faults += 1
            self._note_fault("base_not_braking", f"{abs(self._base_speed):.2f} m/s {now - t0:.2f} s into a stop "
                             f"from {abs(v0):.2f} m/s (at most {allowed:.2f} at {fs.stop_decel_mps2} m/s^2)", now)
            self._rlog.warning("not_braking", "base not braking as the stop deceleration requires: %.2f m/s "
                               "%.2f s into a stop from %.2f m/s", abs(self._base_speed), now - t0, abs(v0))
            self._brake = (now, self._base_speed)  # one fault per lapse, then judge from here
        elif self._base_speed == 0.0:
            self._brake = None

    # --- receive side -----------------------------------------------------------------------

    def _receive(self, now: float) -> None:
        assert self._bus is not None
        for _ in range(self.cfg.can.max_frames_per_tick):
            msg = self._bus.recv(timeout=0.0)
            if msg is None:
                return
            self.counters.frames_rx += 1
            if msg.is_error_frame:
                self._on_error_frame(msg, now)
                if self._bus is None:
                    return
                continue
            try:
                frame = self.proto.decode(msg)
            except p.ProtocolV1Detected as exc:
                self._refuse_v1(exc.detail)
                return
            except p.UnknownFrame:
                self.counters.unknown_frames += 1
                continue
            except p.MalformedFrame as exc:
                self.counters.malformed_frames += 1
                self._note_fault("malformed_frames", exc.detail, now)
                continue
            # Odometry integrates over the frames' own receive stamps (kernel time on socketcan), so
            # two frames read in one tick still count as two periods of motion, placed on the
            # monotonic clock, so a step of the wall clock adds no distance.
            self._dispatch(frame, now, self._frame_time(msg.timestamp, now))

    def _frame_time(self, stamp: float, now: float) -> float:
        """The monotonic time odometry gets for a frame; a wall-clock step is counted and logged, since
        it is the one sign on the robot that the host's clock jumped under a running driver."""
        placed, step = self._frame_clock.place(stamp, now)
        if step:
            self.counters.clock_steps += 1
            self._rlog.warning("clock_step", "CAN frame stamps jumped %+.3f s against the monotonic clock "
                               "(wall clock stepped?): odometry re-anchored, no distance added", step)
        return placed

    def _dispatch(self, frame: p.Frame, now: float, stamp: float) -> None:
        if isinstance(frame, p.SystemState):
            self._last_sys_rx = now
            self._on_system_state(frame, now)
        elif isinstance(frame, p.MotionState):
            self._last_motion_rx = now
            self._base_speed = frame.linear
            self.odom.on_motion_state(frame.linear, frame.angular, stamp)
        elif isinstance(frame, p.WheelOdometry):
            self.odom.on_wheels(frame.left_mm, frame.right_mm, stamp)
        elif isinstance(frame, p.ControlModeRequest | p.MotionCommand):
            # Another host is commanding this base: two masters fight, so report it loudly.
            self.counters.foreign_host_frames += 1
            self._note_fault("foreign_host_commands", "another node on the bus sends 0x421/0x111", now)
        # actuator and light frames: decoded (so malformed ones are counted), nothing to act on

    def _on_system_state(self, s: p.SystemState, now: float) -> None:
        prev = self._sys
        self._sys = s
        if prev is not None and prev.vehicle_state != s.vehicle_state:
            log.warning("base vehicle state %s -> %s", p.vehicle_state_name(prev.vehicle_state),
                        p.vehicle_state_name(s.vehicle_state))
            self._drop_command(immediate=True)
        if prev is not None and prev.error_code != s.error_code:
            log.warning("base error code 0x%04X -> 0x%04X (%s)", prev.error_code, s.error_code,
                        ", ".join(p.bit_names(s.error_code, p.ERROR_BITS)) or "clear")
        mode = s.control_mode
        if mode == p.ControlMode.CAN:
            if self.state is not LinkState.ACTIVE:
                log.info("base in CAN command mode (was %s)", self.state.value)
                self._set_state(LinkState.ACTIVE, now)
        elif mode == p.ControlMode.STANDBY:
            if self.state is not LinkState.HANDSHAKE:
                if self.state is LinkState.ACTIVE:
                    self.counters.reentries += 1
                    self.odom.reset_baseline()  # a restarted base starts its wheel counters again
                    log.warning("base dropped to standby (restarted?): re-entering CAN command mode")
                self._set_state(LinkState.HANDSHAKE, now)
                self._next_handshake_at = now  # re-send 0x421 in this very tick
        elif self.state is not LinkState.OVERRIDDEN:  # RC (3) or UART (2) has control
            log.warning("base control mode %s: commands are overridden", p.mode_name(mode))
            self._set_state(LinkState.OVERRIDDEN, now)

    def _on_error_frame(self, msg: can.Message, now: float) -> None:
        self.counters.error_frames += 1
        cls = msg.arbitration_id & 0x1FF
        names = [n for bit, n in CAN_ERR_CLASSES.items() if cls & bit] or ["unspecified"]
        self._note_fault("can_error_frames", ", ".join(names), now)
        if cls & CAN_ERR_BUSOFF:
            self._bus_failed("can_bus_off", can.CanOperationError("controller went bus-off"), now)

    def _refuse_v1(self, detail: str) -> None:
        """Refuse the base for good. Found in review: going silent at once left this driver's last
        non-zero 0x111 as the last frame on the wire, and a base that had taken it drove on until its
        own 500 ms timeout while base/status said 0. So a base this driver has moved is owed
        `shutdown_zero_frames` zero frames first, one per period, the first in this very tick."""
        if not self._v1_seen:
            log.error("%s", detail)
            if self._moved_base:
                self._zeros_owed = self.cfg.control.shutdown_zero_frames
                log.warning("sending %d zero 0x111 frames to stop the base before going silent", self._zeros_owed)
        self._v1_seen = True
        self._drop_command(immediate=True)
        self._set_state(LinkState.REFUSED, self._now)

    def _check_link(self, now: float) -> None:
        heard = [t for t in (self._last_sys_rx, self._last_motion_rx) if t is not None]  # the base is alive
        since = max(heard) if heard else self._state_since
        lost = now - since > self.cfg.control.link_timeout_s
        if lost and not self._link_lost:
            log.warning("no 0x211/0x221 from the base for %.1f s: link lost", now - since)
            self._drop_command(immediate=True)
            if self.state in (LinkState.ACTIVE, LinkState.OVERRIDDEN):
                self._set_state(LinkState.HANDSHAKE, now)
                self._next_handshake_at = now
        elif not lost and self._link_lost:
            log.info("base link back")
            self._drop_command(immediate=True)
        self._link_lost = lost
        self._check_streams(now)

    def _check_streams(self, now: float) -> None:
        """While commanding, each of 0x211 and 0x221 must be fresh, not just one of them
        (scout_can.md §4 step 6). Why: with 0x221 flowing and 0x211 silent the driver drove on a
        vehicle state and mode of any age, blind to the base's e-stop and an RC takeover; with 0x211
        alone it is blind to the base's speed. A stream counts from the moment ACTIVE began."""
        silent: tuple[str, ...] = ()
        if self.state is LinkState.ACTIVE and not self._link_lost:
            timeout = self.cfg.control.link_timeout_s
            silent = tuple(name for name, last in (("0x211 (system state)", self._last_sys_rx),
                                                   ("0x221 (motion state)", self._last_motion_rx))
                           if now - max(last if last is not None else -math.inf, self._state_since) > timeout)
        if silent and not self._silent_streams:
            log.warning("no %s from the base for %.1f s while it sends the rest: motion refused",
                        " or ".join(silent), self.cfg.control.link_timeout_s)
            self._drop_command(immediate=True)
        elif self._silent_streams and not silent:
            log.info("base streams back (%s)", " and ".join(self._silent_streams))
            self._drop_command(immediate=True)
        self._silent_streams = silent

    # --- bus management ---------------------------------------------------------------------

    def _open(self, now: float) -> bool:
        try:
            self._bus = self._bus_factory()
        except Exception as exc:  # python-can raises OSError, CanError, ValueError, ImportError...
            self.counters.open_failures += 1
            self._bus_failed("can_open_failed", exc, now)
            return False
        log.info("CAN bus open (%s %s)", self.cfg.can.interface, self.cfg.can.channel)
        self._transient.pop("can_open_failed", None)
        self._consecutive_send_errors = 0
        self._last_sys_rx = self._last_motion_rx = None
        self._silent_streams = ()
        self._link_lost = False
        self._sys = None
        self.odom.reset_baseline()
        self._set_state(LinkState.HANDSHAKE, now)
        self._next_handshake_at = now
        return True

    def _send(self, msg: can.Message, now: float) -> bool:
        assert self._bus is not None
        try:
            self._bus.send(msg, timeout=self.cfg.can.send_timeout_s)
        except (can.CanError, OSError) as exc:
            self.counters.send_errors += 1
            self._consecutive_send_errors += 1
            self._note_fault("can_send_failed", repr(exc), now)
            self._drop_command(immediate=True)
            if self._consecutive_send_errors >= self.cfg.recovery.max_consecutive_send_errors:
                self._bus_failed("can_send_failed", exc, now)
            return False
        self._consecutive_send_errors = 0
        self.counters.frames_tx += 1
        return True

    def _bus_failed(self, fault: str, exc: BaseException, now: float) -> None:
        """Close the bus, report, and schedule a reopen after a backoff that grows while trouble lasts."""
        rec = self.cfg.recovery
        if self._last_bus_failure is None or now - self._last_bus_failure > rec.backoff_reset_s:
            self._backoff = rec.backoff_initial_s
        else:
            self._backoff = min(self._backoff * 2.0, rec.backoff_max_s)
        self._last_bus_failure = now
        self._note_fault(fault, repr(exc), now)
        log.warning("%s: %r; retrying in %.1f s", fault, exc, self._backoff)
        self._close_bus()
        if fault != "can_open_failed":
            self.counters.bus_resets += 1
        self._next_open_at = now + self._backoff
        self._drop_command(immediate=True)
        self._set_state(LinkState.OPENING, now)

    def _close_bus(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("bus shutdown: %r", exc)

    def shutdown(self) -> None:
        """Stop the base politely: a few zero frames (and optionally standby), then close the bus."""
        with self._lock:
            self._drop_command(immediate=True)
            bus = self._bus
            # A refused base gets the zero frames too if this driver had moved it (found in review).
            if bus is not None and (self.state is not LinkState.REFUSED or self._moved_base):
                zero = self.proto.encode_motion(0.0, 0.0)
                for i in range(self.cfg.control.shutdown_zero_frames):
                    try:
                        bus.send(zero, timeout=self.cfg.can.send_timeout_s)
                        self.counters.frames_tx += 1
                    except (can.CanError, OSError) as exc:
                        log.warning("zero frame on shutdown failed: %r", exc)
                        break
                    if i + 1 < self.cfg.control.shutdown_zero_frames:
                        self._sleep(self.cfg.control.shutdown_frame_spacing_s)
                if self.cfg.control.standby_on_shutdown:
                    try:
                        bus.send(self.proto.encode_control_mode(p.ControlMode.STANDBY,
                                                                self.cfg.control.control_mode_dlc))
                    except (can.CanError, OSError):
                        pass
            self._close_bus()
            self._closed = True
            self._set_state(LinkState.OPENING, self._now)

    # --- bookkeeping ------------------------------------------------------------------------

    def _set_state(self, state: LinkState, now: float) -> None:
        if state is self.state:
            return
        if state is not LinkState.REFUSED and self.state is LinkState.REFUSED:
            return  # refusal is final
        self.state = state
        self._state_since = now
        # Every transition is an interruption: motion restarts from zero on a fresh command.
        self._drop_command(immediate=True)

    def _drop_command(self, immediate: bool = False) -> None:
        self.gate.drop(self._now)
        if immediate:
            self._out = (0.0, 0.0)

    def _note_fault(self, name: str, detail: str, now: float) -> None:
        self._transient[name] = (detail, now)

    def faults(self, now: float | None = None) -> list[str]:
        with self._lock:
            now = self._now if now is None else now
            out: list[str] = []
            if self.state is LinkState.REFUSED:
                out.append("protocol_v1_unsupported: " + p.V1_REFUSAL)
            hold = self.cfg.recovery.fault_hold_s
            for name, (detail, t) in sorted(self._transient.items()):
                if now - t <= hold or (name == "can_open_failed" and self._bus is None):
                    hint = FAULT_HINTS.get(name)
                    out.append(f"{name}: {detail}" + (f" ({hint})" if hint else ""))
            if self._bus is not None and self._silent_streams:
                out.append(f"base_stream_silent: no {' or '.join(self._silent_streams)} from the base for more "
                           f"than {self.cfg.control.link_timeout_s:g} s while it sends the rest: motion refused")
            if self._bus is not None and self._link_lost:
                out.append("base_silent: no 0x211/0x221 from the base; check wiring (CAN_H yellow, CAN_L blue), "
                           "bitrate 500k, interface name, base power")
            if (self.state is LinkState.HANDSHAKE and not self._link_lost
                    and now - self._state_since > self.cfg.recovery.handshake_fault_after_s):
                if self._sys is not None:
                    out.append("handshake_pending: base stays in standby after 0x421; check the RC switch SWB is up")
                else:
                    out.append("no_system_state: the base sends 0x221 but no 0x211, so its mode is unknown")
            if self._sys is not None:
                if self._sys.vehicle_state == p.VehicleState.ESTOP:
                    out.append("base_estop: the base reports its emergency stop pressed")
                elif self._sys.vehicle_state != p.VehicleState.NORMAL:
                    out.append(f"base_{p.vehicle_state_name(self._sys.vehicle_state)}: vehicle state "
                               f"{self._sys.vehicle_state}, motion refused")
                if self._sys.error_code:
                    bits = ", ".join(p.bit_names(self._sys.error_code, p.ERROR_BITS))
                    out.append(f"base_error_code: 0x{self._sys.error_code:04X} ({bits})")
            out.extend(self.gate.faults())
            return out

    def status(self, now: float | None = None) -> DriverStatus:
        with self._lock:
            s = self._sys
            mode = p.mode_name(s.control_mode) if s is not None else "unknown"
            return DriverStatus(
                state=self.state.value,
                control_mode=mode,
                vehicle_state=p.vehicle_state_name(s.vehicle_state) if s is not None else "unknown",
                battery_voltage=s.battery_voltage if s is not None else None,
                error_code=s.error_code if s is not None else 0,
                error_bits=p.bit_names(s.error_code, p.ERROR_BITS) if s is not None else [],
                rc_override=s is not None and s.control_mode == p.ControlMode.RC,
                estop=self.gate.estop_latched or (s is not None and s.vehicle_state == p.VehicleState.ESTOP),
                faults=self.faults(now),
                commanded_linear=self._out[0],
                commanded_angular=self._out[1],
                counters=self.counters.as_dict(),
            )

    def pose(self) -> PoseEstimate:
        with self._lock:
            return self.odom.estimate()


class ControlLoop:
    """The real-time side: a daemon thread that ticks the core every period_s on the monotonic clock,
    independent of Zenoh, so the watchdog and the 50 Hz stream keep going if the bus stalls."""

    def __init__(self, core: ScoutDriverCore, period_s: float,
                 clock: Callable[[], float] = time.monotonic, name: str = "scout-can") -> None:
        self.core = core
        self.period_s = period_s
        self.clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.overruns = 0

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        next_t = self.clock()
        while not self._stop.is_set():
            try:
                self.core.tick(self.clock())
            except Exception:  # tick() handles CAN trouble itself; this is a bug, keep the loop alive
                log.exception("driver tick failed")
            next_t += self.period_s
            delay = next_t - self.clock()
            if delay < -self.period_s:  # fell behind (machine stalled): resync, never burst
                self.overruns += 1
                next_t = self.clock()
                delay = 0.0
            self._stop.wait(max(delay, 0.0))

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
