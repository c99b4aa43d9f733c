"""Typed pub/sub over a Zenoh session.

- Zenoh configs come from JSON5 profiles under config/zenoh/ (router, robot, sim, test, ...), then
  environment overrides; multicast scouting is forced off whatever the file says.
- `Bus.publisher(stream)` applies the stream's QoS from the catalogue and encodes the model.
- `Bus.subscribe(stream)` returns an Inbox. Decoding happens in the subscriber's own callback thread
  and only hands the message off; a bad payload is counted and dropped there, never raised into a
  node. Depth-1 inboxes keep only the newest message (images, saliency); deeper ones queue and count
  overflow as drops.
"""

from __future__ import annotations

import json
import logging
import os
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
    config key paths to values (e.g. the TLS certificate paths from ezreal.tls).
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
    def __init__(self, bus: Bus, stream: Stream, key: str) -> None:
        self._bus = bus
        self.stream = stream
        self.key = key
        self._pub = bus.session.declare_publisher(key, **_QOS[stream.qos])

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

    def key(self, stream: str) -> str:
        return keys.stream(self.robot, stream)

    def publisher(self, stream: str) -> Publisher:
        pub = Publisher(self, get_stream(stream), self.key(stream))
        self._declared.append(pub)
        return pub

    def subscribe(
        self, stream: str, *, depth: int = 1, on_message: Callable[[BaseModel], None] | None = None
    ) -> Inbox:
        spec = get_stream(stream)
        inbox: Inbox = Inbox(self, spec, depth)

        def callback(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes(), spec.model)
            except DecodeError as exc:
                self.health.decode_error(stream, exc.reason)
                self._rlog.warning(stream, "dropped a malformed %s message: %s", stream, exc.reason)
                return
            except Exception as exc:  # a subscriber thread must never die
                self.health.decode_error(stream, repr(exc))
                self._rlog.warning(stream, "dropped a %s message: %r", stream, exc)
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
