"""Where the picture goes, and where its messages come from: the I/O around scene.py.

Sinks: an .rrd file (`--save`, no window: CI and sharing), the web viewer (`--web`: a gRPC server
in this process and the viewer's page served over HTTP), or a native viewer spawned beside. Rerun's
usage analytics are turned off first, with Rerun's own setting (`rerun analytics disable`, which
writes its per-user config): a robot must not phone home, and the setting is read once per process,
so it has to be off before the recording stream exists.

Sources: an MCAP file read with ezreal.recording.reader (a killed recorder's file too, up to its
last chunk; stops early when `stop` is set: Ctrl-C), or the live bus (one subscriber on
ezreal/<robot>/**, the recorder's pattern, drained on the caller's thread so Rerun is only ever
called from one thread, through a LiveQueue bounded in bytes).
"""

from __future__ import annotations

import bisect
import contextlib
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import rerun as rr

from ezreal.recording.envelope import SeqLess
from ezreal.view.scene import Call, Scene, Time, message_seq, times
from shared import messages as m
from shared.codec import DecodeError, decode
from shared.streams import STREAMS

APP_ID = "ezreal"
GRPC_PORT = 9876           # Rerun's usual gRPC port (--grpc-port)
LIVE_QUEUE_BYTES = 256 * 1024 * 1024  # live: payload bytes waiting for the viewer, at most
LIVE_QUEUE_SMALL = 1000    # live: small messages waiting, at most (their own budget)
SMALL_BYTES = 64 * 1024    # a payload under this is small (odom, state, heading; not images, depth, grids)
HELD_LOGS_MAX = 1000       # --since: text events before the window kept to show at its start
CAMERA_FRAMES_KEPT = 4096  # camera (stamp, seq) pairs kept to place seq-less messages on `frame`
T = TypeVar("T")


class AnalyticsError(RuntimeError):
    """Rerun's analytics could not be turned off: nothing is logged then."""


class SinkError(RuntimeError):
    """A sink could not be set up (the file, a port, the viewer): one line naming the option."""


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


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0].strip() if text else type(exc).__name__


def _sink_step(option: str, step: Callable[[], T]) -> T:
    """Run one sink set-up step; Rerun's errors (RuntimeError, an out-of-range port's
    OverflowError, OSError) become a SinkError naming the option the user can change."""
    try:
        return step()
    except (RuntimeError, OSError, OverflowError, ValueError) as exc:
        raise SinkError(f"{option}: {_first_line(exc)}") from None


def _attach_sinks(rec: rr.RecordingStream, save: Path | None, web: bool, web_port: int,
                  grpc_port: int) -> str | None:
    """The sinks of `open_stream` on `rec`; the web viewer's gRPC address (None without --web).
    Found in review: a port in use, a --save folder that is missing or not writable, an out-of-range
    port or no Rerun viewer to spawn ended in a Python traceback; each is now a SinkError naming
    its option (`ezreal view` prints it as one line, exit code 2)."""
    if web:
        port = grpc_port or GRPC_PORT
        server = _sink_step(f"--grpc-port {port}", lambda: rr.GrpcServerSink(port=port))  # 0.46: `port`
        sinks: list[Any] = [server]
        if save is not None:
            sinks.append(_sink_step(f"--save {save}", lambda: rr.FileSink(str(save))))
        _sink_step(f"--grpc-port {port}" + (f" / --save {save}" if save is not None else ""),
                   lambda: rec.set_sinks(*sinks))
        _sink_step(f"--web-port {web_port}", lambda: rr.serve_web_viewer(
            web_port=web_port, open_browser=False, connect_to=server.uri))
        return server.uri
    if save is not None:
        _sink_step(f"--save {save}", lambda: rec.save(str(save)))
    else:
        _sink_step("no --save or --web: could not start a Rerun viewer (give --save FILE.rrd or --web)",
                   rec.spawn)
    return None


def open_stream(save: Path | None = None, web: bool = False, web_port: int = 0, grpc_port: int = 0,
                recording_id: str | None = None) -> tuple[rr.RecordingStream, str | None]:
    """A recording stream with its sinks, and the web viewer's address (None without --web).
    Raises SinkError (nothing left open) when a sink cannot be set up."""
    disable_analytics()
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)  # only the messages' own times: a file's timelines are its stamps
    rec.set_log_tick_enabled(False)
    try:
        url = _attach_sinks(rec, save, web, web_port, grpc_port)
    except SinkError:
        with contextlib.suppress(Exception):
            rec.disconnect()
        raise
    return rec, url


