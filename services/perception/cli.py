"""Perception: tile pyramid + CLIP-style encoder -> target direction, visibility (method §1-4).

`ezreal run perception [--encoder compact|oracle|hf:FOLDER] [--impl pyramid|whole-image|dense]
[--refined-direction | --centre-direction] [--no-amplification] [--no-fusion]` runs the node; the same options drive
`ezreal perceive` on single images.
"""

from __future__ import annotations

import argparse
from typing import Any

from services.perception.config import PerceptionConfig, load
from shared.runner import Node


def add_pipeline_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Options shared by the node and `ezreal perceive`; each overrides one config value."""
    parser.add_argument("--encoder", default=None,
                        help="compact (offline default), oracle (sim segmentation) or hf:<folder-or-cached-name> "
                             "(default: perception.encoder)")
    parser.add_argument("--impl", choices=["pyramid", "whole-image", "dense"], default=None,
                        help="pyramid = the method; whole-image = the no-pyramid ablation, coarse tiles only; "
                             "dense = hf encoders only: every tile pooled from ONE whole-frame forward "
                             "(MaskCLIP-style, perception.dense) (default: perception.impl)")
    direction = parser.add_mutually_exclusive_group()
    direction.add_argument("--refined-direction", dest="refined_direction", action="store_const", const=True,
                           default=None,
                           help="extension (the default, perception.direction.refined): direction from the "
                                "saliency-weighted centroid of the fine tiles under the anchor")
    direction.add_argument("--centre-direction", dest="refined_direction", action="store_const", const=False,
                           help="the paper's rule: direction from the anchor tile's centre")
    parser.add_argument("--no-amplification", action="store_true",
                        help="ablation: beta = 1 in the fusion")
    parser.add_argument("--no-fusion", action="store_true",
                        help="ablation: no hierarchical fusion, the anchor comes from the raw coarse scores")


def apply_arguments(pc: PerceptionConfig, args: argparse.Namespace) -> PerceptionConfig:
    """A copy of the config with the command-line choices applied."""
    upd: dict[str, Any] = {}
    if getattr(args, "encoder", None):
        upd["encoder"] = args.encoder
    if getattr(args, "impl", None):
        upd["impl"] = args.impl
    pc = pc.model_copy(update=upd)
    fusion = pc.fusion.model_copy(update={
        "amplification": pc.fusion.amplification and not getattr(args, "no_amplification", False),
        "hierarchical": pc.fusion.hierarchical and not getattr(args, "no_fusion", False),
    })
    refined = getattr(args, "refined_direction", None)
    direction = pc.direction.model_copy(update={} if refined is None else {"refined": bool(refined)})
    return pc.model_copy(update={"fusion": fusion, "direction": direction})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(parser.add_argument_group("perception"))


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    from services.perception.node import PerceptionNode

    pc = apply_arguments(load(cfg), args)
    return PerceptionNode(pc, pc.encoder, pc.impl)
