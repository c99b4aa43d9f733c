"""The planner node in lockstep with the real simulated driver (MuJoCo), over real Zenoh.

Perception and memory are replaced by an oracle node that turns the driver's ground truth into
perception/target k and memory/heading k, so this checks the lockstep handshake (one planner cycle
and one cmd_vel per camera frame, no timeouts on either side) and that the robot drives toward the
target; the full closed loop with the real services is the demo's integration test.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pytest

from shared import messages as m
from shared.config import load_config
from shared.runner import Node
from shared.testing import wait_for

pytest.importorskip("mujoco")

FRAMES = 120


class Oracle(Node):
    """perception/target k and memory/heading k from episode/events k (ground truth)."""

    role = "perception"
    impl = "oracle"
    period_s = 0.01

    def setup(self, ctx) -> None:
        self.ctx = ctx
        self.events = ctx.bus.subscribe("episode/events", depth=64)
        self.pub_t = ctx.bus.publisher("perception/target")
        self.pub_h = ctx.bus.publisher("memory/heading")
        self.done: set[int] = set()

    def step(self) -> None:
        for e in self.events.drain():
            if e.seq in self.done:  # the driver re-sends a frame while it waits
                continue
            self.done.add(e.seq)
            p = e.robot_pose.position
            b = math.atan2(e.target_position[1] - p[1], e.target_position[0] - p[0])
            d = (math.cos(b), math.sin(b), 0.0)
            self.pub_t.put(m.TargetObservation(
                seq=e.seq, stamp=e.stamp, prompt="target", visibility="visible", direction_world=d,
                bearing_world=b, bearing_camera=0.0, anchor=(0, 1), anchor_pixel=(320.0, 240.0), anchor_score=0.3,
                level_stats=[], descriptor=np.full(4, 0.5, np.float32), encoder="oracle", robot_pose=e.robot_pose))
            self.pub_h.put(m.Heading(seq=e.seq, stamp=e.stamp, source="live", bearing_world=b, direction_world=d))


@pytest.mark.slow
def test_lockstep_with_sim_driver(graph):
    from services.base_driver import cli as driver_cli
    from services.planner import cli as planner_cli

    cfg = load_config()
    pp = argparse.ArgumentParser()
    planner_cli.add_arguments(pp)
    planner = planner_cli.build_node(pp.parse_args([]), cfg)
    dp = argparse.ArgumentParser()
    driver_cli.add_arguments(dp)
    driver = driver_cli.build_node(dp.parse_args(["--driver", "sim", "--seed", "1", "--scenario", "open",
                                                  "--lockstep"]), cfg)
    graph.start(planner, robot="test", clock_kind="sim")
    graph.start(Oracle(), robot="test", clock_kind="sim")
    time.sleep(0.5)
    graph.start(driver, robot="test", clock_kind="sim")
    assert wait_for(lambda: getattr(driver, "k", 0) >= FRAMES, timeout=90.0, interval=0.2), \
        f"driver at frame {getattr(driver, 'k', 0)}, planner {planner.stats}"
    start = driver.sim.spec.start_pose
    assert planner.stats["lockstep_timeouts"] == 0 and planner.stats["skipped_frames"] == 0
    assert driver.ctx.health.extra["lockstep_timeouts"] == 0
    assert abs(planner.stats["cycles"] - driver.k) <= 1  # one cycle per frame
    assert planner.core.fsm.state == "PURSUE"
    x, y = driver.sim.base.pose.x, driver.sim.base.pose.y
    tx, ty, _ = driver.sim.spec.target_position
    assert math.hypot(tx - x, ty - y) < math.hypot(tx - start.x, ty - start.y) - 5.0  # it drove toward it
