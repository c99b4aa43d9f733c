"""A sim episode across a network link: perception on the "workstation", everything else on the "robot".

Two network namespaces joined by a veth pair (tests/netns.py). The robot namespace runs the real
router (`ezreal router --profile router-remote`, mutual TLS + ACL), `ezreal run base_driver --driver
sim` (wall clock, seed 1, open scenario, goal from the seed), memory and planner, all as TLS clients
on loopback. The workstation runs `ezreal run perception --encoder compact` as a TLS client of the
robot's router over the veth link, on the JPEG copy of the camera and without depth
(`perception.node.rgb_stream=camera/rgb_jpeg`, `perception.node.use_depth=false`).

Measured and printed: perception latency (the image's stamp on the robot -> its perception/target
received back on the robot) and the link's bandwidth (veth byte counters in the robot namespace).
Checked, in order:
1. link up: the planner pursues and the robot closes in on the target (ground-truth distance);
   meanwhile peers in the workstation namespace holding the `perception` certificate and an unknown
   certificate publish cmd_vel: none of it is delivered on the robot and the router logs the refusals;
2. link cut: the robot's own loop keeps running (no odom gap over ROBOT_STALL_MAX_S: the router
   must not wait on the dead link, see docs/deployment.md), the planner leaves PURSUE for MAINTAIN
   (memory's heading) within ~2 s and drives on, then reports "perception lost", commands zero
   velocity and the robot stands still while the cut lasts;
3. link restored: targets flow again, the planner returns to PURSUE and the robot moves again.

The observer on the robot is this file run as a script (`python tests/test_deploy_episode_netns.py
record ...`): a client with the `tools` certificate that prints one JSON line per message of the
streams it watches, as they arrive, so the test follows the episode live. `... intrude ...`
publishes real cmd_vel Twists (a hard spin) as a given identity.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

if __name__ == "__main__":  # script mode, run by the test inside a namespace
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest

STEADY_S = 10.0        # link up, robot pursuing: bandwidth and latency window, intruders active
CUT_S = 9.0            # link down: longer than planner.outage.hold_after_s (2 s) + a few seconds
MAINTAIN_WITHIN_S = 2.0
LOST_WITHIN_S = (1.5, 4.5)  # the outage policy holds 2 s after the last fresh target (was 5 s: 4.0-7.5)
STILL_M = 0.02         # "stands still": odom moves less than this (and < STILL_RAD) once stopped
STILL_RAD = 0.01
# The robot's own loop (base driver -> router -> planner, all local) must not wait on the dead link:
# the longest gap between two odom messages received on the robot, the cut included.
ROBOT_STALL_MAX_S = 0.6
SEED, SCENARIO = 1, "open"
# No --goal-prompt: under router-remote only `tools` may publish the goal (the ACL drops the
# simulator's); the recorder publishes the one `--goal-prompt auto` would, as the operator.
EPISODE = ("--driver", "sim", "--seed", str(SEED), "--scenario", SCENARIO)
REMOTE_PERCEPTION = ("--encoder", "compact", "--set", "perception.node.rgb_stream=camera/rgb_jpeg",
                     "--set", "perception.node.use_depth=false")
WATCHED = ("episode/events", "odom", "perception/target", "planner/state", "cmd_vel", "memory/heading")
INTRUDERS = ("perception", "intruder")  # authenticated but not authorised; our CA, a CN the ACL lacks


# --- script mode: programs run inside a namespace --------------------------------------------------

def _open(args: argparse.Namespace):
    import zenoh

    from ezreal.ops import tls
    from shared.bus import zenoh_config

    zenoh.init_log_from_env_or("error")
    return zenoh.open(zenoh_config(args.profile, connect=[args.connect],
                                   settings=tls.tls_settings(args.tls_dir, args.identity)))


def _emit(lock: threading.Lock, **rec: object) -> None:
    line = json.dumps(rec)
    with lock:
        print(line, flush=True)


def operator_goal(seed: int, scenario: str):
    """The goal `--goal-prompt auto` would pick for this world (the same seeded choice)."""
    import random

    from services.base_driver.sim import TARGET_KINDS, SimConfig, generate_world
    from shared import messages as m
    from shared.config import load_config, section

    kind = generate_world(seed, scenario, None, section(load_config(), "sim", SimConfig)).target_kind
    prompt = random.Random(f"ezreal-goal/{seed}").choice(TARGET_KINDS[kind].prompts)
    return m.Goal(prompt=prompt, episode_id=f"seed{seed}-{scenario}", target_kind=kind)


def cmd_record(args: argparse.Namespace) -> None:
    """One JSON line per message received, with the receive time (Unix, the machine's clock); and,
    as the operator (identity `tools`, the only one the ACL lets publish a goal), the goal every
    second."""
    from shared.bus import Bus
    from shared.health import HealthCounters

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    lock = threading.Lock()

    def on(stream: str):
        def handler(msg) -> None:
            t = time.time()
            if stream == "episode/events":
                p = msg.robot_pose.position
                rec = dict(x=p[0], y=p[1], d=msg.target_distance, px=msg.target_visible_px, kind=msg.kind)
            elif stream == "odom":
                p = msg.pose.position
                rec = dict(x=p[0], y=p[1], yaw=msg.pose.to_se3().yaw, v=msg.linear, w=msg.angular)
            elif stream == "perception/target":
                rec = dict(stamp=msg.stamp, vis=msg.visibility, lat=msg.latency_ms, dep=msg.depth_at_anchor)
            elif stream == "planner/state":
                rec = dict(state=msg.state, reason=msg.reason)
            elif stream == "cmd_vel":
                rec = dict(v=msg.linear, w=msg.angular, src=msg.source)
            else:  # memory/heading
                rec = dict(src=msg.source, b=msg.bearing_world)
            _emit(lock, s=stream, t=t, seq=getattr(msg, "seq", None), **rec)
        return handler

    with _open(args) as session:
        bus = Bus(session, args.robot, HealthCounters("test", "recorder"))
        for stream in WATCHED:
            bus.subscribe(stream, depth=1, on_message=on(stream))
        goal = operator_goal(args.seed, args.scenario)
        goal_pub = bus.publisher("goal")
        time.sleep(0.3)  # let the declarations reach the router
        Path(args.ready_file).write_text("ready")
        _emit(lock, s="goal", t=time.time(), prompt=goal.prompt, kind=goal.target_kind)
        end = time.monotonic() + args.duration
        while not stop.is_set() and time.monotonic() < end:
            goal_pub.put(goal.model_copy(update={"stamp": time.time()}))
            stop.wait(1.0)
        bus.close()
    _emit(lock, s="done", t=time.time(), decode_errors=bus.health.decode_errors)


def cmd_intrude(args: argparse.Namespace) -> None:
    """Publish a hard spin on cmd_vel (a valid Twist: if it were delivered, the robot would turn)."""
    from shared import messages as m
    from shared.bus import Bus
    from shared.health import HealthCounters

    lock = threading.Lock()
    with _open(args) as session:
        bus = Bus(session, args.robot, HealthCounters("test", "intruder"))
        pub = bus.publisher("cmd_vel")
        t0, sent = time.time(), 0
        while time.time() - t0 < args.duration:
            pub.put(m.Twist(stamp=time.time(), frame_id="base_link", linear=0.0, angular=2.5,
                            source=f"intruder:{args.identity}"))
            sent += 1
            time.sleep(1.0 / args.rate)
        time.sleep(0.3)
        bus.close()
    _emit(lock, event="intrude_done", identity=args.identity, sent=sent, t0=t0, t1=time.time())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="helpers of tests/test_deploy_episode_netns.py")
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name in ("record", "intrude"):
        p = sub.add_parser(name)
        p.add_argument("--connect", required=True)
        p.add_argument("--tls-dir", required=True)
        p.add_argument("--identity", required=True)
        p.add_argument("--profile", required=True)
        p.add_argument("--robot", default="scout")
        p.add_argument("--duration", type=float, default=150.0)
    sub.choices["record"].add_argument("--ready-file", required=True)
    sub.choices["record"].add_argument("--seed", type=int, required=True)
    sub.choices["record"].add_argument("--scenario", required=True)
    sub.choices["intrude"].add_argument("--rate", type=float, default=20.0)
    args = parser.parse_args(argv)
    {"record": cmd_record, "intrude": cmd_intrude}[args.cmd](args)


if __name__ == "__main__":
    main()
    sys.exit(0)


# --- the test -------------------------------------------------------------------------------------

import netns  # noqa: E402  (tests/ is on sys.path under pytest)

REASON = netns.unavailable_reason()


class Recording:
    """The recorder's stdout, read incrementally while it grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self.recs: list[dict] = []

    def poll(self) -> Recording:
        if self.path.exists():
            with open(self.path, "rb") as f:
                f.seek(self._pos)
                data = f.read()
            end = data.rfind(b"\n") + 1
            self._pos += end
            self.recs += [json.loads(line) for line in data[:end].splitlines() if line.startswith(b"{")]
        return self

    def of(self, stream: str, t0: float = -math.inf, t1: float = math.inf) -> list[dict]:
        return [r for r in self.recs if r.get("s") == stream and t0 <= r["t"] < t1]

    def state(self) -> str | None:
        st = self.of("planner/state")
        return st[-1]["state"] if st else None


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def travelled(odom: list[dict]) -> float:
    return sum(math.hypot(b["x"] - a["x"], b["y"] - a["y"]) for a, b in itertools.pairwise(odom))


def first(recs: list[dict], pred) -> dict | None:
    return next((r for r in recs if pred(r)), None)


@pytest.mark.skipif(REASON is not None, reason=f"two-namespace harness unavailable: {REASON}")
@pytest.mark.timeout(170)
def test_episode_across_the_link(tmp_path, capsys):
    t_test = time.monotonic()
    with netns.two_hosts(tmp_path) as hosts:
        procs = {"router": hosts.start_router()}
        ready = tmp_path / "recorder.ready"
        common = ("--tls-dir", str(hosts.cert_dir))
        procs["recorder"] = hosts.robot.python(__file__, "record", "--connect", hosts.local_endpoint, *common,
                                               "--identity", "tools", "--profile", "robot-remote",
                                               "--ready-file", str(ready), "--seed", str(SEED),
                                               "--scenario", SCENARIO, name="recorder")
        netns.wait_for(lambda: ready.exists() or procs["recorder"].poll() is not None, 20, "the recorder")
        rec = Recording(hosts.robot.logs / "recorder.out")

        def check_alive() -> None:
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
            assert not dead, f"exited: {dead}\n" + "\n".join(f"--- {n}\n{hosts.log(n)[-2500:]}" for n in dead)

        def wait(cond, timeout: float, what: str) -> None:
            deadline = time.monotonic() + timeout
            while not cond(rec.poll()):
                check_alive()
                if time.monotonic() > deadline:
                    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}; planner state "
                                         f"{rec.state()}, {len(rec.of('perception/target'))} targets so far\n"
                                         f"--- perception\n{hosts.log('perception')[-2500:]}")
                time.sleep(0.1)

        def sleep(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                check_alive()
                time.sleep(min(0.2, max(0.0, end - time.monotonic())))
            rec.poll()

        procs["perception"] = hosts.ezreal("workstation", "run", "perception", *REMOTE_PERCEPTION, name="perception")
        procs["memory"] = hosts.ezreal("robot", "run", "memory", "--state-dir", str(tmp_path / "memory"), name="memory")
        procs["planner"] = hosts.ezreal("robot", "run", "planner", name="planner")
        procs["base_driver"] = hosts.ezreal("robot", "run", "base_driver", *EPISODE, name="base_driver")

        # --- link up: wait until the loop runs, then measure while the robot pursues -------------------
        wait(lambda r: r.state() == "PURSUE" and len(r.of("perception/target")) >= 10, 60,
             "the planner to pursue on remote targets")
        t_loop, t_loop_mono = time.time(), time.monotonic()
        s0, t_a0 = hosts.robot.stats(), time.time()
        intruders = [hosts.workstation.python(__file__, "intrude", "--connect", hosts.router_endpoint, *common,
                                              "--identity", ident, "--profile", "workstation", "--duration", "5",
                                              name=f"intrude-{ident}") for ident in INTRUDERS]
        sleep(STEADY_S)
        s1, t_a1 = hosts.robot.stats(), time.time()
        codes = {ident: p.wait(15) for ident, p in zip(INTRUDERS, intruders, strict=True)}

        # --- link cut -----------------------------------------------------------------------------------
        wait(lambda r: r.state() == "PURSUE", 10, "PURSUE before the cut")
        t_cut = time.time()
        hosts.set_link(False)
        sleep(CUT_S)
        t_up = time.time()
        hosts.set_link(True)

        # --- link restored ------------------------------------------------------------------------------
        def resumed(r: Recording) -> bool:
            back = first(r.of("planner/state", t_up), lambda s: s["state"] == "PURSUE")
            return back is not None and travelled(r.of("odom", back["t"])) > 0.5

        wait(resumed, 20, "PURSUE and motion after the link came back")
        sleep(1.0)
        t_end = time.time()
        router_log = hosts.log("router")
        intruder_logs = {ident: hosts.log(f"intrude-{ident}") for ident in INTRUDERS}

    # --- figures ------------------------------------------------------------------------------------------
    window = (t_a0, t_a1)
    targets = rec.of("perception/target", *window)
    lat = [(r["t"] - r["stamp"]) * 1e3 for r in targets]
    compute = [r["lat"] for r in targets]
    events = rec.of("episode/events", *window)
    frames = rec.of("odom", *window)
    dt = t_a1 - t_a0
    tx, rx = s1["tx_bytes"] - s0["tx_bytes"], s1["rx_bytes"] - s0["rx_bytes"]
    states = rec.of("planner/state", *window)
    pursue_share = sum(s["state"] == "PURSUE" for s in states) / max(1, len(states))
    d0, d1 = (events[0]["d"], events[-1]["d"]) if events else (float("nan"), float("nan"))

    after_cut = rec.of("planner/state", t_cut)
    left = first(after_cut, lambda s: s["state"] != "PURSUE")
    lost = first(after_cut, lambda s: s["reason"].startswith("perception lost"))
    last_target = max((r["t"] for r in rec.of("perception/target", t_loop, t_up)), default=float("nan"))
    stopped_cmds = rec.of("cmd_vel", lost["t"] + 0.25, t_up) if lost else []
    moving_cmds = [c for c in stopped_cmds if c["v"] != 0.0 or c["w"] != 0.0]
    still = rec.of("odom", lost["t"] + 1.0, t_up) if lost else []
    still_m = max((math.hypot(o["x"] - still[0]["x"], o["y"] - still[0]["y"]) for o in still), default=float("nan"))
    still_rad = max((abs(math.remainder(o["yaw"] - still[0]["yaw"], math.tau)) for o in still), default=float("nan"))
    maintain_m = travelled(rec.of("odom", left["t"], lost["t"])) if left and lost else float("nan")
    target_back = first(rec.of("perception/target", t_up), lambda r: True)
    pursue_back = first(rec.of("planner/state", t_up), lambda s: s["state"] == "PURSUE")
    moving_back = first(rec.of("odom", t_up), lambda o: abs(o["v"]) > 0.05)
    lost_after = [s for s in rec.of("planner/state", pursue_back["t"] + 0.5 if pursue_back else math.inf)
                  if s["reason"].startswith("perception lost")]
    ev_end = rec.of("episode/events", t_up)
    foreign = [c for c in rec.of("cmd_vel") if c["src"] != "planner"]
    odom_all = rec.of("odom", t_loop, t_end)
    stall = max(((b["t"] - a["t"], a["t"]) for a, b in itertools.pairwise(odom_all)), default=(0.0, 0.0))
    planner_cmds = rec.of("cmd_vel", *window)

    def ago(r: dict | None, t0: float) -> str:
        return f"{r['t'] - t0:.2f} s" if r else "never"

    rows = [
        f"episode: sim seed 1 open, wall clock; perception (compact) in the workstation namespace over mTLS "
        f"on camera/rgb_jpeg, no depth; pursuing {t_loop_mono - t_test:.1f} s after the test began",
        f"link up, {dt:.1f} s window: {len(targets)} targets ({len(targets) / dt:.1f}/s) for "
        f"{len(frames)} camera frames ({len(frames) / dt:.1f}/s)",
        f"perception latency (image stamp on the robot -> perception/target received on the robot): "
        f"p50 {pct(lat, 0.5):.0f} ms, p95 {pct(lat, 0.95):.0f} ms, max {max(lat, default=float('nan')):.0f} ms; "
        f"of which perception compute p50 {pct(compute, 0.5):.0f} ms",
        f"link bandwidth: robot -> workstation {tx / dt / 1e3:.0f} kB/s = {tx * 8 / dt / 1e6:.2f} Mbit/s "
        f"({tx / max(1, len(targets)) / 1e3:.0f} kB per target), workstation -> robot {rx / dt / 1e3:.0f} kB/s "
        f"= {rx * 8 / dt / 1e6:.2f} Mbit/s",
        f"pursuit: distance to target {d0:.1f} -> {d1:.1f} m, PURSUE in {pursue_share:.0%} of "
        f"{len(states)} planner states, {len(planner_cmds)} planner commands",
        f"intruders ({', '.join(INTRUDERS)}) exit codes {codes}; cmd_vel delivered on the robot from anyone but "
        f"the planner: {len(foreign)}",
        f"link cut for {CUT_S:.0f} s: last target {last_target - t_cut:+.2f} s, left PURSUE after {ago(left, t_cut)} "
        f"({left['state'] if left else '-'}: {left['reason'] if left else '-'}), "
        f"'perception lost' after {ago(lost, t_cut)}; {maintain_m:.2f} m driven in MAINTAIN",
        f"stopped: {len(stopped_cmds)} planner commands after the stop, {len(moving_cmds)} non-zero; odom moved "
        f"{still_m * 100:.1f} cm / {math.degrees(still_rad):.2f} deg over {len(still)} frames",
        f"link restored: first target after {ago(target_back, t_up)}, PURSUE after {ago(pursue_back, t_up)}, "
        f"moving after {ago(moving_back, t_up)}; distance {ev_end[0]['d'] if ev_end else float('nan'):.1f} -> "
        f"{ev_end[-1]['d'] if ev_end else float('nan'):.1f} m by the end ({t_end - t_up:.1f} s later)",
        f"robot-local loop: longest gap between two odom messages on the robot {stall[0]:.2f} s "
        f"(at {stall[1] - t_cut:+.2f} s from the cut)",
        f"whole test {time.monotonic() - t_test:.0f} s",
    ]
    with capsys.disabled():
        print("\n--- episode across the link ---")
        for row in rows:
            print("   " + row)

    # --- checks -------------------------------------------------------------------------------------------
    report = "\n".join(rows)
    # 1. link up: remote perception drives the pursuit
    assert len(targets) >= 2 * dt, report  # >= 2 Hz of targets
    assert all(r["dep"] is None for r in targets), "use_depth=false: no depth_at_anchor"
    assert pursue_share >= 0.8, report
    assert d0 - d1 >= 0.15 * dt, report  # closing in at >= 0.15 m/s on average
    assert tx > 0 and rx > 0, report
    # ... and no cmd_vel from the workstation reached the robot
    for ident in INTRUDERS:
        assert codes[ident] == 0 and '"intrude_done"' in intruder_logs[ident], intruder_logs[ident][-2000:]
        assert json.loads(intruder_logs[ident].splitlines()[-1])["sent"] >= 20, intruder_logs[ident][-500:]
    assert foreign == [], foreign[:5]
    assert "DENIED Put (ingress) on ezreal/scout/cmd_vel from cn=perception" in router_log, router_log[-3000:]
    assert "matches no ACL subject" in router_log, router_log[-3000:]
    # 2. link cut: heading maintenance, then a stop that lasts
    assert stall[0] <= ROBOT_STALL_MAX_S, (
        f"the robot's local loop stalled {stall[0]:.2f} s when the link went down: the router waits up to "
        "transport.link.tx.queue.congestion_control.block.wait_before_close (zenoh default 5 s) to queue a "
        "BLOCK message (odom, camera/info, goal) for the unreachable workstation, and holds up the base "
        "driver meanwhile. See docs/deployment.md, 'Episode across the link'.\n" + report)
    assert left is not None and left["state"] == "MAINTAIN", report
    assert left["t"] - t_cut <= MAINTAIN_WITHIN_S, report
    assert "heading" in left["reason"], report
    assert maintain_m >= 0.2, report  # MAINTAIN drives on along memory's heading (crawling after 5 frames)
    assert lost is not None and LOST_WITHIN_S[0] <= lost["t"] - t_cut <= LOST_WITHIN_S[1], report
    assert t_up - lost["t"] >= 2.0, report  # the stop was observed for a while
    assert len(stopped_cmds) >= 10 and not moving_cmds, (report, moving_cmds[:3])
    assert len(still) >= 10 and still_m < STILL_M and still_rad < STILL_RAD, report
    # 3. link restored: perception, pursuit and motion return
    assert target_back is not None and target_back["t"] - t_up <= 8.0, report
    assert pursue_back is not None and pursue_back["t"] - t_up <= 12.0, report
    assert moving_back is not None, report
    assert not lost_after, (report, lost_after[:2])


# --- the remote-input switch itself (no namespaces, no root) -----------------------------------------

def test_perception_reads_the_jpeg_stream_without_depth(graph):
    """rgb_stream=camera/rgb_jpeg, use_depth=false: frames from the JPEG copy, camera/depth unsubscribed
    (depth published for the frame's seq is ignored), depth_at_anchor None."""
    import numpy as np

    from services.perception.cli import build_node
    from shared import messages as m
    from shared.bus import Bus
    from shared.config import load_config
    from shared.geometry import CameraIntrinsics, camera_pose_in_base
    from shared.health import HealthCounters
    from shared.testing import wait_for

    args = argparse.Namespace(encoder="oracle", impl=None, refined_direction=None, no_amplification=False,
                              no_fusion=False)
    node = build_node(args, load_config(overrides=["perception.node.rgb_stream=camera/rgb_jpeg",
                                                   "perception.node.use_depth=false"]))
    assert node.pc.node.rgb_stream == "camera/rgb_jpeg" and node.pc.node.use_depth is False
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/rgb_jpeg", "camera/depth", "camera/info",
                                          "camera/segmentation", "goal")}
    # camera/segmentation too: a put before the oracle's subscriber matched was lost (seen once in CI)
    assert wait_for(lambda: all(pubs[s].has_subscribers() for s in ("camera/rgb_jpeg", "camera/info", "goal",
                                                                    "camera/segmentation")), 15)
    assert not pubs["camera/rgb"].has_subscribers() and not pubs["camera/depth"].has_subscribers()
    W, H = 640, 480
    K = CameraIntrinsics.from_vfov(W, H, 60.0)
    pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()),
                                         T_base_camera=m.Pose.from_se3(camera_pose_in_base((0.25, 0.0, 0.55)))))
    pubs["goal"].put(m.Goal(prompt="a red water tower", target_kind="water_tower"))
    labels = np.zeros((H, W), np.uint8)
    labels[120:200, 60:100] = 7
    seq = 3
    pubs["camera/segmentation"].put(m.Segmentation(seq=seq, stamp=0.3, labels=labels, classes=[
        "sky", "ground", "building", "billboard", "vegetation", "distractor", "robot", "water_tower"]))
    pubs["camera/depth"].put(m.DepthImage(seq=seq, stamp=0.3, depth=np.full((H, W), 12.0, np.float32)))
    assert wait_for(lambda: node.__dict__.get("seg") is not None and node.seg.get(seq) is not None, 10)
    rgb = np.zeros((H, W, 3), np.uint8)
    pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=seq - 1, stamp=0.2))  # not subscribed: ignored
    pubs["camera/rgb_jpeg"].put(m.Image.from_array(rgb, seq=seq, stamp=0.3, jpeg_quality=80))
    assert wait_for(lambda: targets.latest() is not None, 15), t.error
    obs = targets.latest()
    assert obs.seq == seq and obs.visibility == "visible" and obs.depth_at_anchor is None
    assert node.counts["frames"] == 1 and node.counts["no_depth_for_seq"] == 0
    bus.close()
