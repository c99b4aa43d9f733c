"""`ezreal view`: a Rerun picture of the live bus or of a recording, on the messages' stamps.

  ezreal view --from run.mcap --save run.rrd    a recording into an .rrd file, no window (CI, sharing);
                                                open it later with `rerun run.rrd`
  ezreal view --from run.mcap --web             the same in the web viewer (URL printed; Ctrl-C ends)
  ezreal view --web                             the live bus of --robot
  ezreal view --web --grpc-port 9877 --web-port 9091
                                                a second web view beside one on the usual ports
  ezreal view --save live.rrd --duration 60     the live bus for a minute into a file
  ezreal view --from run.mcap --exclude camera/rgb,camera/depth --save light.rrd
                                                the top-down picture and timelines without the images
  ezreal view --from run.mcap --since 52 --until 54 --save late.rrd
                                                two seconds late in a run, with the trail and rays so far

What it shows: the camera image with every pyramid level's saliency as a heat map on an absolute
scale (0..1, colour bar under scale/, never rescaled per image), the anchor, visibility and prompt;
top-down in the REP-103 world frame the occupancy grid, every frontier and the chosen one, goal,
planned path, the robot's trail, the fused heading, memory's keyframe rays (committed, provisional),
every visible sighting's ray and the target estimate; timelines of
behaviour state, visibility, heading confidence and cmd_vel, transitions as text; in simulation the
ground truth (episode/events) under world/ground_truth. Timelines: sim_time or wall_time (the
stamps), frame (camera seq), message (one step per message).

rerun-sdk is an optional extra: pip install 'ezreal[view]'. Rerun's usage analytics are turned off
(`rerun analytics disable`) before anything is logged. A sink that cannot be set up (a port in use,
a --save folder missing or not writable, no Rerun viewer to spawn) is one line naming the option,
exit code 2; Ctrl-C during --from stops the conversion, finishes the outputs and exits with 130.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ezreal.argtypes import finite, positive
from ezreal.commands.record import stream_list
from ezreal.common import UsageError, add_bus_arguments, client_session

EXTRA = "view"
EXIT_INTERRUPTED = 130  # what ezreal.cli returns on KeyboardInterrupt: 128 + SIGINT
GRPC_PORT = 9876        # Rerun's usual gRPC port (ezreal.view.sink.GRPC_PORT; not imported: rerun may be missing)


def _port(value: str, lowest: int) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a port number") from None
    if not lowest <= n <= 65535:
        raise argparse.ArgumentTypeError(f"{value!r} must be a port between {lowest} and 65535")
    return n


def port(value: str) -> int:
    """argparse type of --grpc-port: a TCP port, 1..65535. Found in review: an out-of-range port
    reached Rerun and ended in an OverflowError traceback."""
    return _port(value, 1)


def port_or_zero(value: str) -> int:
    """argparse type of --web-port: 0 (a free one) or a TCP port."""
    return _port(value, 0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="a Rerun view of the live bus or of a recording (--save FILE.rrd, --web)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="FILE",
                   help="an MCAP file written by `ezreal record` (default: the live bus)")
    p.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="write an .rrd file, without opening a viewer")
    p.add_argument("--web", action="store_true", help="serve the web viewer (its address is printed)")
    p.add_argument("--web-port", type=port_or_zero, default=0,
                   help="HTTP port of the web viewer (default 0: a free one)")
    p.add_argument("--grpc-port", type=port, default=GRPC_PORT,
                   help="--web: the port of the gRPC server the viewer reads from (default %(default)s)")
    p.add_argument("--duration", type=positive, default=None, metavar="S",
                   help="live: stop after S seconds (default: until Ctrl-C or SIGTERM)")
    p.add_argument("--only", type=stream_list, action="extend", default=None, metavar="S[,S...]",
                   help="show only these streams (comma-separated, repeatable)")
    p.add_argument("--exclude", type=stream_list, action="extend", default=None, metavar="S[,S...]",
                   help="leave these streams out, e.g. camera/rgb,camera/depth for a light file of a long run")
    p.add_argument("--since", type=finite, default=None, metavar="T",
                   help="log only messages stamped at or after T (s; the picture still holds what came before: "
                        "trail, rays, state)")
    p.add_argument("--until", type=finite, default=None, metavar="T", help="log only messages stamped at or before T")
    add_bus_arguments(p)
    p.set_defaults(func=_view)


def _check(args: argparse.Namespace) -> None:
    if args.source is not None and not args.source.is_file():
        raise UsageError(f"{args.source}: no such file")
    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise UsageError(f"--save {args.save}: give a file name ending in .rrd")
        if args.save.is_dir():
            raise UsageError(f"--save {args.save}: is a folder, give a file name")
        _check_save_folder(args.save)
    if args.source is not None and args.duration is not None:
        raise UsageError("--duration is for the live bus, not --from")
    for name in ("since", "until"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise UsageError(f"--{name} {v}: give a finite time in seconds")
    if args.since is not None and args.until is not None and args.since > args.until:
        raise UsageError(f"--since {args.since} is after --until {args.until}")


def _check_save_folder(save: Path) -> None:
    """--save's folder must exist and be writable: said before anything is converted (Found in
    review: a missing folder was a RuntimeError traceback from Rerun)."""
    folder = save.parent
    if not folder.is_dir():
        raise UsageError(f"--save {save}: folder {folder} does not exist" if not folder.exists()
                         else f"--save {save}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"--save {save}: folder {folder} is not writable")


@contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT and SIGTERM set `stop` while the view runs; the handlers before are put back after."""
    before = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def _rerun_missing() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return True
    return False


