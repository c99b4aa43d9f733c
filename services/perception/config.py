"""The `perception` config section as a pydantic model: every tunable of the service, validated once.

The defaults and the comments that explain each value live in config/defaults/perception.json5; this
model is what rejects a typo or an out-of-range value at start-up (shared.config.section), never
mid-episode.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.config import ConfigError, section


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FusionConfig(_Strict):
    """Method §2: hierarchical target-saliency fusion and its ablation switches."""

    bases: list[float] = Field(default_factory=lambda: [1.5, 1.5], min_length=1)
    top_k: list[int] = Field(default_factory=lambda: [2, 1], min_length=1)
    amplification: bool = True
    hierarchical: bool = True

    @field_validator("bases")
    @classmethod
    def _bases_positive(cls, v: list[float]) -> list[float]:
        if any(b <= 0 for b in v):
            raise ValueError("every amplification base must be > 0")
        return v

    @field_validator("top_k")
    @classmethod
    def _topk_range(cls, v: list[int]) -> list[int]:
        if any(k < 1 or k > 4 for k in v):
            raise ValueError("top_k per transition must be 1..4 (a 2x2 child set has 4 children)")
        return v


class LevelThreshold(_Strict):
    """Method §4 thresholds of one level: the level passes iff r > r and sigma > sigma."""

    r: float
    sigma: float = Field(ge=0.0)


class VisibilityConfig(_Strict):
    eps: float = Field(default=1e-6, gt=0.0)
    stats_on: Literal["fused", "raw"] = "fused"
    thresholds: dict[str, list[LevelThreshold]] = Field(default_factory=dict)
    partial_min_levels: int = Field(default=1, ge=1)
    fills_view_overrides: bool = True
    calibration_report: str = ""


class DirectionConfig(_Strict):
    refined: bool = True
    default_vfov_deg: float = Field(default=60.0, ge=1.0, lt=179.0)


class CompactConfig(_Strict):
    weights: str = "services/perception/weights/compact.pt"
    score_mode: Literal["softmax", "cosine", "shifted"] = "softmax"


class HFConfig(_Strict):
    score_mode: Literal["softmax", "cosine", "shifted"] = "cosine"
    background_captions: list[str] = Field(default_factory=list)
    batch_size: int = Field(default=0, ge=0)
    local_files_only: bool = True
    # encoders/device.py: "cpu", "cuda", "cuda:N" or "auto"; autocast precision of the forward.
    device: str = Field(default="cpu", min_length=3, max_length=16)
    precision: Literal["float32", "bfloat16", "float16"] = "float32"


class DenseConfig(_Strict):
    """`impl: dense` (hf encoders only): one whole-frame pass, tiles pooled from patch tokens."""

    # Patch grid = the frame's size x scale in patches (1: native; 2: 4x the tokens, finer pooling).
    scale: float = Field(default=1.0, gt=0.0, le=4.0)
    # "value": MaskCLIP's last block (each patch's own value path); "tokens": the stock last block.
    last_block: Literal["value", "tokens"] = "value"


class FillsViewConfig(_Strict):
    score: dict[str, float] = Field(default_factory=dict)
    fraction: float = Field(default=0.4, gt=0.0, le=1.0)


class DepthConfig(_Strict):
    max_m: float = Field(default=30.0, gt=0.0)
    percentile: float = Field(default=50.0, ge=0.0, le=100.0)
    min_valid_fraction: float = Field(default=0.2, ge=0.0, le=1.0)


class DescriptorConfig(_Strict):
    # "target": the mean embedding of the `tiles` best fine tiles under the anchor (the target's own
    # region); "coarse": the whole coarse anchor tile (1/6 of the image, mostly background far away).
    source: Literal["target", "coarse"] = "target"
    tiles: int = Field(default=2, ge=1, le=64)


class NodeConfig(_Strict):
    seq_buffer: int = Field(default=32, ge=1, le=1024)
    aux_wait_ms: float = Field(default=200.0, ge=0.0)
    lockstep_aux_wait_ms: float = Field(default=5000.0, ge=0.0)
    # Live: the odometry sample stamped nearest a frame is its pose if within this many seconds, else
    # the newest is taken and counted (odom_fallback). Past 1 s the "match" is a pose from another
    # moment (57 deg at 1 rad/s): refused as a typo, as is 0 (nothing would ever match).
    odom_match_tolerance_s: float = Field(default=0.1, gt=0.0, le=1.0, allow_inf_nan=False)
    publish_saliency: bool = True
    # Where frames come from: raw on the robot, the base driver's JPEG copy across a network.
    rgb_stream: Literal["camera/rgb", "camera/rgb_jpeg"] = "camera/rgb"
    # Subscribe camera/depth (only for depth_at_anchor); off remotely, where a frame is 1.2 MB.
    use_depth: bool = True


class PerceptionConfig(_Strict):
    levels: list[tuple[int, int]] = Field(default_factory=lambda: [(8, 12), (4, 6), (2, 3)], min_length=1)
    encoder: str = "compact"
    impl: Literal["pyramid", "whole-image", "dense"] = "pyramid"
    torch_threads: int = Field(default=1, ge=1, le=64)
    min_tile_px: int = Field(default=4, ge=1)
    background_exclude_cos: float = Field(default=0.8, ge=-1.0, le=1.0)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    visibility: VisibilityConfig = Field(default_factory=VisibilityConfig)
    direction: DirectionConfig = Field(default_factory=DirectionConfig)
    compact: CompactConfig = Field(default_factory=CompactConfig)
    hf: HFConfig = Field(default_factory=HFConfig)
    dense: DenseConfig = Field(default_factory=DenseConfig)
    fills_view: FillsViewConfig = Field(default_factory=FillsViewConfig)
    depth: DepthConfig = Field(default_factory=DepthConfig)
    descriptor: DescriptorConfig = Field(default_factory=DescriptorConfig)
    node: NodeConfig = Field(default_factory=NodeConfig)

    @model_validator(mode="after")
    def _transitions(self) -> PerceptionConfig:
        n = len(self.levels) - 1
        if n > 0 and (len(self.fusion.bases) < n or len(self.fusion.top_k) < n):
            raise ValueError(f"{len(self.levels)} levels need {n} fusion bases and top_k values")
        return self


def encoder_kind(name: str) -> str:
    """`hf:openai/clip...` -> `hf`; the key thresholds and fill scores are stored under."""
    return name.split(":", 1)[0]


def load(cfg: dict[str, Any]) -> PerceptionConfig:
    """Validate the `perception` section; the pyramid's dyadic rule is checked by the pyramid itself."""
    pc = section(cfg, "perception", PerceptionConfig)
    from services.perception.pyramid import PyramidError, PyramidSpec

    try:
        PyramidSpec(tuple(tuple(lv) for lv in pc.levels))
    except PyramidError as exc:
        raise ConfigError(f"config field perception.levels: {exc}") from None
    return pc
