"""Shared helpers of the introspection commands (status, topic): a short-lived client session and
a JSON-friendly rendering of messages with arrays and byte buffers summarised."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import zenoh
from pydantic import BaseModel

from ezreal.common import zenoh_overrides
from shared.arrays import summarize
from shared.bus import zenoh_config


@contextlib.contextmanager
def client_session(args: argparse.Namespace) -> Iterator[zenoh.Session]:
    conf = zenoh_config(args.profile, **zenoh_overrides(args))
    with zenoh.open(conf) as session:
        yield session


def summarised(value: Any) -> Any:
    """Plain-JSON form of a dumped message: arrays and bytes become one-line summaries."""
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="python")
    if isinstance(value, dict):
        return {k: summarised(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [summarised(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist() if value.size <= 16 else summarize(value)
    if isinstance(value, (bytes, bytearray)):
        return f"<{len(value)} bytes>"
    if isinstance(value, np.generic):
        return value.item()
    return value
