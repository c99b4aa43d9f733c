"""A short lockstep episode in this process, recorded: the simulated driver, perception, memory and
planner as nodes on their own sessions of a LocalGraph (shared.testing), and a Recorder beside them.

What the lockstep replay test and `ezreal bench record` both need: a real recording of every stream
(images, depth, saliency, grid, state...) in a few seconds, without the process launcher. Lockstep
makes it deterministic, so the same inputs replayed into fresh services must give the same outputs.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from ezreal.recording.recorder import Recorder
from shared import keys
from shared import messages as m
from shared.codec import encode
from shared.testing import LocalGraph, wait_for

SERVICES = ("perception", "memory", "planner")
# What drives perception, memory and planner in lockstep: the rest they produce themselves.
LOCKSTEP_INPUTS = ("camera/rgb", "camera/depth", "camera/info", "odom", "clock", "goal")


class EpisodeFailed(RuntimeError):
    """The in-process episode did not come up or did not finish in time."""


def _node(module, argv: list[str], cfg: dict):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return module.build_node(p.parse_args(argv), cfg)


def start_services(graph: LocalGraph, robot: str, state_dir: Path, cfg: dict, encoder: str = "compact") -> list:
    """Perception, memory and planner on the sim clock; their NodeThreads (alive once setup ran)."""
    from services.memory import cli as memory_cli
    from services.perception import cli as perception_cli
    from services.planner import cli as planner_cli

    nodes = [_node(perception_cli, ["--encoder", encoder], cfg),
             _node(memory_cli, ["--state-dir", str(state_dir)], cfg),
             _node(planner_cli, ["--max-time", "600"], cfg)]
    return [graph.start(n, robot=robot, clock_kind="sim") for n in nodes]


def alive(session, robot: str) -> set[str]:
    return {keys.parse_alive(str(r.ok.key_expr))[1]
            for r in session.liveliness().get(keys.alive_pattern(robot), timeout=0.5) if r.ok}


@dataclass
class RecordedEpisode:
    path: Path
    frames: int          # frames the driver published (0 .. frames-1), each answered by a cmd_vel
    sim_s: float
    recorder: dict       # the recorder's final counters
    driver_health: dict


def record_episode(graph: LocalGraph, path: Path, work: Path, *, robot: str = "test", sim_s: float = 1.5,
                   seed: int = 1, target: str = "water_tower", cfg: dict | None = None,
                   timeout_s: float = 300.0) -> RecordedEpisode:
    """Run the episode to its end (sim_s of sim time), record it into `path`, stop every node."""
    from services.base_driver import cli as driver_cli
    from shared.config import load_config

    cfg = cfg if cfg is not None else load_config()
    probe = graph.session()
    rec = Recorder(graph.session(), robot, path)
    threads = []
    try:
        threads = start_services(graph, robot, work / "memory_state", cfg)
        if not wait_for(lambda: alive(probe, robot) >= set(SERVICES), 120, 0.2):
            raise EpisodeFailed(f"services not alive: {sorted(alive(probe, robot))}")
        goal = m.Goal(prompt="the water tower" if target == "water_tower" else target.replace("_", " "),
                      episode_id=f"record-{seed}", target_kind=target)
        goal_pub = probe.declare_publisher(keys.stream(robot, "goal"))
        if not wait_for(lambda: goal_pub.put(encode(goal)) or all(
                t.node.ctx.health.extra.get("goal") == goal.episode_id for t in threads), 30, 0.2):
            raise EpisodeFailed("services did not take the goal")
        driver = _node(driver_cli, ["--driver", "sim", "--seed", str(seed), "--scenario", "open", "--target", target,
                                    "--lockstep", "--max-sim-time", str(sim_s)], cfg)
        threads.append(graph.start(driver, robot=robot, clock_kind="sim"))
        if not wait_for(lambda: driver._ended, timeout_s, 0.2):
            raise EpisodeFailed(f"episode not finished in {timeout_s:.0f} s (frame {driver.k})")
        frames = driver.k + 1
        if not wait_for(lambda: rec.writer.counts.get("cmd_vel", 0) >= frames, 60, 0.2):
            raise EpisodeFailed("the last frame was not answered")
        health = dict(driver.ctx.health.extra)
    finally:
        for t in reversed(threads):
            t.stop()
        stats = rec.stop()
    return RecordedEpisode(path, frames, sim_s, stats, health)
