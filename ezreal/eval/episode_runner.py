"""Run one closed-loop simulated episode: router + the four services as separate processes.

The services run in lockstep on the simulator's clock, so the outcome depends on the seed and the
configuration only. This module is what `ezreal demo` and `ezreal bench nav` share.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from ezreal.commands.status import collect as collect_health
from ezreal.eval.episode import EpisodeRecorder, ScoringConfig, score, steps_as_dicts, trace_as_dict
from ezreal.eval.world_view import distance_to_polygons, target_polygons
from ezreal.ops.launch import Launcher
from ezreal.ops.supervisor import wait_for_port
from shared import keys
from shared import messages as m
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import free_port, session_config

ROBOT = "sim"


class SystemFault(RuntimeError):
    """A service died or never came up: the system, not the navigation, failed."""


class EpisodeInterrupted(RuntimeError):
    """The caller asked the episode to stop (its `stop` event): no result, services stopped."""


@dataclass
class EpisodeSpec:
    seed: int = 1
    scenario: str = "open"
    prompt: str | None = None
    target_kind: str | None = None
    encoder: str = "compact"
    memory_impl: str = "fused"
    perception_args: list[str] = field(default_factory=list)
    planner_args: list[str] = field(default_factory=list)
    max_sim_time_s: float = 240.0
    wall_timeout_s: float = 1800.0
    # Sim seconds recorded after the planner's terminal state (ARRIVED/TIMEOUT): the base's stop
    # ramp. The log is cut there, at a frame the episode decides, not at whichever frame the
    # simulator had reached when this process next polled (that made the final pose, and SR at the
    # 5 m edge, depend on the machine's speed).
    settle_s: float = 2.0
    config: str | None = None
    overrides: list[str] = field(default_factory=list)
    # An MCAP file to record every stream of the episode into (`ezreal demo --record`): an
    # `ezreal record` process, started before the services and stopped (file finished) after them.
    record: Path | None = None


def _alive(session: zenoh.Session) -> set[str]:
    found = set()
    for r in session.liveliness().get(keys.alive_pattern(ROBOT), timeout=1.0):
        if r.ok is not None:
            found.add(keys.parse_alive(str(r.ok.key_expr))[1])
    return found


def episode_world(spec: EpisodeSpec, kind: str | None = None):
    """The world exactly as the simulated driver builds it: same seed, scenario, target kind (always
    passed explicitly: a forced kind draws a different layout than a seed-chosen one) and config."""
    from services.base_driver.sim import SimConfig, generate_world
    from shared.config import load_config, section

    cfg = section(load_config(spec.config, spec.overrides), "sim", SimConfig)
    if kind is None:
        kind = generate_world(spec.seed, spec.scenario, spec.target_kind, cfg).target_kind
    return generate_world(spec.seed, spec.scenario, kind, cfg)


def resolve_target(spec: EpisodeSpec):
    """(world, target kind, prompt): the prompt defaults to the kind's first one."""
    from services.base_driver.sim import TARGET_KINDS

    world = episode_world(spec)
    return world, world.target_kind, spec.prompt or TARGET_KINDS[world.target_kind].prompts[0]


# What an episode writes into its folder. All of it goes before a run: see fresh_episode_dir.
EPISODE_FILES = ("memory_state", "logs", "result.json", "steps.json", "trace.json")


