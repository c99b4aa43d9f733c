"""(stream, payload bytes, receive time, stamp) -> one chunked, indexed MCAP file.

Why the writer decides when a chunk ends (and not mcap's Writer): every chunk must reach the OS as
soon as it is complete, so a recorder killed with SIGKILL leaves a file the mcap reader opens with
every chunk written before the kill. mcap's own chunk threshold is set out of reach, and this class
calls `Writer.flush()` (finish the chunk, write it, flush) when the
open chunk holds `chunk_bytes` or is `flush_s` old: a killed recorder loses at most the last
`flush_s` seconds. `close()` writes the summary (statistics, chunk and message indexes) that makes
the finished file seekable.

Times: MCAP log_time is the recorder's receive time (Unix ns, wall clock); publish_time is the
payload's own `stamp` (the publisher's clock: Unix time on the robot, simulated seconds in lockstep)
where it has one, else the receive time.
"""

from __future__ import annotations

import json
import platform
import time
from collections import Counter
from pathlib import Path

from mcap.writer import CompressionType, Writer

from ezreal.recording.channels import MESSAGE_ENCODING, SCHEMA_ENCODING, channel_spec

PROFILE = "ezreal"
COMPRESSIONS = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
CHUNK_BYTES = 4 * 1024 * 1024
FLUSH_S = 1.0
RECORDING_METADATA = "ezreal.recording"
RECORDER_METADATA = "ezreal.recorder"


def library() -> str:
    from importlib import metadata

    try:
        ours = metadata.version("ezreal")
    except metadata.PackageNotFoundError:
        ours = "unknown"
    return f"ezreal {ours} (mcap {metadata.version('mcap')})"


class BusMcapWriter:
    """One recording. Not thread-safe: the recorder calls it from its one writer thread."""

    def __init__(self, path: str | Path, *, robot: str, compression: str = "lz4", chunk_bytes: int = CHUNK_BYTES,
                 flush_s: float = FLUSH_S, info: dict[str, str] | None = None) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: one of {', '.join(COMPRESSIONS)}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed in close()); Writer.flush() flushes it
        self._mcap = Writer(self._file, chunk_size=2**62, compression=COMPRESSIONS[compression])
        self._mcap.start(profile=PROFILE, library=library())
        self._mcap.add_metadata(RECORDING_METADATA, {
            "robot": robot, "started_unix_s": f"{time.time():.6f}", "host": platform.node(),
            "compression": compression, **(info or {})})
        self._file.flush()
        self._chunk_bytes = chunk_bytes
        self._flush_s = flush_s
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: Counter[str] = Counter()
        self._open_bytes = 0
        self._open_since: float | None = None
        self.counts: Counter[str] = Counter()
        self.bytes: Counter[str] = Counter()
        self.chunks = 0
        self.closed = False

    def _channel(self, stream: str, key: str) -> int:
        cid = self._channels.get(stream)
        if cid is not None:
            return cid
        spec = channel_spec(stream, key)
        schema_id = 0
        if spec.schema_name is not None:
            schema_id = self._schemas.get(spec.schema_name, 0)
            if not schema_id:
                schema_id = self._mcap.register_schema(spec.schema_name, SCHEMA_ENCODING, spec.schema_data)
                self._schemas[spec.schema_name] = schema_id
        cid = self._mcap.register_channel(spec.topic, MESSAGE_ENCODING, schema_id, spec.metadata)
        self._channels[stream] = cid
        return cid

    def write(self, stream: str, key: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              now: float | None = None) -> None:
        """Add one message; ends the chunk when it is full or old enough."""
        cid = self._channel(stream, key)
        self._mcap.add_message(cid, log_time=log_time_ns, data=data,
                               publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                               sequence=self._sequence[stream] & 0xFFFFFFFF)
        self._sequence[stream] += 1
        self.counts[stream] += 1
        self.bytes[stream] += len(data)
        self._open_bytes += len(data)
        now = time.monotonic() if now is None else now
        if self._open_since is None:
            self._open_since = now
        if self._open_bytes >= self._chunk_bytes:
            self.flush()
        else:
            self.tick(now)

    def tick(self, now: float | None = None) -> None:
        """End the open chunk if it is flush_s old (the recorder calls this while the bus is quiet)."""
        now = time.monotonic() if now is None else now
        if self._open_since is not None and now - self._open_since >= self._flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the open chunk and hand it to the OS."""
        if self._open_since is None:
            return
        self._mcap.flush()
        self.chunks += 1
        self._open_bytes = 0
        self._open_since = None

    def close(self, recorder: dict | None = None) -> None:
        """Write the recorder's counters, the summary and the footer; close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
            if recorder:
                self._mcap.add_metadata(RECORDER_METADATA, {k: v if isinstance(v, str) else json.dumps(v)
                                                            for k, v in recorder.items()})
            self._mcap.finish()
            self._file.flush()
        finally:
            self._file.close()
