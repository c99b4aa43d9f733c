"""`ezreal view`: a Rerun picture of the live bus or of a recording, on the messages' stamps.

  ezreal view --from run.mcap --save run.rrd    a recording into an .rrd file, no window (CI, sharing);
                                                open it later with `rerun run.rrd`
  ezreal view --from run.mcap --web             the same in the web viewer (URL printed; Ctrl-C ends)
  ezreal view --web                             the live bus of --robot
  ezreal view --save live.rrd --duration 60     the live bus for a minute into a file

What it shows: the camera image with every pyramid level's saliency as a heat map on an absolute
scale (0..1, colour bar under scale/, never rescaled per image), the anchor, visibility and prompt;
top-down in the REP-103 world frame the occupancy grid, chosen frontier, goal, planned path, the
robot's trail, the fused heading, every visible sighting's ray and the target estimate; timelines of
behaviour state, visibility, heading confidence and cmd_vel, transitions as text; in simulation the
ground truth (episode/events) under world/ground_truth. Timelines: sim_time or wall_time (the
stamps), frame (camera seq), message (one step per message).

rerun-sdk is an optional extra: pip install 'ezreal[view]'. Rerun's usage analytics are turned off
(`rerun analytics disable`) before anything is logged.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from ezreal.commands.record import positive
from ezreal.common import UsageError, add_bus_arguments, client_session

EXTRA = "view"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="a Rerun view of the live bus or of a recording (--save FILE.rrd, --web)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="source", type=Path, default=None, metavar="FILE",
                   help="an MCAP file written by `ezreal record` (default: the live bus)")
    p.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="write an .rrd file, without opening a viewer")
    p.add_argument("--web", action="store_true", help="serve the web viewer (its address is printed)")
    p.add_argument("--web-port", type=int, default=0, help="HTTP port of the web viewer (default: a free one)")
    p.add_argument("--duration", type=positive, default=None, metavar="S",
                   help="live: stop after S seconds (default: until Ctrl-C or SIGTERM)")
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
    if args.source is not None and args.duration is not None:
        raise UsageError("--duration is for the live bus, not --from")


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
    from ezreal.recording.reader import RecordingError
    from ezreal.view.sink import AnalyticsError, Viewer, from_recording, live, open_stream

    stop = threading.Event()
    try:
        rec, url = open_stream(save=args.save, web=args.web, web_port=args.web_port)
    except AnalyticsError as exc:
        raise UsageError(str(exc)) from None
    if url:
        print(f"web viewer serving {url} (open the printed HTTP address; Ctrl-C ends)", file=sys.stderr, flush=True)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    viewer = Viewer(rec)
    try:
        if args.source is not None:
            try:
                stats = from_recording(args.source, viewer)
            except RecordingError as exc:
                raise UsageError(str(exc)) from None
        else:
            with client_session(args) as session:
                print(f"viewing ezreal/{args.robot}/**", file=sys.stderr, flush=True)
                stats = live(session, args.robot, viewer, stop, args.duration)
        print(f"logged {stats['logged']} messages {stats['by_stream']}"
              f"{', malformed ' + str(stats['malformed']) if stats['malformed'] else ''}"
              f"{' to ' + str(args.save) if args.save else ''}", file=sys.stderr, flush=True)
        if args.web:  # the server lives as long as this process
            stop.wait()
    finally:
        rec.flush()
        rec.disconnect()
    return 0