def fresh_episode_dir(out: Path) -> None:
    """Empty an episode's folder of what an earlier attempt left there. Why: a run that was stopped
    part-way (a killed `bench nav`, a session that ended, a second `ezreal demo`) leaves memory's
    persisted window in memory_state/, and memory restores it on start for the same robot and goal:
    the rerun would begin with the stopped run's keyframes and not reproduce. Old logs would also
    be appended to."""
    out.mkdir(parents=True, exist_ok=True)
    for name in EPISODE_FILES:
        path = out / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def run_episode(spec: EpisodeSpec, out: Path, progress: Callable[[float, str], None] | None = None,
                scoring: ScoringConfig | None = None, stop: threading.Event | None = None) -> dict:
    """Run the episode, write out/result.json, return the result. Raises SystemFault on a crash, and
    EpisodeInterrupted within about half a second of `stop` being set (the services are stopped on
    the way out, as after any exception: the launcher's context)."""
    fresh_episode_dir(out)
    check = _checker(stop)
    world, kind, prompt = resolve_target(spec)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--robot", ROBOT, "--profile", "sim", "--connect", endpoint, "--clock", "sim"]
    cfg_args = (["--config", spec.config] if spec.config else []) + [a for o in spec.overrides for a in ("--set", o)]
    recorder = EpisodeRecorder()
    ended = threading.Event()
    with Launcher(out / "logs") as launcher:
        launcher.start("router", ["router", "--robot", ROBOT, "--listen", endpoint])
        if not wait_for_port(endpoint, 30.0):
            raise SystemFault(f"router did not open port {port} within 30 s")
        if spec.record is not None:
            _start_recorder(launcher, spec.record, endpoint, check=check)
        launcher.start("perception", ["run", "perception", *common, *cfg_args, "--encoder", spec.encoder,
                                      *spec.perception_args])
        launcher.start("memory", ["run", "memory", *common, *cfg_args, "--impl", spec.memory_impl,
                                  "--state-dir", str(out / "memory_state")])
        launcher.start("planner", ["run", "planner", *common, *cfg_args, "--max-time", str(spec.max_sim_time_s),
                                   *spec.planner_args])
        with zenoh.open(session_config("client", [], [endpoint])) as session:
            bus = Bus(session, ROBOT, HealthCounters("episode", "recorder"))
            bus.subscribe("episode/events", on_message=_guard(recorder.on_event, ended))
            bus.subscribe("perception/target", on_message=recorder.on_target)
            bus.subscribe("memory/heading", on_message=recorder.on_heading)
            bus.subscribe("planner/state", on_message=recorder.on_state)
            goal_pub = bus.publisher("goal")
            deadline = time.monotonic() + 120.0
            while _alive(session) < {"perception", "memory", "planner"}:
                check(launcher)
                if time.monotonic() > deadline:
                    raise SystemFault(f"services not alive after 120 s: {sorted(_alive(session))}")
                time.sleep(0.2)
            goal = m.Goal(prompt=prompt, episode_id=f"{spec.scenario}-{spec.seed}", target_kind=kind)
            _hand_out_goal(session, goal_pub, goal, launcher, check=check)
            seg = ["--publish-segmentation"] if spec.encoder == "oracle" else []
            launcher.start("base_driver", ["run", "base_driver", *common, *cfg_args, "--driver", "sim", "--lockstep",
                                           "--seed", str(spec.seed), "--scenario", spec.scenario, *seg,
                                           "--target", kind, "--max-sim-time", str(spec.max_sim_time_s)])
            start = time.monotonic()
            last_goal = 0.0
            terminal: dict | None = None  # the transition into ARRIVED/TIMEOUT
            while not ended.is_set():
                check(launcher)
                now = time.monotonic()
                if now - last_goal > 1.0:  # late joiners (a restarted service) get the goal again
                    goal_pub.put(goal)
                    last_goal = now
                if terminal is None and (terminal := recorder.terminal()) is not None:
                    recorder.log.end_reason = f"planner {terminal['to']}: {terminal['reason']}"
                if terminal is not None and recorder.newest_t() >= terminal["t"] + spec.settle_s - 1e-6:
                    break
                if now - start > spec.wall_timeout_s:
                    recorder.log.end_reason = f"wall-clock timeout {spec.wall_timeout_s:.0f} s"
                    break
                if progress is not None:
                    progress(recorder.newest_t() if recorder.log.steps else 0.0, _progress_line(recorder))
                ended.wait(0.05 if terminal is not None else 0.5)
            if ended.is_set() and not recorder.log.end_reason:
                recorder.log.end_reason = f"sim time limit {spec.max_sim_time_s:.0f} s"
            time.sleep(0.3)  # let the last messages land
            # The services' own counters (lockstep timeouts, skipped or re-sent frames, unanswered
            # re-ID queries) say whether an episode ran as designed or was bent by machine load.
            services_health = {f"{e['role']}/{e['impl']}": e["health"] for e in collect_health(session, ROBOT, 1.0)}
            bus.close()
            recorder_health = bus.health.snapshot(0.0)
    if terminal is not None:  # after the bus closed: no step can land behind the cut
        recorder.cut_after(terminal["t"] + spec.settle_s)
    polygons = target_polygons(world)
    for st in recorder.log.steps:
        st.surface_distance = distance_to_polygons(st.x, st.y, polygons)
    result = score(recorder.log, scoring or ScoringConfig())
    result.update(recorder_decode_errors=recorder_health.decode_errors,
                  recorder_errors=recorder_health.extra.get("decode_errors_by_reason", {}),
                  prompt=prompt, target_kind=kind, encoder=spec.encoder, memory_impl=spec.memory_impl,
                  planner_args=spec.planner_args, perception_args=spec.perception_args,
                  services_health=services_health)
    (out / "result.json").write_text(json.dumps(result, indent=2))
    (out / "steps.json").write_text(json.dumps(steps_as_dicts(recorder.log)))
    (out / "trace.json").write_text(json.dumps(trace_as_dict(recorder.log)))
    return result


