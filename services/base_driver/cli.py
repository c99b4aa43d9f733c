"""Base driver: the robot's wheels and sensors (Scout-Mini over CAN, or the MuJoCo simulation).

--driver sim   runs the simulated robot: a procedural outdoor world from --seed/--scenario that
               publishes camera, depth, odom, clock and ground truth and consumes cmd_vel.
--driver scout runs the AgileX Scout-Mini CAN driver (python-can); --emulate adds a protocol-level
               Scout-Mini emulator on the same (virtual) bus for hardware-free runs.
"""

from __future__ import annotations

import argparse
import importlib

from shared.runner import Node

DRIVERS = {"sim": "services.base_driver.sim.node", "scout": "services.base_driver.scout.node"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--driver", choices=sorted(DRIVERS), default="sim",
                        help="which base: the MuJoCo simulation or the real Scout-Mini over CAN (default %(default)s)")
    for name, module_name in DRIVERS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        module.add_arguments(parser.add_argument_group(f"--driver {name}"))


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    module = importlib.import_module(DRIVERS[args.driver])
    return module.build_node(args, cfg)
