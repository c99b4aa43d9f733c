"""`ezreal run base_driver --driver scout`: the Scout-Mini driver core bound to the Zenoh bus.

Thin on purpose. Zenoh callbacks hand cmd_vel, base/estop, the commander's liveliness and the
session's link state (watch.BusWatch) straight to the core (which takes a lock for microseconds; a
safety stop puts its zero frame on the bus from that thread); the 50 Hz CAN loop runs in its own
thread (`ControlLoop`), so the watchdog and the 0x111 stream keep their timing however Zenoh or this
node's loop behaves; `step()` only publishes odom and base/status from the core's snapshots. With
`--emulate` an emulated Scout-Mini runs in a third thread on the same virtual CAN channel.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any, ClassVar

import can

from services.base_driver.config import FailsafeConfig, load_failsafe_config
from services.base_driver.scout.config import ScoutConfig, check_failsafe, load_scout_config
from services.base_driver.scout.driver import ControlLoop, ScoutDriverCore
from services.base_driver.scout.emulator import EmulatorLoop, ScoutEmulator
from services.base_driver.watch import BusWatch
from shared.config import ConfigError
from shared.messages import BaseStatus, EmergencyStop, Odometry, Pose, Twist
from shared.runner import Node, NodeContext


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--can-interface", default=None, metavar="NAME",
                       help="python-can interface: socketcan, pcan, kvaser, slcan, virtual, ... "
                            "(default: base_driver.scout.can.interface, socketcan)")
    group.add_argument("--can-channel", default=None, metavar="CHANNEL",
                       help="CAN channel, e.g. can0, can2, PCAN_USBBUS1, /dev/ttyACM0 "
                            "(default: base_driver.scout.can.channel, can0)")
    group.add_argument("--can-bitrate", type=int, default=None, metavar="BPS",
                       help="bit rate for adapters python-can configures (the Scout uses 500000); "
                            "socketcan takes it from `ip link` instead")
    group.add_argument("--emulate", action="store_true",
                       help="also run a protocol-level Scout-Mini emulator on the same bus "
                            "(needs --can-interface virtual, or socketcan on a vcan channel)")


def apply_cli(cfg: ScoutConfig, args: argparse.Namespace) -> ScoutConfig:
    """CLI options override the config file; the result is re-validated like the file was."""
    can_over = {k: v for k, v in (("interface", getattr(args, "can_interface", None)),
                                  ("channel", getattr(args, "can_channel", None)),
                                  ("bitrate", getattr(args, "can_bitrate", None))) if v is not None}
    if not can_over:
        return cfg
    data = cfg.model_dump()
    data["can"].update(can_over)
    try:
        return ScoutConfig.model_validate(data)
    except Exception as exc:
        raise ConfigError(f"--can-* option rejected: {exc}") from None


def check_emulation_target(cfg: ScoutConfig) -> None:
    """Never put an emulated base on a bus where a real one may be listening."""
    c = cfg.can
    if c.interface == "virtual" or (c.interface == "socketcan" and c.channel.startswith("vcan")):
        return
    raise ConfigError(f"--emulate needs --can-interface virtual (or socketcan on vcan*), not "
                      f"{c.interface} {c.channel}: an emulator must not share a bus with a real base")


def open_bus(cfg: ScoutConfig, **extra: Any) -> can.BusABC:
    c = cfg.can
    return can.Bus(interface=c.interface, channel=c.channel, bitrate=c.bitrate, **extra)


class ScoutNode(Node):
    role: ClassVar[str] = "base_driver"
    impl: ClassVar[str] = "scout"
    # Wall clock always: the CAN side runs in real time whatever the rest of the graph does.
    follows_sim_clock: ClassVar[bool] = False

    def __init__(self, cfg: ScoutConfig, emulate: bool = False, failsafe: FailsafeConfig | None = None) -> None:
        self.cfg = cfg
        self.failsafe = failsafe or FailsafeConfig()
        check_failsafe(cfg, self.failsafe)
        self.emulate = emulate
        self.watch: BusWatch | None = None
        self.period_s = min(cfg.publish.odom_period_s, cfg.publish.status_period_s)
        self.core: ScoutDriverCore | None = None
        self.loop: ControlLoop | None = None
        self.emulator: ScoutEmulator | None = None
        self._emu_loop: EmulatorLoop | None = None
        self._next_odom = 0.0
        self._next_status = 0.0
        self._last_pose_updates = -1

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        if self.emulate:
            check_emulation_target(self.cfg)
            # preserve_timestamps: frames carry the emulator's monotonic time, as socketcan's do the kernel's
            extra = {"preserve_timestamps": True} if self.cfg.can.interface == "virtual" else {}
            self.emulator = ScoutEmulator(open_bus(self.cfg, **extra), self.cfg.emulator,
                                          stop_decel=self.failsafe.stop_decel)
            self._emu_loop = EmulatorLoop(self.emulator, self.cfg.emulator.tick_period_s)
            self._emu_loop.start()
            ctx.log.info("Scout-Mini emulator running on %s %s", self.cfg.can.interface, self.cfg.can.channel)
        self.core = ScoutDriverCore(self.cfg, lambda: open_bus(self.cfg), failsafe=self.failsafe)
        self._odom_pub = ctx.bus.publisher("odom")
        self._status_pub = ctx.bus.publisher("base/status")
        # depth=1, as the sim driver subscribes: on_message hands every message to the core, and the
        # inbox is never drained. Found in review: with depth=4 the full, undrained queue counted a
        # health drop for nearly every cmd_vel delivered.
        ctx.bus.subscribe("cmd_vel", depth=1, on_message=self._on_cmd_vel)
        ctx.bus.subscribe("base/estop", depth=1, on_message=self._on_estop)
        self.loop = ControlLoop(self.core, self.cfg.control.period_s)
        self.loop.start()
        core = self.core
        self.watch = BusWatch(ctx.bus.session, ctx.robot, self.failsafe.commander_role,
                              on_commander=core.set_commander, on_bus=core.set_bus)

    def _on_cmd_vel(self, msg: Any) -> None:
        if isinstance(msg, Twist) and self.core is not None:
            self.core.submit_command(msg.linear, msg.angular, time.monotonic(), msg.source)

    def _on_estop(self, msg: Any) -> None:
        if isinstance(msg, EmergencyStop) and self.core is not None:
            self.core.set_estop(msg.engage, msg.reason, time.monotonic())

    def step(self) -> None:
        assert self.core is not None
        mono = time.monotonic()
        stamp = self.ctx.clock.now()
        if mono >= self._next_odom:
            self._next_odom = mono + self.cfg.publish.odom_period_s
            est = self.core.pose()
            if est.updates != self._last_pose_updates or est.linear or est.angular:
                self._last_pose_updates = est.updates
                half = 0.5 * est.yaw
                self._odom_pub.put(Odometry(
                    stamp=stamp, frame_id=self.cfg.odometry.frame_id,
                    pose=Pose(position=(est.x, est.y, 0.0), orientation=(0.0, 0.0, math.sin(half), math.cos(half))),
                    linear=est.linear, angular=est.angular))
        if mono >= self._next_status:
            self._next_status = mono + self.cfg.publish.status_period_s
            st = self.core.status()
            self.ctx.health.extra["scout"] = {"state": st.state, **st.counters}
            self._status_pub.put(BaseStatus(
                stamp=stamp, frame_id="base_link", driver="scout", battery_voltage=st.battery_voltage,
                control_mode=st.control_mode, error_code=st.error_code, error_bits=st.error_bits[:32],
                rc_override=st.rc_override, estop=st.estop, faults=st.faults[:64],
                commanded_linear=st.commanded_linear, commanded_angular=st.commanded_angular))

    def teardown(self) -> None:
        if self.watch is not None:
            self.watch.close()
        if self.loop is not None:
            self.loop.stop()
        if self.core is not None:
            self.core.shutdown()
        if self._emu_loop is not None:
            self._emu_loop.stop()
        if self.emulator is not None:
            try:
                self.emulator.bus.shutdown()
            except Exception:
                pass


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    scout = apply_cli(load_scout_config(cfg), args)
    emulate = bool(getattr(args, "emulate", False))
    if emulate:
        check_emulation_target(scout)
    return ScoutNode(scout, emulate=emulate, failsafe=load_failsafe_config(cfg))
