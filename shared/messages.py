"""One pydantic model per stream: the only contract between services.

Every model carries `stamp` (seconds on the service clock: wall time on the robot, simulated time in
lockstep), `frame_id` (the frame its geometry is expressed in) and, where the data derives from a
camera frame, `seq` (that frame's sequence number) so any output traces back to its input. Units are
SI, angles radians. Validation rejects what a downstream service could not act on safely (NaN
velocities, negative image sizes, a pixel buffer that does not match its header).
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from shared.arrays import ndarray_field
from shared.codec import MAX_PAYLOAD_BYTES
from shared.geometry import SE3

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegFinite = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Seq = Annotated[int, Field(ge=0, le=2**62)]
MAX_IMAGE_SIDE = 8192
MAX_KEYFRAME_RAYS = 2048  # above memory's largest window (1000) with its provisional keyframes
MAX_FRONTIERS = 1024
MAX_PATH_POINTS = 10000  # planner.node.publish_path_points' bound
WIRE_BYTES_FRAME = MAX_PAYLOAD_BYTES  # an image, depth, label or saliency frame, a grid: the codec's limit


def check_rows(name: str, a: np.ndarray, cols: int, max_rows: int) -> None:
    """A table field (one row per item) must have `cols` columns and at most `max_rows` rows: a
    viewer or a converter indexes columns, and an unbounded table is a memory attack."""
    if a.shape[1] != cols or a.shape[0] > max_rows:  # also when empty: (3, 0) is 3 rows of nothing
        raise ValueError(f"{name} must be (N <= {max_rows}, {cols}), got {a.shape}")


class Message(BaseModel):
    """Base of every stream model. SCHEMA_VERSION bumps on any incompatible field change."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, validate_assignment=False)
    SCHEMA_VERSION: ClassVar[int] = 1
    # Largest payload the codec decodes for this type, checked before msgpack builds anything. Why:
    # lists and maps are built in Python before validation, ~74x their wire size (a 4 MB Twist of
    # empty lists took 283 MB and 1.6 s of the subscriber thread, found in review). Messages that
    # carry pixels or grids raise it to the codec's MAX_PAYLOAD_BYTES.
    MAX_WIRE_BYTES: ClassVar[int] = 1024 * 1024

    stamp: NonNegFinite = 0.0
    frame_id: str = Field(default="", max_length=128)


class Pose(BaseModel):
    """A 6-DoF pose on the wire: position (m) and unit quaternion (x, y, z, w)."""

    model_config = ConfigDict(extra="forbid")
    position: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    orientation: tuple[Finite, Finite, Finite, Finite] = (0.0, 0.0, 0.0, 1.0)

    @model_validator(mode="after")
    def _unit_quaternion(self) -> Pose:
        n = math.sqrt(sum(c * c for c in self.orientation))
        if not 0.9 < n < 1.1:
            raise ValueError(f"orientation {self.orientation} is not a unit quaternion (norm {n:.3f})")
        return self

    @staticmethod
    def from_se3(T: SE3) -> Pose:
        return Pose(position=tuple(float(c) for c in T.t), orientation=tuple(float(c) for c in T.q))

    def to_se3(self) -> SE3:
        return SE3(np.array(self.position), np.array(self.orientation))


Vec3 = tuple[Finite, Finite, Finite]


# --- camera -------------------------------------------------------------------------------------


class ImageDecodeError(ValueError):
    """A frame whose pixels cannot be recovered. `kind` is the stable category health counts by."""

    def __init__(self, reason: str, kind: str) -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


# JPEG start-of-frame markers (baseline, extended, progressive, lossless, arithmetic): the ones that
# carry the frame size. 0xC4 (DHT), 0xC8 (JPG) and 0xCC (DAC) share the range but are not frames.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])  # TEM, RSTn: no length field


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header, without decoding it; None if there is none
    before the scan data (random bytes behind an SOI, a cut header). Reading the size first is what
    keeps a 30-byte payload that claims 65535x65535 from making the decoder allocate 12 GB."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # EOI, start of scan: no frame header came first
            return None
        length = (data[i + 2] << 8) | data[i + 3]
        if length < 2:
            return None
        if marker in _JPEG_SOF:
            if i + 9 > n or length < 7:
                return None
            height = (data[i + 5] << 8) | data[i + 6]
            width = (data[i + 7] << 8) | data[i + 8]
            return width, height
        i += 2 + length
    return None


