"""SimConfig: every tunable of the simulated driver, one pydantic model per concern.

Defaults and their documentation live in config/defaults/sim.json5 (`{ sim: {...} }`); the values
here mirror them so that a bare `SimConfig()` (tests, notebooks) behaves exactly like the shipped
configuration. Load the section with `load_sim_config(cfg)` or `shared.config.section(cfg, "sim",
SimConfig)`.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.config import section

Range = tuple[float, float]


class _Strict(BaseModel):
    # Infinity parses from JSON5 and passes gt/ge bounds: an infinite speed limit, acceleration or
    # stall guard would switch the limit off, so it is refused with the field named.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class WorldConfig(_Strict):
    """Procedural world layout (see worlds.py)."""

    size_x_m: float = Field(200.0, ge=50.0)
    size_y_m: float = Field(170.0, ge=50.0)
    ground_margin_m: float = Field(150.0, ge=0.0)
    ground_grid_m: float = Field(20.0, gt=0.0)
    edge_margin_m: float = Field(8.0, ge=0.0)
    n_buildings: int = Field(36, ge=0)
    n_billboards: int = Field(14, ge=0)
    n_trees: int = Field(40, ge=0)
    n_shrubs: int = Field(30, ge=0)
    n_distractors: int = Field(16, ge=0)
    other_targets: bool = True
    building_half_extent_m: Range = (3.0, 12.0)
    building_height_m: Range = (4.0, 26.0)
    corridor_half_width_m: float = Field(12.0, ge=2.0)
    target_clearance_m: float = Field(14.0, ge=0.0)
    start_clearance_m: float = Field(6.0, ge=0.0)
    landmark_min_separation_m: float = Field(45.0, ge=0.0)
    start_distance_m: Range = (60.0, 80.0)
    start_yaw_jitter_deg: float = Field(0.0, ge=0.0, le=180.0)
    max_attempts: int = Field(40, ge=1)


class RobotConfig(_Strict):
    """Scout-Mini body and the limits the kinematic base enforces (see robot.py)."""

    length_m: float = Field(0.612, gt=0.0)
    width_m: float = Field(0.580, gt=0.0)
    height_m: float = Field(0.245, gt=0.0)
    wheel_track_m: float = Field(0.490, gt=0.0)
    wheel_radius_m: float = Field(0.0875, gt=0.0)
    ground_clearance_m: float = Field(0.05, ge=0.01)
    max_linear_mps: float = Field(1.5, gt=0.0)
    max_angular_rps: float = Field(1.5, gt=0.0)
    max_linear_accel_mps2: float = Field(1.0, gt=0.0)
    max_angular_accel_rps2: float = Field(2.0, gt=0.0)
    physics_dt_s: float = Field(0.02, gt=0.0, le=0.1)


class CameraConfig(_Strict):
    """Forward camera: image size, field of view, mounting on base_link, clip planes."""

    width: int = Field(640, ge=16, le=4096)
    height: int = Field(480, ge=16, le=4096)
    vfov_deg: float = Field(60.0, ge=5.0, le=150.0)
    hfov_deg: float | None = Field(None, ge=5.0, le=170.0)
    position_m: tuple[float, float, float] = (0.25, 0.0, 0.55)
    pitch_deg: float = Field(0.0, ge=-45.0, le=45.0)
    near_m: float = Field(0.1, gt=0.0)
    far_m: float = Field(300.0, gt=1.0)
    sky_top_rgb: tuple[int, int, int] = (110, 150, 215)
    sky_horizon_rgb: tuple[int, int, int] = (190, 210, 235)
    render_quality_slices: int = Field(16, ge=6, le=64)
    render_quality_stacks: int = Field(8, ge=4, le=64)

    @property
    def effective_vfov_deg(self) -> float:
        """hfov, when given, wins: vfov follows from it and the aspect ratio (square pixels)."""
        if self.hfov_deg is None:
            return self.vfov_deg
        t = math.tan(math.radians(self.hfov_deg) / 2.0) * self.height / self.width
        return math.degrees(2.0 * math.atan(t))


class ScenarioConfig(_Strict):
    """Occlusion scenarios and how their intervals are measured (see scenarios.py)."""

    cruise_speed_mps: float = Field(1.0, gt=0.0)
    measure_step_s: float = Field(0.1, gt=0.0)
    stop_short_m: float = Field(4.0, ge=0.0)
    occluded_below_fraction: float = Field(0.25, gt=0.0, lt=1.0)
    min_interval_s: float = Field(0.5, ge=0.0)
    merge_gap_s: float = Field(0.5, ge=0.0)
    samples_lateral: int = Field(9, ge=1, le=64)
    samples_vertical: int = Field(15, ge=1, le=64)
    sample_min_height_fraction: float = Field(0.02, ge=0.0, lt=1.0)
    short_range_s: Range = (2.0, 4.5)
    long_range_s: Range = (6.0, 10.0)
    mixed_short: int = Field(1, ge=0)
    mixed_long: int = Field(1, ge=0)
    short_goal_s: Range = (2.6, 3.8)
    long_goal_s: Range = (7.0, 9.0)
    min_clear_start_s: float = Field(5.0, ge=0.0)
    min_clear_between_s: float = Field(3.0, ge=0.0)
    gate_min_start_gap_m: float = Field(10.0, ge=0.0)
    gate_min_target_gap_m: float = Field(10.0, ge=0.0)
    passage_width_m: Range = (1.6, 2.4)
    passage_height_m: Range = (1.0, 1.6)
    passage_height_max_fraction: float = Field(0.25, gt=0.0, le=1.0)
    gantry_width_m: Range = (10.0, 16.0)
    gantry_fraction: float = Field(0.5, ge=0.0, le=1.0)
    top_fraction: Range = (0.12, 0.5)
    search_positions: int = Field(6, ge=3)
    search_refinements: int = Field(5, ge=0)
    search_step_s: float = Field(0.2, gt=0.0)
    max_shapes: int = Field(12, ge=1)


class NodeConfig(_Strict):
    """Zenoh node timing (see node.py)."""

    camera_hz: float = Field(10.0, gt=0.0, le=100.0)
    max_catchup_s: float = Field(0.5, gt=0.0)
    lockstep_timeout_s: float = Field(20.0, gt=0.0)
    lockstep_republish_s: float = Field(1.0, gt=0.0)
    info_period_s: float = Field(1.0, gt=0.0)
    status_period_s: float = Field(1.0, gt=0.0)
    goal_period_s: float = Field(1.0, gt=0.0)
    loop_period_s: float = Field(0.005, gt=0.0, le=0.1)
    max_sim_time_s: float = Field(0.0, ge=0.0)
    exit_on_end: bool = True
    truth_pixels: bool = True
    jpeg_quality: int = Field(80, ge=1, le=100)
    battery_voltage: float = Field(26.4, ge=0.0)


class SimConfig(_Strict):
    """The `sim` config section."""

    world: WorldConfig = Field(default_factory=WorldConfig)
    robot: RobotConfig = Field(default_factory=RobotConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig)
    node: NodeConfig = Field(default_factory=NodeConfig)

    @model_validator(mode="after")
    def _ranges_ordered(self) -> SimConfig:
        for group in (self.world, self.scenario):
            for name, value in group:
                if isinstance(value, tuple) and len(value) == 2 and value[0] > value[1]:
                    raise ValueError(f"{name}: range {value} has min > max")
        return self


def load_sim_config(cfg: dict[str, Any] | None = None) -> SimConfig:
    """The `sim` section of a loaded config dict (shared.config.load_config), or the defaults."""
    if cfg is None:
        from shared.config import load_config

        cfg = load_config()
    return section(cfg, "sim", SimConfig)
