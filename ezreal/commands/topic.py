"""`ezreal topic list|echo|hz|pub`: look at and poke the streams, like `ros2 topic`.

Messages are decoded (and, for pub, validated) through the same models the services use, so what
`echo` prints and `pub` accepts is exactly what crosses the bus.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import deque

from pydantic import ValidationError

from ezreal.argtypes import hertz_or_zero, seconds, seconds_or_zero
from ezreal.common import add_bus_arguments, client_session
from ezreal.ops.introspect import summarised
from shared import keys
from shared.codec import DecodeError, decode
from shared.streams import STREAMS
from shared.streams import get as get_stream


def _stream_arg(value: str) -> str:
    try:
        get_stream(value)
    except KeyError as exc:
        raise argparse.ArgumentTypeError(str(exc.args[0])) from None
    return value


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("topic", help="list, echo, measure or publish streams", description=__doc__)
    tsub = parser.add_subparsers(dest="topic_cmd", metavar="ACTION", required=True)

    p = tsub.add_parser("list", help="list the streams, their message models and QoS")
    add_bus_arguments(p)
    p.add_argument("--active", type=seconds_or_zero, default=0.0, metavar="SECONDS",
                   help="also listen this long and show which streams carry data, with their rates")
    p.set_defaults(func=_list)

    p = tsub.add_parser("echo", help="print decoded messages of a stream (arrays summarised)")
    add_bus_arguments(p)
    p.add_argument("stream", type=_stream_arg, help="stream name, e.g. odom or camera/rgb")
    p.add_argument("--count", type=int, default=0, help="stop after N messages (0 = until Ctrl-C)")
    p.add_argument("--timeout", type=seconds_or_zero, default=0.0,
                   help="give up after this many seconds (0 = never); exit code 1 if nothing arrived")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.set_defaults(func=_echo)

    p = tsub.add_parser("hz", help="print the message rate of a stream once a second")
    add_bus_arguments(p)
    p.add_argument("stream", type=_stream_arg, help="stream name")
    p.add_argument("--window", type=seconds, default=5.0, help="averaging window in seconds (default %(default)s)")
    p.add_argument("--duration", type=seconds_or_zero, default=0.0,
                   help="stop after this many seconds (0 = until Ctrl-C)")
    p.set_defaults(func=_hz)

    p = tsub.add_parser("pub", help="publish a message given as JSON, validated by the stream's model",
                        description="Publish JSON validated by the stream's model. cmd_vel takes "
                                    "{\"linear\": m/s, \"angular\": rad/s}; stamp defaults to now. --wait S "
                                    "bounds the wait for the router and then, again, the wait for a subscriber "
                                    "(a message nobody hears is lost).")
    add_bus_arguments(p)
    p.add_argument("stream", type=_stream_arg, help="stream name, e.g. cmd_vel")
    p.add_argument("message", help='JSON object, e.g. \'{"linear": 0.5, "angular": 0.0}\'')
    p.add_argument("--rate", type=hertz_or_zero, default=0.0, help="repeat at this rate in Hz (0 = publish once)")
    p.add_argument("--duration", type=seconds_or_zero, default=0.0,
                   help="with --rate: stop after this many seconds (0 = until Ctrl-C)")
    p.set_defaults(func=_pub)


def _list(args: argparse.Namespace) -> int:
    seen: dict[str, deque] = {}
    if args.active > 0:
        with client_session(args) as session:
            def cb(sample) -> None:
                name = keys.stream_of(args.robot, str(sample.key_expr))
                seen.setdefault(name, deque(maxlen=1000)).append(time.monotonic())

            sub = session.declare_subscriber(keys.all_streams(args.robot), cb)
            time.sleep(args.active)
            sub.undeclare()
    print(f"{'STREAM':<22} {'MODEL':<18} {'QOS':<8} {'RATE':>7}  DESCRIPTION")
    for name, s in STREAMS.items():
        rate = "-"
        if name in seen and len(seen[name]) > 1:
            t = seen[name]
            rate = f"{(len(t) - 1) / max(t[-1] - t[0], 1e-6):.1f}"
        elif name in seen:
            rate = "1 msg"
        print(f"{name:<22} {s.model.__name__:<18} {s.qos.value:<8} {rate:>7}  {s.doc}")
    return 0


def _echo(args: argparse.Namespace) -> int:
    spec = get_stream(args.stream)
    done = threading.Event()
    received = [0]
    lock = threading.Lock()

    def cb(sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), spec.model)
        except DecodeError as exc:
            print(f"# rejected: {exc.reason}", file=sys.stderr, flush=True)
            return
        with lock:
            if done.is_set():
                return
            received[0] += 1
            data = summarised(msg)
            if args.json:
                print(json.dumps(data), flush=True)
            else:
                print("---")
                for k, v in data.items():
                    print(f"{k}: {v}")
                sys.stdout.flush()
            if args.count and received[0] >= args.count:
                done.set()

    with client_session(args) as session:
        sub = session.declare_subscriber(keys.stream(args.robot, args.stream), cb)
        try:
            done.wait(args.timeout if args.timeout > 0 else None)
        finally:
            sub.undeclare()
    return 0 if received[0] else 1


def _hz(args: argparse.Namespace) -> int:
    times: deque[float] = deque(maxlen=10000)
    with client_session(args) as session:
        sub = session.declare_subscriber(keys.stream(args.robot, args.stream), lambda s: times.append(time.monotonic()))
        start = time.monotonic()
        try:
            while not args.duration or time.monotonic() - start < args.duration:
                time.sleep(1.0)
                now = time.monotonic()
                recent = [t for t in times if now - t <= args.window]
                if len(recent) > 1:
                    print(f"{args.stream}: {(len(recent) - 1) / (recent[-1] - recent[0]):.2f} Hz "
                          f"({len(recent)} msgs in {args.window:.0f} s window)", flush=True)
                else:
                    print(f"{args.stream}: no messages", flush=True)
        finally:
            sub.undeclare()
    return 0


def _pub(args: argparse.Namespace) -> int:
    spec = get_stream(args.stream)
    try:
        raw = json.loads(args.message)
    except json.JSONDecodeError as exc:
        print(f"ezreal topic pub: message is not JSON: {exc}", file=sys.stderr)
        return 2
    if not isinstance(raw, dict):
        print("ezreal topic pub: message must be a JSON object", file=sys.stderr)
        return 2
    try:
        spec.model.model_validate({"stamp": time.time(), **raw})
    except ValidationError as exc:
        for err in exc.errors():
            print(f"ezreal topic pub: field {'.'.join(map(str, err['loc']))}: {err['msg']}", file=sys.stderr)
        return 2
    from shared.bus import Bus, router_wait_s
    from shared.health import HealthCounters

    with client_session(args) as session:
        bus = Bus(session, args.robot, HealthCounters("cli", "topic-pub"))
        pub = bus.publisher(args.stream)
        deadline = time.monotonic() + router_wait_s(args.wait)
        while not pub.has_subscribers() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not pub.has_subscribers():
            print(f"ezreal topic pub: no subscriber of {args.stream} yet; publishing anyway", file=sys.stderr)
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        start = time.monotonic()
        n = 0
        try:
            while True:
                msg = spec.model.model_validate({"stamp": time.time(), **raw})
                pub.put(msg)
                n += 1
                if period == 0.0 or (args.duration and time.monotonic() - start >= args.duration):
                    break
                time.sleep(max(0.0, start + n * period - time.monotonic()))
        except KeyboardInterrupt:
            pass
        finally:
            bus.close()
    print(f"published {n} {args.stream} message(s)", file=sys.stderr)
    return 0


