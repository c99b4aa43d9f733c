"""`ezreal status`: every alive service (from liveliness tokens) with its health counters."""

from __future__ import annotations

import argparse
import json

from ezreal.common import add_bus_arguments
from ezreal.introspect import client_session
from shared import keys
from shared.codec import DecodeError, decode
from shared.messages import Health


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("status", help="list alive services and their health", description=__doc__)
    add_bus_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--timeout", type=float, default=1.5, help="seconds to wait for replies (default %(default)s)")
    parser.set_defaults(func=_run)


def collect(session, robot: str, timeout: float) -> list[dict]:
    services = []
    for reply in session.liveliness().get(keys.alive_pattern(robot), timeout=timeout):
        if reply.ok is None:
            continue
        try:
            _, role, impl = keys.parse_alive(str(reply.ok.key_expr))
        except ValueError:
            continue
        entry: dict = {"role": role, "impl": impl, "health": None}
        for h in session.get(keys.health(robot, role, impl), timeout=timeout):
            if h.ok is not None:
                try:
                    entry["health"] = decode(h.ok.payload.to_bytes(), Health).model_dump(mode="json")
                except DecodeError as exc:
                    entry["health_error"] = exc.reason
        services.append(entry)
    return sorted(services, key=lambda e: (e["role"], e["impl"]))


def _run(args: argparse.Namespace) -> int:
    with client_session(args) as session:
        services = collect(session, args.robot, args.timeout)
    if args.json:
        print(json.dumps({"robot": args.robot, "services": services}, indent=2))
        return 0
    if not services:
        print(f"no services alive for robot {args.robot!r}")
        return 0
    print(f"{'ROLE':<12} {'IMPL':<14} {'PID':>7} {'UP s':>8} {'IN':>8} {'IN Hz':>7} {'OUT':>8} {'OUT Hz':>7} "
          f"{'DROP':>6} {'BAD':>5} {'LOOP ms':>8} {'LAT ms':>8}")
    for e in services:
        h = e["health"] or {}
        rates = h.get("rates_hz", {})
        hz_in = sum(v for k, v in rates.items() if k.startswith("in:"))
        hz_out = sum(v for k, v in rates.items() if k.startswith("out:"))
        print(f"{e['role']:<12} {e['impl']:<14} {h.get('pid', '-'):>7} {h.get('uptime_s', 0):>8.1f} "
              f"{h.get('msgs_in', 0):>8} {hz_in:>7.1f} {h.get('msgs_out', 0):>8} {hz_out:>7.1f} "
              f"{h.get('drops', 0):>6} {h.get('decode_errors', 0):>5} {h.get('loop_period_ms', 0):>8.1f} "
              f"{h.get('latency_ms', 0):>8.1f}")
    print("per-stream rates: ezreal status --json (health.rates_hz)")
    return 0
