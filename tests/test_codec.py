"""Codec round-trips and rejections, property-based where the input space is large."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from shared import messages as m
from shared.codec import DecodeError, EncodeError, decode, encode

finite = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)


@given(linear=finite, angular=finite, seq=st.one_of(st.none(), st.integers(0, 2**40)),
       stamp=st.floats(0, 1e10, allow_nan=False))
def test_twist_round_trip(linear, angular, seq, stamp):
    msg = m.Twist(linear=linear, angular=angular, seq=seq, stamp=stamp)
    assert decode(encode(msg), m.Twist) == msg


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 40), w=st.integers(1, 40), seed=st.integers(0, 1000))
def test_depth_and_image_round_trip(h, w, seed):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0, 300, (h, w)).astype(np.float32)
    depth[0, 0] = np.inf
    d = decode(encode(m.DepthImage(seq=seed, depth=depth)), m.DepthImage)
    assert np.array_equal(d.depth, depth) and d.depth.dtype == np.float32
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    img = decode(encode(m.Image.from_array(rgb, seq=1, stamp=0.0)), m.Image)
    assert np.array_equal(img.to_array(), rgb)


def test_jpeg_image_round_trip_is_close():
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, 32:] = (200, 30, 30)
    img = decode(encode(m.Image.from_array(rgb, seq=1, stamp=0.0, jpeg_quality=95)), m.Image)
    assert img.encoding == "jpeg"
    assert np.abs(img.to_array().astype(int) - rgb).mean() < 4


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=64))
def test_random_bytes_never_escape_as_other_errors(data):
    try:
        decode(data, m.Twist)
    except DecodeError:
        pass


@settings(max_examples=100, deadline=None)
@given(cut=st.integers(0, 200))
def test_truncated_payload_rejected(cut):
    payload = encode(m.DepthImage(seq=3, depth=np.ones((8, 8), np.float32)))
    cut = min(cut, len(payload) - 1)
    with pytest.raises(DecodeError):
        decode(payload[:cut], m.DepthImage)


def _envelope(name: str, version: int, fields: dict) -> bytes:
    return msgpack.packb([name, version, fields], use_bin_type=True)


@pytest.mark.parametrize("fields,needle", [
    ({"linear": math.nan}, "linear"),
    ({"linear": math.inf}, "linear"),
    ({"linear": 99.0}, "linear"),
    ({"angular": "fast"}, "angular"),
    ({"bogus": 1}, "bogus"),
])
def test_out_of_range_twist_rejected_with_field(fields, needle):
    with pytest.raises(DecodeError) as err:
        decode(_envelope("Twist", 1, fields), m.Twist)
    assert needle in err.value.reason


def test_wrong_type_and_version_rejected():
    with pytest.raises(DecodeError, match="expected Twist"):
        decode(encode(m.Goal(prompt="a tower")), m.Twist)
    with pytest.raises(DecodeError, match="schema version"):
        decode(_envelope("Twist", 99, {}), m.Twist)


def test_negative_image_size_rejected():
    with pytest.raises(DecodeError, match="width"):
        decode(_envelope("Image", 1, {"seq": 0, "width": -640, "height": 480, "data": b""}), m.Image)


def test_image_buffer_mismatch_rejected():
    with pytest.raises(DecodeError, match="buffer"):
        decode(_envelope("Image", 1, {"seq": 0, "width": 64, "height": 48, "data": b"\0" * 10}), m.Image)


def test_ten_gigabyte_array_claim_rejected_without_allocating():
    claim = {"__nd__": 1, "dtype": "<f4", "shape": [50000, 50000], "data": b"\0" * 16}
    with pytest.raises(DecodeError, match="claims"):
        decode(_envelope("DepthImage", 1, {"seq": 0, "depth": claim}), m.DepthImage)


def test_object_dtype_rejected_both_ways():
    claim = {"__nd__": 1, "dtype": "|O", "shape": [1], "data": b"\0" * 8}
    with pytest.raises(DecodeError, match="dtype"):
        decode(_envelope("DepthImage", 1, {"seq": 0, "depth": claim}), m.DepthImage)
    with pytest.raises(EncodeError):
        encode(m.Health.model_construct(role="a", impl="b", extra={"x": np.array([object()])}))


def test_nan_depth_rejected():
    d = np.ones((4, 4), np.float32)
    d[1, 1] = np.nan
    payload = encode(m.DepthImage.model_construct(seq=0, depth=d, stamp=0.0, frame_id=""))
    with pytest.raises(DecodeError, match="NaN"):
        decode(payload, m.DepthImage)


@pytest.mark.parametrize("dtype", ["uint16", "int32", "uint8", "bool"])
def test_an_integer_depth_image_is_refused_not_read_as_metres(dtype):
    """Found in review: a 16UC1 depth image (1500 = 1.5 m in mm) was cast to float32 and accepted
    as 1500 m. Depth is metres: an integer array is refused, naming the field and both dtypes."""
    from shared.codec import pack

    raw = np.full((4, 6), 1500 if dtype in ("uint16", "int32") else 1, dtype)
    payload = pack("DepthImage", 1, {"stamp": 0.0, "frame_id": "cam", "seq": 3, "depth": raw})
    with pytest.raises(DecodeError, match=f"field depth: {dtype} array where float32 is expected") as exc:
        decode(payload, m.DepthImage)
    assert exc.value.kind == "field depth: array_dtype"
    with pytest.raises(ValidationError, match="float32"):
        m.DepthImage(seq=3, depth=raw)
    for ok in (raw.astype(np.float64), raw.astype(np.float16), [[1.5, 2.0]]):  # floats still convert
        assert m.DepthImage(seq=3, depth=ok).depth.dtype == np.float32


@pytest.mark.parametrize("value", [256, 257, -1, 2**40])
def test_labels_outside_uint8_are_refused_not_wrapped(value):
    """Found in review: an int32 label 257 was cast to uint8 and became 1 (another class)."""
    from shared.codec import pack

    labels = np.zeros((2, 3), np.int64)
    labels[1, 2] = value
    payload = pack("Segmentation", 1, {"stamp": 0.0, "frame_id": "cam", "seq": 3, "labels": labels, "classes": []})
    with pytest.raises(DecodeError, match=f"field labels: values .*{value}.* outside the range of uint8") as exc:
        decode(payload, m.Segmentation)
    assert exc.value.kind == "field labels: array_range"
    with pytest.raises(ValidationError, match="uint8"):
        m.Segmentation(seq=3, labels=labels.tolist())
    labels[1, 2] = 255  # in range: converted as before, from an array or a JSON list
    assert m.Segmentation(seq=3, labels=labels).labels[1, 2] == 255
    assert m.Segmentation(seq=3, labels=labels.tolist()).labels.dtype == np.uint8


# --- images that lie, kinds that stay few, nothing kept alive (issue 13) ---------------------------

def _jpeg(w: int = 64, h: int = 48) -> m.Image:
    rgb = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return m.Image.from_array(rgb, seq=1, stamp=0.0, jpeg_quality=80)


def _as_image(data: bytes, w: int = 64, h: int = 48) -> bytes:
    from shared.codec import pack

    return pack("Image", 1, {"stamp": 0.0, "frame_id": "", "seq": 1, "width": w, "height": h, "encoding": "jpeg",
                             "data": data})


def test_jpeg_size_reads_the_frame_header_without_decoding():
    img = _jpeg(64, 48)
    assert m.jpeg_size(img.data) == (64, 48)
    padded = img.data[:2] + b"\xff\xff" + img.data[2:]  # fill bytes before a marker are legal
    assert m.jpeg_size(padded) == (64, 48)
    assert m.jpeg_size(b"\xff\xd8") is None and m.jpeg_size(b"\xff\xd8\xff\xda\x00\x02") is None
    rng = np.random.default_rng(1)
    for _ in range(200):  # random bytes behind an SOI: no frame header, never an exception
        m.jpeg_size(b"\xff\xd8" + rng.bytes(int(rng.integers(0, 200))))


def test_a_jpeg_that_lies_is_rejected_by_the_codec_with_its_kind():
    img = _jpeg()
    lies = bytearray(img.data)
    sof = lies.index(b"\xff\xc0")
    lies[sof + 5:sof + 9] = b"\xff\xff\xff\xff"  # claims 65535 x 65535: the decoder would allocate 12 GB
    cases = {b"\xff\xd8" + bytes(range(64)): "field <root>: jpeg_header",
             bytes(lies): "field <root>: jpeg_size",
             b"\x89PNG....": "field <root>: jpeg_soi"}
    for data, kind in cases.items():
        with pytest.raises(DecodeError) as exc:
            decode(_as_image(data), m.Image)
        assert exc.value.kind == kind, exc.value.reason
    with pytest.raises(DecodeError) as exc:
        decode(encode(m.Image.model_construct(seq=1, stamp=0.0, frame_id="", width=4, height=4, encoding="rgb8",
                                              data=b"\x00" * 47)), m.Image)
    assert exc.value.kind == "field <root>: rgb8_size" and "47 bytes" in exc.value.reason


def test_jpeg_data_that_does_not_decode_raises_image_decode_error():
    img = _jpeg()
    cut = decode(_as_image(img.data[: len(img.data) // 3]), m.Image)  # the header is intact
    with pytest.raises(m.ImageDecodeError) as exc:
        cut.to_array()
    assert exc.value.kind == "jpeg_decode"
    assert isinstance(exc.value, ValueError)


def test_random_bytes_fall_into_a_few_kinds():
    """Health counts rejections by kind: a flood must be a handful of counters, not fifty reasons."""
    rng = np.random.default_rng(2)
    kinds = set()
    for _ in range(2000):
        try:
            decode(rng.bytes(int(rng.integers(0, 64))), m.Odometry)
        except DecodeError as exc:
            kinds.add(exc.kind)
    assert kinds <= {"not msgpack", "bad envelope", "wrong type", "schema version"}, kinds


def test_a_rejected_payload_does_not_keep_the_callers_frame_alive():
    """An array field's ValueError used to form a reference cycle with decode()'s frame: the bus
    callback's sample and payload (or a re-ID query, unanswered until its timeout) stayed alive
    until the cyclic GC ran."""
    import gc
    import weakref

    from shared.codec import pack

    bad = pack("DepthImage", 1, {"stamp": 0.0, "frame_id": "", "seq": 1, "depth": np.zeros((2, 2, 2), np.float32)})

    class Sample:
        pass

    def callback(sample: Sample, payload: bytes) -> None:
        try:
            decode(payload, m.DepthImage)
        except DecodeError:
            pass

    gc.disable()
    try:
        s = Sample()
        ref = weakref.ref(s)
        callback(s, bad)
        del s
        assert ref() is None
    finally:
        gc.enable()


# --- found in review: payloads that passed validation or cost far more than their size ---------------


def _nd(a: np.ndarray) -> dict:
    return {"__nd__": 1, "dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


_POSE = {"position": [0, 0, 0], "orientation": [0, 0, 0, 1]}
_OBS = dict(seq=1, prompt="a tower", visibility="visible", direction_world=[1, 0, 0], bearing_world=0.0,
            bearing_camera=0.0, anchor=[0, 0], anchor_pixel=[1.0, 1.0], anchor_score=1.0, level_stats=[],
            descriptor=_nd(np.zeros(8, np.float32)), encoder="x", robot_pose=_POSE, image_size=[64, 48])


@pytest.mark.parametrize(("name", "model", "fields", "says"), [
    ("TargetObservation", m.TargetObservation,
     {**_OBS, "target_boxes": _nd(np.zeros((3, 0), np.int32)), "target_box_scores": _nd(np.ones(3, np.float32))},
     "target_boxes must be"),
    ("Heading", m.Heading, {"seq": 1, "source": "live", "keyframe_rays": _nd(np.zeros((5, 0), np.float32))},
     "keyframe_rays must be"),
    ("PlannerState", m.PlannerState, {"seq": 1, "state": "PURSUE", "path": _nd(np.zeros((3, 1), np.float32))},
     "path must be"),
])
def test_tables_with_rows_of_nothing_are_rejected(name, model, fields, says):
    """A (3, 0) table has no elements, so its columns went unchecked: the planner then indexed
    column 0 of target_boxes, or unpacked four values from a keyframe ray, inside its step."""
    with pytest.raises(DecodeError, match=says):
        decode(_envelope(name, 1, fields), model)


def test_an_empty_array_cannot_claim_a_huge_side():
    """A zero side made the size product 0, so the others went unbounded: 70 bytes for 2**28 empty
    rows, each a Python list to whatever walks them (ezreal topic echo calls tolist())."""
    claim = {"__nd__": 1, "dtype": "<u1", "shape": [2**28, 0], "data": b""}
    with pytest.raises(DecodeError, match="empty array"):
        decode(_envelope("Segmentation", 1, {"seq": 0, "labels": claim, "classes": ["a"]}), m.Segmentation)
    ok = {"__nd__": 1, "dtype": "<f4", "shape": [0, 2], "data": b""}
    assert decode(_envelope("PlannerState", 1, {"seq": 0, "state": "PURSUE", "frontiers": ok}),
                  m.PlannerState).frontiers.shape == (0, 2)


@pytest.mark.parametrize("version", [_nd(np.array([1, 1])), _nd(np.array([1])), 1.0, True, "1"])
def test_a_schema_version_that_is_not_a_plain_int_is_a_decode_error(version):
    """An array there made `version != want` raise a plain ValueError past every `except DecodeError`."""
    with pytest.raises(DecodeError, match="schema version"):
        decode(_envelope("Twist", version, {}), m.Twist)


def test_a_small_message_is_bounded_before_msgpack_builds_it():
    """Lists and maps are built in Python before validation, ~74x their wire size: a Twist of empty
    lists just under the 64 MB payload limit cost gigabytes. A small type has a small limit; a frame
    type keeps the codec's."""
    bomb = msgpack.packb(["Twist", 1, {"source": [[[]] * 1000] * 1600}], use_bin_type=True)
    assert m.Twist.MAX_WIRE_BYTES < len(bomb) < 1024 * 1024 * 2
    with pytest.raises(DecodeError, match="limit") as exc:
        decode(bomb, m.Twist)
    assert exc.value.kind == "payload too large"
    rgb = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)  # 2.8 MB of rgb8
    assert decode(encode(m.Image.from_array(rgb, seq=1, stamp=0.0)), m.Image).width == 1280


