"""Typed pub/sub over a Zenoh session.

- Zenoh configs come from JSON5 profiles under config/zenoh/ (router, robot, sim, test, ...), then
  environment overrides; multicast scouting is forced off whatever the file says.
- `Bus.publisher(stream)` applies the stream's QoS from the catalogue and encodes the model.
- `Bus.subscribe(stream)` returns an Inbox. Decoding happens in the subscriber's own callback thread
  and only hands the message off; a bad payload is counted and dropped there, never raised into a
  node. Depth-1 inboxes keep only the newest message (images, saliency); deeper ones queue and count
  overflow as drops. A node that rejects a message the codec let through (a JPEG whose data does not
  decode, a camera model that does not fit the frame) calls `Bus.reject()`, so both kinds show in
  health alike: decode_errors, by reason, and per stream (extra `decode_errors_by_stream`).
- `open_session()` waits a bounded time for the router and turns "cannot connect" into one
  BusUnavailable line that says how to start one, instead of a Zenoh traceback.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Generic, TypeVar

import zenoh
from pydantic import BaseModel

from shared import keys
from shared.codec import DecodeError, decode, encode
from shared.config import CONFIG_DIR, ConfigError
from shared.health import HealthCounters
from shared.log import RateLimitedLog
from shared.streams import QoS, Stream
from shared.streams import get as get_stream

M = TypeVar("M", bound=BaseModel)
log = logging.getLogger("ezreal.bus")

ZENOH_DIR = CONFIG_DIR / "zenoh"
# How long a command or service waits for its router by default (s): long enough for a router started
# a moment earlier (`ezreal router &` then a command), short enough that a typo'd endpoint fails soon.
# `--wait` on the command line, EZREAL_ROUTER_WAIT in the environment.
ROUTER_WAIT_S = 5.0
MAX_ROUTER_WAIT_S = 1e6  # the argparse --wait bound too (ezreal.argtypes.MAX_SECONDS)
# Retry period while waiting (ms): Zenoh's own default starts at 1 s, too coarse for a 5 s budget.
_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


class BusUnavailable(RuntimeError):
    """No session could be opened: no router at the endpoints, or a listener that cannot bind.
    The message is one line meant for the user."""


def router_wait_s(value: float | None = None) -> float:
    """The router wait: `value` if given, else EZREAL_ROUTER_WAIT, else ROUTER_WAIT_S."""
    if value is not None:
        return max(0.0, float(value))
    raw = os.environ.get("EZREAL_ROUTER_WAIT")
    if not raw:
        return ROUTER_WAIT_S
    try:
        wait = float(raw)
    except ValueError:
        wait = math.nan
    if not 0.0 <= wait <= MAX_ROUTER_WAIT_S:  # inf waited for ever, nan and -1 meant 0 (found in review)
        raise ConfigError(f"EZREAL_ROUTER_WAIT={raw!r} is not a number of seconds in 0..{MAX_ROUTER_WAIT_S:g}")
    return wait


def zenoh_reason(exc: BaseException) -> str:
    """Zenoh's error without the Rust source location it appends ("... at /root/.cargo/...rs:447.")."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return re.sub(r"\s+at \S+\.rs:\d+\.?$", "", text)


def _json(conf: zenoh.Config, key: str) -> object:
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


def open_session(conf: zenoh.Config, wait_s: float | None = None) -> zenoh.Session:
    """zenoh.open(conf), but a client waits up to `wait_s` for its router (retrying every 100-500 ms)
    and every failure is a BusUnavailable with one line that says what to do."""
    wait = router_wait_s(wait_s)
    mode = _json(conf, "mode") or "peer"
    connect = _json(conf, "connect/endpoints")
    endpoints = connect if isinstance(connect, list) else []
    if mode == "client":
        if not endpoints:
            raise BusUnavailable("this Zenoh profile connects to no router: pass --connect tcp/HOST:PORT")
        try:
            conf.insert_json5("connect/timeout_ms", json.dumps({"client": int(wait * 1000)}))
            if _json(conf, "connect/retry") is None:
                conf.insert_json5("connect/retry", json.dumps(_RETRY))
        except Exception as exc:
            raise ConfigError(f"zenoh config override rejected: {zenoh_reason(exc)}") from None
    try:
        return zenoh.open(conf)
    except Exception as exc:
        reason = zenoh_reason(exc)
        if mode == "client" and "connect" in reason.lower():
            raise BusUnavailable(
                f"no Zenoh router at {', '.join(map(str, endpoints))} after {wait:g} s; start one with "
                f"`ezreal router` (or the whole stack with `ezreal up`), or point --connect at yours") from None
        listen = _json(conf, "listen/endpoints")
        where = f" on {', '.join(map(str, listen))}" if isinstance(listen, list) and listen else ""
        raise BusUnavailable(f"cannot open a Zenoh {mode} session{where}: {reason}") from None


