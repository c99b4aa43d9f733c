"""`ezreal` entry point. Each module in ezreal/commands/ contributes subcommands via
`register(subparsers)`, so adding a command never means editing this file.

A user error never ends in a traceback: a bad argument, a bad configuration (ConfigError), no
router (BusUnavailable), a UsageError raised by a command, a file that cannot be read or written,
each prints one line `ezreal <command>: <what is wrong>` on stderr and exits with 2. Anything else
is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

# MuJoCo picks its GL backend at import; headless EGL must be chosen before anything imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

from ezreal.common import UsageError

EXIT_USAGE = 2


class ArgumentError(UsageError):
    """An argument the parser rejected; its message names the command, e.g. `ezreal swap: ...`."""


class Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage and exiting: main() prints one line, and
    code that only checks an argument list (the supervisor, before a swap) gets the reason."""

    def error(self, message: str):
        raise ArgumentError(f"{self.prog}: {message} (see {self.prog} --help)")


def version() -> str:
    from importlib import metadata

    try:
        ours = metadata.version("ezreal")
    except metadata.PackageNotFoundError:
        ours = "unknown (not installed)"
    try:
        zenoh = metadata.version("eclipse-zenoh")
    except metadata.PackageNotFoundError:
        zenoh = "?"
    return f"ezreal {ours} (eclipse-zenoh {zenoh}, Python {sys.version.split()[0]})"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole CLI; with `only`, just the command of that name when a module of that name defines
    it (`ezreal status` then imports no simulator, encoder or CAN code: a container healthcheck runs
    it every few seconds)."""
    parser = Parser(
        prog="ezreal",
        description="EZREAL: zero-shot outdoor navigation toward distant targets, as Zenoh services.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=version(),
                        help="print the version (and Zenoh's and Python's) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    from ezreal import commands

    names = sorted(info.name for info in pkgutil.iter_modules(commands.__path__))
    for name in [only] if only in names else names:
        importlib.import_module(f"ezreal.commands.{name}").register(sub)
    if only in names and only not in sub.choices:  # that module defines other commands: all of them
        return build_parser()
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv == ["--version"]:  # without importing every command first
        print(version())
        return 0
    from shared.allocator import keep_freed_memory

    keep_freed_memory()  # before any large allocation: a fifth of a perception frame was page faults
    from shared.bus import BusUnavailable
    from shared.config import ConfigError

    first = argv[0] if argv and not argv[0].startswith("-") else None
    try:
        args = build_parser(first).parse_args(argv)
    except ArgumentError as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as exc:  # a --set default read while the parser is built
        print(f"ezreal: configuration error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    who = f"ezreal {args.command}"
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"{who}: configuration error: {exc}", file=sys.stderr)
    except (BusUnavailable, UsageError) as exc:
        print(f"{who}: {exc}", file=sys.stderr)
    except OSError as exc:  # a path given on the command line: missing, unreadable, not writable
        print(f"{who}: {exc.strerror or exc}{f': {exc.filename}' if exc.filename else ''}", file=sys.stderr)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        import zenoh

        if not isinstance(exc, zenoh.ZError):
            raise
        from shared.bus import zenoh_reason

        print(f"{who}: zenoh: {zenoh_reason(exc)}", file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
