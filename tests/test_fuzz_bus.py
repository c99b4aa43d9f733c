"""Bus-level fuzz: perception, memory and the planner against whatever their streams can carry.

The three services run in-process, each on its own client session of a loopback router (the
`graph` fixture), as `ezreal run` would run them. Every stream they consume, and memory's re-ID
queryable, then gets:

1. decodable-but-corrupt messages, one at a time: a JPEG whose data does not decode, a JPEG frame
   header that lies about the size, a frame of another aspect than the camera model, camera models
   whose rays would be inf/NaN, depth and segmentation that do not fit the frame. Each must be
   counted once under its reason (health decode_errors_by_reason) and never answered;
2. a flood of payloads that do not decode (random bytes; valid messages with bytes flipped, cut or
   inserted; valid envelopes with fields of the wrong type or range): each service must count
   exactly what it was sent, per stream (health extra decode_errors_by_stream);
3. a flood of valid envelopes whose fields were mutated to extreme but legal values (1e300
   positions, 2**62 sequence numbers, empty or huge arrays, blank prompts): nothing to count, but
   nothing may raise out of a step either.

Throughout no step may fail (health step_errors stays 0: ten in a row would end the process), and
afterwards every service still answers a valid frame. Bounded: EZREAL_FUZZ_N payloads per stream
and kind (default 60), a fixed seed (EZREAL_FUZZ_SEED), loopback only, well under a minute.
"""

from __future__ import annotations

import argparse
import os
import random
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from pydantic import BaseModel

from services.memory.config import MemoryConfig
from services.memory.node import FusedMemoryNode
from services.perception.cli import build_node as build_perception
from services.planner.config import PlannerConfig
from services.planner.node import PlannerNode
from shared import keys
from shared import messages as m
from shared.bus import Bus
from shared.codec import DecodeError, decode, encode, pack, type_name
from shared.config import load_config
from shared.geometry import SE3, CameraIntrinsics, camera_pose_in_base, quat_from_yaw
from shared.health import HealthCounters
from shared.streams import get as get_stream
from shared.testing import wait_for

N = int(os.environ.get("EZREAL_FUZZ_N", "60"))
SEED = int(os.environ.get("EZREAL_FUZZ_SEED", "0"))
ROBOT = "test"
W, H = 64, 48
K = CameraIntrinsics.from_vfov(W, H, 60.0)
T_BC = camera_pose_in_base((0.25, 0.0, 0.55))
CLASSES = ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
           "water_tower", "library", "radio_mast", "statue"]
PROMPT = "a red water tower"
# What each service consumes (perception with the oracle encoder, so segmentation too).
CONSUMES = {
    "perception": ("camera/rgb", "camera/info", "camera/depth", "camera/segmentation", "odom", "goal"),
    "memory": ("perception/target", "goal"),
    "planner": ("odom", "camera/depth", "camera/info", "perception/target", "memory/heading", "goal"),
}
STREAMS = sorted({s for v in CONSUMES.values() for s in v})


# --- valid messages: the seeds every mutation starts from -----------------------------------------

def camera_info(**kw: Any) -> m.CameraInfo:
    return m.CameraInfo(**{"width": W, "height": H, "K": tuple(K.K.ravel()),
                           "T_base_camera": m.Pose.from_se3(T_BC), **kw})


def frame(seq: int, stamp: float) -> dict[str, BaseModel]:
    """One consistent camera frame: rgb, depth, segmentation (the tower at the upper left), odom."""
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    labels = np.zeros((H, W), np.uint8)
    labels[8:20, 4:12] = CLASSES.index("water_tower")
    depth = np.full((H, W), np.inf, np.float32)
    depth[24:, :] = 4.0
    pose = SE3(np.array([1.0, 2.0, 0.0]), quat_from_yaw(0.3))
    return {
        "camera/rgb": m.Image.from_array(rgb, seq=seq, stamp=stamp),
        "camera/depth": m.DepthImage(seq=seq, stamp=stamp, depth=depth),
        "camera/segmentation": m.Segmentation(seq=seq, stamp=stamp, labels=labels, classes=CLASSES),
        "odom": m.Odometry(seq=seq, stamp=stamp, frame_id="odom", pose=m.Pose.from_se3(pose), linear=0.3),
    }