def zenoh_config(
    profile: str = "robot",
    *,
    path: str | Path | None = None,
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    settings: dict[str, object] | None = None,
) -> zenoh.Config:
    """Load a Zenoh profile. Precedence: arguments > EZREAL_ZENOH_* environment > file.

    EZREAL_ZENOH_CONFIG replaces the profile file; EZREAL_ZENOH_MODE, EZREAL_ZENOH_CONNECT and
    EZREAL_ZENOH_LISTEN (comma-separated endpoints) override single settings. `settings` maps
    config key paths to values (e.g. the TLS certificate paths from ezreal.ops.tls).
    """
    file = Path(path or os.environ.get("EZREAL_ZENOH_CONFIG") or ZENOH_DIR / f"{profile}.json5")
    if not file.exists():
        known = ", ".join(sorted(p.stem for p in ZENOH_DIR.glob("*.json5")))
        raise ConfigError(f"zenoh profile {profile!r}: no file {file} (profiles: {known})")
    try:
        conf = zenoh.Config.from_file(str(file))
    except Exception as exc:
        raise ConfigError(f"zenoh config {file}: {exc}") from None

    def env_list(name: str) -> list[str] | None:
        v = os.environ.get(name)
        return [e.strip() for e in v.split(",") if e.strip()] if v else None

    mode = mode or os.environ.get("EZREAL_ZENOH_MODE")
    connect = connect if connect is not None else env_list("EZREAL_ZENOH_CONNECT")
    listen = listen if listen is not None else env_list("EZREAL_ZENOH_LISTEN")
    try:
        if mode:
            if mode not in ("peer", "client", "router"):
                raise ConfigError(f"zenoh mode {mode!r} must be peer, client or router")
            conf.insert_json5("mode", json.dumps(mode))
        if connect is not None:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if listen is not None:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        for key, value in (settings or {}).items():
            conf.insert_json5(key, json.dumps(value))
        # Never scout the LAN: a test or a second robot must not join this graph by accident.
        conf.insert_json5("scouting/multicast/enabled", "false")
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"zenoh config override rejected: {exc}") from None
    return conf


_QOS = {
    QoS.STREAM: dict(congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.DATA),
    QoS.CONTROL: dict(
        congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True
    ),
    QoS.STATE: dict(congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.DATA),
}


class Publisher(Generic[M]):
    def __init__(self, bus: Bus, stream: Stream, key: str, *, lossless: bool = False) -> None:
        self._bus = bus
        self.stream = stream
        self.key = key
        qos = dict(_QOS[stream.qos])
        if lossless:
            qos["congestion_control"] = zenoh.CongestionControl.BLOCK
        self._pub = bus.session.declare_publisher(key, **qos)

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.stream.model):
            raise TypeError(f"{self.stream.name} carries {self.stream.model.__name__}, got {type(msg).__name__}")
        self._pub.put(encode(msg))
        self._bus.health.sent(self.stream.name)

    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


