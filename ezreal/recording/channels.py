"""MCAP schema and channel records for the bus's streams.

Each stream of the catalogue (shared/streams.py) becomes one MCAP channel whose topic is the stream
name (`camera/rgb`), message encoding `msgpack` (MCAP's well-known name for our wire format,
shared/codec.py) and schema the pydantic model's JSON schema with the schema version beside it, so a
file says what its bytes mean even after the models changed. A key under the robot's prefix that is
no stream of the catalogue is still recorded (the bus carried it), on a channel with no schema.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache

from shared.streams import STREAMS

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_PREFIX = "ezreal."


@dataclass(frozen=True)
class ChannelSpec:
    """What the writer registers for one stream: the schema record (None: no schema) and channel
    metadata (all strings, as MCAP wants)."""

    topic: str
    schema_name: str | None
    schema_data: bytes
    metadata: dict[str, str]


@cache
def channel_spec(stream: str, key: str) -> ChannelSpec:
    """The channel of `stream`, published on Zenoh key `key`."""
    spec = STREAMS.get(stream)
    if spec is None:
        return ChannelSpec(stream, None, b"", {"key": key, "catalogue": "false"})
    version = int(getattr(spec.model, "SCHEMA_VERSION", 1))
    schema = dict(spec.model.model_json_schema())
    schema["x-ezreal-schema-version"] = version
    schema["x-ezreal-wire"] = "msgpack [type_name, schema_version, fields]; arrays as {__nd__, dtype, shape, data}"
    return ChannelSpec(
        topic=stream,
        schema_name=SCHEMA_PREFIX + spec.model.__name__,
        schema_data=json.dumps(schema, sort_keys=True).encode(),
        metadata={"key": key, "catalogue": "true", "model": spec.model.__name__,
                  "schema_version": str(version), "qos": spec.qos.value},
    )
