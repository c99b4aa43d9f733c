"""Planner: occupancy grid, frontiers, behaviour state machine (pursue/maintain/search/fallback), cmd_vel.

Subscribes odom, camera/depth, camera/info, perception/target, memory/heading and goal; publishes
cmd_vel, planner/state and planner/grid. With --clock sim it answers every camera frame of the
lockstep simulation exactly once (cmd_vel seq = frame seq). Ablations: --no-visibility-detection,
--no-active-search. Parameters: config section `planner` (config/defaults/planner.json5).
"""

from __future__ import annotations

import argparse

from services.planner.config import load
from shared.runner import Node


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("planner")
    g.add_argument("--no-visibility-detection", action="store_true",
                   help="ablation: treat every target observation as visible (always trust the current direction)")
    g.add_argument("--no-active-search", action="store_true",
                   help="ablation: no active search or fallback; keep following the fused heading to frontiers")
    g.add_argument("--max-time", type=float, default=None, metavar="S",
                   help="episode time budget in seconds before TIMEOUT (default: planner.fsm.max_time_s)")


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    from services.planner.node import PlannerNode

    pc = load(cfg)
    changes: dict = {}
    if getattr(args, "no_visibility_detection", False):
        changes["visibility_detection"] = False
    if getattr(args, "no_active_search", False):
        changes["active_search"] = False
    if getattr(args, "max_time", None) is not None:
        changes["max_time_s"] = args.max_time
    if changes:
        pc = pc.with_fsm(**changes)
    return PlannerNode(pc)
