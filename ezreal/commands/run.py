"""`ezreal run ROLE`: run one service as this process.

Each role's package exposes services/<role>/cli.py with `add_arguments(parser)` and
`build_node(args, cfg) -> Node`; this command adds the bus, config and clock options every service
shares and hands the node to the runner. It waits `--wait` seconds for the router; what a user got
wrong (no router, a bad configuration, an encoder that is not one) ends in one line and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib

from ezreal.common import add_bus_arguments, add_config_arguments, zenoh_overrides

ROLES = ("base_driver", "camera", "perception", "memory", "planner")


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("run", help="run one service (base_driver, camera, perception, memory, planner)",
                            description="Run one service in this process until SIGINT/SIGTERM.")
    roles = parser.add_subparsers(dest="role", metavar="ROLE", required=True)
    for role in ROLES:
        try:
            module = importlib.import_module(f"services.{role}.cli")
        except ModuleNotFoundError as exc:
            if exc.name != f"services.{role}.cli":
                raise
            continue  # role not built into this checkout
        p = roles.add_parser(role, help=(module.__doc__ or role).strip().splitlines()[0],
                             description=module.__doc__)
        add_bus_arguments(p)
        add_config_arguments(p)
        p.add_argument("--clock", choices=["wall", "sim"], default="wall",
                       help="time source: wall clock (robot) or the simulator's clock stream (lockstep)")
        module.add_arguments(p)
        p.set_defaults(func=_run, role_module=module)


def _check_perception(args: argparse.Namespace, cfg: dict) -> None:
    """The encoder name, before the node is built (which would only miss its thresholds)."""
    from services.perception.encoders import check_name

    check_name(args.encoder or cfg.get("perception", {}).get("encoder", "compact"))


# Checks a role's own parser cannot make, run before anything is built or connected.
PRECHECKS = {"perception": _check_perception}


def _run(args: argparse.Namespace) -> int:
    from shared.config import load_config
    from shared.runner import serve

    cfg = load_config(args.config, args.overrides)
    if args.role in PRECHECKS:
        PRECHECKS[args.role](args, cfg)
    node = args.role_module.build_node(args, cfg)
    return serve(node, robot=args.robot, profile=args.profile, zenoh_overrides=zenoh_overrides(args),
                 clock_kind=args.clock, wait_s=args.wait)