def target(seq: int, stamp: float) -> m.TargetObservation:
    return m.TargetObservation(
        seq=seq, stamp=stamp, frame_id="odom", prompt=PROMPT, visibility="visible",
        direction_world=(1.0, 0.0, 0.0), bearing_world=0.0, bearing_camera=0.0, anchor=(0, 1),
        anchor_pixel=(32.0, 24.0), anchor_score=0.4,
        level_stats=[m.LevelStats(level=2, mu=0.2, sigma=0.1, r=2.0, max=0.4, passed=True)],
        descriptor=np.ones(16, np.float32) / 4.0, encoder="oracle", robot_pose=m.Pose(),
        target_boxes=np.array([[0, 0, 8, 8]], np.int32), target_box_scores=np.ones(1, np.float32),
        image_size=(W, H), depth_at_anchor=12.0)


def heading(seq: int, stamp: float) -> m.Heading:
    return m.Heading(seq=seq, stamp=stamp, frame_id="odom", source="fused", direction_world=(1.0, 0.0, 0.0),
                     confidence=0.8, keyframe_count=2, newest_keyframe_pose=m.Pose(), impl="fused",
                     reference_bearing_world=0.1, target_xy=(50.0, 3.0), target_range_m=50.0,
                     target_range_sigma_m=2.0, track_start=stamp, provisional_count=1)


def seeds(stream: str, stamp: float, seq: int | None = None) -> list[BaseModel]:
    """Valid messages of `stream` to mutate (of frame `seq`, else of frames 1-3)."""
    if stream in ("camera/rgb", "camera/depth", "camera/segmentation", "odom"):
        out: list[BaseModel] = [frame(s, stamp)[stream] for s in ((seq,) if seq is not None else (1, 2))]
        if stream == "camera/rgb":
            rgb = out[0].to_array()
            out.append(m.Image.from_array(rgb, seq=out[0].seq, stamp=stamp, jpeg_quality=80))
        return out
    return {
        "camera/info": [camera_info()],
        "goal": [m.Goal(prompt=PROMPT, episode_id="fuzz", target_kind="water_tower")],
        "perception/target": [target(seq or 1, stamp)],
        "memory/heading": [heading(seq or 1, stamp)],
    }[stream]


# --- mutations ------------------------------------------------------------------------------------

FLOATS = (0.0, -0.0, 1e300, -1e300, 1e-300, 5e-324, 3.5e38, -1e9, 1e9, float("nan"), float("inf"), -1.0)
INTS = (0, -1, 1, 2**62, -(2**62), 2**31, 2**63 - 1, 10**9, 65535)
STRINGS = ("", " ", "   ", "x" * 300, "\x00", "塔" * 60, "nan", "../../etc/passwd")