def _view(args: argparse.Namespace) -> int:
    _check(args)
    if _rerun_missing():
        raise UsageError(f"rerun-sdk is not installed: pip install 'ezreal[{EXTRA}]' (the optional extra {EXTRA!r})")
    from ezreal.view.sink import AnalyticsError, SinkError, Viewer, open_stream

    stop = threading.Event()
    try:
        rec, url = open_stream(save=args.save, web=args.web, web_port=args.web_port, grpc_port=args.grpc_port)
    except (AnalyticsError, SinkError) as exc:
        raise UsageError(str(exc)) from None
    if url:
        print(f"web viewer serving {url} (open the printed HTTP address; Ctrl-C ends)", file=sys.stderr, flush=True)
    viewer = Viewer(rec, only=None if args.only is None else frozenset(args.only),
                    exclude=frozenset(args.exclude or ()), since=args.since, until=args.until)
    with _stop_on_signals(stop):
        try:
            stats = _run(args, viewer, stop)
            print(f"logged {stats['logged']} messages {stats['by_stream']}"
                  f"{', malformed ' + str(stats['malformed']) if stats['malformed'] else ''}"
                  f"{' to ' + str(args.save) if args.save else ''}", file=sys.stderr, flush=True)
            if stats.get("interrupted"):
                print("interrupted: the conversion stopped early", file=sys.stderr, flush=True)
                return EXIT_INTERRUPTED
            if args.web:  # the server lives as long as this process
                stop.wait()
        finally:
            rec.flush()
            rec.disconnect()
    return 0


def _run(args: argparse.Namespace, viewer: object, stop: threading.Event) -> dict:
    """The recording (stops at `stop`: Ctrl-C) or the live bus into the viewer; the stats."""
    from ezreal.recording.reader import RecordingError
    from ezreal.view.sink import from_recording, live

    if args.source is not None:
        try:
            return from_recording(args.source, viewer, stop)
        except RecordingError as exc:
            raise UsageError(str(exc)) from None
    with client_session(args) as session:
        print(f"viewing ezreal/{args.robot}/**", file=sys.stderr, flush=True)
        return live(session, args.robot, viewer, stop, args.duration)
