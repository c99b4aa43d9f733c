"""`ezreal status`: every alive service (from liveliness tokens) with its health counters, and,
where a supervisor runs the stack (`ezreal up`), every role it runs, alive or not: a role whose
process keeps dying shows as crash-looping with its restart count and last exit code, instead of
silently missing from the list.

`--role ROLE` exits 0 only if ROLE is alive and answers its health query, 1 otherwise: the
health check of a container (compose.yaml) or a script.
"""

from __future__ import annotations

import argparse
import json

from ezreal.argtypes import seconds
from ezreal.common import add_bus_arguments, client_session, key_chunk
from shared import keys
from shared.codec import DecodeError, decode
from shared.messages import Health


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("status", help="list alive services and their health", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--timeout", type=seconds, default=1.5,
                        help="seconds to wait for replies (default %(default)s)")
    parser.add_argument("--role", default=None, metavar="ROLE", dest="check_role", type=key_chunk,
                        help="only this role; exit code 0 if it is alive and answers its health query, else 1")
    parser.set_defaults(func=_run)


def collect(session, robot: str, timeout: float, role: str = "*") -> list[dict]:
    services = []
    for reply in session.liveliness().get(keys.alive_pattern(robot, role), timeout=timeout):
        if reply.ok is None:
            continue
        try:
            _, role_, impl = keys.parse_alive(str(reply.ok.key_expr))
        except ValueError:
            continue
        entry: dict = {"role": role_, "impl": impl, "health": None}
        for h in session.get(keys.health(robot, role_, impl), timeout=timeout):
            if h.ok is not None:
                try:
                    entry["health"] = decode(h.ok.payload.to_bytes(), Health).model_dump(mode="json")
                except DecodeError as exc:
                    entry["health_error"] = exc.reason
        services.append(entry)
    return sorted(services, key=lambda e: (e["role"], e["impl"]))


def supervisor_state(session, robot: str, timeout: float) -> dict | None:
    """The supervisor's own view (ezreal.ops.supervisor: state, restarts, last exit per service), or
    None where no supervisor runs this robot."""
    import zenoh

    from ezreal.ops.supervisor import control_key

    for reply in session.get(control_key(robot), payload=json.dumps({"cmd": "status"}), timeout=timeout,
                             consolidation=zenoh.ConsolidationMode.NONE):
        if reply.ok is not None:
            try:
                state = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return None
            return state if state.get("ok") else None
    return None


def merge(services: list[dict], supervisor: dict | None) -> tuple[list[dict], list[dict]]:
    """(alive services with the supervisor's state and restarts where it runs them, the supervised
    roles that are not alive: crash-looping, restarting, starting or stopped)."""
    supervised = {s["role"]: {"name": name, **s} for name, s in (supervisor or {}).get("services", {}).items()
                  if s.get("role")}
    alive_roles = set()
    for e in services:
        s = supervised.get(e["role"])
        e["state"] = "alive" if s is None or s.get("state") in ("running", "crash-looping") else s["state"]
        e["restarts"] = s.get("restarts", 0) if s is not None else None
        alive_roles.add(e["role"])
    down = [{"role": role, "impl": s.get("impl") or "-", "state": s.get("state", "?"),
             "restarts": s.get("restarts", 0), "last_exit": s.get("last_exit"), "log": s.get("log")}
            for role, s in sorted(supervised.items()) if role not in alive_roles]
    return services, down


def problems(services: list[dict]) -> list[str]:
    """One line per service that holds a goal it cannot act on (health.extra.goal_error: e.g. a
    prompt the perception encoder cannot ground), so the table is not the only thing a user sees."""
    return [f"{e['role']}: goal rejected: {err}" for e in services
            if (err := ((e.get("health") or {}).get("extra") or {}).get("goal_error"))]


def _run(args: argparse.Namespace) -> int:
    role = args.check_role or "*"
    with client_session(args) as session:
        services = collect(session, args.robot, args.timeout, role)
        supervisor = supervisor_state(session, args.robot, min(args.timeout, 1.0))
    services, down = merge(services, supervisor)
    if args.check_role:
        down = [d for d in down if d["role"] == args.check_role]
    healthy = any(s["health"] is not None for s in services)
    if args.json:
        print(json.dumps({"robot": args.robot, "services": services, "down": down,
                          "supervisor": supervisor is not None}, indent=2))
        return 0 if healthy or not args.check_role else 1
    if not services and not down:
        print(f"no services alive for robot {args.robot!r}" + (f" in role {args.check_role!r}" if args.check_role
                                                               else ""))
        return 1 if args.check_role else 0
    print(f"{'ROLE':<12} {'IMPL':<14} {'STATE':<13} {'RESTARTS':>8} {'PID':>7} {'UP s':>8} {'IN':>8} {'IN Hz':>7} "
          f"{'OUT':>8} {'OUT Hz':>7} {'DROP':>6} {'BAD':>5} {'LOOP ms':>8} {'LAT ms':>8}")
    for e in services:
        h = e["health"] or {}
        rates = h.get("rates_hz", {})
        hz_in = sum(v for k, v in rates.items() if k.startswith("in:"))
        hz_out = sum(v for k, v in rates.items() if k.startswith("out:"))
        restarts = "-" if e["restarts"] is None else e["restarts"]
        print(f"{e['role']:<12} {e['impl']:<14} {e['state']:<13} {restarts:>8} {h.get('pid', '-'):>7} "
              f"{h.get('uptime_s', 0):>8.1f} {h.get('msgs_in', 0):>8} {hz_in:>7.1f} {h.get('msgs_out', 0):>8} "
              f"{hz_out:>7.1f} {h.get('drops', 0):>6} {h.get('decode_errors', 0):>5} "
              f"{h.get('loop_period_ms', 0):>8.1f} {h.get('latency_ms', 0):>8.1f}")
    for line in problems(services):
        print(line)
    for d in down:
        exit_ = f"last exit {d['last_exit']}" if d.get("last_exit") is not None else ""
        print(f"{d['role']:<12} {d['impl']:<14} {d['state']:<13} {d['restarts']:>8}   {exit_}  log {d['log']}")
    print("per-stream rates and decode errors by reason: ezreal status --json (health.rates_hz, health.extra)")
    return 0 if healthy or not args.check_role else 1