def nasty(value: Any, rng: random.Random) -> Any:
    """An extreme or wrong replacement for `value`, mostly of the same type."""
    if rng.random() < 0.1:  # any type at all
        return rng.choice([None, [], {}, "x", 1, 1.5, b"\x00", [1, "a"], {"__nd__": 1}])
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return rng.choice(INTS)
    if isinstance(value, float):
        return rng.choice(FLOATS)
    if isinstance(value, str):
        return rng.choice(STRINGS)
    if isinstance(value, bytes):
        return rng.choice([b"", rng.randbytes(16), b"\xff\xd8" + rng.randbytes(64), value[: len(value) // 2]])
    if isinstance(value, np.ndarray):
        shapes = [(0,), (0, 4), (1, 1), (3, 3, 3), (1, 2000), (value.size,), value.shape[::-1]]
        shape = rng.choice(shapes)
        kind = rng.random()
        if kind < 0.3:
            return np.full(shape, rng.choice(FLOATS[:9]), np.float32)
        if kind < 0.5:
            return np.zeros(shape, rng.choice([np.int8, np.uint8, np.int64, np.float64, np.bool_]))
        if kind < 0.7:
            return np.full(value.shape, rng.choice(FLOATS), np.float32 if value.dtype.kind == "f" else value.dtype)
        return np.asarray(value).reshape(-1)[: rng.randrange(0, max(1, value.size))]
    if isinstance(value, (list, tuple)):
        choice = rng.random()
        if choice < 0.3 or not value:
            return [] if choice < 0.15 else list(value) * rng.randrange(2, 5)
        out = list(value)
        i = rng.randrange(len(out))
        out[i] = nasty(out[i], rng)
        return out
    if isinstance(value, dict):
        return rng.choice([{}, {"unknown": 1}, value])
    return rng.choice([0, "", None])


def leaves(fields: Any, path: tuple = ()) -> Iterator[tuple]:
    """Paths to every value in a dumped message (arrays are values, not lists)."""
    yield path
    if isinstance(fields, dict):
        for k, v in fields.items():
            yield from leaves(v, (*path, k))
    elif isinstance(fields, (list, tuple)):
        for i, v in enumerate(fields):
            yield from leaves(v, (*path, i))


def replace(fields: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(fields, dict):
        return {**fields, head: replace(fields[head], rest, value)}
    out = list(fields)
    out[head] = replace(out[head], rest, value)
    return out


def field_mutant(msg: BaseModel, rng: random.Random) -> bytes:
    """A msgpack envelope of `msg` with 1-3 values replaced (sometimes the envelope itself)."""
    fields: Any = msg.model_dump(mode="python")
    name, version = type_name(type(msg)), getattr(type(msg), "SCHEMA_VERSION", 1)
    r = rng.random()
    if r < 0.04:
        name = rng.choice(["Twist", "Image", "", "x" * 200])
    elif r < 0.08:
        version = rng.choice([0, 2, "1", None, 2**62])
    elif r < 0.1:
        fields = rng.choice([[], "fields", None, {**fields, "extra": 1}])
    if isinstance(fields, dict):
        paths = [p for p in leaves(fields) if p]
        for path in rng.sample(paths, min(len(paths), rng.randint(1, 3))):
            try:
                fields = replace(fields, path, nasty(_get(fields, path), rng))
            except (KeyError, IndexError, TypeError):  # an earlier replacement removed the path
                continue
    return pack(name, version, fields)


def _get(fields: Any, path: tuple) -> Any:
    for p in path:
        fields = fields[p]
    return fields


def legal_mutant(msgs: list[BaseModel], rng: random.Random, model: type[BaseModel], tries: int = 20) -> bytes | None:
    """A field mutant of one of `msgs` that still decodes (None if `tries` attempts found none)."""
    for _ in range(tries):
        payload = field_mutant(rng.choice(msgs), rng)
        if decodes(payload, model):
            return payload
    return None


def byte_mutant(payload: bytes, rng: random.Random) -> bytes:
    """`payload` with bits flipped, a cut, an insertion, a repeated slice or a poisoned byte."""
    b = bytearray(payload)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        if op == 0 and b:
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            del b[rng.randrange(len(b)):]
        elif op == 2:
            i = rng.randrange(len(b) + 1)
            b[i:i] = rng.randbytes(rng.randint(1, 32))
        elif op == 3 and b:
            i = rng.randrange(len(b))
            b[i:i] = b[i:i + rng.randint(1, 64)]
        elif b:
            b[rng.randrange(min(len(b), 64))] = rng.choice([0xC1, 0xFF, 0xDD, 0xDF, 0xC6, 0x00])
    return bytes(b)


def random_bytes(rng: random.Random) -> bytes:
    n = rng.choice([0, 1, 2, 8, 64, 512, 4096]) if rng.random() < 0.95 else 256 * 1024
    return rng.randbytes(n)


def decodes(payload: bytes, model: type[BaseModel]) -> bool:
    try:
        decode(payload, model)
    except DecodeError:
        return False
    return True


def payloads(rng: random.Random, stamp: float) -> dict[str, list[bytes]]:
    """Payloads the codec must reject, per stream: random bytes, byte and field mutants."""
    bad: dict[str, list[bytes]] = {}
    for stream in STREAMS:
        msgs = seeds(stream, stamp)
        valid = [encode(msg) for msg in msgs]
        candidates = [random_bytes(rng) for _ in range(N)]
        candidates += [byte_mutant(rng.choice(valid), rng) for _ in range(N)]
        candidates += [field_mutant(rng.choice(msgs), rng) for _ in range(2 * N)]
        bad[stream] = [p for p in candidates if not decodes(p, get_stream(stream).model)]
    return bad


# --- the graph under test -------------------------------------------------------------------------

class Rig:
    """The three services plus the test's own publishers (typed, and raw ones that block rather
    than drop, so every payload sent is a payload delivered and the counts can be exact)."""

    def __init__(self, graph: Any, state_dir: Any) -> None:
        args = argparse.Namespace(encoder="oracle", impl=None, refined_direction=None, no_amplification=False,
                                  no_fusion=False)
        self.perception = build_perception(args, load_config())
        self.memory = FusedMemoryNode(MemoryConfig(), state_dir)
        pc = PlannerConfig()
        pc = pc.model_copy(update={"grid": pc.grid.model_copy(update={"size_m": 100.0})})
        self.planner = PlannerNode(pc)
        self.nodes = {"perception": self.perception, "memory": self.memory, "planner": self.planner}
        self.threads = {name: graph.start(node, robot=ROBOT) for name, node in self.nodes.items()}
        self.session = graph.session()
        self.bus = Bus(self.session, ROBOT, HealthCounters("fuzzer", "test"))
        self.typed = {s: self.bus.publisher(s) for s in STREAMS}
        self.raw = {s: self.session.declare_publisher(keys.stream(ROBOT, s),
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
                    for s in STREAMS}
        self.targets = self.bus.subscribe("perception/target", depth=256)
        self.headings = self.bus.subscribe("memory/heading", depth=256)
        self.cmds = self.bus.subscribe("cmd_vel", depth=256)

    def ready(self) -> bool:
        return (all(p.has_subscribers() for p in self.typed.values())
                and all(p.matching_status.matching for p in self.raw.values())
                and all(hasattr(n, "ctx") for n in self.nodes.values()))

    def errors(self, name: str) -> dict[str, int]:
        return dict(self.nodes[name].ctx.bus.errors_by_stream)

    def reason(self, name: str, stream: str, kind: str) -> int:
        return self.nodes[name].ctx.health.errors_by_reason.get(f"{stream}: {kind}", 0)

    def frames_handled(self) -> int:
        """Frames perception took off its inbox: processed, rejected by it or by the codec."""
        c = self.perception.counts
        return c["frames"] + c["rejected_frames"] + c["frames_without_goal"] + self.errors("perception")["camera/rgb"]

    def healthy(self) -> dict[str, str]:
        """What is wrong with each service (empty: nothing): a step error, a dead thread."""
        out = {}
        for name, node in self.nodes.items():
            t = self.threads[name]
            if node.ctx.health.step_errors or t.error is not None or not t.thread.is_alive():
                out[name] = f"step_errors={node.ctx.health.step_errors} error={t.error!r}"
        return out

    def send_frame(self, seq: int, stamp: float, **replace: BaseModel) -> None:
        """Depth, segmentation and odom of frame seq first (perception waits for them), rgb last."""
        parts = {**frame(seq, stamp), **replace}
        for stream in ("odom", "camera/depth", "camera/segmentation", "camera/rgb"):
            self.typed[stream].put(parts[stream])
            if stream != "camera/rgb":
                time.sleep(0.005)

    def close(self) -> None:
        for p in self.raw.values():
            p.undeclare()
        self.bus.close()


@pytest.fixture
def rig(graph, tmp_path):
    r = Rig(graph, tmp_path)
    try:
        assert wait_for(r.ready, 30), "services did not come up"
        goal = m.Goal(prompt=PROMPT, episode_id="fuzz", target_kind="water_tower")

        def held() -> bool:
            # A message put before every subscriber has matched is lost: re-send until all hold it,
            # as the episode runner does.
            if all(n.ctx.health.extra.get("goal") for n in r.nodes.values()):
                return True
            r.typed["camera/info"].put(camera_info())
            r.typed["goal"].put(goal)
            return False

        assert wait_for(held, 30, interval=0.25), "the services did not take the goal"
        yield r
    finally:
        r.close()


def _answered(rig: Rig, seq: int) -> Callable[[], bool]:
    return lambda: any(t.seq == seq for t in rig.targets.drain())


# --- the test -------------------------------------------------------------------------------------

@pytest.mark.timeout(300)
def test_services_survive_and_count_every_payload(rig: Rig):
    rng = random.Random(SEED)
    stamp = time.time()
    p = rig.perception
    rig.send_frame(1, stamp)
    assert wait_for(_answered(rig, 1), 15), "no answer to a valid frame"

    # 0. legal inputs a kilometre-scale robot never sees: an episode that begins at 1e300 m (the map
    # centred there, a path beyond float32 once the planner pursues), goals and bearings at 1e300
    far = (1e300, -1e300)
    rig.typed["goal"].put(m.Goal(prompt=PROMPT, episode_id="far", target_kind="water_tower"))
    assert wait_for(lambda: all(n.ctx.health.extra.get("goal") == "far" for n in rig.nodes.values()), 15)
    for k in range(30, 50):
        now = time.time()
        h, t, odom = heading(k, now), target(k, now), frame(k, now)["odom"]
        if k < 40:
            odom = odom.model_copy(update={"pose": m.Pose(position=(1.0, 1e300, 0.0))})
        else:
            h = h.model_copy(update={
                "target_xy": far, "newest_keyframe_pose": m.Pose(position=(*far, 0.0)), "bearing_world": 1e300,
                "reference_bearing_world": -1e300, "target_range_m": 1e300, "track_start": 1e300})
            t = t.model_copy(update={
                "bearing_world": 1e300, "anchor_pixel": far, "robot_pose": m.Pose(position=(*far, 0.0)),
                "depth_at_anchor": 1e300, "target_boxes": np.array([[0, 0, 2**31 - 1, 2**31 - 1]], np.int32)})
        rig.typed["memory/heading"].put(h)
        rig.typed["perception/target"].put(t)
        rig.send_frame(k, now, odom=odom)
        time.sleep(0.15)  # the planner's control period: each combination gets its cycles
    assert not rig.healthy(), rig.healthy()
    rig.typed["goal"].put(m.Goal(prompt=PROMPT, episode_id="fuzz", target_kind="water_tower"))
    assert wait_for(lambda: all(n.ctx.health.extra.get("goal") == "fuzz" for n in rig.nodes.values()), 15)

    # 1. decodable but corrupt, one at a time, each counted under its reason and left unanswered.
    jpeg = frame(5, stamp)["camera/rgb"]
    jpeg = m.Image.from_array(jpeg.to_array(), seq=5, stamp=stamp, jpeg_quality=80)
    cut = m.Image(seq=5, stamp=stamp, width=W, height=H, encoding="jpeg", data=jpeg.data[: len(jpeg.data) // 2])
    wide = m.Image.from_array(np.zeros((H // 2, W, 3), np.uint8), seq=6, stamp=stamp)
    narrow_depth = np.ones((H, 3), np.float32)
    small_seg = m.Segmentation(seq=7, stamp=stamp, labels=np.zeros((H // 2, W // 2), np.uint8), classes=CLASSES)
    cases: list[tuple[str, dict, str, str]] = [  # (what, frame parts, stream counted, kind)
        ("jpeg data that does not decode", {"camera/rgb": cut}, "camera/rgb", "jpeg_decode"),
        ("a frame of another aspect than the camera model", {"camera/rgb": wide}, "camera/rgb",
         "size: not the camera model's aspect"),
        ("depth of another aspect", {"camera/depth": m.DepthImage(seq=7, stamp=stamp, depth=narrow_depth)},
         "camera/depth", "size: does not fit the frame"),
        ("segmentation of another size", {"camera/segmentation": small_seg}, "camera/segmentation",
         "size: does not fit the frame"),
    ]
    for i, (what, parts, stream, kind) in enumerate(cases):
        seq = 10 + i
        parts = {k: v.model_copy(update={"seq": seq}) for k, v in parts.items()}
        before = rig.reason("perception", stream, kind)
        rig.send_frame(seq, stamp, **parts)
        assert wait_for(lambda s=stream, k=kind, b=before: rig.reason("perception", s, k) == b + 1, 10), what
    for what, info, kind in (
            ("a principal point outside the image", camera_info(K=(50.0, 0, 1e300, 0, 50.0, 24.0, 0, 0, 1)),
             "camera model: principal point outside the image"),
            ("a field of view of 0.0001 deg", camera_info(K=(1e300, 0, 32.0, 0, 1e300, 24.0, 0, 0, 1)),
             "camera model: field of view out of range"),
            ("a field of view of 180 deg", camera_info(K=(1e-300, 0, 32.0, 0, 1e-300, 24.0, 0, 0, 1)),
             "camera model: field of view out of range")):
        before = rig.reason("perception", "camera/info", kind)
        rig.typed["camera/info"].put(info)
        time.sleep(0.05)
        rig.send_frame(20, stamp)  # the check runs when a frame needs the model: still answered, with the old one
        assert wait_for(lambda k=kind, b=before: rig.reason("perception", "camera/info", k) == b + 1, 10), what
    # frame headers that lie are the codec's to reject: counted on arrival, the decoder never runs
    lies = bytearray(jpeg.data)
    sof = lies.index(b"\xff\xc0")
    lies[sof + 5:sof + 9] = b"\xff\xff\xff\xff"  # 65535 x 65535
    rogue = {"jpeg frame header claiming 65535x65535": (bytes(lies), "field <root>: jpeg_size"),
             "random bytes behind an SOI": (b"\xff\xd8" + rng.randbytes(64), "field <root>: jpeg_header")}
    for what, (data, kind) in rogue.items():
        before = rig.reason("perception", "camera/rgb", kind)
        rig.raw["camera/rgb"].put(pack("Image", 1, {**jpeg.model_dump(), "data": data}))
        assert wait_for(lambda k=kind, b=before: rig.reason("perception", "camera/rgb", k) == b + 1, 10), what
    assert not rig.healthy(), rig.healthy()
    assert p.counts["rejected_frames"] == 2 and p.counts["rejected_depth"] == 1
    assert p.counts["rejected_segmentation"] == 1 and p.counts["rejected_camera_info"] == 3

    # 2. a flood the codec must reject: every payload counted, per stream, by every consumer.
    bad = payloads(rng, stamp)
    before = {name: rig.errors(name) for name in rig.nodes}
    sent: Counter[str] = Counter()
    order = [(s, pl) for s, pls in bad.items() for pl in pls]
    rng.shuffle(order)
    for stream, payload in order:
        rig.raw[stream].put(payload)
        sent[stream] += 1
    reid_before = rig.memory.ctx.health.extra["reid_errors"]
    reid_bad = [random_bytes(rng) for _ in range(N // 2)] + [field_mutant(m.ReidRequest(
        embeddings=np.ones((2, 16), np.float32), prompt_scores=[0.3, 0.4]), rng) for _ in range(N // 2)]
    reid_bad = [q for q in reid_bad if not decodes(q, m.ReidRequest)]
    for q in reid_bad:  # one error reply each, at once (a kept query would end in a second: "Timeout")
        replies = list(rig.session.get(keys.reid(ROBOT), payload=q, timeout=5.0))
        assert len(replies) == 1 and replies[0].err is not None, [
            (r.err or r.ok).payload.to_bytes()[:200] for r in replies]
    request = m.ReidRequest(embeddings=np.ones((2, 16), np.float32), prompt_scores=[0.3, 0.4], reference_before=stamp)
    for _ in range(N // 4):  # legal requests with extreme values: one answer each, whatever it says
        q = legal_mutant([request], rng, m.ReidRequest)
        if q is not None:
            t0 = time.monotonic()
            replies = list(rig.session.get(keys.reid(ROBOT), payload=q, timeout=5.0))
            assert len(replies) == 1 and time.monotonic() - t0 < 4.0, [
                (r.err or r.ok).payload.to_bytes()[:200] for r in replies]

    def counted() -> dict[str, dict[str, tuple[int, int]]]:
        """Streams where a service's count differs from what it was sent: (counted, sent)."""
        diff = {}
        for name, streams in CONSUMES.items():
            now = rig.errors(name)
            d = {s: (now.get(s, 0) - before[name].get(s, 0), sent[s]) for s in streams
                 if now.get(s, 0) - before[name].get(s, 0) != sent[s]}
            if d:
                diff[name] = d
        return diff

    assert wait_for(lambda: not counted(), 60), counted()
    assert rig.memory.ctx.health.extra["reid_errors"] - reid_before >= len(reid_bad)
    for name, node in rig.nodes.items():  # the per-stream counts are the total (memory: plus its queries)
        h = node.ctx.health
        extra = h.extra["reid_errors"] if name == "memory" else 0
        assert h.decode_errors == sum(rig.errors(name).values()) + extra, name
    assert not rig.healthy(), rig.healthy()

    # 3. legal but extreme messages, frame by frame so that each is processed, not overwritten.
    handled = 0
    for k in range(100, 100 + N):
        stamp = time.time()
        parts: dict[str, Any] = {s: encode(v) for s, v in frame(k, stamp).items()}
        parts["perception/target"] = encode(target(k, stamp))
        parts["memory/heading"] = encode(heading(k, stamp))
        if k % 10 == 0:
            parts["camera/info"] = encode(camera_info())
            parts["goal"] = encode(m.Goal(prompt=PROMPT, episode_id="fuzz", target_kind="water_tower"))
        for stream in rng.sample(sorted(parts), rng.randint(1, 3)):
            mutant = legal_mutant(seeds(stream, stamp, seq=k), rng, get_stream(stream).model)
            if mutant is not None:
                parts[stream] = mutant
        before_k = rig.frames_handled()
        for stream in sorted(parts, key=lambda s: s == "camera/rgb"):  # the frame last: the rest is in
            rig.raw[stream].put(parts[stream])
        handled += wait_for(lambda b=before_k: rig.frames_handled() > b, 2.0, interval=0.005)
    assert not rig.healthy(), rig.healthy()
    assert handled >= 0.9 * N, f"perception handled only {handled} of {N} frames: {p.counts}"
    # Memory still answers properly with the fuzzed episode's window in place (the goal below clears
    # it): a failed observation is answered with a "none" heading and counted, so an answer alone
    # would not show a memory that fails every frame (a keyframe at an extreme pose once made every
    # later heading fail validation: tests/test_memory_impls.py).
    rig.headings.drain()
    rig.typed["perception/target"].put(target(999, time.time()))
    got: list[m.Heading] = []
    assert wait_for(lambda: any(h.seq == 999 for h in got.extend(rig.headings.drain()) or got), 10)
    probe = next(h for h in got if h.seq == 999)
    assert probe.source == "live", (probe.source, rig.memory.ctx.health.extra.get("observe_errors"))

    # ... and every service still answers a valid frame, observation and heading.
    rig.typed["camera/info"].put(camera_info())
    rig.typed["goal"].put(m.Goal(prompt=PROMPT, episode_id="after", target_kind="water_tower"))
    assert wait_for(lambda: p.ctx.health.extra.get("goal") == "after", 10)
    rig.targets.drain()
    stamp = time.time()
    assert wait_for(lambda: (rig.send_frame(1000, stamp) or True) and _answered(rig, 1000)(), 20, interval=1.0)
    rig.headings.drain()
    rig.typed["perception/target"].put(target(1001, stamp))
    assert wait_for(lambda: any(h.seq == 1001 for h in rig.headings.drain()), 10)
    rig.cmds.drain()
    assert wait_for(lambda: bool(rig.cmds.drain()), 10)
    assert not rig.healthy(), rig.healthy()

