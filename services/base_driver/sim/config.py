"""SimConfig: every tunable of the simulated driver, one pydantic model per concern.

Defaults and their documentation live in config/defaults/sim.json5 (`{ sim: {...} }`); the values
here mirror them so that a bare `SimConfig()` (tests, notebooks) behaves exactly like the shipped
configuration. Load the section with `load_sim_config(cfg)` or `shared.config.section(cfg, "sim",
SimConfig)`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from shared.config import section

# Bounded ranges, found in review: only min <= max was checked, so a range such as
# building_half_extent_m = [-3, 12] loaded and failed later in MuJoCo ("size must be positive")
# without the field's name. Each bound is now checked at load, naming the field and the index.
_Positive = Annotated[float, Field(gt=0.0)]
_NonNegative = Annotated[float, Field(ge=0.0)]
PositiveRange = tuple[_Positive, _Positive]        # sizes (m) and goal lengths (s)
NonNegativeRange = tuple[_NonNegative, _NonNegative]  # measurement bands (s)
# start -> target distance: more than 50 m, as sim.json5 states and test_sim_scenarios asserts (found
# in review: [5, 10] loaded; the documented lower bound was not checked).
StartDistanceRange = tuple[Annotated[float, Field(gt=50.0)], Annotated[float, Field(gt=50.0)]]
# An sRGB channel (found in review: 300 or -5 loaded and wrapped into another colour at render).
_Channel = Annotated[int, Field(ge=0, le=255)]
RGB = tuple[_Channel, _Channel, _Channel]
VFOV_MIN_DEG, VFOV_MAX_DEG = 5.0, 150.0


def vfov_from_hfov_deg(hfov_deg: float, width: int, height: int) -> float:
    """The vertical field of view of square pixels for a horizontal one and the image size."""
    t = math.tan(math.radians(hfov_deg) / 2.0) * height / width
    return math.degrees(2.0 * math.atan(t))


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
    building_half_extent_m: PositiveRange = (3.0, 12.0)
    building_height_m: PositiveRange = (4.0, 26.0)
    corridor_half_width_m: float = Field(12.0, ge=2.0)
    target_clearance_m: float = Field(14.0, ge=0.0)
    start_clearance_m: float = Field(6.0, ge=0.0)
    landmark_min_separation_m: float = Field(45.0, ge=0.0)
    start_distance_m: StartDistanceRange = (60.0, 80.0)
    start_yaw_jitter_deg: float = Field(0.0, ge=0.0, le=180.0)
    max_attempts: int = Field(40, ge=1)


class RobotConfig(_Strict):
    """Scout-Mini body and the limits the kinematic base enforces (see robot.py)."""

    length_m: float = Field(0.612, gt=0.0)
    width_m: float = Field(0.580, gt=0.0)
    height_m: float = Field(0.245, gt=0.0)
    wheel_track_m: float = Field(0.490, gt=0.0)
    wheel_radius_m: float = Field(0.0875, gt=0.0)
    # validate_default: the check against height_m must run when only height_m is given, too.
    ground_clearance_m: float = Field(0.05, ge=0.01, validate_default=True)
    max_linear_mps: float = Field(1.5, gt=0.0)
    max_angular_rps: float = Field(1.5, gt=0.0)
    max_linear_accel_mps2: float = Field(1.0, gt=0.0)
    max_angular_accel_rps2: float = Field(2.0, gt=0.0)
    physics_dt_s: float = Field(0.02, gt=0.0, le=0.1)

    @field_validator("ground_clearance_m")
    @classmethod
    def _clearance_below_top(cls, v: float, info: ValidationInfo) -> float:
        """Found in review: a clearance >= height_m gave the collision box no height, and that failed
        only when MuJoCo built the world, without the field's name."""
        height = info.data.get("height_m")
        if height is not None and v >= height:
            raise ValueError(f"ground clearance {v} m must be below the body height height_m={height} m")
        return v


