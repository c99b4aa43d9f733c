"""msgpack wire format for message models.

A payload is a msgpack array `[type_name, schema_version, fields]`; numpy arrays inside `fields`
travel as maps `{"__nd__": 1, "dtype": str, "shape": [..], "data": bytes}` so any msgpack reader
can rebuild them. Decoding never trusts the sender: sizes are checked before anything is allocated
(the payload against its type's MAX_WIRE_BYTES before msgpack builds a list or map, each array's
header before its buffer is read), and every failure (truncated, malformed, wrong type or version,
out-of-range value) raises the one `DecodeError`, which node code logs, counts and drops.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
import numpy as np
from pydantic import BaseModel, ValidationError

from shared.arrays import MAX_ARRAY_BYTES, WIRE_DTYPES

M = TypeVar("M", bound=BaseModel)

MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
MAX_EMPTY_DIM = 65536  # a side of an array with no elements (larger than any image side)
_ND = "__nd__"


class DecodeError(ValueError):
    """A payload that cannot become a valid message.

    `reason` is short and loggable, with the particulars (sizes, values); `kind` is its stable
    category ("not msgpack", "field data: jpeg_size", ...), what health counts by: a flood of random
    bytes then shows as a few counters instead of fifty one-off reasons that crowd out the rest.
    """

    def __init__(self, reason: str, model: str = "?", kind: str | None = None) -> None:
        super().__init__(f"{model}: {reason}")
        self.reason = reason
        self.model = model
        self.kind = kind or reason


class EncodeError(ValueError):
    """A message that cannot be put on the wire (e.g. an array of a forbidden dtype)."""


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.name not in WIRE_DTYPES:
            raise EncodeError(f"array dtype {obj.dtype} not allowed on the wire")
        arr = np.ascontiguousarray(obj)
        return {_ND: 1, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise EncodeError(f"cannot encode {type(obj).__name__}")


def _unpack_array(d: dict) -> np.ndarray:
    try:
        dtype = np.dtype(d["dtype"])
        shape = d["shape"]
        data = d["data"]
    except (KeyError, TypeError, ValueError) as exc:  # np.dtype("nonsense") is a TypeError, "<x9" a ValueError
        raise DecodeError(f"array map malformed: {exc}", kind="array map") from None
    if dtype.name not in WIRE_DTYPES:
        raise DecodeError(f"array dtype {dtype} not allowed", kind="array dtype")
    if not isinstance(shape, list) or len(shape) > 8 or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise DecodeError(f"array shape {shape!r} invalid", kind="array shape")
    n = 1
    for s in shape:
        n *= s
        if n * dtype.itemsize > MAX_ARRAY_BYTES:
            raise DecodeError(f"array claims {n * dtype.itemsize} bytes, limit {MAX_ARRAY_BYTES}", kind="array size")
    if n == 0 and max(shape, default=0) > MAX_EMPTY_DIM:
        # A zero anywhere made the product 0, so the other sides went unbounded: (2**28, 0) is 70
        # bytes on the wire and 2**28 empty rows to whatever walks them (found in review).
        raise DecodeError(f"empty array of shape {shape} claims a side above {MAX_EMPTY_DIM}", kind="array shape")
    if not isinstance(data, bytes) or len(data) != n * dtype.itemsize:
        got = len(data) if isinstance(data, bytes) else type(data).__name__
        raise DecodeError(f"array data is {got} bytes, shape {shape} needs {n * dtype.itemsize}", kind="array data")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


def _object_hook(d: dict) -> Any:
    if d.get(_ND) == 1:
        return _unpack_array(d)
    return d


def type_name(model: type[BaseModel]) -> str:
    return model.__name__


def pack(name: str, version: Any, fields: Any) -> bytes:
    """The envelope `[name, version, fields]` as msgpack, unvalidated: encode() builds on it, and a
    fuzzer uses it to put field values on the wire that no model would let through."""
    try:
        return msgpack.packb([name, version, fields], default=_pack_default, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as exc:
        if isinstance(exc, EncodeError):
            raise
        raise EncodeError(str(exc)) from exc


def encode(msg: BaseModel) -> bytes:
    """Message -> bytes. Raises EncodeError for content that has no wire form."""
    return pack(type_name(type(msg)), getattr(type(msg), "SCHEMA_VERSION", 1), msg.model_dump(mode="python"))


def _field_kind(loc: tuple, err_type: str) -> str:
    """`levels.3.raw` + value_error -> `field levels.*.raw: value_error` (list indices folded)."""
    path = ".".join("*" if isinstance(p, int) else str(p) for p in loc) or "<root>"
    return f"field {path}: {err_type}"


def decode(data: bytes | bytearray | memoryview, model: type[M]) -> M:
    """bytes -> validated message of `model`, or DecodeError with the reason."""
    name = type_name(model)
    limit = min(int(getattr(model, "MAX_WIRE_BYTES", MAX_PAYLOAD_BYTES)), MAX_PAYLOAD_BYTES)
    if len(data) > limit:
        raise DecodeError(f"payload is {len(data)} bytes, limit {limit} for {name}", name, "payload too large")
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            object_hook=_object_hook,
            strict_map_key=True,
            max_bin_len=MAX_PAYLOAD_BYTES,
            max_str_len=1024 * 1024,
            max_array_len=1_000_000,
            max_map_len=100_000,
        )
    except DecodeError as exc:
        raise DecodeError(exc.reason, name, exc.kind) from None
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise DecodeError(f"not msgpack: {type(exc).__name__}: {exc}", name, "not msgpack") from None
    if not (isinstance(obj, list) and len(obj) == 3 and isinstance(obj[0], str) and isinstance(obj[2], dict)):
        raise DecodeError("envelope is not [type, version, fields]", name, "bad envelope")
    got_type, version, fields = obj
    if got_type != name:
        raise DecodeError(f"payload is a {got_type[:64]}, expected {name}", name, "wrong type")
    want = getattr(model, "SCHEMA_VERSION", 1)
    if type(version) is not int or version != want:  # an array here made `!=` raise (found in review)
        raise DecodeError(f"schema version {version!r:.32}, this build speaks {want}", name, "schema version")
    try:
        return model.model_validate(fields)
    except ValidationError as exc:
        raise _invalid(exc, name) from None
    except Exception as exc:  # a validator tripping over a value it did not expect: still just a bad payload
        raise DecodeError(f"invalid: {type(exc).__name__}: {exc}", name, "invalid") from None


def _invalid(exc: ValidationError, name: str) -> DecodeError:
    """The DecodeError for a failed validation, built outside decode()'s frame on purpose: a local
    there holding exc.errors() (whose ctx keeps a validator's ValueError, whose traceback leads back
    to that frame) made a reference cycle that kept the caller's frame, the subscriber's sample and
    its payload among them, alive until the cyclic GC ran: under a flood of malformed arrays, up to
    hundreds of payloads at once, and a re-ID query unanswered until its timeout."""
    first = exc.errors(include_url=False)[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<root>"
    return DecodeError(f"field {loc}: {first['msg']} ({exc.error_count()} error(s))", name,
                       _field_kind(first["loc"], first["type"]))
