"""Memory: keyframes of clear sightings, the fused heading under occlusion, target re-identification.

--impl fused          EZREAL (method §5-§7): saliency- and age-weighted fusion of the keyframe window.
--impl latest         ablation "w/o direction fusion": the newest keyframe's direction only.
--impl fixed-heading  baseline: keep the last observed direction; no fusion, no re-identification.

Subscribes perception/target (and goal), publishes memory/heading (one per observation, same seq),
answers ezreal/<robot>/memory/reid. The keyframe window is persisted in --state-dir on every new
keyframe and restored on start.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.memory.config import memory_config
from services.memory.node import NODES
from shared.runner import Node


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--impl", choices=sorted(NODES), default="fused",
                        help="implementation of the memory role (default %(default)s)")
    parser.add_argument("--state-dir", default=None, metavar="DIR",
                        help="directory of the persisted keyframe window (default: config memory.store.state_dir)")


def resolve_state_dir(args: argparse.Namespace, configured: str) -> Path:
    raw = args.state_dir if getattr(args, "state_dir", None) else configured
    return Path(os.path.expandvars(os.path.expanduser(raw)))


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    mc = memory_config(cfg)
    return NODES[getattr(args, "impl", "fused")](mc, resolve_state_dir(args, mc.store.state_dir))
