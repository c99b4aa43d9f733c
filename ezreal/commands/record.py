"""`ezreal record`: every stream of the robot into one MCAP file; `ezreal record info FILE`.

record      one channel per stream, the payload bytes exactly as they were on the bus, each channel's
            schema (the pydantic model's JSON schema and its schema version), the receive time
            (MCAP log_time) and the publisher's stamp (publish_time). Chunked (lz4 by default) and
            indexed; a chunk goes to disk as soon as it is full or --flush seconds old, so a recorder
            killed even with SIGKILL leaves a file the mcap reader opens, up to its last chunk.
            Stops after --duration, on Ctrl-C or SIGTERM, and then writes the summary.
info FILE   channels, message counts, rates, sizes and duration; whether the file was finished, and
            the recorder's counters (dropped, malformed payloads by reason).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

from ezreal.argtypes import seconds
from ezreal.common import UsageError, add_bus_arguments, client_session
from shared.streams import STREAMS


def stream_list(value: str) -> list[str]:
    """argparse type of --streams/--only/--exclude: comma-separated stream names of the catalogue."""
    names = [v.strip() for v in value.split(",") if v.strip()]
    if not names:
        raise argparse.ArgumentTypeError("names no stream")
    unknown = [n for n in names if n not in STREAMS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown stream {unknown[0]!r}; known: {', '.join(sorted(STREAMS))}")
    return names


def default_out(robot: str) -> Path:
    return Path("out/recordings") / f"{robot}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record the bus into an MCAP file; `record info FILE` describes one",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--streams", type=stream_list, action="extend", default=None, metavar="S[,S...]",
                   help="record only these streams (comma-separated, repeatable; default: every stream)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="the MCAP file (default out/recordings/<robot>-<date>-<time>.mcap)")
    p.add_argument("--duration", type=seconds, default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C or SIGTERM)")
    p.add_argument("--compression", choices=["lz4", "zstd", "none"], default="lz4",
                   help="chunk compression (default %(default)s: the cheapest on CPU)")
    p.add_argument("--flush", type=seconds, default=1.0, metavar="S",
                   help="write the open chunk at least every S seconds: what a killed recorder can lose "
                        "(default %(default)s)")
    p.set_defaults(func=_record)
    isub = p.add_subparsers(dest="record_cmd", metavar="ACTION", required=False)
    i = isub.add_parser("info", help="channels, counts, rates and duration of a recording")
    i.add_argument("file", type=Path, help="an MCAP file written by `ezreal record`")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=_info)


def _record(args: argparse.Namespace) -> int:
    from ezreal.recording.recorder import Recorder

    out = args.out or default_out(args.robot)
    if out.exists() and out.is_dir():
        raise UsageError(f"--out {out}: is a folder, give a file name")
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    with client_session(args) as session:
        rec = Recorder(session, args.robot, out, streams=set(args.streams) if args.streams else None,
                       compression=args.compression, flush_s=args.flush)
        print(f"recording ezreal/{args.robot}/** to {out}", file=sys.stderr, flush=True)
        stop.wait(args.duration)
        stats = rec.stop()
    bad = sum(stats["malformed"].values())
    print(f"recorded {stats['written']} messages in {stats['duration_s']:.1f} s to {out} "
          f"({stats['dropped']} dropped, {bad} malformed{': ' + json.dumps(stats['malformed']) if bad else ''})",
          file=sys.stderr)
    if stats["write_error"]:
        raise UsageError(f"writing {out} failed: {stats['write_error']}")
    return 0


def _info(args: argparse.Namespace) -> int:
    from ezreal.recording.reader import RecordingError, summarize

    if not args.file.is_file():
        raise UsageError(f"{args.file}: no such file")
    try:
        s = summarize(args.file)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    mb = s["file_bytes"] / 1e6
    state = "finished" if s["complete"] else f"NOT finished (recorder killed?), read up to its last chunk: {s['stop']}"
    print(f"{s['path']}: {mb:.1f} MB, {s['messages']} messages, {s['duration_s']:.2f} s, {state}")
    if s["duration_s"] > 0:
        print(f"size per minute: {mb * 60 / s['duration_s']:.1f} MB/min")
    rec = s["recording"]
    if rec:
        print(f"robot {rec.get('robot', '?')}, streams {rec.get('streams', '?')}, compression "
              f"{rec.get('compression', '?')}")
    print(f"{'STREAM':<22} {'MODEL':<18} {'V':>2} {'COUNT':>7} {'RATE Hz':>8} {'MB':>8}")
    for c in s["channels"]:
        print(f"{c['stream']:<22} {c['model']:<18} {c['schema_version']:>2} {c['count']:>7} {c['rate_hz']:>8.2f} "
              f"{c['bytes'] / 1e6:>8.2f}")
    r = s["recorder"]
    if r:
        print(f"recorder: received {r.get('received')}, written {r.get('written')}, dropped {r.get('dropped')}, "
              f"malformed {r.get('malformed') or 0}")
    return 0
