"""The `memory` config section as a pydantic model: every tunable of keyframes, fusion, re-ID, tracks,
the target estimate, store.

The documented defaults live in config/defaults/memory.json5; this model validates them (and any user
override) at start-up, so a typo or an out-of-range value fails before the first frame, naming the
field. Unknown keys are rejected everywhere (extra="forbid").
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.config import section


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class KeyframeParams(_Strict):
    """Method §5: when an observation becomes a keyframe, and how many are kept."""

    window_size: int = Field(20, ge=1, le=1000)
    min_anchor_score: float = Field(0.0, allow_inf_nan=False)
    anchor_level: int | None = Field(None, ge=0, le=8)
    min_interval_s: float = Field(0.5, ge=0.0, allow_inf_nan=False)
    min_distance_m: float = Field(1.0, ge=0.0, allow_inf_nan=False)
    min_angle_deg: float = Field(3.0, ge=0.0, le=180.0)
    refresh_interval_s: float = Field(2.0, ge=0.0, allow_inf_nan=False)
    time_reset_tolerance_s: float = Field(1.0, ge=0.0, allow_inf_nan=False)
    # A "partial" observation seeds a memory that holds nothing (keyframes.py, "Partial seed").
    partial_seed: bool = True

    @property
    def min_angle_rad(self) -> float:
        return math.radians(self.min_angle_deg)

    @model_validator(mode="after")
    def _refresh_after_interval(self) -> KeyframeParams:
        if self.refresh_interval_s < self.min_interval_s:
            raise ValueError(f"refresh_interval_s={self.refresh_interval_s} < min_interval_s={self.min_interval_s}")
        return self


class TargetPointParams(_Strict):
    """Optional extension to §6: steer toward a triangulated target point instead of the mean ray."""

    enabled: bool = False
    min_baseline_m: float = Field(3.0, gt=0.0, allow_inf_nan=False)
    min_conditioning: float = Field(0.02, gt=0.0, le=0.5)
    max_range_m: float = Field(500.0, gt=0.0, allow_inf_nan=False)
    max_residual_deg: float = Field(2.0, gt=0.0, le=90.0)


# log2 of the least fusion weight a configuration may give a keyframe within max_age_s (FusionParams).
MIN_WEIGHT_LOG2 = -1000.0


class FusionParams(_Strict):
    """Method §6: weights, decay and confidence of the fused heading."""

    half_life_s: float = Field(5.0, gt=0.0, allow_inf_nan=False)
    r_exponent: float = Field(1.0, ge=0.0, le=10.0)
    sigma_exponent: float = Field(1.0, ge=0.0, le=10.0)
    saliency_floor: float = Field(1e-6, gt=0.0, le=1.0)
    max_age_s: float = Field(120.0, gt=0.0, allow_inf_nan=False)
    confidence_half_life_s: float = Field(10.0, gt=0.0, allow_inf_nan=False)
    min_resultant: float = Field(1e-6, gt=0.0, lt=1.0)
    live_smoothing: float = Field(0.0, ge=0.0, lt=1.0)
    live_confidence: float = Field(1.0, ge=0.0, le=1.0)
    partial_policy: Literal["fused", "live"] = "fused"
    partial_live_confidence: float = Field(0.5, ge=0.0, le=1.0)
    target_point: TargetPointParams = TargetPointParams()

    @model_validator(mode="after")
    def _weights_stay_normal(self) -> FusionParams:
        """The least weight a keyframe within max_age_s can get, saliency_floor * 2^(-max_age_s /
        half_life_s), must be a normal float. Why: with max_age_s far above half_life_s every weight
        of a window still within max_age_s underflowed to 0 and the heading vanished (source "none",
        found in review). The formula stays as it is (simulated episodes are bit-for-bit the same);
        such a configuration is refused instead. Bound: log2 of that weight >= MIN_WEIGHT_LOG2 = -1000,
        22 binary orders above the smallest normal double (2^-1022), so the weights' sum and its
        normalisation stay exact too; the defaults give -24 - 19.9 (saliency_floor 1e-6)."""
        ratio = self.max_age_s / self.half_life_s
        if math.log2(self.saliency_floor) - ratio < MIN_WEIGHT_LOG2:
            raise ValueError(
                f"max_age_s / half_life_s = {self.max_age_s} / {self.half_life_s} = {ratio:.6g} with saliency_floor="
                f"{self.saliency_floor}: the oldest keyframe's weight saliency_floor * 2^-(max_age_s / half_life_s) "
                f"underflows; need max_age_s / half_life_s <= {-MIN_WEIGHT_LOG2:.0f} + log2(saliency_floor) "
                f"= {math.log2(self.saliency_floor) - MIN_WEIGHT_LOG2:.6g}")
        return self


class ReidParams(_Strict):
    """Method §7: a candidate is the target iff prompt score AND descriptor consistency pass."""

    min_prompt_score: float = Field(0.0, allow_inf_nan=False)
    prompt_score_ratio: float = Field(0.5, ge=0.0, le=10.0)
    min_consistency: float = Field(0.8, ge=-1.0, le=1.0)
    # Per encoder kind ("compact", "oracle", "hf": the name before ':'), from `ezreal perception
    # calibrate-reid`; an encoder not listed uses min_consistency.
    min_consistency_by_encoder: dict[str, Annotated[float, Field(ge=-1.0, le=1.0)]] = Field(
        default_factory=lambda: {"compact": 0.819})
    consistency: Literal["max", "weighted_mean"] = "max"

    def threshold(self, encoder: str) -> float:
        """min_consistency for descriptors of this encoder (e.g. "compact" or "hf:openai/clip...")."""
        return self.min_consistency_by_encoder.get(encoder.split(":", 1)[0], self.min_consistency)


class TrackParams(_Strict):
    """Tracks (runs of visible observations) and their provisional keyframes (services/memory/tracks.py).

    A track ends where two visible observations are gap_s or more apart, or where the world bearing
    jumps by more than bearing_jump_deg between them (an anchor sliding off the target onto an
    occluder without a visibility gap). Keyframes of a track that starts after memory already holds
    committed ones are provisional until re-ID accepts them."""

    gap_s: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    bearing_jump_deg: float = Field(15.0, gt=0.0, le=180.0)
    self_verify: bool = True
    # Self-verification commits a sighting with nobody's second opinion, and a false commit
    # contaminates the reference every later decision rests on: a stricter consistency threshold
    # than the planner's settle queries (per encoder kind; one not listed uses reid's own).
    self_verify_min_consistency: dict[str, Annotated[float, Field(ge=-1.0, le=1.0)]] = Field(
        default_factory=lambda: {"compact": 0.8527})
    drop_unverified_on_new_track: bool = True
    settle_tolerance_s: float = Field(1e-3, ge=0.0, le=1.0)

    @property
    def bearing_jump_rad(self) -> float:
        return math.radians(self.bearing_jump_deg)


class TargetEstimateParams(_Strict):
    """The triangulated target point and its range uncertainty published with every heading
    (services/memory/triangulate.py, estimate()); the same well-posedness checks as target_point."""

    enabled: bool = True
    bearing_sigma_deg: float = Field(3.0, gt=0.0, le=45.0)
    min_baseline_m: float = Field(3.0, gt=0.0, allow_inf_nan=False)
    min_conditioning: float = Field(1e-3, gt=0.0, le=0.5)
    max_range_m: float = Field(500.0, gt=0.0, allow_inf_nan=False)
    max_residual_deg: float = Field(5.0, gt=0.0, le=90.0)
    # 1-sigma of where on the target a ray aims, beside the point the rays cross at (m):
    # triangulate.py's s_a^2 A^-1 term. 0 = a point target, bearing noise only.
    aim_sigma_m: float = Field(3.0, ge=0.0, le=100.0)

    @property
    def bearing_sigma_rad(self) -> float:
        return math.radians(self.bearing_sigma_deg)


class StoreParams(_Strict):
    """Where and how the window survives a restart (requirement 5)."""

    state_dir: str = Field("~/.local/state/ezreal/memory", min_length=1)
    fsync: bool = True


class NodeParams(_Strict):
    """The thin node's queueing: every perception/target message is answered, in order."""

    inbox_depth: int = Field(256, ge=2, le=100_000)
    period_s: float = Field(0.05, gt=0.0, le=10.0)


class MemoryConfig(_Strict):
    keyframes: KeyframeParams = KeyframeParams()
    fusion: FusionParams = FusionParams()
    reid: ReidParams = ReidParams()
    tracks: TrackParams = TrackParams()
    target_estimate: TargetEstimateParams = TargetEstimateParams()
    store: StoreParams = StoreParams()
    node: NodeParams = NodeParams()


def memory_config(cfg: dict[str, Any]) -> MemoryConfig:
    """The validated `memory` section of a loaded config (ConfigError naming the field otherwise)."""
    return section(cfg, "memory", MemoryConfig)
