"""Options and helpers shared by commands that talk to the bus."""

from __future__ import annotations

import argparse
import os


def add_bus_arguments(parser: argparse.ArgumentParser, default_profile: str = "robot") -> None:
    g = parser.add_argument_group("bus")
    g.add_argument("--robot", default=os.environ.get("EZREAL_ROBOT", "scout"),
                   help="robot name: keys live under ezreal/<robot>/ (env EZREAL_ROBOT; default %(default)s)")
    g.add_argument("--profile", default=default_profile,
                   help="Zenoh profile file config/zenoh/<profile>.json5 (default %(default)s)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; overrides the profile)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; overrides the profile)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None,
                   help="Zenoh session mode (overrides the profile)")
    from ezreal import tls

    tls.add_arguments(g)


def zenoh_overrides(args: argparse.Namespace) -> dict:
    from ezreal import tls

    return {"connect": args.connect, "listen": args.listen, "mode": args.mode,
            "settings": tls.settings_from_args(args)}


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("configuration")
    g.add_argument("--config", default=None, metavar="FILE",
                   help="JSON5 file merged over config/defaults/*.json5 (env EZREAL_CONFIG)")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one config value, value in JSON5 (repeatable), e.g. --set planner.max_speed=0.8")
