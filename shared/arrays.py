"""Numpy array fields for pydantic message models.

A field declared `ndarray_field("float32", ndim=2)` accepts an ndarray (or nested lists, for JSON
input from `ezreal topic pub`), converts it to the declared dtype and checks its rank, so a message
that validates is one a service can use without re-checking shapes.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, SerializationInfo, WithJsonSchema

# dtypes allowed on the wire. Object arrays would let a payload smuggle pickles: never allowed.
WIRE_DTYPES = frozenset(
    ["bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float16", "float32", "float64"]
)
MAX_ARRAY_BYTES = 256 * 1024 * 1024


def _make_validator(dtype: str, ndim: int | None, finite: bool):
    np_dtype = np.dtype(dtype)

    def validate(value: Any) -> np.ndarray:
        if isinstance(value, np.ndarray):
            arr = value
        elif isinstance(value, (list, tuple)):
            try:
                arr = np.asarray(value)
            except ValueError as exc:  # ragged lists
                raise ValueError(f"not a rectangular array: {exc}") from None
        else:
            raise ValueError(f"expected an array, got {type(value).__name__}")
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"array dtype {arr.dtype} is not numeric")
        if arr.size and arr.dtype != np_dtype:
            if np_dtype.kind in "iu" and arr.dtype.kind == "f":
                raise ValueError(f"float array where {dtype} is expected")
            arr = arr.astype(np_dtype)
        elif arr.dtype != np_dtype:
            arr = arr.astype(np_dtype)
        if ndim is not None and arr.ndim != ndim:
            raise ValueError(f"array has {arr.ndim} dimensions, expected {ndim}")
        if finite and np_dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise ValueError("array holds NaN or inf")
        return arr

    return validate


def _serialize(arr: np.ndarray, info: SerializationInfo) -> Any:
    # Python-mode dumps keep the ndarray for the msgpack codec; JSON dumps become nested lists.
    return arr.tolist() if info.mode == "json" else arr


def ndarray_field(dtype: str, ndim: int | None = None, finite: bool = False) -> Any:
    """An Annotated ndarray type for use as a pydantic field annotation."""
    if dtype not in WIRE_DTYPES:
        raise ValueError(f"dtype {dtype} not allowed on the wire")
    return Annotated[
        np.ndarray,
        PlainValidator(_make_validator(dtype, ndim, finite)),
        PlainSerializer(_serialize),
        WithJsonSchema({"type": "array", "description": f"ndarray dtype={dtype} ndim={ndim}"}),
    ]


def summarize(arr: np.ndarray) -> str:
    """A short human form for `ezreal topic echo`: shape, dtype and range, never the data."""
    if arr.size == 0:
        return f"array{tuple(arr.shape)} {arr.dtype} (empty)"
    if arr.dtype.kind in "biuf":
        finite = arr[np.isfinite(arr)] if arr.dtype.kind == "f" else arr
        if finite.size:
            return f"array{tuple(arr.shape)} {arr.dtype} min={finite.min():.4g} max={finite.max():.4g}"
    return f"array{tuple(arr.shape)} {arr.dtype}"