class CameraConfig(_Strict):
    """Forward camera: image size, field of view, mounting on base_link, clip planes."""

    width: int = Field(640, ge=16, le=4096)
    height: int = Field(480, ge=16, le=4096)
    vfov_deg: float = Field(60.0, ge=VFOV_MIN_DEG, le=VFOV_MAX_DEG)
    # validate_default on hfov_deg / far_m: their checks against width/height / near_m must run
    # when only the other field is given, too.
    hfov_deg: float | None = Field(None, ge=5.0, le=170.0, validate_default=True)
    position_m: tuple[float, float, float] = (0.25, 0.0, 0.55)
    pitch_deg: float = Field(0.0, ge=-45.0, le=45.0)
    near_m: float = Field(0.1, gt=0.0)
    far_m: float = Field(300.0, gt=1.0, validate_default=True)
    sky_top_rgb: RGB = (110, 150, 215)
    sky_horizon_rgb: RGB = (190, 210, 235)
    render_quality_slices: int = Field(16, ge=6, le=64)
    render_quality_stacks: int = Field(8, ge=4, le=64)

    @field_validator("hfov_deg")
    @classmethod
    def _vfov_from_hfov_in_bounds(cls, v: float | None, info: ValidationInfo) -> float | None:
        """Found in review: hfov_deg within its own bounds can still give an effective vfov outside
        what the renderer takes (width 16, height 4096, hfov 90 -> vfov ~179.6 deg), refused only at
        Simulator(). The vfov that follows from hfov and the aspect must obey vfov_deg's bounds."""
        w, h = info.data.get("width"), info.data.get("height")
        if v is None or w is None or h is None:
            return v
        vfov = vfov_from_hfov_deg(v, w, h)
        if not VFOV_MIN_DEG <= vfov <= VFOV_MAX_DEG:
            raise ValueError(f"hfov {v} deg at {w}x{h} px gives a vertical fov of {vfov:.1f} deg, outside "
                             f"[{VFOV_MIN_DEG}, {VFOV_MAX_DEG}] (vfov_deg's bounds)")
        return v

    @field_validator("far_m")
    @classmethod
    def _far_beyond_near(cls, v: float, info: ValidationInfo) -> float:
        """Found in review: near_m >= far_m loaded and the depth image was garbage."""
        near = info.data.get("near_m")
        if near is not None and v <= near:
            raise ValueError(f"far clip {v} m must be beyond the near clip near_m={near} m")
        return v

    @property
    def effective_vfov_deg(self) -> float:
        """hfov, when given, wins: vfov follows from it and the aspect ratio (square pixels)."""
        if self.hfov_deg is None:
            return self.vfov_deg
        return vfov_from_hfov_deg(self.hfov_deg, self.width, self.height)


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
    short_range_s: NonNegativeRange = (2.0, 4.5)
    long_range_s: NonNegativeRange = (6.0, 10.0)
    mixed_short: int = Field(1, ge=0)
    mixed_long: int = Field(1, ge=0)
    short_goal_s: PositiveRange = (2.6, 3.8)
    long_goal_s: PositiveRange = (7.0, 9.0)
    min_clear_start_s: float = Field(5.0, ge=0.0)
    min_clear_between_s: float = Field(3.0, ge=0.0)
    gate_min_start_gap_m: float = Field(10.0, ge=0.0)
    gate_min_target_gap_m: float = Field(10.0, ge=0.0)
    passage_width_m: PositiveRange = (1.6, 2.4)   # > robot.width_m: checked by SimConfig
    passage_height_m: PositiveRange = (1.0, 1.6)  # > robot.height_m: checked by SimConfig
    passage_height_max_fraction: float = Field(0.25, gt=0.0, le=1.0)
    gantry_width_m: PositiveRange = (10.0, 16.0)
    gantry_fraction: float = Field(0.5, ge=0.0, le=1.0)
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
    # validate_default: the passage-vs-robot check must run when only sim.robot is given, too.
    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig, validate_default=True)
    node: NodeConfig = Field(default_factory=NodeConfig)

    @field_validator("scenario")
    @classmethod
    def _passage_fits_robot(cls, v: ScenarioConfig, info: ValidationInfo) -> ScenarioConfig:
        """Found in review: an arch passage narrower or lower than the robot loaded, and the approach
        the scenario promises to be drivable was blocked. The robot lives in another section, so
        the check is here (the error names sim.scenario and the field)."""
        robot = info.data.get("robot")
        if robot is None:  # robot itself was invalid: that error is reported
            return v
        for name, limit, what in (("passage_width_m", robot.width_m, "robot.width_m"),
                                  ("passage_height_m", robot.height_m, "robot.height_m")):
            low = getattr(v, name)[0]
            if low <= limit:
                raise ValueError(f"{name}: its minimum {low} m must exceed {what}={limit} m (the robot drives through)")
        return v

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
