"""Numpy array fields for pydantic message models.

A field declared `ndarray_field("float32", ndim=2)` accepts an ndarray (or nested lists, for JSON
input from `ezreal topic pub`), converts it to the declared dtype and checks its rank, so a message
that validates is one a service can use without re-checking shapes.

A conversion that would change values is refused, not made: floats for an integer dtype, integers
outside the declared integer dtype's range (found in review: segmentation labels of 257 wrapped to
1, another class), and, for a field declared `integers=False`, any integer array for a float dtype
(found in review: a 16-bit millimetre depth image validated as float32 metres, 1000x too far).
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import PlainSerializer, PlainValidator, SerializationInfo, WithJsonSchema
from pydantic_core import PydanticCustomError

# dtypes allowed on the wire. Object arrays would let a payload smuggle pickles: never allowed.
WIRE_DTYPES = frozenset(
    ["bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float16", "float32", "float64"]
)
MAX_ARRAY_BYTES = 256 * 1024 * 1024


def _make_validator(dtype: str, ndim: int | None, finite: bool, integers: bool):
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
        if arr.dtype != np_dtype:
            arr = _convert(arr, np_dtype, integers)
        if ndim is not None and arr.ndim != ndim:
            raise ValueError(f"array has {arr.ndim} dimensions, expected {ndim}")
        if finite and np_dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise ValueError("array holds NaN or inf")
        return arr

    return validate


def _convert(arr: np.ndarray, np_dtype: np.dtype, integers: bool) -> np.ndarray:
    """`arr` (numeric, of another dtype) as `np_dtype`, or an error where the cast would change what
    the values mean: a float truncated to an integer, an integer wrapped around, or (`integers`
    False) an integer taken for a float quantity it only encodes in raw units."""
    if arr.size and np_dtype.kind in "iu" and arr.dtype.kind == "f":
        raise ValueError(f"float array where {np_dtype} is expected")
    if arr.size and np_dtype.kind == "f" and arr.dtype.kind in "biu" and not integers:
        raise PydanticCustomError(
            "array_dtype", "{got} array where {want} is expected: integers are raw sensor units here "
            "(16-bit depth is millimetres), convert them first", {"got": str(arr.dtype), "want": str(np_dtype)})
    if arr.size and np_dtype.kind in "iu" and arr.dtype.kind in "biu":
        lo, hi, info = int(arr.min()), int(arr.max()), np.iinfo(np_dtype)
        if lo < info.min or hi > info.max:
            raise PydanticCustomError(
                "array_range", "values {lo}..{hi} outside the range of {want} ({min}..{max})",
                {"lo": lo, "hi": hi, "want": str(np_dtype), "min": int(info.min), "max": int(info.max)})
    return arr.astype(np_dtype)


def _serialize(arr: np.ndarray, info: SerializationInfo) -> Any:
    # Python-mode dumps keep the ndarray for the msgpack codec; JSON dumps become nested lists.
    return arr.tolist() if info.mode == "json" else arr


def ndarray_field(dtype: str, ndim: int | None = None, finite: bool = False, integers: bool = True) -> Any:
    """An Annotated ndarray type for use as a pydantic field annotation. `integers=False` (float
    dtypes): refuse integer arrays rather than convert them, for a quantity whose integer form is a
    raw encoding (depth in mm), not the value itself."""
    if dtype not in WIRE_DTYPES:
        raise ValueError(f"dtype {dtype} not allowed on the wire")
    return Annotated[
        np.ndarray,
        PlainValidator(_make_validator(dtype, ndim, finite, integers)),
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
