"""`ezreal router`: the Zenoh router every service on the robot (and a remote perception host)
connects to. A Python session in router mode is enough: no plugins are needed (zenoh note §1.9)."""

from __future__ import annotations

import argparse

from ezreal.common import add_bus_arguments, zenoh_overrides
from shared.runner import Node, NodeContext, serve


class RouterNode(Node):
    """Holds the router session open and declares its presence, so `ezreal status` lists it."""

    role = "router"
    impl = "zenoh"
    period_s = 0.5
    follows_sim_clock = False
    exclusive = False  # a robot may run several routers (e.g. one per network interface)

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx

    def step(self) -> None:
        pass


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("router", help="run the Zenoh router the services connect to",
                            description=__doc__)
    add_bus_arguments(parser, default_profile="router")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ezreal.ops import acl_audit

    acl_audit.install()  # zenoh's own log, with access-control refusals as warnings (docs/deployment.md)
    return serve(RouterNode(), robot=args.robot, profile=args.profile, zenoh_overrides=zenoh_overrides(args),
                 wait_s=args.wait)