class Image(Message):
    """camera/rgb: raw rgb8 between processes on one host, JPEG across a network link.

    Validation checks what can be checked without decoding: the rgb8 buffer's length, and a JPEG's
    own frame header against width x height (an encoding that lies about its size is rejected
    here, with the decoder never run on it). The entropy-coded data is only checked by to_array(),
    which raises ImageDecodeError with a reason."""

    MAX_WIRE_BYTES: ClassVar[int] = WIRE_BYTES_FRAME

    STREAM: ClassVar[str] = "camera/rgb"
    seq: Seq
    width: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    height: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    encoding: Literal["rgb8", "jpeg"] = "rgb8"
    data: bytes

    @model_validator(mode="after")
    def _buffer_matches_header(self) -> Image:
        if self.encoding == "rgb8" and len(self.data) != self.width * self.height * 3:
            raise PydanticCustomError("rgb8_size", "rgb8 buffer is {got} bytes, header says {w}x{h}x3",
                                      {"got": len(self.data), "w": self.width, "h": self.height})
        if self.encoding == "jpeg":
            if not self.data.startswith(b"\xff\xd8"):
                raise PydanticCustomError("jpeg_soi", "jpeg payload lacks the SOI marker")
            size = jpeg_size(self.data)
            if size is None:
                raise PydanticCustomError("jpeg_header", "jpeg payload has no frame header before its data")
            if size != (self.width, self.height):
                raise PydanticCustomError("jpeg_size", "jpeg frame is {fw}x{fh}, header says {w}x{h}",
                                          {"fw": size[0], "fh": size[1], "w": self.width, "h": self.height})
        return self

    @staticmethod
    def from_array(rgb: np.ndarray, *, seq: int, stamp: float, frame_id: str = "camera_optical",
                   jpeg_quality: int | None = None) -> Image:
        h, w = rgb.shape[:2]
        if jpeg_quality is None:
            return Image(seq=seq, stamp=stamp, frame_id=frame_id, width=w, height=h, encoding="rgb8",
                         data=np.ascontiguousarray(rgb, dtype=np.uint8).tobytes())
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return Image(seq=seq, stamp=stamp, frame_id=frame_id, width=w, height=h, encoding="jpeg",
                     data=buf.tobytes())

    def to_array(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB, whatever the wire encoding; ImageDecodeError if the pixels cannot
        be recovered (corrupt JPEG data, or a decoder result of another size than the header's)."""
        if self.encoding == "rgb8":
            return np.frombuffer(self.data, np.uint8).reshape(self.height, self.width, 3)
        try:
            bgr = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_COLOR)
        except cv2.error as exc:
            raise ImageDecodeError(f"jpeg decoder failed: {str(exc).strip()[:120]}", "jpeg_decode") from None
        if bgr is None:
            raise ImageDecodeError(f"jpeg data ({len(self.data)} bytes) does not decode", "jpeg_decode")
        if bgr.shape[:2] != (self.height, self.width):
            raise ImageDecodeError(f"jpeg decodes to {bgr.shape[1]}x{bgr.shape[0]}, header says "
                                   f"{self.width}x{self.height}", "jpeg_size")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class DepthImage(Message):
    """camera/depth: metric depth along the optical axis (m); inf where nothing returned.

    Float only (found in review: a 16UC1 millimetre image was cast to float32 and read as metres,
    1000x too far); every producer converts raw units first (services/camera/depth.py)."""

    MAX_WIRE_BYTES: ClassVar[int] = WIRE_BYTES_FRAME

    STREAM: ClassVar[str] = "camera/depth"
    seq: Seq
    depth: ndarray_field("float32", ndim=2, integers=False)

    @model_validator(mode="after")
    def _no_nan_or_negative(self) -> DepthImage:
        d = self.depth
        if d.shape[0] < 1 or d.shape[1] < 1 or max(d.shape) > MAX_IMAGE_SIDE:
            raise PydanticCustomError("depth_size", "depth size {shape} out of range", {"shape": str(d.shape)})
        if np.isnan(d).any() or (d < 0).any():
            raise PydanticCustomError("depth_values", "depth holds NaN or negative values")
        return self


class Segmentation(Message):
    """camera/segmentation: simulator ground-truth class per pixel (sim only; the oracle encoder's
    input and the training labels of the compact encoder). `classes[label]` names each label;
    labels outside uint8 are refused, not wrapped (found in review: 257 became class 1)."""

    MAX_WIRE_BYTES: ClassVar[int] = WIRE_BYTES_FRAME

    STREAM: ClassVar[str] = "camera/segmentation"
    seq: Seq
    labels: ndarray_field("uint8", ndim=2)
    classes: list[str] = Field(default_factory=list, max_length=256)


class CameraInfo(Message):
    """camera/info: intrinsics and the optical frame's pose in base_link (its extrinsics)."""

    STREAM: ClassVar[str] = "camera/info"
    width: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    height: int = Field(ge=1, le=MAX_IMAGE_SIDE)
    K: tuple[Finite, Finite, Finite, Finite, Finite, Finite, Finite, Finite, Finite]
    T_base_camera: Pose

    @model_validator(mode="after")
    def _positive_focal(self) -> CameraInfo:
        if self.K[0] <= 0 or self.K[4] <= 0:
            raise ValueError(f"focal lengths fx={self.K[0]} fy={self.K[4]} must be positive")
        return self


# --- base ---------------------------------------------------------------------------------------


class Odometry(Message):
    """odom: base_link pose in the odom frame and its body-frame velocity."""

    STREAM: ClassVar[str] = "odom"
    seq: Seq = 0
    pose: Pose
    linear: Finite = 0.0
    angular: Finite = 0.0


MAX_LINEAR = 5.0
MAX_ANGULAR = 5.0


class Twist(Message):
    """cmd_vel: body-frame command. `seq` is the camera frame the command answers (lockstep)."""

    STREAM: ClassVar[str] = "cmd_vel"
    linear: Annotated[float, Field(ge=-MAX_LINEAR, le=MAX_LINEAR, allow_inf_nan=False)] = 0.0
    angular: Annotated[float, Field(ge=-MAX_ANGULAR, le=MAX_ANGULAR, allow_inf_nan=False)] = 0.0
    seq: Seq | None = None
    source: str = Field(default="", max_length=64)


class BaseStatus(Message):
    """base/status: what the base reports about itself and what the driver thinks of the link."""

    STREAM: ClassVar[str] = "base/status"
    driver: str = Field(max_length=32)
    battery_voltage: NonNegFinite | None = None
    control_mode: str = Field(default="unknown", max_length=32)
    error_code: int = Field(default=0, ge=0, le=0xFFFF)
    error_bits: list[str] = Field(default_factory=list, max_length=32)
    rc_override: bool = False
    estop: bool = False
    faults: list[str] = Field(default_factory=list, max_length=64)
    commanded_linear: Finite = 0.0
    commanded_angular: Finite = 0.0


class EmergencyStop(Message):
    """base/estop: latch (engage=True) or clear the emergency stop in the base driver."""

    STREAM: ClassVar[str] = "base/estop"
    engage: bool
    reason: str = Field(default="", max_length=200)


# --- task ---------------------------------------------------------------------------------------


class Goal(Message):
    """goal: the text prompt naming the target, and the episode it belongs to."""

    STREAM: ClassVar[str] = "goal"
    prompt: str = Field(min_length=1, max_length=200)
    episode_id: str = Field(default="", max_length=64)
    target_kind: str | None = Field(default=None, max_length=64)  # sim only: for the oracle encoder


class Clock(Message):
    """clock: simulated time, published by the simulated driver each lockstep step."""

    STREAM: ClassVar[str] = "clock"
    step: int = Field(ge=0)
    lockstep: bool = True


class EpisodeEvent(Message):
    """episode/events: simulator ground truth, for evaluation only; no service may act on it."""

    STREAM: ClassVar[str] = "episode/events"
    seq: Seq
    kind: Literal["start", "step", "end"] = "step"
    scenario: str = Field(default="", max_length=32)
    seed: int = 0
    robot_pose: Pose
    target_position: Vec3
    target_distance: NonNegFinite
    target_visible_px: int = Field(ge=0)
    target_visible_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    collision: bool = False
    collisions: int = Field(default=0, ge=0)
    reason: str = Field(default="", max_length=200)


# --- perception ---------------------------------------------------------------------------------


class LevelSaliency(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    rows: int = Field(ge=1, le=256)
    cols: int = Field(ge=1, le=256)
    raw: ndarray_field("float32", ndim=2, finite=True)
    fused: ndarray_field("float32", ndim=2, finite=True) | None = None

    @model_validator(mode="after")
    def _shapes(self) -> LevelSaliency:
        for name in ("raw", "fused"):
            a = getattr(self, name)
            if a is not None and a.shape != (self.rows, self.cols):
                raise ValueError(f"{name} has shape {a.shape}, expected ({self.rows}, {self.cols})")
        return self


class Saliency(Message):
    """perception/saliency: every pyramid level's tile scores, raw and fused, finest first."""

    MAX_WIRE_BYTES: ClassVar[int] = WIRE_BYTES_FRAME

    STREAM: ClassVar[str] = "perception/saliency"
    seq: Seq
    prompt: str = Field(max_length=200)
    levels: list[LevelSaliency] = Field(min_length=1, max_length=8)


class LevelStats(BaseModel):
    """Per-level visibility evidence (method §4): mu, sigma and the sparsity ratio r = max/mu."""

    model_config = ConfigDict(extra="forbid")
    level: int = Field(ge=0, le=8)
    mu: Finite
    sigma: NonNegFinite
    r: Finite
    max: Finite
    passed: bool


Visibility = Literal["visible", "partial", "occluded"]


class TargetObservation(Message):
    """perception/target: where the prompted target is, and whether it is seen at all."""

    STREAM: ClassVar[str] = "perception/target"
    seq: Seq
    prompt: str = Field(max_length=200)
    visibility: Visibility
    direction_world: Vec3
    bearing_world: Finite
    bearing_camera: Finite
    anchor: tuple[int, int]
    anchor_pixel: tuple[Finite, Finite]
    anchor_score: Finite
    level_stats: list[LevelStats] = Field(max_length=8)
    descriptor: ndarray_field("float32", ndim=1, finite=True)
    encoder: str = Field(max_length=200)
    robot_pose: Pose
    latency_ms: NonNegFinite = 0.0
    depth_at_anchor: NonNegFinite | None = None
    fills_view: bool = False
    # The target's own pixels: the finest tiles under the anchor, best raw score first, as pixel
    # boxes (x0, y0, x1, y1) of an image of image_size (width, height). A planner reads the arrival
    # depth there from its own depth frame, so arrival needs no depth from perception (remote link).
    target_boxes: ndarray_field("int32", ndim=2) = Field(default_factory=lambda: np.zeros((0, 4), np.int32))
    target_box_scores: ndarray_field("float32", ndim=1, finite=True) = Field(
        default_factory=lambda: np.zeros(0, np.float32))
    image_size: tuple[Annotated[int, Field(gt=0, le=16384)], Annotated[int, Field(gt=0, le=16384)]] | None = None

    @model_validator(mode="after")
    def _unit_direction(self) -> TargetObservation:
        n = math.sqrt(sum(c * c for c in self.direction_world))
        if not 0.99 < n < 1.01:
            raise ValueError(f"direction_world norm {n:.3f} is not 1")
        if self.descriptor.size > 4096:
            raise ValueError("descriptor longer than 4096")
        b = self.target_boxes
        check_rows("target_boxes", b, 4, 256)
        if b.shape[0] != self.target_box_scores.size:
            raise ValueError(f"{b.shape[0]} target_boxes but {self.target_box_scores.size} scores")
        if b.size and ((b[:, 2] <= b[:, 0]).any() or (b[:, 3] <= b[:, 1]).any() or (b < 0).any()):
            raise ValueError("target_boxes need 0 <= x0 < x1 and 0 <= y0 < y1")
        if b.size and self.image_size is None:
            raise ValueError("target_boxes need image_size")
        return self


# --- memory -------------------------------------------------------------------------------------


class Heading(Message):
    """memory/heading: the heading the planner should follow, and how much to trust it."""

    STREAM: ClassVar[str] = "memory/heading"
    seq: Seq
    source: Literal["live", "fused", "none"]
    direction_world: Vec3 = (1.0, 0.0, 0.0)
    bearing_world: Finite = 0.0
    confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    keyframe_count: int = Field(default=0, ge=0)
    newest_keyframe_age: NonNegFinite | None = None
    newest_keyframe_pose: Pose | None = None
    impl: str = Field(default="", max_length=64)
    # What was established before the current, unverified sighting (memory's committed keyframes
    # only; provisional ones, of a track re-ID has not accepted, are left out): the fused bearing
    # and, where keyframe rays from different positions pin it down, the target's x-y position
    # with the 1-sigma uncertainty of its range from the robot. None where there is none.
    reference_bearing_world: Finite | None = None
    target_xy: tuple[Finite, Finite] | None = None
    target_range_m: NonNegFinite | None = None
    target_range_sigma_m: NonNegFinite | None = None
    # The current run of visible observations (memory's track rule): when it began, and whether
    # its keyframes are provisional (awaiting re-ID) or committed. None while the target is unseen.
    track_start: NonNegFinite | None = None
    track_provisional: bool = False
    provisional_count: int = Field(default=0, ge=0)
    # Every keyframe's ray, for the viewer and for post-mortems (no service steers by it): one row
    # (x, y, bearing_world, committed) per keyframe, committed ones oldest first, then provisional
    # ones: the robot's x-y when it was taken, the world bearing it saw the target at, and 1.0 for
    # committed / 0.0 for provisional.
    keyframe_rays: ndarray_field("float32", ndim=2, finite=True) = Field(
        default_factory=lambda: np.zeros((0, 4), np.float32))

    @model_validator(mode="after")
    def _rays(self) -> Heading:
        check_rows("keyframe_rays", self.keyframe_rays, 4, MAX_KEYFRAME_RAYS)
        return self


class ReidRequest(BaseModel):
    """Query payload for ezreal/<robot>/memory/reid: candidate tiles to check against keyframes."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    SCHEMA_VERSION: ClassVar[int] = 1
    embeddings: ndarray_field("float32", ndim=2, finite=True)
    prompt_scores: list[Finite]
    # The frozen reference: compare only with committed keyframes stamped before this time (the
    # start of the track being verified, so a candidate never meets keyframes made from itself).
    # None = every committed keyframe.
    reference_before: NonNegFinite | None = None
    # Settle the provisional track that began at reference_before by the verdict of the first
    # candidate: accepted -> its keyframes are committed; rejected -> they are dropped.
    settle: bool = False
    # With settle: the requester has already rejected the track on its own evidence (the planner's
    # bearing or geometry test): drop it whatever the descriptors say.
    reject: bool = False

    @model_validator(mode="after")
    def _paired(self) -> ReidRequest:
        if self.embeddings.shape[0] != len(self.prompt_scores):
            raise ValueError(f"{self.embeddings.shape[0]} embeddings but {len(self.prompt_scores)} scores")
        if self.embeddings.shape[0] > 512:
            raise ValueError("at most 512 candidates per query")
        return self


class ReidVerdict(BaseModel):
    model_config = ConfigDict(extra="forbid")
    consistency: Finite
    prompt_score: Finite
    is_target: bool
    reason: str = ""


class ReidReply(BaseModel):
    model_config = ConfigDict(extra="forbid")
    SCHEMA_VERSION: ClassVar[int] = 1
    verdicts: list[ReidVerdict]
    keyframe_count: int = Field(ge=0)
    reference_count: int = Field(default=0, ge=0)  # keyframes the candidates were compared with
    committed: int = Field(default=0, ge=0)  # provisional keyframes committed by this verdict (settle)
    dropped: int = Field(default=0, ge=0)  # provisional keyframes dropped by this verdict (settle)


# --- planner ------------------------------------------------------------------------------------


class OccupancyGrid(Message):
    """planner/grid: a window of the occupancy map; cells -1 unknown, 0 free, 100 occupied."""

    MAX_WIRE_BYTES: ClassVar[int] = WIRE_BYTES_FRAME

    STREAM: ClassVar[str] = "planner/grid"
    seq: Seq
    resolution: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)]
    origin: tuple[Finite, Finite]
    cells: ndarray_field("int8", ndim=2)

    @model_validator(mode="after")
    def _size(self) -> OccupancyGrid:
        if max(self.cells.shape) > 16384:
            raise ValueError(f"grid {self.cells.shape} too large")
        return self


BehaviourState = Literal["IDLE", "PURSUE", "MAINTAIN", "ACTIVE_SEARCH", "FALLBACK", "ARRIVED", "TIMEOUT"]


class PlannerState(Message):
    """planner/state: behaviour state, why it was entered, and what the robot is heading for."""

    STREAM: ClassVar[str] = "planner/state"
    seq: Seq
    state: BehaviourState
    reason: str = Field(default="", max_length=300)
    frontier: tuple[Finite, Finite] | None = None
    goal: tuple[Finite, Finite] | None = None
    path: ndarray_field("float32", ndim=2, finite=True) | None = None
    frontiers_searched: int = Field(default=0, ge=0)
    # Every frontier the planner chose among this cycle (x, y of each, nearest first), so a viewer
    # can show what the choice of `frontier` was made from.
    frontiers: ndarray_field("float32", ndim=2, finite=True) = Field(
        default_factory=lambda: np.zeros((0, 2), np.float32))

    @model_validator(mode="after")
    def _frontiers(self) -> PlannerState:
        check_rows("frontiers", self.frontiers, 2, MAX_FRONTIERS)
        if self.path is not None:  # a viewer draws it point by point: (x, y) rows, bounded
            check_rows("path", self.path, 2, MAX_PATH_POINTS)
        return self


# --- service health -----------------------------------------------------------------------------


class Health(Message):
    """Reply of a service's health queryable: counters that `ezreal status` shows."""

    STREAM: ClassVar[str] = "health"
    role: str
    impl: str
    pid: int = 0
    uptime_s: NonNegFinite = 0.0
    msgs_in: int = 0
    msgs_out: int = 0
    drops: int = 0
    decode_errors: int = 0
    loop_period_ms: NonNegFinite = 0.0
    latency_ms: NonNegFinite = 0.0
    rates_hz: dict[str, NonNegFinite] = Field(default_factory=dict)
    extra: dict[str, Any] = Field(default_factory=dict)

    @field_validator("extra")
    @classmethod
    def _extra_is_json(cls, v: dict[str, Any]) -> dict[str, Any]:
        """`ezreal status` prints this as JSON: an array or bytes from the wire passed validation
        and then made the dump raise outside status' `except DecodeError` (found in review)."""
        return _json_like(v, "extra")


def _json_like(value: Any, path: str) -> Any:
    """`value` with numpy scalars made Python numbers and tuples lists, or ValueError naming the
    first part that has no JSON form."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, np.generic) and isinstance(value.item(), (bool, int, float)):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_json_like(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise ValueError(f"{path} has a key that is not a string")
        return {k: _json_like(v, f"{path}.{k}") for k, v in value.items()}
    raise ValueError(f"{path} is a {type(value).__name__}, which has no JSON form")


ALL_MODELS: tuple[type[BaseModel], ...] = (
    Image, DepthImage, Segmentation, CameraInfo, Odometry, Twist, BaseStatus, EmergencyStop, Goal, Clock, EpisodeEvent,
    Saliency, TargetObservation, Heading, OccupancyGrid, PlannerState, Health, ReidRequest, ReidReply,
)