class FrameClock:
    """Which camera frame a message goes on (the `frame` timeline).

    Found in review: the Scout driver's odometry leaves seq at its default 0, and every such sample
    went on frame 0. A message with a frame number goes on that frame; one without (seq None, or
    a stream that never numbers its messages: envelope.SeqLess) goes by its stamp on the latest
    camera frame stamped at or before it, or where no camera frame is known on the frame of the
    message before it (what arrival order says), or on no frame at all.
    """

    def __init__(self, camera_stream: str = "camera/rgb") -> None:
        self.camera_stream = camera_stream
        self._seqless = SeqLess()
        self._stamps: list[float] = []  # camera frames' stamps, ascending
        self._seqs: list[int] = []
        self._last: int | None = None

    def place(self, stream: str, msg: m.Message) -> int | None:
        seq = self._seqless.seq(stream, message_seq(msg), msg.stamp)
        if seq is None:
            return self._by_stamp(msg.stamp)
        if stream == self.camera_stream:
            self._add_camera(float(msg.stamp), seq)
        self._last = seq
        return seq

    def _add_camera(self, stamp: float, seq: int) -> None:
        if self._stamps and stamp < self._stamps[-1]:  # the clock went back: a new episode
            self._stamps.clear()
            self._seqs.clear()
        self._stamps.append(stamp)
        self._seqs.append(seq)
        if len(self._stamps) > 2 * CAMERA_FRAMES_KEPT:  # trimmed in halves: amortised O(1)
            del self._stamps[:CAMERA_FRAMES_KEPT]
            del self._seqs[:CAMERA_FRAMES_KEPT]

    def _by_stamp(self, stamp: float) -> int | None:
        i = bisect.bisect_right(self._stamps, float(stamp))
        return self._seqs[i - 1] if i else self._last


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
    frames: FrameClock = field(default_factory=FrameClock)
    # --since: per entity its last call before the window (text events: all, bounded), logged once
    # at the window's start (see _restore)
    held: dict[str, tuple[list[Time], Any]] = field(default_factory=dict)
    held_logs: deque = field(default_factory=lambda: deque(maxlen=HELD_LOGS_MAX))
    restored: int | None = None  # entities logged at the window's start (None: not yet)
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
        if self.until is not None and msg.stamp > self.until:
            self.left_out[stream] += 1
            return
        stamped = times(self.index, msg, self.frames.place(stream, msg))
        if self.since is not None and msg.stamp < self.since:
            self._hold(calls, stamped)
            self.left_out[stream] += 1
            return
        self._restore()
        self._log(stamped, calls)
        self.index += 1
        self.counts[stream] += 1

    def finish(self) -> None:
        """The end of the source: a window that no message reached still shows the state at its start."""
        self._restore()

    def _log(self, stamped: list[Time], calls: list[Call]) -> None:
        self.rec.reset_time()  # no time of the message before sticks to this one (its frame above all)
        for t in stamped:
            self.rec.set_time(t.timeline, **{t.kind: t.value})
        for entity, archetype in calls:
            self.rec.log(entity, archetype)

    def _hold(self, calls: list[Call], stamped: list[Time]) -> None:
        """Before --since: keep each entity's last call (text events all, up to HELD_LOGS_MAX)."""
        for entity, archetype in calls:
            if entity.startswith("log/"):
                self.held_logs.append((stamped, entity, archetype))
            else:
                self.held.pop(entity, None)  # re-inserted last: the dict keeps the order of the last calls
                self.held[entity] = (stamped, archetype)

    def _restore(self) -> None:
        """Log, once, at --since, the state in force there: each entity's last call before it.
        Found in review: what was drawn only before the window (the sightings' rays while the
        target is then occluded, the goal, the transitions, a sparse grid) was missing from a
        `--since` view; now the view at t=since is what a full view shows at that time."""
        if self.since is None or self.restored is not None:
            return
        self.restored = len(self.held) + len(self.held_logs)
        for stamped, entity, archetype in [*((s, e, a) for e, (s, a) in self.held.items()), *self.held_logs]:
            self._log(self._at_since(stamped), [(entity, archetype)])
        self.held.clear()
        self.held_logs.clear()
        if self.restored:
            self.index += 1

    def _at_since(self, stamped: list[Time]) -> list[Time]:
        """A held call's times moved to the window's start: its stamp at --since, the next step of
        `message`, its own frame."""
        out = []
        for t in stamped:
            if t.timeline == "message":
                out.append(Time("message", "sequence", self.index))
            elif t.timeline in ("sim_time", "wall_time"):
                out.append(Time(t.timeline, t.kind, float(self.since)))
            else:
                out.append(t)
        return out

    def stats(self) -> dict:
        return {"logged": self.index, "by_stream": dict(self.counts), "malformed": dict(self.malformed),
                "not_shown": dict(self.not_shown), "left_out": dict(self.left_out),
                "restored": self.restored or 0}