@pytest.mark.parametrize("value, says", [
    (np.zeros(3, dtype=np.float32), "ndarray"),
    ({"nested": [1, np.ones(2, dtype=np.uint8)]}, "extra.x.nested[1]"),
    (b"\x00\x01", "bytes"),
    ({b"raw": 1}, "not a string"),
])
def test_health_extra_that_has_no_json_form_is_a_decode_error(value, says):
    """`ezreal status` prints Health as JSON: an array in `extra` passed decode and then made
    `model_dump(mode="json")` raise outside status' `except DecodeError` (found in review)."""
    wire = m.Health.model_construct(role="planner", impl="ezreal", extra={"x": value})
    with pytest.raises(DecodeError) as err:
        decode(encode(wire), m.Health)
    assert "extra" in err.value.reason and says in err.value.reason


def test_health_extra_keeps_what_services_put_there():
    """Counters, nested maps and lists, numpy scalars (a mean of a float32 array) and None."""
    extra = {"counts": {"visible": 3, "lost": 0}, "state": "PURSUE", "mean": np.float32(0.25),
             "frames": np.int64(7), "ok": True, "last": None, "hz": [1.5, 2.0], "pair": (1, 2)}
    h = decode(encode(m.Health(role="memory", impl="ezreal", extra=extra)), m.Health)
    dumped = h.model_dump(mode="json")["extra"]
    assert dumped == {"counts": {"visible": 3, "lost": 0}, "state": "PURSUE", "mean": 0.25, "frames": 7,
                      "ok": True, "last": None, "hz": [1.5, 2.0], "pair": [1, 2]}
