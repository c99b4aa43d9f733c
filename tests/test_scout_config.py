"""The base_driver.scout config: defaults load, bad values fail at start-up naming the field."""

from __future__ import annotations

import argparse

import pytest

from services.base_driver.config import FailsafeConfig, load_failsafe_config
from services.base_driver.scout import node
from services.base_driver.scout.config import ScoutConfig, load_scout_config
from shared.config import ConfigError, load_config


def test_defaults_file_matches_the_model():
    cfg = load_scout_config(load_config())
    assert cfg == ScoutConfig()  # every default in the JSON5 file is the model's default, and vice versa
    assert cfg.can.interface == "socketcan" and cfg.can.channel == "can0" and cfg.can.bitrate == 500000
    assert cfg.control.period_s == 0.02
    fs = load_failsafe_config(load_config())
    assert fs == FailsafeConfig() and fs.cmd_timeout_s == 0.25 and fs.commander_role == "planner"


@pytest.mark.parametrize(("override", "field"), [
    ("base_driver.scout.control.cmd_timeout_s=0.2", "base_driver.scout.control.cmd_timeout_s"),  # moved
    ("base_driver.scout.limits.max_linear_mps=4.0", "base_driver.scout.limits.max_linear_mps"),
    ("base_driver.scout.can.interface=socketcann", "base_driver.scout.can.interface"),
    ("base_driver.scout.control.contrl_mode_dlc=1", "base_driver.scout.control.contrl_mode_dlc"),
    ("base_driver.scout.control.control_mode_dlc=4", "base_driver.scout.control.control_mode_dlc"),
    ("base_driver.scout.odometry.source=imu", "base_driver.scout.odometry.source"),
])
def test_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError) as exc:
        load_scout_config(load_config(overrides=[override]))
    assert field in str(exc.value)


def test_cli_options_override_the_file():
    parser = argparse.ArgumentParser()
    node.add_arguments(parser.add_argument_group("scout"))
    args = parser.parse_args(["--can-interface", "virtual", "--can-channel", "sim0", "--can-bitrate", "250000",
                              "--emulate"])
    n = node.build_node(args, load_config())
    assert n.cfg.can.interface == "virtual" and n.cfg.can.channel == "sim0" and n.cfg.can.bitrate == 250000
    assert n.emulate and n.role == "base_driver" and n.impl == "scout"


def test_emulate_refuses_a_real_bus():
    parser = argparse.ArgumentParser()
    node.add_arguments(parser.add_argument_group("scout"))
    with pytest.raises(ConfigError, match="--emulate"):
        node.build_node(parser.parse_args(["--emulate"]), load_config())
    with pytest.raises(ConfigError, match="interface"):
        node.build_node(parser.parse_args(["--can-interface", "nope"]), load_config())
