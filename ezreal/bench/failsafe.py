"""`ezreal bench failsafe`: how soon each base driver stops when its commander or its bus fails.

Per driver (the sim driver in wall-clock mode; the Scout driver against its CAN emulator on
python-can's virtual bus) the bench runs a router, the driver and a stand-in commander as separate
processes (services/base_driver/failsafe_probe.py). The commander holds the planner's liveliness
token and publishes cmd_vel at 20 Hz: 1 m/s forward on a gentle circle (0.5 rad/s), so the robot
never leaves its start area however many trials run. Once the base cruises at 1 m/s, one fault:

  kill_commander  kill -9 of the commander          -> its liveliness token vanishes (~10 ms)
  kill_router     kill -9 of the Zenoh router        -> the driver's session loses its link
  stop_commander  SIGSTOP of the commander (a hang)  -> token and TCP stay: only the watchdog sees it
  cut_link        the commander's link cut (veth pair between two network namespaces set down)

and it times, from the fault: the first zero command at the base (the simulated base's sub-step
command; the 0x111 the emulated Scout-Mini accepts) and standstill (the base's own speed at zero),
then repairs the fault (a standby process takes over in milliseconds; SIGCONT; the link up) and
waits for cruise speed again. `cut_link` needs root and `ip netns`; then every fault runs in the
namespaces (router and driver in one, the commander in the other, traffic only on the veth pair the
bench creates and deletes), else on loopback without cut_link.

Figures: p50 and max per driver and fault, the braking time over the model's v0/stop_decel (1.0 =
the base brakes exactly as base_driver.failsafe says), and for kill_commander the goal (zero command
<= 300 ms, standstill <= 600 ms from 1 m/s, at p100) as max/goal ratios.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ezreal.argtypes import positive

FAULTS = {
    "kill_commander": "kill -9 of the commander (it holds the planner's liveliness token)",
    "kill_router": "kill -9 of the Zenoh router",
    "stop_commander": "SIGSTOP of the commander (hung: its token and TCP connection stay)",
    "cut_link": "the commander's network link cut (veth between network namespaces down)",
}
DRIVERS = ("sim", "scout")
GOALS = {"kill_commander": {"zero_ms": 300.0, "still_ms": 600.0}}
PROBE = "services.base_driver.failsafe_probe"


class BenchError(RuntimeError):
    """The rig could not run a trial (a process died, the robot never reached speed)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("failsafe", help="time to zero command and standstill when the commander or bus fails",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=10, help="trials per driver and fault (default %(default)s)")
    p.add_argument("--drivers", default=",".join(DRIVERS), help="comma-separated: sim, scout (default: both)")
    p.add_argument("--faults", default=",".join(FAULTS),
                   help=f"comma-separated: {', '.join(FAULTS)} (default: all)")
    p.add_argument("--speed", type=positive, default=1.0, help="cruise speed before each fault, m/s (default 1.0)")
    p.add_argument("--topology", choices=["auto", "local", "netns"], default="auto",
                   help="auto: network namespaces when cut_link is asked for and possible, else loopback")
    p.add_argument("--log-dir", default=None, help="keep the processes' logs here (default: a temp dir, removed)")
    p.add_argument("--json", action="store_true", help="print one JSON object of named figures")
    p.set_defaults(func=_run)


# --- processes --------------------------------------------------------------------------------

