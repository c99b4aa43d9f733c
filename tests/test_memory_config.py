"""config/defaults/memory.json5 is the documented source of every memory tunable: it validates,
matches the model's defaults, comments every parameter, and the CLI takes its state dir from it."""

from __future__ import annotations

import argparse
import re

import numpy as np
import pytest

from services.memory import cli
from services.memory.config import FusionParams, MemoryConfig, memory_config
from services.memory.heading_fusion import fuse
from shared.config import DEFAULTS_DIR, ConfigError, _apply_override, load_json5

FILE = DEFAULTS_DIR / "memory.json5"


def test_defaults_file_validates_and_equals_the_model_defaults():
    cfg = memory_config(load_json5(FILE))
    assert cfg == MemoryConfig()


def _leaves(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        out += _leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else [prefix + k]
    return out


def test_every_parameter_is_commented():
    lines = FILE.read_text().splitlines()
    leaves = _leaves(load_json5(FILE)["memory"])
    assert len(leaves) >= 25
    for leaf in leaves:
        name = leaf.split(".")[-1]
        idx = [i for i, ln in enumerate(lines) if re.match(rf"\s*{name}\s*:", ln)]
        assert idx, leaf
        i = idx[0]
        commented = "//" in lines[i] or any(lines[j].strip().startswith("//") for j in range(max(0, i - 4), i))
        assert commented, f"{leaf} has no comment"


def test_bad_values_fail_naming_the_field():
    cfg = load_json5(FILE)
    _apply_override(cfg, "memory.fusion.half_life_s=-1")
    with pytest.raises(ConfigError, match=r"memory\.fusion\.half_life_s"):
        memory_config(cfg)
    cfg = load_json5(FILE)
    _apply_override(cfg, "memory.reid.typo=1")
    with pytest.raises(ConfigError, match="typo"):
        memory_config(cfg)


def test_a_decay_that_underflows_every_weight_is_refused_naming_the_fields():
    """max_age_s far above half_life_s: every weight of keyframes still within max_age_s underflowed
    to 0 and the heading vanished (found in review). The formula is kept (bit-identical episodes);
    such a configuration fails at load instead, naming the fields to change."""
    cfg = load_json5(FILE)
    _apply_override(cfg, "memory.fusion.max_age_s=100000")
    with pytest.raises(ConfigError, match=r"memory\.fusion.*max_age_s / half_life_s.*saliency_floor"):
        memory_config(cfg)
    with pytest.raises(ValueError, match="max_age_s / half_life_s"):
        FusionParams(half_life_s=1e-3)  # the same ratio from the other side
    # just inside the bound, the oldest, least salient keyframe still gives a heading
    edge = FusionParams(half_life_s=1.0, max_age_s=980.0, saliency_floor=1e-6)
    f = fuse(np.array([[1.0, 0.0, 0.0]]), np.zeros(1), np.zeros(1), np.zeros(1), 980.0, edge)
    assert f is not None and f.weights[0] == 1.0


def test_cli_contract(tmp_path):
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    assert cli.__doc__.splitlines()[0]
    cfg = load_json5(FILE)
    for impl in ("fused", "fixed-heading", "latest"):
        node = cli.build_node(parser.parse_args(["--impl", impl, "--state-dir", str(tmp_path)]), cfg)
        assert (node.role, node.impl, type(node).impl) == ("memory", impl, impl)
        assert node.state_dir == tmp_path
    node = cli.build_node(parser.parse_args([]), cfg)
    assert node.impl == "fused" and "~" not in str(node.state_dir)
    with pytest.raises(SystemExit):
        parser.parse_args(["--impl", "nope"])