def _start_recorder(launcher: Launcher, path: Path, endpoint: str, timeout_s: float = 60.0,
                    check: Callable[[Launcher], None] | None = None) -> None:
    """`ezreal record` on the episode's router, up (its file begun, its subscriber declared) before
    any service starts; the launcher stops it after them (SIGTERM: it finishes the file)."""
    path = Path(path).resolve()
    path.unlink(missing_ok=True)
    launcher.start("recorder", ["record", "--robot", ROBOT, "--profile", "sim", "--connect", endpoint,
                                "--out", str(path), "--wait", "30"])
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size > 0):
        (check or _check)(launcher)
        if time.monotonic() > deadline:
            raise SystemFault(f"the recorder did not start within {timeout_s:.0f} s")
        time.sleep(0.1)
    time.sleep(0.3)  # its subscription reaches the router


def _hand_out_goal(session: zenoh.Session, goal_pub, goal: m.Goal, launcher: Launcher, timeout_s: float = 60.0,
                   check: Callable[[Launcher], None] | None = None) -> None:
    """Publish the goal until every service reports holding it (health extra 'goal'), and only then
    let the simulator start: a first frame that reaches perception before the goal would be dropped
    and re-sent a wall-clock second later, and the episode would depend on timing."""
    want = {"perception", "memory", "planner"}
    deadline = time.monotonic() + timeout_s
    while True:
        goal_pub.put(goal)
        holding = {e["role"] for e in collect_health(session, ROBOT, 0.5)
                   if (e["health"] or {}).get("extra", {}).get("goal") == goal.episode_id}
        if want <= holding:
            return
        (check or _check)(launcher)
        if time.monotonic() > deadline:
            raise SystemFault(f"services {sorted(want - holding)} did not take the goal within {timeout_s:.0f} s")
        time.sleep(0.1)


def _guard(on_event: Callable[[m.EpisodeEvent], None], ended: threading.Event) -> Callable[[m.EpisodeEvent], None]:
    def handler(ev: m.EpisodeEvent) -> None:
        on_event(ev)
        if ev.kind == "end":
            ended.set()

    return handler


def _checker(stop: threading.Event | None) -> Callable[[Launcher], None]:
    """The check every wait loop of an episode runs: a dead service is a SystemFault, a set `stop`
    an EpisodeInterrupted."""
    def check(launcher: Launcher) -> None:
        if stop is not None and stop.is_set():
            raise EpisodeInterrupted("stopped on request")
        _check(launcher)

    return check


def _check(launcher: Launcher) -> None:
    dead = launcher.dead()
    if dead:
        sp = dead[0]
        raise SystemFault(f"service {sp.name} exited with code {sp.proc.returncode}; last log lines:\n{sp.tail()}")


def _progress_line(rec: EpisodeRecorder) -> str:
    if not rec.log.steps:
        return "waiting for the simulator..."
    s = rec.log.steps[-1]
    # The frame's own observation lands after its ground truth: show the newest one there is.
    newest = max(rec.log.perception, default=None)
    vis = rec.log.perception[newest][0] if newest is not None else "?"
    state = rec.last_state.state if rec.last_state else "?"
    return (f"to target {s.distance:5.1f} m, {state}, perception {vis}, gt_px {s.visible_px}, "
            f"collisions {s.collisions}")
