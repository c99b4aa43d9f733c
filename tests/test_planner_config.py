"""The planner config section: defaults file = model defaults, errors name the field, CLI switches."""

from __future__ import annotations

import argparse

import pytest

from services.planner import cli
from services.planner.config import PlannerConfig, load
from shared.config import DEFAULTS_DIR, ConfigError, load_config, load_json5


def test_defaults_file_matches_model_both_ways():
    raw = load_json5(DEFAULTS_DIR / "planner.json5")["planner"]
    model = PlannerConfig().model_dump()
    assert set(raw) == set(model)
    for group, values in model.items():
        assert set(raw[group]) == set(values), group  # every field is in the file, nothing extra
        for key, default in values.items():
            assert raw[group][key] == pytest.approx(default), f"planner.{group}.{key}"


def test_every_parameter_line_is_commented():
    lines = (DEFAULTS_DIR / "planner.json5").read_text().splitlines()
    for i, line in enumerate(lines):
        s = line.strip()
        if s.endswith(",") and ":" in s and not s.endswith("{"):
            above = [x.strip() for x in lines[max(0, i - 6):i]]
            assert any(x.startswith("//") for x in above), f"line {i + 1} ({s}) has no comment nearby"


def test_bad_value_names_the_field():
    with pytest.raises(ConfigError, match=r"planner\.follower\.max_linear"):
        load(load_config(overrides=["planner.follower.max_linear=-1"]))
    with pytest.raises(ConfigError, match=r"planner\.grid\.typo"):
        load(load_config(overrides=["planner.grid.typo=1"]))
    with pytest.raises(ConfigError, match="max_obstacle_height_m"):
        load(load_config(overrides=["planner.grid.max_obstacle_height_m=0.1"]))


@pytest.mark.parametrize(("overrides", "says"), [
    (["planner.grid.min_ray_m=5", "planner.grid.max_ray_m=4.5"], "min_ray_m=5.0 must be below max_ray_m"),
    (["planner.frontier.min_distance_m=30"], "min_distance_m=30.0 must not exceed max_distance_m"),
    (["planner.fsm.arrival_margin_m=5"], "arrival_margin_m=5.0 must be below success_radius_m"),
])
def test_pairs_that_would_switch_a_function_off_are_refused(overrides, says):
    """Each value passed its own bounds, and the pair silently mapped no obstacle, dropped every
    frontier or made arrival by depth impossible (found in review)."""
    with pytest.raises(ConfigError, match=says):
        load(load_config(overrides=overrides))


def test_cli_ablation_switches():
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(["--no-visibility-detection", "--no-active-search", "--max-time", "42"])
    node = cli.build_node(args, load_config())
    assert node.role == "planner" and node.impl == "default"
    fsm = node.cfg.fsm
    assert not fsm.visibility_detection and not fsm.active_search and fsm.max_time_s == 42
    node = cli.build_node(parser.parse_args([]), load_config())
    assert node.cfg.fsm.visibility_detection and node.cfg.fsm.active_search
    with pytest.raises(ConfigError, match="max_time_s"):
        cli.build_node(parser.parse_args(["--max-time", "-1"]), load_config())
    assert cli.__doc__.strip().splitlines()[0]


def test_ezreal_run_planner_help(capsys):
    from ezreal.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["run", "planner", "--help"])
    assert exc.value.code == 0
    assert "--no-active-search" in capsys.readouterr().out