class Proc:
    """A child process whose stdout is JSON lines of stamped events (the probe's), read in a thread."""

    def __init__(self, name: str, argv: list[str], log_dir: Path, standby: bool = False) -> None:
        from ezreal.ops.launch import service_env
        from shared.config import REPO_ROOT

        self.name = name
        self.events: list[dict] = []
        self._cond = threading.Condition()
        self.log_path = log_dir / f"{name}.log"
        err = open(self.log_path, "ab")  # noqa: SIM115 - owned by the child
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE if standby else subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=err, cwd=REPO_ROOT, env=service_env(),
                                     start_new_session=True)
        err.close()
        self._reader = threading.Thread(target=self._read, name=f"read-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                self.events.append(ev)
                self._cond.notify_all()

    def go(self) -> None:
        """Release a --standby process onto the bus."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(b"\n")
        self.proc.stdin.flush()

    def wait(self, kind: str, after: float = -1e18, timeout: float = 10.0) -> dict | None:
        """The first event `kind` stamped at or after `after`, waiting up to `timeout` for it."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for ev in self.events:
                    if ev.get("ev") == kind and ev.get("t", 0.0) >= after:
                        return ev
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    return None
                self._cond.wait(min(left, 0.1))

    def last(self, kinds: tuple[str, ...], before: float) -> dict | None:
        with self._cond:
            hits = [ev for ev in self.events if ev.get("ev") in kinds and ev.get("t", 0.0) < before]
        return hits[-1] if hits else None

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, sig)

    def stop(self, grace_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait(5)
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()

    def tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


# --- where the processes run ------------------------------------------------------------------

class Loopback:
    """Everything in this network namespace on 127.0.0.1."""

    name = "local"

    def __init__(self) -> None:
        from shared.testing import free_port

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"

    def argv(self, side: str, *cmd: str) -> list[str]:
        return list(cmd)

    def set_link(self, up: bool) -> None:
        raise BenchError("cut_link needs the netns topology")

    def close(self) -> None:
        pass


def netns_unavailable() -> str | None:
    """Why the namespace topology cannot run here (None when it can)."""
    from shared.testing import netns_unavailable as probe

    return probe("ezr-fsp")


class Netns:
    """Two namespaces joined by a veth pair created inside them: "robot" (router, driver) and
    "remote" (the commander). Nothing is routed to the host; close() deletes both."""

    name = "netns"

    def __init__(self) -> None:
        self.sweep_stale()
        tag = str(os.getpid())  # (device names stay under 15 characters: ezf<pid>r)
        a, b = random.randint(100, 250), random.randint(0, 63) * 4
        self.ns = {"robot": f"ezr-fsr-{tag}", "remote": f"ezr-fsc-{tag}"}
        self.dev = {"robot": f"ezf{tag}r", "remote": f"ezf{tag}c"}
        self.addr = {"robot": f"10.{a}.{b}.1", "remote": f"10.{a}.{b}.2"}
        self.endpoint = f"tcp/{self.addr['robot']}:7449"
        try:
            for side in ("robot", "remote"):
                self._ip("netns", "add", self.ns[side])
                self._ip("-n", self.ns[side], "link", "set", "lo", "up")
            self._ip("-n", self.ns["robot"], "link", "add", self.dev["robot"], "type", "veth",
                     "peer", "name", self.dev["remote"])
            self._ip("-n", self.ns["robot"], "link", "set", self.dev["remote"], "netns", self.ns["remote"])
            for side in ("robot", "remote"):
                self._ip("-n", self.ns[side], "addr", "add", f"{self.addr[side]}/30", "dev", self.dev[side])
                self._ip("-n", self.ns[side], "link", "set", self.dev[side], "up")
        except BaseException:
            self.close()
            raise

    @staticmethod
    def sweep_stale() -> None:
        """Delete the namespaces of an earlier bench whose process died without cleaning up (kill -9)."""
        r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
        for line in r.stdout.splitlines():
            m = re.fullmatch(r"ezr-fs[rc]-(\d+)", line.split()[0]) if line.split() else None
            if m and int(m[1]) != os.getpid() and not Path(f"/proc/{m[1]}").exists():
                subprocess.run(["ip", "netns", "del", line.split()[0]], capture_output=True)

    @staticmethod
    def _ip(*args: str) -> None:
        r = subprocess.run(["ip", *args], capture_output=True, text=True)
        if r.returncode != 0:
            raise BenchError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    def argv(self, side: str, *cmd: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[side], *cmd]

    def set_link(self, up: bool) -> None:
        """The commander's end of the veth pair down or up: its host dropped off the network."""
        self._ip("-n", self.ns["remote"], "link", "set", self.dev["remote"], "up" if up else "down")

    def close(self) -> None:
        for ns in self.ns.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


# --- one driver under test --------------------------------------------------------------------

class Rig:
    """Router, driver and commander of one driver, with standby replacements for the ones a fault kills."""

    def __init__(self, driver: str, topo: Loopback | Netns, speed: float, log_dir: Path, robot: str = "failsafe"
                 ) -> None:
        self.driver_name = driver
        self.topo = topo
        self.speed = speed
        self.log_dir = log_dir
        self.robot = robot
        self._n = 0
        self.procs: list[Proc] = []
        self.recovered = -1e18

    def _spawn(self, kind: str, side: str, *args: str, standby: bool = False) -> Proc:
        self._n += 1
        argv = self.topo.argv(side, sys.executable, "-m", PROBE, kind, *args, *(["--standby"] if standby else []))
        p = Proc(f"{self.driver_name}-{kind}-{self._n}", argv, self.log_dir, standby=standby)
        self.procs.append(p)
        return p

    def _router(self) -> Proc:
        return self._spawn("router", "robot", "--listen", self.topo.endpoint, standby=True)

    def _commander(self) -> Proc:
        return self._spawn("commander", "remote", "--connect", self.topo.endpoint, "--robot", self.robot,
                           "--linear", str(self.speed), "--angular", "0.5", "--rate", "20", standby=True)

    def _go(self, p: Proc, timeout: float = 30.0) -> None:
        p.go()
        if p.wait("ready", timeout=timeout) is None:
            raise BenchError(f"{p.name} did not come up:\n{p.tail()}")

    def start(self) -> None:
        self.router = self._router()
        self._go(self.router)
        self.driver = self._spawn("driver", "robot", "--driver", self.driver_name, "--connect", self.topo.endpoint,
                                  "--robot", self.robot, "--cruise-mps", str(0.98 * self.speed),
                                  "--set", "sim.node.truth_pixels=false")
        self.commander = self._commander()
        self._go(self.commander)
        self.spare_router = self._router()
        self.spare_commander = self._commander()

    def _cruising(self) -> None:
        if self.driver.wait("cruise", after=self.recovered, timeout=60.0) is None:
            raise BenchError(f"{self.driver_name}: the base never reached {self.speed} m/s "
                             f"(driver alive: {self.driver.alive()}):\n{self.driver.tail()}")

    def trial(self, fault: str) -> dict:
        for _ in range(3):
            self._cruising()
            time.sleep(0.3)  # steady at speed
            t0 = time.monotonic()
            last = self.driver.last(("zero", "drive"), before=t0)
            if last is None or last["ev"] != "drive":  # a hiccup stopped it already: not a trial
                self.recovered = t0
                continue
            self._inject(fault)
            zero = self.driver.wait("zero", after=t0, timeout=3.0)
            still = self.driver.wait("still", after=t0, timeout=3.0)
            self._repair(fault)
            return {"zero_ms": None if zero is None else (zero["t"] - t0) * 1e3,
                    "still_ms": None if still is None else (still["t"] - t0) * 1e3,
                    "v0": None if zero is None else abs(zero["v"])}
        raise BenchError(f"{self.driver_name}/{fault}: the base kept stopping before the fault")

    def _inject(self, fault: str) -> None:
        if fault == "kill_commander":
            self.commander.signal(signal.SIGKILL)
        elif fault == "kill_router":
            self.router.signal(signal.SIGKILL)
        elif fault == "stop_commander":
            self.commander.signal(signal.SIGSTOP)
        elif fault == "cut_link":
            self.topo.set_link(False)
        else:
            raise BenchError(f"unknown fault {fault!r}")

    def _repair(self, fault: str) -> None:
        if fault == "kill_commander":
            self.commander.proc.wait(5)
            self.commander, self.spare_commander = self.spare_commander, None
            self._go(self.commander)
            self.spare_commander = self._commander()
        elif fault == "kill_router":
            self.router.proc.wait(5)
            self.router, self.spare_router = self.spare_router, None
            self._go(self.router)
            self.spare_router = self._router()
        elif fault == "stop_commander":
            self.commander.signal(signal.SIGCONT)
        elif fault == "cut_link":
            self.topo.set_link(True)
        self.recovered = time.monotonic()

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


# --- figures ----------------------------------------------------------------------------------

def _p50_max(xs: list[float]) -> dict[str, float] | None:
    return {"p50": round(statistics.median(xs), 1), "max": round(max(xs), 1)} if xs else None


def summarise(trials: list[dict], fault: str, stop_decel: float) -> dict:
    """p50/max of the zero-command and standstill times, the braking ratio, the goal ratios."""
    ok = [t for t in trials if t["zero_ms"] is not None and t["still_ms"] is not None]
    zero = [t["zero_ms"] for t in ok]
    still = [t["still_ms"] for t in ok]
    braking = [(t["still_ms"] - t["zero_ms"]) / 1e3 / (t["v0"] / stop_decel) for t in ok if t["v0"]]
    out: dict = {"n": len(trials), "missed": len(trials) - len(ok), "zero_ms": _p50_max(zero),
                 "still_ms": _p50_max(still),
                 "v0_mps_min": round(min(t["v0"] for t in ok), 3) if ok else None,
                 "braking_over_model": ({"p50": round(statistics.median(braking), 2), "max": round(max(braking), 2)}
                                        if braking else None)}
    goal = GOALS.get(fault)
    if goal is not None and ok:
        zr, sr = max(zero) / goal["zero_ms"], max(still) / goal["still_ms"]
        out["goal"] = {**goal, "zero_ratio": round(zr, 2), "still_ratio": round(sr, 2),
                       "met": zr <= 1.0 and sr <= 1.0 and not out["missed"]}
    return out


def _parse_list(raw: str, known: tuple[str, ...] | dict, what: str) -> list[str]:
    items = [x.strip() for x in raw.split(",") if x.strip()]
    bad = [x for x in items if x not in known]
    if bad or not items:
        raise SystemExit(f"ezreal bench failsafe: unknown {what} {bad or raw!r}; known: {', '.join(known)}")
    return items


def _run(args: argparse.Namespace) -> int:
    from services.base_driver.config import load_failsafe_config
    from shared.config import load_config

    drivers = _parse_list(args.drivers, DRIVERS, "driver")
    faults = _parse_list(args.faults, FAULTS, "fault")
    if args.trials < 1:
        raise SystemExit("ezreal bench failsafe: --trials must be >= 1")
    fs = load_failsafe_config(load_config())
    skipped: dict[str, str] = {}
    topology = args.topology
    if topology != "local" and ("cut_link" in faults or topology == "netns"):
        why = netns_unavailable()
        if why is not None:
            if topology == "netns":
                raise SystemExit(f"ezreal bench failsafe: --topology netns: {why}")
            topology = "local"
            skipped["cut_link"] = why
        else:
            topology = "netns"
    else:
        topology = "local"
    if topology == "local" and "cut_link" in faults:
        skipped.setdefault("cut_link", "needs the netns topology")
    faults = [f for f in faults if f not in skipped]

    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="ezreal-failsafe-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    raw: dict[str, dict] = {}
    t_start = time.monotonic()
    failed = False
    try:
        for driver in drivers:
            topo = Netns() if topology == "netns" else Loopback()
            rig = Rig(driver, topo, args.speed, log_dir)
            try:
                rig.start()
                results[driver], raw[driver] = {}, {}
                for fault in faults:
                    trials = [rig.trial(fault) for _ in range(args.trials)]
                    raw[driver][fault] = trials
                    results[driver][fault] = summarise(trials, fault, fs.stop_decel_mps2)
                    if not args.json:
                        print(f"  {driver:<6} {fault:<15} done", file=sys.stderr, flush=True)
            finally:
                rig.close()
                topo.close()
    except BenchError as exc:
        failed = True
        print(f"ezreal bench failsafe: {exc}\n(logs in {log_dir})", file=sys.stderr)
    finally:
        if not args.log_dir and not failed:
            shutil.rmtree(log_dir, ignore_errors=True)
    figures = {
        "trials": args.trials, "speed_mps": args.speed, "topology": topology,
        "cmd_timeout_ms": fs.cmd_timeout_s * 1e3, "stop_decel_mps2": fs.stop_decel_mps2,
        "model_braking_ms": round(args.speed / fs.stop_decel_mps2 * 1e3, 1),
        "faults": {f: FAULTS[f] for f in faults}, "skipped": skipped, "results": results,
        "goals_met": all(r[f]["goal"]["met"] for r in results.values() for f in r if "goal" in r[f]),
        "wall_s": round(time.monotonic() - t_start, 1), "raw": raw,
    }
    if args.json:
        print(json.dumps(figures))
    else:
        _print(figures)
    return 1 if failed else 0


def _fmt(d: dict | None) -> str:
    return "-" if d is None else f"{d['p50']:.0f} / {d['max']:.0f}"


def _print(f: dict) -> None:
    print(f"fail-safe stops from {f['speed_mps']} m/s, {f['trials']} trials each ({f['topology']} topology); "
          f"watchdog {f['cmd_timeout_ms']:.0f} ms, stop deceleration {f['stop_decel_mps2']} m/s^2 "
          f"(braking {f['model_braking_ms']:.0f} ms by the model)")
    print(f"{'driver':<7}{'fault':<16}{'zero cmd ms p50/max':>21}{'standstill ms p50/max':>23}"
          f"{'braking/model':>15}  goal")
    for driver, faults in f["results"].items():
        for fault, r in faults.items():
            b = r["braking_over_model"]
            goal = ""
            if "goal" in r:
                g = r["goal"]
                goal = (f"{'met' if g['met'] else 'MISSED'}: max {g['zero_ratio']:.2f} x {g['zero_ms']:.0f} ms, "
                        f"{g['still_ratio']:.2f} x {g['still_ms']:.0f} ms")
            missed = f" ({r['missed']} without a stop)" if r["missed"] else ""
            ratio = "-" if b is None else f"{b['p50']:.2f}"
            print(f"{driver:<7}{fault:<16}{_fmt(r['zero_ms']):>21}{_fmt(r['still_ms']):>23}"
                  f"{ratio:>15}  {goal}{missed}")
    for fault, why in f["skipped"].items():
        print(f"skipped {fault}: {why}")
    print(f"({f['wall_s']:.0f} s)")
