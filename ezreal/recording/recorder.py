"""The Zenoh side of recording: every message under ezreal/<robot>/ into one MCAP file.

- One subscriber on ezreal/<robot>/** (keys.all_streams), not one per stream: a single callback
  thread sees the samples in the order the session delivers them, so the file keeps the bus's order
  across streams (per-stream subscribers each get their own thread and would interleave at random).
  `streams` filters by name inside the callback.
- The callback only copies the payload, stamps the receive time and hands it to the writer thread
  (a slow Zenoh callback stalls every delivery of its session). The hand-off queue is bounded in
  bytes: a writer that falls behind (a full disk, a slow card) drops and counts, never grows
  without limit.
- The writer thread looks inside each payload (envelope.look) for its stamp and counts what does
  not look like a message of its stream, by reason; the bytes are recorded either way.
- stop() undeclares the subscriber, lets the writer thread drain the queue and end, and only then
  finishes the file (summary and footer): the file is never closed under a write in progress.

Side effect worth knowing: the simulated driver publishes camera/rgb_jpeg only while someone
subscribes to it, and a recorder of everything does, so the simulator then encodes a JPEG per frame.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from pathlib import Path

import zenoh

from ezreal.recording.envelope import look
from ezreal.recording.writer import CHUNK_BYTES, FLUSH_S, BusMcapWriter
from shared import keys

QUEUE_BYTES = 512 * 1024 * 1024


class Recorder:
    """Record `robot`'s streams (all, or `streams`) from `session` into `path` until stop()."""

    def __init__(self, session: zenoh.Session, robot: str, path: str | Path, *, streams: set[str] | None = None,
                 compression: str = "lz4", chunk_bytes: int = CHUNK_BYTES, flush_s: float = FLUSH_S,
                 queue_bytes: int = QUEUE_BYTES) -> None:
        self.session = session
        self.robot = robot
        self.streams = set(streams) if streams else None
        self._prefix = keys.all_streams(robot)[:-2]  # "ezreal/<robot>/"
        self.writer = BusMcapWriter(path, robot=robot, compression=compression, chunk_bytes=chunk_bytes,
                                    flush_s=flush_s, info={"streams": ",".join(sorted(self.streams or [])) or "all"})
        self.path = self.writer.path
        self._queue: deque[tuple[str, str, bytes, int]] = deque()
        self._queued_bytes = 0
        self._queue_limit = queue_bytes
        self._cond = threading.Condition()
        self._stopping = False
        self._writer_done = False  # set (under _cond) when the writer thread takes nothing more
        self.received = 0
        self.filtered = 0
        self.dropped = 0
        self.malformed: Counter[str] = Counter()
        self.malformed_by_stream: Counter[str] = Counter()
        self.write_error: str | None = None
        self.started_unix_s = time.time()
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()
        self._sub = session.declare_subscriber(keys.all_streams(robot), self._on_sample)

    # --- Zenoh callback thread: copy and hand off ----------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        t = time.time_ns()
        key = str(sample.key_expr)
        stream = key[len(self._prefix):] if key.startswith(self._prefix) else key
        if self.streams is not None and stream not in self.streams:
            self.filtered += 1
            return
        data = sample.payload.to_bytes()
        with self._cond:
            self.received += 1
            # Found in review: a sample still in flight when the writer had already ended was
            # neither written nor counted; after the writer ends it is a counted drop.
            if self._writer_done or self._queued_bytes + len(data) > self._queue_limit \
                    or self.write_error is not None:
                self.dropped += 1
                return
            self._queue.append((stream, key, data, t))
            self._queued_bytes += len(data)
            self._cond.notify()

    # --- writer thread ---------------------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            with self._cond:
                if not self._queue and not self._stopping:
                    self._cond.wait(0.1)
                if not self._queue:
                    if self._stopping:
                        self._writer_done = True
                        return
                    item = None
                else:
                    item = self._queue.popleft()
                    self._queued_bytes -= len(item[2])
            try:
                if item is None:
                    self.writer.tick()
                    continue
                stream, key, data, t = item
                seen = look(stream, data)
                if seen.problem is not None:
                    self.malformed[seen.problem] += 1
                    self.malformed_by_stream[stream] += 1
                self.writer.write(stream, key, data, t, seen.stamp_ns)
            except Exception as exc:  # a full disk: stop writing, count the rest as dropped
                self.write_error = f"{type(exc).__name__}: {exc}"
                with self._cond:
                    self._drop_queued()
                    self._writer_done = True
                return

    def _drop_queued(self) -> None:
        """Count what is still queued as dropped and forget it (caller holds _cond)."""
        self.dropped += len(self._queue)
        self._queue.clear()
        self._queued_bytes = 0

    # --- control -------------------------------------------------------------------------------
    def _join_writer(self, timeout: float) -> bool:
        """Wait for the writer thread to drain and end; past `timeout`, drop what is queued and wait
        (once more) for the write in progress only. True when the thread has ended."""
        self._thread.join(timeout)
        if self._thread.is_alive():
            with self._cond:
                self._drop_queued()
                self._cond.notify_all()
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def written(self) -> int:
        return sum(self.writer.counts.values())

    def stats(self) -> dict:
        return {"received": self.received, "written": self.written, "dropped": self.dropped,
                "filtered": self.filtered, "malformed": dict(self.malformed),
                "malformed_by_stream": dict(self.malformed_by_stream), "chunks": self.writer.chunks,
                "write_error": self.write_error, "duration_s": round(time.time() - self.started_unix_s, 3)}

    def stop(self, timeout: float = 30.0) -> dict:
        """Stop listening, write what is queued, finish the file; the final counters.

        Found in review: after a join that timed out (a slow disk), the file used to be closed while
        the writer thread was still writing, so queued messages vanished uncounted and the thread
        wrote after close. Now the file is closed only once the writer thread has ended: within
        `timeout` it drains the whole queue; past it, what is still queued is counted as dropped and
        only the write in progress is waited for (another `timeout`). A writer stuck even then
        leaves the file unfinished (readable up to its last chunk) rather than closed under it.
        """
        try:
            self._sub.undeclare()
        except Exception:  # the session is already closed
            pass
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if not self._join_writer(timeout):
            stats = self.stats()
            stats["write_error"] = stats["write_error"] or f"the writer was still writing after {2 * timeout:g} s; " \
                "file left unfinished"
            return stats
        stats = self.stats()
        try:
            self.writer.close(stats)
        except Exception as exc:  # the disk that failed a write fails the summary too
            stats["write_error"] = stats["write_error"] or f"{type(exc).__name__}: {exc}"
        return stats