def from_recording(path: str | Path, viewer: Viewer, stop: threading.Event | None = None) -> dict:
    """Every message of an MCAP file into the viewer, in file order, until `stop` is set.
    Found in review: Ctrl-C only set `stop`, which this loop never looked at, so a long conversion
    ran on to its end; now it stops at the next message and says so (`interrupted`)."""
    from ezreal.recording.reader import Scan, iter_recorded

    scan = Scan()
    interrupted = False
    with contextlib.closing(iter_recorded(path, scan)) as messages:  # the file closed at once on a stop
        for msg in messages:
            if stop is not None and stop.is_set():
                interrupted = True
                break
            viewer.feed(msg.stream, msg.data)
    viewer.finish()
    return {**viewer.stats(), "complete": scan.complete, "stop": scan.stop, "interrupted": interrupted}


class LiveQueue:
    """The hand-off between the Zenoh callback and the logging thread, bounded in bytes.

    Found in review: the queue was bounded by message count only (1000), so a burst of images or
    depth frames (a megabyte each) could hold a gigabyte. Now two budgets: large payloads (images,
    depth, grids) at most `max_bytes` in all, small ones (odom, state, heading...) at most
    `max_small` messages, each lane dropping its oldest (counted by stream) when over budget, so a
    burst of images never pushes out the small messages and the viewer shows the newest of both.
    Order across lanes is arrival order. A dropped entry leaves a hole (its bytes freed at once)
    that get() skips; holes are compacted when they outnumber the rest.
    """

    def __init__(self, max_bytes: int = LIVE_QUEUE_BYTES, max_small: int = LIVE_QUEUE_SMALL,
                 small_bytes: int = SMALL_BYTES) -> None:
        self.max_bytes = max_bytes
        self.max_small = max_small
        self.small_bytes = small_bytes
        self._order: deque[list[Any]] = deque()  # [stream, data] in arrival order; data None: dropped
        self._large: deque[list[Any]] = deque()
        self._small: deque[list[Any]] = deque()
        self._holes = 0
        self._cond = threading.Condition()
        self.bytes = 0
        self.peak_bytes = 0
        self.dropped: Counter[str] = Counter()

    def _lane(self, data: bytes) -> deque[list[Any]]:
        return self._large if len(data) >= self.small_bytes else self._small

    def put(self, stream: str, data: bytes) -> None:
        entry = [stream, data]
        with self._cond:
            self._lane(data).append(entry)
            self._order.append(entry)
            self.bytes += len(data)
            while self.bytes > self.max_bytes and self._large:
                self._drop(self._large)
            while len(self._small) > self.max_small:
                self._drop(self._small)
            self.peak_bytes = max(self.peak_bytes, self.bytes)
            self._compact()
            self._cond.notify()

    def _drop(self, lane: deque[list[Any]]) -> None:
        entry = lane.popleft()
        self.bytes -= len(entry[1])
        self.dropped[entry[0]] += 1
        entry[1] = None
        self._holes += 1

    def _compact(self) -> None:
        if self._holes > 1024 and self._holes > len(self._order) // 2:
            self._order = deque(e for e in self._order if e[1] is not None)
            self._holes = 0

    def get(self, timeout: float = 0.0) -> tuple[str, bytes] | None:
        """The oldest message still queued, waiting up to `timeout` s; None when there is none."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                while self._order:
                    entry = self._order.popleft()
                    if entry[1] is None:
                        self._holes -= 1
                        continue
                    self._lane(entry[1]).popleft()  # the oldest of its lane: both keep arrival order
                    self.bytes -= len(entry[1])
                    return entry[0], entry[1]
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)


def live(session: Any, robot: str, viewer: Viewer, stop: threading.Event, duration_s: float | None = None,
         max_queue: int = LIVE_QUEUE_SMALL, max_queue_bytes: int | None = None) -> dict:
    """The live bus into the viewer until `stop` is set or `duration_s` passed. The Zenoh callback
    only queues (stream, bytes) on a LiveQueue (at most `max_queue_bytes` of large payloads,
    default LIVE_QUEUE_BYTES, and `max_queue` small messages; the oldest dropped and counted), so a
    slow viewer never blocks the bus nor grows without bound."""
    from shared import keys

    pattern = keys.all_streams(robot)
    prefix = pattern[:-2]
    q = LiveQueue(max_bytes=LIVE_QUEUE_BYTES if max_queue_bytes is None else max_queue_bytes, max_small=max_queue)

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        stream = key[len(prefix):] if key.startswith(prefix) else key
        q.put(stream, bytes(sample.payload.to_bytes()))

    sub = session.declare_subscriber(pattern, on_sample)
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            item = q.get(timeout=0.1)
            if item is not None:
                viewer.feed(*item)
    finally:
        sub.undeclare()
    while (item := q.get()) is not None:  # what arrived before the stop is still shown
        viewer.feed(*item)
    viewer.finish()
    return {**viewer.stats(), "dropped": dict(q.dropped), "queue_peak_bytes": q.peak_bytes}
