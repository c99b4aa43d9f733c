"""Test doubles for the Scout driver: an in-memory python-can bus, a bus that fails on command, and a
rig that steps driver core + emulator on one `virtual` channel with a fake clock.

They live beside the code (not in tests/) so other suites, e.g. a simulator integration, can reuse
them. Nothing here opens hardware or reads the wall clock for decisions.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass

import can

from services.base_driver.config import FailsafeConfig
from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import ScoutConfig
from services.base_driver.scout.driver import ScoutDriverCore
from services.base_driver.scout.emulator import ScoutEmulator

_channels = itertools.count()


def unique_channel(prefix: str = "scout-test") -> str:
    """A fresh virtual channel name: python-can's virtual buses with one name share traffic."""
    return f"{prefix}-{next(_channels)}-{id(object())}"


class FakeBus(can.BusABC):
    """In-memory bus: `inject()` frames for the driver to read, inspect `sent`; can fail on demand."""

    def __init__(self, channel: str = "fake", **kwargs: object) -> None:
        super().__init__(channel=channel)
        self.rx: deque[can.Message] = deque()
        self.sent: list[can.Message] = []
        self.fail_send: BaseException | None = None
        self.fail_recv: BaseException | None = None
        self.closed = False
        self.channel_info = f"fake {channel}"

    def inject(self, msg: can.Message) -> None:
        self.rx.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.fail_recv is not None:
            raise self.fail_recv
        return (self.rx.popleft() if self.rx else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_send is not None:
            raise self.fail_send
        self.sent.append(msg)

    def shutdown(self) -> None:
        self.closed = True
        super().shutdown()


class FlakyBusFactory:
    """Bus factory whose open() fails while `fail_open` is set, and whose buses raise on send while
    `fail_send` is set: the CAN-trouble cases (interface missing, no ACK, bus-off)."""

    def __init__(self) -> None:
        self.fail_open: BaseException | None = None
        self.fail_send: BaseException | None = None
        self.opened: list[FakeBus] = []
        self.open_attempts = 0

    def __call__(self) -> FakeBus:
        self.open_attempts += 1
        if self.fail_open is not None:
            raise self.fail_open
        bus = _FlakySendBus(self)
        self.opened.append(bus)
        return bus

    @property
    def bus(self) -> FakeBus:
        return self.opened[-1]


class _FlakySendBus(FakeBus):
    def __init__(self, factory: FlakyBusFactory) -> None:
        super().__init__("flaky")
        self._factory = factory

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._factory.fail_send is not None:
            raise self._factory.fail_send
        super().send(msg, timeout)


@dataclass(frozen=True)
class Sent:
    """A frame the driver put on the bus, with the fake time it was sent at."""

    t: float
    msg: can.Message

    @property
    def id(self) -> int:
        return self.msg.arbitration_id


class Rig:
    """Driver core and emulator on one virtual channel, stepped together on a fake clock.

    `run(seconds)` advances time in emulator ticks; the driver ticks every control period. A third
    bus sniffs what the driver sends, tagged with the fake time, for timing assertions.
    """

    def __init__(self, cfg: ScoutConfig | None = None, protocol_v1: bool = False,
                 failsafe: FailsafeConfig | None = None, emulator_decel: tuple[float, float] | None = None) -> None:
        """`emulator_decel` makes the emulated base brake differently from what the driver expects."""
        self.cfg = cfg or ScoutConfig()
        self.failsafe = failsafe or FailsafeConfig()
        self.channel = unique_channel()
        self.proto = p.ScoutProtocol()
        self.emu = ScoutEmulator(can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True),
                                 self.cfg.emulator, self.proto, protocol_v1=protocol_v1,
                                 stop_decel=emulator_decel or self.failsafe.stop_decel)
        self.sniffer = can.Bus(interface="virtual", channel=self.channel)
        self.core = ScoutDriverCore(
            self.cfg, lambda: can.Bus(interface="virtual", channel=self.channel), self.proto, sleep=lambda s: None,
            failsafe=self.failsafe)
        self.t = 0.0
        self._next_driver = 0.0
        self.sent: list[Sent] = []

    def run(self, seconds: float, driver: bool = True) -> None:
        dt = self.cfg.emulator.tick_period_s
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.emu.tick(self.t)
            if driver and self.t >= self._next_driver - 1e-9:
                self._next_driver += self.cfg.control.period_s
                self.core.tick(self.t)
                self._sniff()
            self.t = round(self.t + dt, 9)

    def _sniff(self) -> None:
        while (msg := self.sniffer.recv(timeout=0.0)) is not None:
            if msg.arbitration_id in (p.FrameId.MOTION_COMMAND, p.FrameId.CONTROL_MODE):
                self.sent.append(Sent(self.t, msg))

    def motion_frames(self, since: float = -1.0) -> list[tuple[float, p.MotionCommand]]:
        out = []
        for s in self.sent:
            if s.id == p.FrameId.MOTION_COMMAND and s.t >= since:
                f = self.proto.decode(s.msg)
                assert isinstance(f, p.MotionCommand)
                out.append((s.t, f))
        return out

    def command(self, linear: float, angular: float = 0.0, source: str = "") -> bool:
        return self.core.submit_command(linear, angular, self.t, source)

    def drive(self, linear: float, angular: float, seconds: float, rate_hz: float = 20.0) -> None:
        """Publish a command at rate_hz for `seconds`, as a planner would."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.command(linear, angular)
            self.run(1.0 / rate_hz)

    def close(self) -> None:
        self.core.shutdown()
        for bus in (self.emu.bus, self.sniffer):
            bus.shutdown()
