"""Where the picture goes, and where its messages come from: the I/O around scene.py.

Sinks: an .rrd file (`--save`, no window: CI and sharing), the web viewer (`--web`: a gRPC server
in this process and the viewer's page served over HTTP), or a native viewer spawned beside. Rerun's
usage analytics are turned off first, with Rerun's own setting (`rerun analytics disable`, which
writes its per-user config): a robot must not phone home, and the setting is read once per process,
so it has to be off before the recording stream exists.

Sources: an MCAP file read with ezreal.recording.reader (a killed recorder's file too, up to its
last chunk), or the live bus (one subscriber on ezreal/<robot>/**, the recorder's pattern, drained
on the caller's thread so Rerun is only ever called from one thread).
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun as rr

from ezreal.view.scene import Scene, times
from shared.codec import DecodeError, decode
from shared.streams import STREAMS

APP_ID = "ezreal"


class AnalyticsError(RuntimeError):
    """Rerun's analytics could not be turned off: nothing is logged then."""


def _analytics_config() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "rerun" / "analytics.json"


def disable_analytics() -> None:
    """Turn Rerun's anonymous usage reports off for this user, unless its config already says so,
    and check that this process sees them off. Must run before any recording stream or viewer."""
    try:
        off = json.loads(_analytics_config().read_text()).get("analytics_enabled") is False
    except (OSError, ValueError):
        off = False
    if not off:
        cli = Path(sys.executable).with_name("rerun")
        cmd = [str(cli)] if cli.exists() else [sys.executable, "-m", "rerun_cli"]
        try:
            subprocess.run([*cmd, "analytics", "disable"], capture_output=True, timeout=60, check=True)
        except (OSError, subprocess.SubprocessError) as exc:
            raise AnalyticsError(f"could not turn Rerun's analytics off ({exc}); run `rerun analytics disable`") \
                from None
    import rerun_bindings

    if rerun_bindings.analytics_allowed():
        raise AnalyticsError("Rerun's analytics are still on after `rerun analytics disable`; not starting")


def open_stream(save: Path | None = None, web: bool = False, web_port: int = 0, grpc_port: int = 0,
                recording_id: str | None = None) -> tuple[rr.RecordingStream, str | None]:
    """A recording stream with its sinks, and the web viewer's address (None without --web)."""
    disable_analytics()
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)  # only the messages' own times: a file's timelines are its stamps
    rec.set_log_tick_enabled(False)
    url = None
    if web:
        server = rr.GrpcServerSink(port=grpc_port or 9876)  # 0.46: `port`, not `grpc_port`
        sinks: list[Any] = [server] + ([rr.FileSink(str(save))] if save is not None else [])
        rec.set_sinks(*sinks)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
        url = server.uri
    elif save is not None:
        rec.save(str(save))
    else:
        rec.spawn()
    return rec, url


@dataclass
class Viewer:
    """Decodes bus payloads and logs their scene calls on one recording stream."""

    rec: rr.RecordingStream
    scene: Scene = field(default_factory=Scene)
    only: frozenset[str] | None = None      # --only: these streams and no other (None: all)
    exclude: frozenset[str] = frozenset()   # --exclude: e.g. camera/rgb, for a light picture of a long run
    # --since / --until (message stamps): only that stretch is logged, but the scene sees everything
    # before it, so the trail, the rays and the last state are there at its first time point.
    since: float | None = None
    until: float | None = None
    index: int = 0  # messages logged so far: the `message` timeline
    counts: Counter = field(default_factory=Counter)       # logged, by stream
    malformed: Counter = field(default_factory=Counter)    # not decodable, by stream
    not_shown: Counter = field(default_factory=Counter)    # streams the picture has no place for
    left_out: Counter = field(default_factory=Counter)     # left out by --only / --exclude / --since / --until

    def __post_init__(self) -> None:
        for entity, archetype in self.scene.static():
            self.rec.log(entity, archetype, static=True)

    def feed(self, stream: str, data: bytes) -> None:
        if stream in self.exclude or (self.only is not None and stream not in self.only):
            self.left_out[stream] += 1
            return
        spec = STREAMS.get(stream)
        if spec is None:
            self.not_shown[stream] += 1
            return
        try:
            msg = decode(data, spec.model)
        except DecodeError:
            self.malformed[stream] += 1
            return
        calls = self.scene.entities(stream, msg)
        if not calls:
            self.not_shown[stream] += 1
            return
        if (self.since is not None and msg.stamp < self.since) or (self.until is not None and msg.stamp > self.until):
            self.left_out[stream] += 1
            return
        for t in times(self.index, msg):
            self.rec.set_time(t.timeline, **{t.kind: t.value})
        for entity, archetype in calls:
            self.rec.log(entity, archetype)
        self.index += 1
        self.counts[stream] += 1

    def stats(self) -> dict:
        return {"logged": self.index, "by_stream": dict(self.counts), "malformed": dict(self.malformed),
                "not_shown": dict(self.not_shown), "left_out": dict(self.left_out)}


def from_recording(path: str | Path, viewer: Viewer) -> dict:
    """Every message of an MCAP file into the viewer, in file order."""
    from ezreal.recording.reader import Scan, iter_recorded

    scan = Scan()
    for msg in iter_recorded(path, scan):
        viewer.feed(msg.stream, msg.data)
    return {**viewer.stats(), "complete": scan.complete, "stop": scan.stop}


def live(session: Any, robot: str, viewer: Viewer, stop: threading.Event, duration_s: float | None = None,
         max_queue: int = 1000) -> dict:
    """The live bus into the viewer until `stop` is set or `duration_s` passed. The Zenoh callback
    only queues (stream, bytes); a full queue drops the newest and counts it, so a slow viewer never
    blocks the bus."""
    from shared import keys

    pattern = keys.all_streams(robot)
    prefix = pattern[:-2]
    q: queue.Queue[tuple[str, bytes]] = queue.Queue(max_queue)
    dropped = Counter()

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        stream = key[len(prefix):] if key.startswith(prefix) else key
        try:
            q.put_nowait((stream, bytes(sample.payload.to_bytes())))
        except queue.Full:
            dropped[stream] += 1

    sub = session.declare_subscriber(pattern, on_sample)
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            try:
                stream, data = q.get(timeout=0.1)
            except queue.Empty:
                continue
            viewer.feed(stream, data)
    finally:
        sub.undeclare()
    while True:  # what arrived before the stop is still shown
        try:
            viewer.feed(*q.get_nowait())
        except queue.Empty:
            break
    return {**viewer.stats(), "dropped": dict(dropped)}
