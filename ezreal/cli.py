"""`ezreal` entry point. Each module in ezreal/commands/ contributes subcommands via
`register(subparsers)`, so adding a command never means editing this file."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

# MuJoCo picks its GL backend at import; headless EGL must be chosen before anything imports it.
os.environ.setdefault("MUJOCO_GL", "egl")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ezreal",
        description="EZREAL: zero-shot outdoor navigation toward distant targets, as Zenoh services.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    from ezreal import commands

    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"ezreal.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from shared.config import ConfigError

    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"ezreal: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
