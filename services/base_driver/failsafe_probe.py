"""The processes of the fail-safe bench (ezreal/bench/failsafe.py): a driver under observation, a
stand-in commander and a router, each a separate OS process so that a fault can kill one of them.

    python -m services.base_driver.failsafe_probe driver --driver sim|scout --connect EP [--robot R]
    python -m services.base_driver.failsafe_probe commander --connect EP [--linear 1.0 --angular 0.5]
    python -m services.base_driver.failsafe_probe router --listen EP

`driver` runs the real driver node (the sim driver in wall-clock mode, or the Scout driver with its
CAN emulator on python-can's in-process virtual bus) and prints one JSON line per transition of the
base it drives, stamped with time.monotonic() (one clock for every process on the machine, network
namespaces included): "zero" when the command reaching the base becomes zero (the simulated base's
sub-step command; the 0x111 the emulated Scout-Mini takes), "drive" when it stops being zero,
"still" when the base's own speed reaches zero, "moving" when it leaves zero, "cruise" the first
time it reaches --cruise-mps after moving. The bench times faults against these.

`commander` plays the planner: it holds the planner's liveliness token (what the drivers watch) and
publishes cmd_vel with source "planner" at --rate. `commander` and `router` with --standby import
everything, then wait for a line on stdin before they go on the bus, so the bench can replace a
killed one in milliseconds instead of a Python start-up.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Callable

FAST_RECONNECT = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


class MotionTracer:
    """(time, command at the base, the base's speed) samples in, transitions out."""

    def __init__(self, emit: Callable[[dict], None], cruise_mps: float) -> None:
        self.emit = emit
        self.cruise_mps = cruise_mps
        self._commanded: bool | None = None
        self._moving: bool | None = None
        self._cruised = False
        self._vel: tuple[float, float] | None = None

    def observe(self, t_cmd: float, cmd: tuple[float, float], t_vel: float, vel: tuple[float, float]) -> None:
        commanded = cmd != (0.0, 0.0)
        if commanded != self._commanded:  # (the first sample reports the state it starts in)
            before = self._vel if self._vel is not None else vel  # the speed the new command met
            self.emit({"ev": "drive" if commanded else "zero", "t": t_cmd, "v": before[0], "w": before[1]})
            self._commanded = commanded
        self._vel = vel
        moving = vel != (0.0, 0.0)
        if moving != self._moving:
            self.emit({"ev": "moving" if moving else "still", "t": t_vel})
            self._moving = moving
            self._cruised = False
        if moving and not self._cruised and abs(vel[0]) >= self.cruise_mps:
            self._cruised = True
            self.emit({"ev": "cruise", "t": t_vel, "v": vel[0]})


def _printer() -> Callable[[dict], None]:
    lock = threading.Lock()

    def emit(rec: dict) -> None:
        with lock:
            sys.stdout.write(json.dumps(rec) + "\n")
            sys.stdout.flush()
    return emit


def _session_conf(args: argparse.Namespace, mode: str = "client"):
    from shared.bus import zenoh_config

    if mode == "router":
        return zenoh_config("router", listen=args.listen, connect=[])
    return zenoh_config("test", connect=args.connect, settings={"connect/retry": FAST_RECONNECT})


def _standby(args: argparse.Namespace) -> None:
    if args.standby:
        sys.stdin.readline()


def _driver(args: argparse.Namespace) -> int:
    import zenoh

    from services.base_driver.config import load_failsafe_config
    from shared.config import load_config
    from shared.log import setup_logging
    from shared.runner import install_stop_signals, run_in_session

    emit = _printer()
    tracer = MotionTracer(emit, args.cruise_mps)
    cfg = load_config(overrides=args.overrides)
    if args.driver == "sim":
        from services.base_driver.sim import node as sim_node

        parser = argparse.ArgumentParser()
        sim_node.add_arguments(parser.add_argument_group("sim"))
        node = sim_node.build_node(parser.parse_args(["--seed", str(args.seed), "--scenario", "open"]), cfg)
        node.on_substep = lambda s, vel: tracer.observe(s.t, (s.linear, s.angular), s.t + s.dt, vel)
    else:
        from services.base_driver.scout.config import ScoutConfig, load_scout_config
        from services.base_driver.scout.node import ScoutNode
        from services.base_driver.scout.testing import unique_channel

        scout = load_scout_config(cfg).model_dump()
        scout["can"].update(interface="virtual", channel=unique_channel("failsafe-probe"))

        class ObservedScout(ScoutNode):
            def setup(self, ctx) -> None:
                super().setup(ctx)
                assert self.emulator is not None
                self.emulator.observer = lambda now, e: tracer.observe(now, e.cmd, now, (e.v, e.w))

        node = ObservedScout(ScoutConfig.model_validate(scout), emulate=True, failsafe=load_failsafe_config(cfg))
    log = setup_logging("ezreal.failsafe_probe")
    stop = threading.Event()
    install_stop_signals(stop)
    with zenoh.open(_session_conf(args)) as session:
        run_in_session(node, session, args.robot, stop, "wall", log)
    return 0


def _commander(args: argparse.Namespace) -> int:
    import zenoh

    from shared import keys
    from shared.bus import Bus
    from shared.health import HealthCounters
    from shared.messages import Twist
    from shared.runner import install_stop_signals

    stop = threading.Event()
    install_stop_signals(stop)
    with zenoh.open(_session_conf(args)) as session:
        bus = Bus(session, args.robot, HealthCounters(args.role, args.impl))
        pub = bus.publisher("cmd_vel")
        _standby(args)
        token = session.liveliness().declare_token(keys.alive(args.robot, args.role, args.impl))
        _printer()({"ev": "ready", "t": time.monotonic()})
        period = 1.0 / args.rate
        nxt = time.monotonic()
        try:
            while not stop.is_set():
                pub.put(Twist(stamp=time.time(), linear=args.linear, angular=args.angular, source=args.role))
                # A fixed rate that never bursts to catch up (after SIGCONT, a stall, a cut link).
                nxt = max(nxt + period, time.monotonic())
                stop.wait(max(0.0, nxt - time.monotonic()))
        finally:
            token.undeclare()
            bus.close()
    return 0


def _router(args: argparse.Namespace) -> int:
    import zenoh

    from shared.runner import install_stop_signals

    stop = threading.Event()
    install_stop_signals(stop)
    conf = _session_conf(args, "router")
    _standby(args)
    with zenoh.open(conf):
        _printer()({"ev": "ready", "t": time.monotonic()})
        stop.wait()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.base_driver.failsafe_probe", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    d = sub.add_parser("driver", help="run a driver and print its base's transitions")
    d.add_argument("--driver", choices=["sim", "scout"], required=True)
    d.add_argument("--seed", type=int, default=1, help="sim world seed (scenario open)")
    d.add_argument("--cruise-mps", type=float, default=0.98, help="speed reported as 'cruise' (m/s)")
    d.add_argument("--set", action="append", default=[], dest="overrides", metavar="SECTION.KEY=VALUE")
    c = sub.add_parser("commander", help="hold the commander's liveliness token and publish cmd_vel")
    c.add_argument("--linear", type=float, default=1.0)
    c.add_argument("--angular", type=float, default=0.5)
    c.add_argument("--rate", type=float, default=20.0)
    c.add_argument("--role", default="planner")
    c.add_argument("--impl", default="failsafe-bench")
    for p in (d, c):
        p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
        p.add_argument("--robot", default="scout")
    r = sub.add_parser("router", help="a Zenoh router")
    r.add_argument("--listen", action="append", required=True, metavar="ENDPOINT")
    for p in (c, r):
        p.add_argument("--standby", action="store_true", help="wait for a line on stdin before going on the bus")
    args = parser.parse_args(argv)
    return {"driver": _driver, "commander": _commander, "router": _router}[args.what](args)


if __name__ == "__main__":
    sys.exit(main())
