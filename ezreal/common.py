"""Options and helpers shared by commands that talk to the bus.

Every command that needs a router waits for it a bounded time (`--wait`, default
shared.bus.ROUTER_WAIT_S, env EZREAL_ROUTER_WAIT) and then fails with one line that says how to
start one (shared.bus.BusUnavailable, printed by ezreal.cli). A user error inside a command is a
UsageError: one line on stderr, exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from typing import Any

# The --set example of every help text: a real key (tests/test_cli.py parses every example).
SET_EXAMPLE = "planner.follower.max_linear=0.8"


class UsageError(Exception):
    """A mistake of the user's (a bad argument, a blank prompt): one line, exit code 2."""


def key_chunk(value: str) -> str:
    """argparse type of a robot or role name: one key chunk (letters, digits, '_' or '-')."""
    from shared.keys import chunk

    try:
        return chunk("name", value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} must be letters, digits, '_' or '-'") from None


def add_wait_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    from ezreal.argtypes import seconds_or_zero

    parser.add_argument("--wait", type=seconds_or_zero, default=None, metavar="S",
                        help="seconds to wait for the Zenoh router before giving up (default "
                             "$EZREAL_ROUTER_WAIT or 5)")


def add_bus_arguments(parser: argparse.ArgumentParser, default_profile: str = "robot") -> None:
    g = parser.add_argument_group("bus")
    g.add_argument("--robot", default=os.environ.get("EZREAL_ROBOT", "scout"), type=key_chunk,
                   help="robot name: keys live under ezreal/<robot>/ (env EZREAL_ROBOT; default %(default)s)")
    g.add_argument("--profile", default=default_profile,
                   help="Zenoh profile file config/zenoh/<profile>.json5 (default %(default)s)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; overrides the profile)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; overrides the profile)")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None,
                   help="Zenoh session mode (overrides the profile)")
    add_wait_argument(g)
    from ezreal.ops import tls

    tls.add_arguments(g)


def zenoh_overrides(args: argparse.Namespace) -> dict:
    from ezreal.ops import tls

    return {"connect": args.connect, "listen": args.listen, "mode": args.mode,
            "settings": tls.settings_from_args(args)}


@contextlib.contextmanager
def client_session(args: argparse.Namespace) -> Iterator[Any]:
    """A short-lived session of the command's profile, opened once the router answers (--wait)."""
    from shared.bus import open_session, zenoh_config

    conf = zenoh_config(args.profile, **zenoh_overrides(args))
    with open_session(conf, getattr(args, "wait", None)) as session:
        yield session


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("configuration")
    g.add_argument("--config", default=None, metavar="FILE",
                   help="JSON5 file merged over config/defaults/*.json5 (env EZREAL_CONFIG)")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help=f"override one config value, value in JSON5 (repeatable; unknown sections and keys are "
                        f"errors), e.g. --set {SET_EXAMPLE}")


def nonblank(option: str, value: str | None) -> str | None:
    """`value` stripped, or UsageError when it holds only blanks (a prompt that names nothing)."""
    if value is None:
        return None
    if not value.strip():
        raise UsageError(f"{option}: a blank value names nothing")
    return value.strip()
