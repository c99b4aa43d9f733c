"""The simulated driver as a real process on a real Zenoh graph: cmd_vel in, odom out."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from services.base_driver.sim import CLASS_NAMES, TARGET_KINDS
from shared import messages as m
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for

REPO = Path(__file__).resolve().parent.parent
ROBOT = "simtest"


def start_driver(graph, tmp_path: Path, *extra: str, sets: str = "") -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ezreal.cli", "run", "base_driver", "--driver", "sim", "--seed", "1",
           "--scenario", "open", "--target", "statue", "--robot", ROBOT, "--profile", "test",
           "--connect", graph.endpoint, *extra]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), LP_NUM_THREADS="1",
               EZREAL_SET=";".join(x for x in ("sim.node.truth_pixels=false", sets) if x))
    log = open(tmp_path / "driver.log", "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)


def stop_driver(proc: subprocess.Popen, tmp_path: Path) -> str:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return (tmp_path / "driver.log").read_text()


class Recorder:
    """Collects every message of some streams, from the subscriber threads."""

    def __init__(self, bus: Bus, streams: list[str]) -> None:
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {s: [] for s in streams}
        for s in streams:
            bus.subscribe(s, depth=4, on_message=lambda msg, s=s: self._add(s, msg))

    def _add(self, stream: str, msg) -> None:
        with self.lock:
            self.msgs[stream].append(msg)

    def get(self, stream: str) -> list:
        with self.lock:
            return list(self.msgs[stream])


def xy(odom: m.Odometry) -> tuple[float, float]:
    return odom.pose.position[0], odom.pose.position[1]


@pytest.mark.timeout(90)
def test_wall_clock_driver_integrates_cmd_vel_and_times_out(graph, tmp_path):
    bus = Bus(graph.session(), ROBOT, HealthCounters("test", "x"))
    rec = Recorder(bus, ["odom", "camera/info", "clock", "episode/events", "base/status", "camera/rgb"])
    cmd = bus.publisher("cmd_vel")
    proc = start_driver(graph, tmp_path)
    log = ""
    try:
        assert wait_for(lambda: len(rec.get("odom")) >= 3, timeout=45), "no odom from the driver"
        start = rec.get("odom")[-1]
        x0, y0 = xy(start)
        yaw0 = start.pose.to_se3().yaw
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:                       # 0.5 m/s at 20 Hz for 3 s
            cmd.put(m.Twist(linear=0.5, angular=0.0, stamp=time.time(), source="test"))
            time.sleep(0.05)
        moving = rec.get("odom")[-1]
        x1, y1 = xy(moving)
        d = math.hypot(x1 - x0, y1 - y0)
        assert 0.9 < d < 1.7, f"moved {d:.2f} m for 0.5 m/s x 3 s"          # v t minus the 0.5 s ramp
        assert abs(math.remainder(math.atan2(y1 - y0, x1 - x0) - yaw0, 2 * math.pi)) < 0.05  # straight ahead
        assert moving.linear == pytest.approx(0.5, abs=0.05) and moving.frame_id == "odom"
        # no cmd_vel: the 500 ms watchdog stops the robot
        assert wait_for(lambda: rec.get("odom")[-1].linear == 0.0, timeout=3.0), "robot did not stop"
        stopped = xy(rec.get("odom")[-1])
        time.sleep(1.0)
        assert math.hypot(*(a - b for a, b in zip(xy(rec.get("odom")[-1]), stopped, strict=True))) < 1e-6
        assert math.hypot(stopped[0] - x1, stopped[1] - y1) < 0.6          # coasting < 0.5 s + decel
        # the other streams
        info = rec.get("camera/info")[0]
        assert (info.width, info.height) == (640, 480) and info.K[0] == pytest.approx(415.69, abs=0.05)
        steps = [c.step for c in rec.get("clock")]
        assert steps == sorted(steps) and not rec.get("clock")[-1].lockstep
        ev = rec.get("episode/events")[-1]
        assert ev.target_distance > 50 and ev.scenario == "open" and ev.seed == 1
        assert rec.get("base/status")[0].driver == "sim"
        img = rec.get("camera/rgb")[-1]
        assert (img.width, img.height) == (640, 480)
    finally:
        log = stop_driver(proc, tmp_path)
        bus.close()
    assert proc.returncode == 0, log


@pytest.mark.timeout(90)
def test_lockstep_advances_one_frame_per_cmd_vel(graph, tmp_path):
    bus = Bus(graph.session(), ROBOT, HealthCounters("test", "x"))
    rec = Recorder(bus, ["odom", "clock", "episode/events", "goal", "camera/segmentation"])
    cmd = bus.publisher("cmd_vel")
    proc = start_driver(graph, tmp_path, "--lockstep", "--max-sim-time", "0.6", "--goal-prompt", "auto",
                        "--publish-segmentation")
    log = ""
    try:
        assert wait_for(lambda: rec.get("odom"), timeout=45), "no odom from the driver"
        assert rec.get("odom")[0].seq == 0
        positions = [xy(rec.get("odom")[0])]
        for k in range(6):
            if k == 2:  # a stale command (an old frame's) must not advance the world
                cmd.put(m.Twist(linear=1.0, seq=k - 1))
                time.sleep(0.3)
                assert max(o.seq for o in rec.get("odom")) == k
            cmd.put(m.Twist(linear=1.0, angular=0.0, seq=k))
            assert wait_for(lambda k=k: max(o.seq for o in rec.get("odom")) >= k + 1, timeout=10)
            time.sleep(0.15)  # nothing more may come without the next command
            seqs = [o.seq for o in rec.get("odom")]
            assert max(seqs) == k + 1, seqs
            positions.append(xy([o for o in rec.get("odom") if o.seq == k + 1][-1]))
        odom = {o.seq: o for o in rec.get("odom")}
        assert odom[3].stamp == pytest.approx(0.3)                          # stamps are sim time
        clocks = {c.step: c.stamp for c in rec.get("clock")}
        assert clocks[6] == pytest.approx(0.6) and rec.get("clock")[-1].lockstep
        # 0.1 s per command under the 1 m/s^2 ramp: 0.005, 0.02, 0.045 ... m from the start
        d = math.hypot(positions[-1][0] - positions[0][0], positions[-1][1] - positions[0][1])
        assert d == pytest.approx(0.5 * 1.0 * 0.6 ** 2, abs=1e-3)
        assert wait_for(lambda: any(e.kind == "end" for e in rec.get("episode/events")), timeout=5)
        assert rec.get("episode/events")[0].kind == "start"
        goal = rec.get("goal")[0]
        assert goal.target_kind == "statue" and goal.prompt in TARGET_KINDS["statue"].prompts
        seg = rec.get("camera/segmentation")[-1]
        assert seg.classes == CLASS_NAMES and seg.labels.shape == (480, 640)
        assert (seg.labels == TARGET_KINDS["statue"].label).any()
        proc.wait(15)                                                       # exits at the end
    finally:
        log = stop_driver(proc, tmp_path)
        bus.close()
    assert proc.returncode == 0, log


@pytest.mark.timeout(90)
def test_lockstep_without_commands_republishes_then_times_out(graph, tmp_path):
    bus = Bus(graph.session(), ROBOT, HealthCounters("test", "x"))
    rec = Recorder(bus, ["odom"])
    proc = start_driver(graph, tmp_path, "--lockstep",
                        sets="sim.node.lockstep_timeout_s=1.5;sim.node.lockstep_republish_s=0.3")
    log = ""
    try:
        assert wait_for(lambda: rec.get("odom"), timeout=45), "no odom from the driver"
        t0 = time.monotonic()
        # frame 0 is re-sent while the driver waits for its command ...
        assert wait_for(lambda: sum(o.seq == 0 for o in rec.get("odom")) >= 3, timeout=5)
        assert max(o.seq for o in rec.get("odom")) == 0
        # ... until the lockstep timeout applies zero velocity and moves on
        assert wait_for(lambda: max(o.seq for o in rec.get("odom")) >= 1, timeout=5)
        assert time.monotonic() - t0 > 0.8
        first = {o.seq: o for o in rec.get("odom")}
        assert xy(first[1]) == xy(first[0]) and first[1].linear == 0.0
    finally:
        log = stop_driver(proc, tmp_path)
        bus.close()
    assert proc.returncode == 0, log
    assert "applying zero velocity" in log


# --- the fail-safe contract (base_driver.failsafe), wall-clock mode ------------------------------

def driver_health(session) -> dict:
    from shared import keys
    from shared.codec import decode

    for reply in session.get(keys.health(ROBOT, "base_driver", "sim"), timeout=2.0):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), m.Health).extra
    return {}


def cruise(rec: Recorder, pub, speed: float = 1.0, source: str = "", hold_s: float = 0.3) -> None:
    """Publish `speed` at 20 Hz until odom shows it, then hold_s more."""
    end = None
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        pub.put(m.Twist(linear=speed, angular=0.0, stamp=time.time(), source=source))
        time.sleep(0.05)
        odom = rec.get("odom")
        if end is None and odom and odom[-1].linear >= 0.99 * speed:
            end = time.monotonic() + hold_s
        if end is not None and time.monotonic() >= end:
            return
    raise AssertionError(f"never reached {speed} m/s: {rec.get('odom')[-1:]}")


def coasted(rec: Recorder, t_event: float, settle_s: float = 0.4) -> float:
    """Distance from the last pose received before t_event to where the robot came to rest."""
    assert wait_for(lambda: rec.get("odom")[-1].linear == 0.0, timeout=5.0), "robot did not stop"
    time.sleep(settle_s)
    with rec.lock:
        before = [o for t, o in rec.stamped if t <= t_event][-1]
    rest = rec.get("odom")[-1]
    assert rest.linear == 0.0
    return math.hypot(*(a - b for a, b in zip(xy(rest), xy(before), strict=True)))


class StampedRecorder(Recorder):
    """A Recorder that also keeps (arrival time, odom) pairs."""

    def __init__(self, bus: Bus, streams: list[str]) -> None:
        self.stamped: list[tuple[float, m.Odometry]] = []
        super().__init__(bus, streams)

    def _add(self, stream: str, msg) -> None:
        with self.lock:
            self.msgs[stream].append(msg)
            if stream == "odom":
                self.stamped.append((time.monotonic(), msg))


@pytest.mark.timeout(120)
def test_wall_clock_fail_safe_commander_loss_estop_and_watchdog(graph, tmp_path):
    """From 1 m/s: the planner's liveliness token vanishing stops the base at once (0.2 m of braking
    at 2.5 m/s^2; the old driver drove on for its 0.5 s timeout and ramped down at 1 m/s^2: ~1 m),
    an e-stop too (the old sim driver ignored base/estop), and the watchdog after 250 ms, not 500."""
    from shared import keys

    bus = Bus(graph.session(), ROBOT, HealthCounters("test", "x"))
    rec = StampedRecorder(bus, ["odom", "base/status"])
    pub = bus.publisher("cmd_vel")
    estop = bus.publisher("base/estop")
    proc = start_driver(graph, tmp_path)
    log = ""
    try:
        assert wait_for(lambda: len(rec.get("odom")) >= 3, timeout=45), "no odom from the driver"
        # 1. the commander: a planner session holding the planner's token
        planner = graph.session()
        token = planner.liveliness().declare_token(keys.alive(ROBOT, "planner", "test"))
        pbus = Bus(planner, ROBOT, HealthCounters("planner", "test"))
        ppub = pbus.publisher("cmd_vel")
        assert wait_for(ppub.has_subscribers, timeout=10)
        cruise(rec, ppub, source="planner")
        t_kill = time.monotonic()
        token.undeclare()
        planner.close()  # the planner is gone: its token and its session
        d_kill = coasted(rec, t_kill)
        assert d_kill < 0.4, f"coasted {d_kill:.2f} m after the commander's token vanished"
        # 2. base/estop while the commander keeps publishing (an operator: no planner source)
        cruise(rec, pub)
        t_estop = time.monotonic()
        estop.put(m.EmergencyStop(engage=True, reason="test"))
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            pub.put(m.Twist(linear=1.0, stamp=time.time()))
            time.sleep(0.05)
        d_estop = coasted(rec, t_estop, settle_s=0.0)
        assert d_estop < 0.4, f"coasted {d_estop:.2f} m after base/estop"
        assert wait_for(lambda: rec.get("base/status")[-1].estop, timeout=3.0)
        estop.put(m.EmergencyStop(engage=False, reason="test"))
        time.sleep(0.3)
        # 3. the watchdog: the publisher just stops
        cruise(rec, pub)
        t_last = time.monotonic()
        d_wd = coasted(rec, t_last)
        assert d_wd < 0.75, f"coasted {d_wd:.2f} m after the last cmd_vel (250 ms + braking is ~0.45 m)"
        stops = driver_health(bus.session).get("failsafe_stops", {})
        assert stops.get("commander_lost") == 1 and stops.get("estop") == 1 and stops.get("cmd_timeout") == 1, stops
    finally:
        log = stop_driver(proc, tmp_path)
        bus.close()
    assert proc.returncode == 0, log
    assert "commander ezreal/simtest/alive/planner/test gone" in log


@pytest.mark.timeout(120)
def test_wall_clock_fail_safe_router_loss(tmp_path):
    """kill -9 of the router: the driver's session loses its link and the base stops at once (the
    bus_lost stop, not the watchdog), and drives again only on a command sent after the link is back."""
    import signal

    import zenoh

    from services.base_driver.failsafe_probe import FAST_RECONNECT
    from shared.bus import zenoh_config
    from shared.testing import free_port

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"

    def router() -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-m", "services.base_driver.failsafe_probe", "router", "--listen",
                              endpoint], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert p.stdout is not None and '"ready"' in p.stdout.readline()
        return p

    class Remote:  # what start_driver needs of a graph
        pass

    remote = Remote()
    remote.endpoint = endpoint
    r1 = router()
    r2 = None
    session = None
    proc = None
    log = ""
    try:
        session = zenoh.open(zenoh_config("test", connect=[endpoint], settings={"connect/retry": FAST_RECONNECT}))
        bus = Bus(session, ROBOT, HealthCounters("test", "x"))
        rec = StampedRecorder(bus, ["odom"])
        pub = bus.publisher("cmd_vel")
        proc = start_driver(remote, tmp_path)
        assert wait_for(lambda: len(rec.get("odom")) >= 3, timeout=45), "no odom from the driver"
        cruise(rec, pub)
        with rec.lock:
            before = rec.stamped[-1][1]
        r1.send_signal(signal.SIGKILL)
        r1.wait(5)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:  # the commander keeps publishing into the void
            pub.put(m.Twist(linear=1.0, stamp=time.time()))
            time.sleep(0.05)
        r2 = router()
        n = len(rec.get("odom"))
        assert wait_for(lambda: len(rec.get("odom")) > n + 5, timeout=20), "the driver did not reconnect"
        rest = rec.get("odom")[-1]
        assert rest.linear == 0.0  # nothing held across the loss: no stale command drives it again
        d = math.hypot(*(a - b for a, b in zip(xy(rest), xy(before), strict=True)))
        assert d < 0.45, f"coasted {d:.2f} m after the router died"
        stops = driver_health(session).get("failsafe_stops", {})
        assert stops == {"bus_lost": 1}, stops
        cruise(rec, pub)  # a fresh command after the link is back drives
    finally:
        if proc is not None:
            log = stop_driver(proc, tmp_path)
        if session is not None:
            session.close()
        for r in (r1, r2):
            if r is not None and r.poll() is None:
                r.kill()
                r.wait(5)
    assert proc is not None and proc.returncode == 0, log
    assert "bus lost" in log