class Inbox(Generic[M]):
    """Messages of one stream, handed off by the subscriber callback to the node loop."""

    def __init__(self, bus: Bus, stream: Stream, depth: int) -> None:
        self.stream = stream
        self._bus = bus
        self._lock = threading.Lock()
        self._queue: deque[M] = deque(maxlen=max(1, depth))
        self._latest: M | None = None
        self._fresh = False
        self.count = 0

    def _push(self, msg: M) -> None:
        with self._lock:
            if len(self._queue) == self._queue.maxlen and self._queue.maxlen > 1:
                self._bus.health.dropped()
            self._queue.append(msg)
            self._latest = msg
            self._fresh = True
            self.count += 1
        self._bus.wake()

    def latest(self) -> M | None:
        """The newest message ever received (stays after take())."""
        with self._lock:
            return self._latest

    def take(self) -> M | None:
        """The newest message not yet taken, or None: the latest-only read for image streams."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            self._queue.clear()
            return self._latest

    def drain(self) -> list[M]:
        """Every queued message, oldest first: the read for command streams."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
            self._fresh = False
            return items


class Bus:
    """A node's view of one Zenoh session: typed publishers and inboxes under ezreal/<robot>/."""

    def __init__(self, session: zenoh.Session, robot: str, health: HealthCounters) -> None:
        self.session = session
        self.robot = robot
        self.health = health
        self._wake = threading.Condition()
        self._woken = False
        self._declared: list = []
        self._rlog = RateLimitedLog(log)
        self._errors_lock = threading.Lock()
        # Shown in health; its keys are set at subscribe() (a status poll copies it while callbacks
        # count, and only a dict whose size never changes is safe to copy from another thread).
        self.errors_by_stream: dict[str, int] = health.extra.setdefault("decode_errors_by_stream", {})

    def key(self, stream: str) -> str:
        return keys.stream(self.robot, stream)

    def publisher(self, stream: str, *, lossless: bool = False) -> Publisher:
        """`lossless`: block on congestion whatever the stream's QoS. For a lockstep source (the
        simulator, the camera's folder in lockstep): the loop waits for each frame anyway, so
        dropping one gains no latency and loses it for every other subscriber (a recorder, a live
        view), which lockstep's re-send does not repair once the loop's own consumer answered."""
        pub = Publisher(self, get_stream(stream), self.key(stream), lossless=lossless)
        self._declared.append(pub)
        return pub

    def subscribe(
        self, stream: str, *, depth: int = 1, on_message: Callable[[BaseModel], None] | None = None
    ) -> Inbox:
        spec = get_stream(stream)
        inbox: Inbox = Inbox(self, spec, depth)
        self.count_errors_of(stream)

        def callback(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes(), spec.model)
            except DecodeError as exc:
                self.reject(stream, exc.kind, exc.reason)
                return
            except Exception as exc:  # a subscriber thread must never die
                self.reject(stream, type(exc).__name__, repr(exc))
                return
            self.health.received(stream)
            inbox._push(msg)
            if on_message is not None:
                try:
                    on_message(msg)
                except Exception:
                    log.exception("on_message handler for %s failed", stream)

        sub = self.session.declare_subscriber(self.key(stream), callback)
        self._declared.append(sub)
        return inbox

    def count_errors_of(self, stream: str) -> None:
        """Give `stream` its decode-error counter before anything can be counted on it."""
        with self._errors_lock:
            if stream not in self.errors_by_stream:
                self.errors_by_stream[stream] = 0

    def reject(self, stream: str, kind: str, detail: str = "") -> None:
        """Count a message of `stream` that was dropped as malformed (health decode_errors, by
        `kind`, and per stream) and log it, at most once per stream every few seconds."""
        self.health.decode_error(stream, kind)
        with self._errors_lock:
            self.errors_by_stream[stream] = self.errors_by_stream.get(stream, 0) + 1
        self._rlog.warning(stream, "dropped a malformed %s message: %s", stream, detail or kind)

    def wake(self) -> None:
        with self._wake:
            self._woken = True
            self._wake.notify_all()

    def wait(self, timeout: float) -> bool:
        """Block until any inbox received something or `timeout` passed; True if woken by input."""
        with self._wake:
            if not self._woken and timeout > 0:
                self._wake.wait(timeout)
            woken, self._woken = self._woken, False
            return woken

    def close(self) -> None:
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:  # already closed with the session
                pass
        self._declared.clear()
