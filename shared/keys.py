"""Every Zenoh key expression the system uses, built in one place.

Data:      ezreal/<robot>/<stream>            e.g. ezreal/scout/camera/rgb
Presence:  ezreal/<robot>/alive/<role>/<impl>  (liveliness tokens)
Health:    ezreal/<robot>/health/<role>/<impl> (queryable)
Queries:   ezreal/<robot>/memory/reid
Ownership: ezreal/<robot>/lease/<role>         (queryable held by the active implementation)
"""

from __future__ import annotations

import re

PREFIX = "ezreal"
# fullmatch, not match with "$": "$" also matches before a final newline, so "scout\n" passed and
# put a node on a namespace of its own instead of failing (found in review).
_CHUNK = re.compile(r"[A-Za-z0-9_\-]+")


def chunk(kind: str, value: str) -> str:
    """`value` if it is one key chunk (no wildcard, no '/'), else ValueError naming `kind`: every
    name that goes into a key (robot, role, impl) passes here or through a function below."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise ValueError(f"{kind} {value!r} must be letters, digits, '_' or '-'")
    return value


def stream(robot: str, name: str) -> str:
    """Key of a data stream; `name` may hold '/' (camera/rgb) but no wildcards."""
    for part in name.split("/"):
        chunk("stream part", part)
    return f"{PREFIX}/{chunk('robot', robot)}/{name}"


def alive(robot: str, role: str, impl: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/alive/{chunk('role', role)}/{chunk('impl', impl)}"


def alive_pattern(robot: str, role: str = "*") -> str:
    role_part = "*" if role == "*" else chunk("role", role)
    return f"{PREFIX}/{chunk('robot', robot)}/alive/{role_part}/*"


def parse_alive(key: str) -> tuple[str, str, str]:
    """ezreal/<robot>/alive/<role>/<impl> -> (robot, role, impl)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "alive":
        raise ValueError(f"{key!r} is not a liveliness key")
    return parts[1], parts[3], parts[4]


def health(robot: str, role: str, impl: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/health/{chunk('role', role)}/{chunk('impl', impl)}"


def health_pattern(robot: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/health/*/*"


def reid(robot: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/memory/reid"


def lease(robot: str, role: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/lease/{chunk('role', role)}"


def all_streams(robot: str) -> str:
    return f"{PREFIX}/{chunk('robot', robot)}/**"


def stream_of(robot: str, key: str) -> str:
    """Inverse of stream(): the stream name of a data key."""
    head = f"{PREFIX}/{robot}/"
    if not key.startswith(head):
        raise ValueError(f"{key!r} is not under {head}")
    return key[len(head):]
