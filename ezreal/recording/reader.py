"""An MCAP recording back as bus messages, and its summary (`ezreal record info`).

Read linearly, in file order (the order the recorder received the messages), with mcap's
StreamReader, never through the summary: a file a killed recorder left has no summary or footer,
and reading stops at its first incomplete record, after every chunk that was written whole.
`complete` says whether the file was finished (its footer read), `stop` why reading ended early.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ezreal.recording.writer import RECORDER_METADATA, RECORDING_METADATA


@dataclass(frozen=True)
class Recorded:
    """One recorded message: the payload exactly as it was on the bus, and its two times (ns)."""

    stream: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class Scan:
    """What reading a file found besides its messages (filled while iterating)."""

    header: Header | None = None
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    stop: str | None = None  # why reading stopped before the footer, None when it reached it


class RecordingError(ValueError):
    """Not an MCAP file at all (its first bytes are not MCAP's magic and header)."""


def iter_recorded(path: str | Path, scan: Scan | None = None) -> Iterator[Recorded]:
    """Every message of the file in file order; `scan` (if given) collects the rest."""
    scan = scan if scan is not None else Scan()
    with open(path, "rb") as f:
        try:
            records = StreamReader(f, skip_magic=False).records
            for rec in records:
                if isinstance(rec, Message):
                    ch = scan.channels.get(rec.channel_id)
                    yield Recorded(ch.topic if ch else f"?{rec.channel_id}", rec.data, rec.log_time, rec.publish_time)
                elif isinstance(rec, Channel):
                    scan.channels.setdefault(rec.id, rec)
                elif isinstance(rec, Schema):
                    scan.schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Metadata):
                    scan.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Header):
                    scan.header = rec
                elif isinstance(rec, Footer):
                    scan.complete = True
                elif isinstance(rec, DataEnd):
                    pass
        except Exception as exc:  # a truncated tail raises whatever the cut record trips over
            if scan.header is None:
                raise RecordingError(f"{path}: not an MCAP file ({type(exc).__name__}: {exc})") from None
            scan.stop = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def read_all(path: str | Path) -> tuple[list[Recorded], Scan]:
    scan = Scan()
    return list(iter_recorded(path, scan)), scan


@dataclass
class ChannelInfo:
    stream: str
    model: str
    schema_version: str
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def summarize(path: str | Path) -> dict:
    """Channels with counts, rates and sizes, the duration, and whether the file was finished."""
    scan = Scan()
    per: dict[str, ChannelInfo] = {}
    first = last = None
    n = 0
    for msg in iter_recorded(path, scan):
        n += 1
        info = per.get(msg.stream)
        if info is None:
            ch = next((c for c in scan.channels.values() if c.topic == msg.stream), None)
            md = ch.metadata if ch else {}
            info = per[msg.stream] = ChannelInfo(msg.stream, md.get("model", "-"), md.get("schema_version", "-"),
                                                 first_ns=msg.log_time_ns)
        info.count += 1
        info.bytes += len(msg.data)
        info.last_ns = msg.log_time_ns
        first = msg.log_time_ns if first is None else min(first, msg.log_time_ns)
        last = msg.log_time_ns if last is None else max(last, msg.log_time_ns)
    duration = (last - first) / 1e9 if n else 0.0
    recorder = {k: _json(v) for k, v in scan.metadata.get(RECORDER_METADATA, {}).items()}
    return {
        "path": str(path), "file_bytes": Path(path).stat().st_size, "complete": scan.complete, "stop": scan.stop,
        "messages": n, "duration_s": duration, "start_unix_s": first / 1e9 if n else None,
        "recording": scan.metadata.get(RECORDING_METADATA, {}), "recorder": recorder,
        "channels": [{"stream": c.stream, "model": c.model, "schema_version": c.schema_version, "count": c.count,
                      "rate_hz": round(c.rate_hz, 3), "bytes": c.bytes}
                     for c in sorted(per.values(), key=lambda c: c.stream)],
    }


def _json(v: str) -> object:
    try:
        return json.loads(v)
    except ValueError:
        return v
