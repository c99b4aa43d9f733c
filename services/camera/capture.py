"""The source's lifecycle on its own thread: open, read, detect a stall, close, re-open with backoff.

Why a thread: a device read blocks (a USB frameset wait, a VideoCapture read, a folder's pacing),
and the node loop must keep answering health queries and never hand out an old frame as new. The
capture thread owns the source exclusively (librealsense and VideoCapture objects are used from
one thread) and hands each new frame to `on_frame`; nothing else crosses.

States: "opening" (waiting for the next attempt), "streaming", "hung" (a read that has not returned
for longer than the stall limit: a driver blocking in the kernel, which no thread can interrupt;
shown, and the source re-opened once the read returns), "ended" (a recording played to its end
with looping off: the thread stops reading, nothing is re-opened), "stopped". Faults, each logged
(rate-limited), counted in `stats` and followed by close + re-open after a backoff that doubles from
`backoff_initial_s` to `backoff_max_s` and resets once a frame arrives again:
- open failed (no device, no permission, bad mode): `open_failures`, `last_error`;
- a read raised (unplugged, a folder that vanished, a file cut short): `read_errors`;
- no frame for `stall_s` while streaming (`first_frame_s` after an open, which takes longer), plus
  the source's own pacing (`Source.frame_gap_s`: a recording played at its rate): `stalls`.
Any exception a source raises counts as its SourceError of kind "io": one unexpected error type
(np.load's EOFError on a cut depth file) used to end the thread for good while the node stayed
alive and published nothing (found in review). A failing `on_frame` is logged and the thread goes on.
With a `gate` (lockstep, services/camera/lockstep.py) each read first takes the gate's permit;
time spent waiting for it is the consumers' answer, not the device, so it is never a stall, and a
read that hands out no frame gives the permit back.
No Zenoh here: the node (services/camera/node.py) publishes; tests drive this with fake sources.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from services.camera.frames import Frame, Source, SourceError
from services.camera.lockstep import Gate
from shared.log import RateLimitedLog


class Capture:
    def __init__(self, make_source: Callable[[], Source], on_frame: Callable[[Frame], None], *,
                 stall_s: float, backoff_initial_s: float, backoff_max_s: float,
                 first_frame_s: float | None = None, log: logging.Logger | None = None,
                 gate: Gate | None = None) -> None:
        self.gate = gate
        self.make_source = make_source
        self.on_frame = on_frame
        self.stall_s = stall_s
        self.first_frame_s = max(first_frame_s if first_frame_s is not None else 3.0, stall_s)
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.log = log or logging.getLogger("ezreal.camera")
        self._rlog = RateLimitedLog(self.log)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._read_since: float | None = None  # when the read now in progress began
        self._limit = self.first_frame_s
        self.source: Source | None = None
        self.described: dict = {}
        self.stats: dict = {"state": "opening", "opens": 0, "open_failures": 0, "read_errors": 0, "stalls": 0,
                            "frames": 0, "last_error": "", "last_error_kind": ""}

    # --- control -----------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="camera-capture", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def snapshot(self) -> dict:
        with self._lock:
            out = dict(self.stats)
            since = self._read_since
        if out["state"] == "streaming" and since is not None and time.monotonic() - since > self._limit:
            out["state"] = "hung"
        return out

    # --- the thread ----------------------------------------------------------------------------

    def _set(self, **kv) -> None:
        with self._lock:
            self.stats.update(kv)

    def _count(self, key: str, error: SourceError | None = None) -> None:
        with self._lock:
            self.stats[key] += 1
            if error is not None:
                self.stats["last_error"] = error.reason
                self.stats["last_error_kind"] = error.kind

    def _close(self) -> None:
        if self.source is not None:
            try:
                self.source.close()
            except Exception:
                self.log.exception("closing the camera source failed")
            self.source = None

    def _run(self) -> None:
        backoff = self.backoff_initial_s
        next_open = 0.0
        last_frame = 0.0
        first = True
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if self.source is None:
                    if now < next_open:
                        self._stop.wait(min(next_open - now, 0.05))
                        continue
                    src = None
                    try:
                        src = self.make_source()
                        src.open()
                    except Exception as raised:
                        exc = _as_source_error(raised)
                        if src is not None:
                            self.source = src
                            self._close()
                        self._count("open_failures", exc)
                        self._rlog.warning("open", "camera source cannot open (%s): %s; retrying in %.1f s",
                                           exc.kind, exc.reason, backoff)
                        next_open, backoff = now + backoff, min(backoff * 2, self.backoff_max_s)
                        continue
                    self.source = src
                    self.described = src.describe()
                    self._count("opens")
                    self._set(state="streaming")
                    self.log.info("camera source open: %s", self.described)
                    last_frame, first = time.monotonic(), True
                    continue
                limit = (self.first_frame_s if first else self.stall_s) + self.source.frame_gap_s()
                if self.gate is not None and not self.gate.take(0.05):
                    last_frame = time.monotonic()  # waiting for the answer, not for the device
                    continue
                with self._lock:
                    self._read_since, self._limit = time.monotonic(), limit + 0.2
                try:
                    frame = self.source.read(min(0.1, self.stall_s / 2))
                except Exception as raised:
                    exc = _as_source_error(raised)
                    with self._lock:
                        self._read_since = None
                    self._count("read_errors", exc)
                    self._give_back()
                    self._rlog.warning("read", "camera source failed (%s): %s; re-opening in %.1f s",
                                       exc.kind, exc.reason, backoff)
                    self._fault()
                    next_open, backoff = time.monotonic() + backoff, min(backoff * 2, self.backoff_max_s)
                    continue
                now = time.monotonic()
                with self._lock:
                    self._read_since = None
                if frame is not None:
                    try:
                        frame.check()
                    except ValueError as exc:  # a source bug: drop the frame, never publish it
                        self._count("read_errors", SourceError(str(exc), "bad_frame"))
                        self._give_back()
                        self._rlog.warning("bad", "camera source gave a bad frame: %s", exc)
                        continue
                    last_frame, first = now, False
                    backoff = self.backoff_initial_s
                    self._count("frames")
                    try:
                        self.on_frame(frame)
                    except Exception as exc:  # the node's bug: log it, keep capturing
                        self._rlog.warning("publish", "handing out camera frame %d failed: %r", frame.index, exc)
                    continue
                self._give_back()
                if self.source.ended():
                    self.log.info("camera source ended after its last frame (looping is off)")
                    self._set(state="ended")
                    return
                if now - last_frame > limit:
                    err = SourceError(f"no frame for {1000 * (now - last_frame):.0f} ms", "stall")
                    self._count("stalls", err)
                    self._rlog.warning("stall", "camera stalled: %s; re-opening in %.1f s", err.reason, backoff)
                    self._fault()
                    next_open, backoff = time.monotonic() + backoff, min(backoff * 2, self.backoff_max_s)
        finally:
            self._close()
            with self._lock:
                if self.stats["state"] != "ended":
                    self.stats["state"] = "stopped"

    def _give_back(self) -> None:
        """No frame came of this read: the next read may go ahead without a new answer."""
        if self.gate is not None:
            self.gate.grant()

    def _fault(self) -> None:
        self._close()
        self._set(state="opening")


def _as_source_error(exc: Exception) -> SourceError:
    """A source's error as the SourceError it should have raised: counted, re-opened, never fatal."""
    return exc if isinstance(exc, SourceError) else SourceError(f"{type(exc).__name__}: {exc}", "io")
