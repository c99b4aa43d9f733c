"""`ezreal bench latency`: capture-to-command latency of the whole stack on the wall clock.

Per encoder, a fresh stack as separate processes, as `ezreal demo` starts it but WITHOUT lockstep:
the router, perception (the encoder under test), memory, the planner (wall clock: control_rate_hz on
the newest inputs) and the simulated base driver as a wall-clock camera (frames at --camera-hz,
stamped with the wall clock when they go out). This process is one more client of the router and
subscribes perception/target, memory/heading and cmd_vel; ezreal/eval/latency_join.py turns what it saw
into per-frame latencies: from a frame's capture stamp to the arrival of the first cmd_vel computed
with that frame's heading in hand, with the hops (to_perception: the frame's transfer and wait for
perception; perception: its compute; memory; planner: its wait for a control cycle, compute and the
command's hop), which add up to the total. The first --warmup frames are left out (model warm-up,
subscriptions settling).

Goal (issue 17): p99 <= one perception period + 20 ms for compact at 10 Hz (1000/camera_hz + 20).
Frames perception skips (latest-only: a frame that arrives while one is being processed replaces
the waiting one) never get an answer and are counted, not timed.

--compare-set KEY=VALUE runs every encoder a second time with that override added, right after its
own run (keyed "<encoder> +KEY=VALUE"), so a setting's effect is measured in one run of the benchmark.

--json prints one object keyed by encoder: frames, total_ms and hops.<hop> each as p50/p99/max/mean
(ms), counts, goal_p99_ms, meets_goal, complete, frames_wanted, and the settings. meets_goal is true
only for a complete run (--frames frames timed before --timeout) whose p99 is within the goal.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ezreal.argtypes import positive, seconds_or_auto

ROBOT = "sim"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("latency", help="capture stamp -> cmd_vel latency of the wall-clock stack, per hop",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--encoders", default="compact",
                   help="comma-separated perception encoders: compact, oracle, hf:<folder> (default %(default)s)")
    p.add_argument("--impl", choices=["pyramid", "dense"], default=None,
                   help="perception implementation for every encoder (default: perception.impl)")
    p.add_argument("--frames", type=int, default=300, help="timed frames per encoder (default %(default)s)")
    p.add_argument("--warmup", type=int, default=20, help="first frames left out (default %(default)s)")
    p.add_argument("--camera-hz", type=positive, default=10.0, help="simulated camera rate (default %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="world seed (default %(default)s)")
    p.add_argument("--scenario", default="open", help="world scenario (default %(default)s)")
    p.add_argument("--timeout", type=seconds_or_auto, default=0.0, metavar="S",
                   help="wall seconds per encoder before giving up on --frames (default: 60 + 3 frame periods "
                        "per frame)")
    p.add_argument("--out", default=None, help="folder for the services' logs (default: a temporary folder)")
    p.add_argument("--config", default=None, metavar="FILE", help="config file handed to every service")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="config override handed to every service (repeatable), e.g. "
                        "planner.node.control_rate_hz=50")
    p.add_argument("--compare-set", dest="compare", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="also run every encoder with this override added (repeatable: all of them together), "
                        "right after its own run, so both figures come from one run of the benchmark; e.g. "
                        "planner.node.cycle_on_heading=false")
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    from services.base_driver.sim import SCENARIOS
    from services.perception.encoders import check_impl, check_name
    from shared.config import ConfigError, load_config

    load_config(args.config, list(args.overrides) + list(args.compare))  # a bad key fails here, naming it
    if args.frames < 1:
        raise ConfigError("--frames: must be >= 1")
    if args.warmup < 0:
        raise ConfigError("--warmup: must be >= 0")
    if not 0.5 <= args.camera_hz <= 100.0:
        raise ConfigError("--camera-hz: must be in 0.5..100")
    if args.scenario not in SCENARIOS:
        raise ConfigError(f"--scenario: {args.scenario!r} is not one of {', '.join(SCENARIOS)}")
    names = [e.strip() for e in args.encoders.split(",") if e.strip()]
    if not names:
        raise ConfigError("--encoders: name at least one encoder")
    if len(set(names)) != len(names):
        # Found in review: "compact,compact" ran the stack twice and kept only the second run's figures
        # under the one key, silently.
        raise ConfigError(f"--encoders: an encoder is named twice in {args.encoders!r}")
    for name in names:
        check_name(name)
        if args.impl:
            check_impl(name, args.impl)


def run(args: argparse.Namespace) -> int:
    _check_args(args)  # a ConfigError: one line naming the option, rc 2 (ezreal.cli)
    names = [e.strip() for e in args.encoders.split(",") if e.strip()]
    log = (lambda *a: None) if args.json else print
    out_dir = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ezreal-latency-"))
    results: dict[str, Any] = {}
    variants = [("", list(args.overrides))]
    if args.compare:
        variants.append((" +" + ",".join(args.compare), list(args.overrides) + list(args.compare)))
    for name in names:
        for i, (suffix, overrides) in enumerate(variants):
            log(f"{name}{suffix}: starting the wall-clock stack (logs in {out_dir}) ...")
            folder = name.replace("/", "_").replace(":", "_") + (f"-compare{i}" if i else "")
            results[name + suffix] = measure(name, args, overrides, out_dir / folder, log)
    if args.json:
        print(json.dumps(results))
        return 0
    print(f"\n{'encoder':<22} {'frames':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'goal p99':>9}   "
          "hop means ms: to_perception / perception / memory / planner")
    for name, r in results.items():
        t, h = r["total_ms"], r["hops"]
        frames = f"{r['frames']}" if r.get("complete", True) else f"{r['frames']}?"
        print(f"{name:<22} {frames:>6} {t['p50']:8.1f} {t['p99']:8.1f} {t['max']:8.1f} "
              f"{r['goal_p99_ms']:8.0f}{'' if r['meets_goal'] else '!'}   "
              + " / ".join(f"{h[k]['mean']:.1f}" for k in ("to_perception_ms", "perception_ms", "memory_ms",
                                                          "planner_ms")))
    print(f"(camera {args.camera_hz:g} Hz; '!' = p99 above the goal of one perception period + 20 ms, or a run "
          f"that timed out before --frames {args.frames} frames were timed ('?' after its frames); "
          "skipped and superseded frames are in --json counts)")
    return 0


class _Observer:
    """Arrival-stamps perception/target, memory/heading and the planner's cmd_vel. The stamp is
    taken when the sample arrives, BEFORE it is decoded (a TargetObservation takes milliseconds to
    decode, a Heading less: stamped after decoding, a heading could look older than its target)."""

    def __init__(self) -> None:
        self.events: list = []
        self.lock = threading.Lock()
        self.undecodable = 0
        self._subs: list = []

    def attach(self, bus: Any) -> None:
        from shared import messages as m

        for stream, model, handler in (("perception/target", m.TargetObservation, self._target),
                                       ("memory/heading", m.Heading, self._heading),
                                       ("cmd_vel", m.Twist, self._cmd)):
            self._subs.append(bus.session.declare_subscriber(bus.key(stream), self._callback(model, handler)))

    def _callback(self, model: Any, handler: Any) -> Any:
        from shared.codec import decode

        def cb(sample: Any) -> None:
            at = time.time()
            try:
                msg = decode(sample.payload.to_bytes(), model)
            except Exception:  # a Zenoh thread must not die; counted in the report
                self.undecodable += 1
                return
            ev = handler(msg, at)
            if ev is not None:
                with self.lock:
                    self.events.append(ev)

        return cb

    @staticmethod
    def _target(msg: Any, at: float) -> Any:
        from ezreal.eval.latency_join import Event

        return Event("target", at, int(msg.seq), float(msg.stamp), float(msg.latency_ms or 0.0))

    @staticmethod
    def _heading(msg: Any, at: float) -> Any:
        from ezreal.eval.latency_join import Event

        return Event("heading", at, int(msg.seq))

    @staticmethod
    def _cmd(msg: Any, at: float) -> Any:
        from ezreal.eval.latency_join import Event

        return Event("cmd", at, msg.seq) if msg.source == "planner" else None

    def close(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs = []

    def snapshot(self) -> list:
        with self.lock:
            return list(self.events)


def _timed(frames: list, warmup: int) -> list:
    if not frames:
        return []
    first = frames[0].seq
    return [f for f in frames if f.seq >= first + warmup]


def measure(encoder: str, args: argparse.Namespace, overrides: list[str], log_dir: Path, log: Any) -> dict[str, Any]:
    """One encoder with these config overrides: start the stack, observe until --frames timed frames
    joined, stop, summarise."""
    import zenoh

    from ezreal.commands.status import collect as collect_health
    from ezreal.eval.episode_runner import EpisodeSpec, SystemFault, _check, _hand_out_goal, resolve_target
    from ezreal.eval.latency_join import join, summarise
    from ezreal.ops.launch import Launcher
    from ezreal.ops.supervisor import wait_for_port
    from shared import messages as m
    from shared.bus import Bus
    from shared.health import HealthCounters
    from shared.testing import free_port, session_config

    spec = EpisodeSpec(seed=args.seed, scenario=args.scenario, config=args.config, overrides=list(overrides))
    _, kind, prompt = resolve_target(spec)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--robot", ROBOT, "--profile", "sim", "--connect", endpoint, "--clock", "wall"]
    cfg_args = (["--config", args.config] if args.config else []) + [a for o in overrides for a in ("--set", o)]
    impl = ["--impl", args.impl] if args.impl else []
    timeout = args.timeout or 60.0 + 3.0 * (args.frames + args.warmup) / args.camera_hz
    obs = _Observer()
    with Launcher(log_dir) as launcher:
        launcher.start("router", ["router", "--robot", ROBOT, "--listen", endpoint])
        if not wait_for_port(endpoint, 30.0):
            raise SystemFault(f"router did not open {endpoint} within 30 s")
        launcher.start("perception", ["run", "perception", *common, *cfg_args, "--encoder", encoder, *impl])
        launcher.start("memory", ["run", "memory", *common, *cfg_args, "--state-dir", str(log_dir / "memory_state")])
        launcher.start("planner", ["run", "planner", *common, *cfg_args])
        with zenoh.open(session_config("client", [], [endpoint])) as session:
            bus = Bus(session, ROBOT, HealthCounters("bench", "latency"))
            try:
                obs.attach(bus)
                goal_pub = bus.publisher("goal")
                goal = m.Goal(prompt=prompt, episode_id=f"latency-{args.scenario}-{args.seed}", target_kind=kind)
                # before the camera starts: otherwise the first frames are only counted, not answered
                _hand_out_goal(session, goal_pub, goal, launcher, timeout_s=120.0)
                seg = ["--publish-segmentation"] if encoder == "oracle" else []
                launcher.start("base_driver", ["run", "base_driver", *common, *cfg_args, "--driver", "sim",
                                               "--seed", str(args.seed), "--scenario", args.scenario, "--target",
                                               kind, "--camera-hz", str(args.camera_hz), *seg])
                start, last_goal, last_join = time.monotonic(), 0.0, 0.0
                while True:
                    _check(launcher)
                    now = time.monotonic()
                    if now - last_goal > 1.0:
                        goal_pub.put(goal)
                        last_goal = now
                    if now - last_join > 2.0:  # seldom: the join holds the GIL the observer's callbacks need
                        timed = _timed(join(obs.snapshot())[0], args.warmup)
                        if len(timed) >= args.frames:
                            break
                        log(f"  {len(timed)}/{args.frames} frames timed")
                        last_join = now
                    if now - start > timeout:
                        break
                    time.sleep(0.2)
                health = {e["role"]: e["health"] for e in collect_health(session, ROBOT, 1.0)}
            finally:
                obs.close()
                bus.close()
    frames, counts = join(obs.snapshot())
    timed = _timed(frames, args.warmup)[: args.frames]
    seqs = [e.seq for e in obs.snapshot() if e.kind == "target"]
    counts["undecodable"] = obs.undecodable
    counts["frames_skipped_by_perception"] = (max(seqs) - min(seqs) + 1 - len(set(seqs))) if seqs else 0
    res = summarise(timed)
    goal_ms = 1000.0 / args.camera_hz + 20.0
    complete = len(timed) >= args.frames
    res.update(encoder=encoder, impl=args.impl or "config", camera_hz=args.camera_hz, warmup=args.warmup,
               counts=counts, goal_p99_ms=goal_ms, meets_goal=meets_goal(res, complete, goal_ms),
               complete=complete, frames_wanted=args.frames, overrides=list(overrides),
               planner_control_rate_hz=_control_rate(args.config, overrides),
               perception_health=_short(health.get("perception")))
    return res


def meets_goal(res: dict[str, Any], complete: bool, goal_ms: float) -> bool:
    """Whether the p99 goal is met: on every one of the --frames timed frames, never on fewer.

    Found in review: a stack that timed out after a handful of joined frames (a stalled perception, a
    planner that stopped answering) reported meets_goal true whenever those few were fast, although
    its p99 rested on a sliver of the run and the frames that never joined are the slow ones."""
    return bool(complete and res["frames"]) and res["total_ms"]["p99"] <= goal_ms


def _control_rate(config: str | None, overrides: list[str]) -> float:
    from shared.config import load_config

    cfg = load_config(config, overrides)
    return float(cfg.get("planner", {}).get("node", {}).get("control_rate_hz", 0.0))


def _short(health: dict | None) -> dict:
    """The perception node's own view: its compute latency and counters (skips, failures)."""
    if not health:
        return {}
    extra = health.get("extra", {})
    return {"latency_ms": health.get("latency_ms"), "counts": extra.get("counts", {}),
            "last_timing_ms": extra.get("last_timing_ms", {})}
