"""The `planner` config section as a pydantic model: every tunable of grid, frontiers, FSM, path, speed.

The documented defaults live in config/defaults/planner.json5; this model validates them (and any
user override) at start-up, so a typo or an out-of-range value fails before the first frame with a
ConfigError naming the field. Unknown keys are rejected everywhere (extra="forbid").
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from shared.config import config_error, section


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GridParams(_Strict):
    """Method §9: the occupancy grid built from depth + odometry (log-odds ray casting)."""

    resolution_m: float = Field(0.2, gt=0.01, le=2.0)
    size_m: float = Field(500.0, ge=20.0, le=4000.0)
    max_ray_m: float = Field(20.0, gt=0.5, le=200.0)
    min_ray_m: float = Field(0.3, ge=0.0, le=10.0)
    pixel_stride: int = Field(4, ge=1, le=64)
    azimuth_step_deg: float = Field(0.5, gt=0.01, le=10.0)
    min_obstacle_height_m: float = Field(0.15, allow_inf_nan=False)
    max_obstacle_height_m: float = Field(0.9, allow_inf_nan=False)
    base_link_height_m: float = Field(0.0, allow_inf_nan=False)
    p_hit: float = Field(0.9, gt=0.5, lt=1.0)
    p_miss: float = Field(0.45, gt=0.0, lt=0.5)
    p_min: float = Field(0.1, gt=0.0, lt=0.5)
    p_max: float = Field(0.98, gt=0.5, lt=1.0)
    p_occ: float = Field(0.8, gt=0.5, lt=1.0)
    robot_radius_m: float = Field(0.35, ge=0.0, le=5.0)
    footprint_free_radius_m: float = Field(0.5, ge=0.0, le=5.0)
    window_m: float = Field(50.0, ge=5.0, le=400.0)

    @model_validator(mode="after")
    def _consistent(self) -> GridParams:
        if self.max_obstacle_height_m <= self.min_obstacle_height_m:
            raise ValueError("max_obstacle_height_m must exceed min_obstacle_height_m")
        if not self.p_min < self.p_occ < self.p_max:
            raise ValueError(f"need p_min < p_occ < p_max, got {self.p_min}, {self.p_occ}, {self.p_max}")
        if self.window_m > self.size_m:
            raise ValueError(f"window_m={self.window_m} larger than size_m={self.size_m}")
        if self.min_ray_m >= self.max_ray_m:  # no depth would be mapped at all
            raise ValueError(f"min_ray_m={self.min_ray_m} must be below max_ray_m={self.max_ray_m}")
        return self

    @property
    def l_hit(self) -> float:
        return _logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        return _logit(self.p_miss)

    @property
    def l_min(self) -> float:
        return _logit(self.p_min)

    @property
    def l_max(self) -> float:
        return _logit(self.p_max)

    @property
    def l_occ(self) -> float:
        return _logit(self.p_occ)


class FrontierParams(_Strict):
    """Method §9: free/unknown boundaries, clustered, one representative point each."""

    min_unknown_neighbors: int = Field(2, ge=1, le=8)
    min_cluster_cells: int = Field(3, ge=1, le=100000)
    split_angle_deg: float = Field(15.0, gt=0.0, le=360.0)
    min_distance_m: float = Field(3.0, ge=0.0)
    max_distance_m: float = Field(24.0, gt=0.0)
    require_reachable: bool = True

    @model_validator(mode="after")
    def _band(self) -> FrontierParams:
        if self.min_distance_m > self.max_distance_m:  # every frontier would be dropped
            raise ValueError(f"min_distance_m={self.min_distance_m} must not exceed "
                             f"max_distance_m={self.max_distance_m}")
        return self


class SelectionParams(_Strict):
    """Method §7/§9: direction-guided frontier scoring (lower cost wins)."""

    w_align: float = Field(1.0, ge=0.0)
    w_distance: float = Field(0.15, ge=0.0)
    w_visited: float = Field(1.0, ge=0.0)
    distance_norm_m: float = Field(20.0, gt=0.0)
    visited_radius_m: float = Field(3.0, ge=0.0)
    max_align_deg: float = Field(90.0, gt=0.0, le=180.0)
    pursue_cone_deg: float = Field(60.0, gt=0.0, le=180.0)
    stick_radius_m: float = Field(2.0, ge=0.0)
    virtual_goal_m: float = Field(5.0, gt=0.0, le=50.0)
    virtual_goal_min_m: float = Field(1.5, ge=0.0, le=50.0)
    maintain_virtual_goal_m: float = Field(8.0, gt=0.0, le=50.0)


class FsmParams(_Strict):
    """Method §7–8: the behaviour state machine, one state per method step."""

    success_radius_m: float = Field(5.0, gt=0.0)
    arrival_margin_m: float = Field(1.0, ge=0.0)
    arrival_confirm_frames: int = Field(2, ge=1, le=100)
    fills_view_max_depth_m: float = Field(4.5, gt=0.0)
    reid_on_arrival: bool = True
    arrival_min_approach_m: float = Field(15.0, ge=0.0)
    arrival_history_s: float = Field(30.0, gt=0.0)
    arrival_jump_m: float = Field(2.0, ge=0.0)
    arrival_jump_fraction: float = Field(0.25, ge=0.0)
    arrival_bearing_jump_deg: float = Field(90.0, ge=0.0, le=180.0)
    arrival_approach_test: Literal["odometer", "position"] = "position"
    arrival_reference_bearing_deg: float = Field(20.0, gt=0.0, le=180.0)
    arrival_bearing_test_unverified_only: bool = True
    arrival_bearing_test: Literal["reference", "rays"] = "rays"
    arrival_ray_noise_deg: float = Field(5.0, ge=0.0, lt=90.0)
    arrival_ray_min_range_m: float = Field(10.0, ge=0.0)
    arrival_ray_extent_m: float = Field(8.0, ge=0.0)
    arrival_handover_max_m: float = Field(5.5, ge=0.0)
    arrival_handover_reid: bool = False
    arrival_handover_window_s: float = Field(10.0, gt=0.0)
    arrival_range_sigma_k: float = Field(2.0, ge=0.0)
    arrival_range_margin_m: float = Field(10.0, ge=0.0)
    rejected_suppress_s: float = Field(60.0, ge=0.0)
    rejected_radius_m: float = Field(2.0, ge=0.0)
    rejected_depth_tolerance_m: float = Field(3.0, ge=0.0)
    max_time_s: float = Field(300.0, gt=0.0)
    partial_is_visible: bool = True
    occluded_grace_s: float = Field(0.3, ge=0.0)
    bearing_smoothing_s: float = Field(0.5, ge=0.0)
    fov_margin_deg: float = Field(5.0, ge=0.0, le=90.0)
    out_of_view_max_s: float = Field(10.0, ge=0.0)
    frontier_reach_m: float = Field(1.5, gt=0.0)
    frontier_timeout_s: float = Field(30.0, gt=0.0)
    scan_half_angle_deg: float = Field(30.0, ge=0.0, le=180.0)
    scan_yaw_tolerance_deg: float = Field(5.0, gt=0.0, le=45.0)
    scan_dwell_s: float = Field(0.5, ge=0.0)
    scan_timeout_s: float = Field(15.0, gt=0.0)
    fallback_after_frontiers: int = Field(3, ge=1, le=1000)
    keyframe_reach_m: float = Field(1.5, gt=0.0)
    fallback_goto_timeout_s: float = Field(40.0, gt=0.0)
    spin_timeout_s: float = Field(20.0, gt=0.0)
    reid_in_maintain: bool = False
    accept_without_reid: bool = True
    visibility_detection: bool = True
    active_search: bool = True

    @model_validator(mode="after")
    def _arrival_band(self) -> FsmParams:
        if self.arrival_margin_m >= self.success_radius_m:  # no depth could ever end an approach
            raise ValueError(f"arrival_margin_m={self.arrival_margin_m} must be below "
                             f"success_radius_m={self.success_radius_m}")
        return self


class TargetDepthParams(_Strict):
    """The arrival depth from the target's own pixels in the planner's depth frame (target_depth.py)."""

    top_boxes: int = Field(3, ge=1, le=256)
    min_score_fraction: float = Field(0.7, ge=0.0, le=1.0)
    min_valid_pixels: int = Field(8, ge=1)
    min_valid_fraction: float = Field(0.25, ge=0.0, le=1.0)
    min_mode_fraction: float = Field(0.2, gt=0.0, le=0.5)
    far_near_ratio: float = Field(2.0, gt=1.0)
    max_depth_m: float = Field(60.0, gt=0.0)


class PathParams(_Strict):
    """Method §9: A* on the inflated grid, 8-connected, with a cost for obstacle proximity."""

    downsample: int = Field(1, ge=1, le=8)
    proximity_margin_m: float = Field(1.0, ge=0.0)
    proximity_weight: float = Field(3.0, ge=0.0)
    unknown_cost: float = Field(0.5, ge=0.0)
    heuristic_weight: float = Field(1.3, ge=1.0, le=5.0)
    max_expansions: int = Field(12000, ge=100)
    replan_period_s: float = Field(0.0, ge=0.0)
    escape_cost: float = Field(20.0, ge=1.0)
    escape_radius_m: float = Field(1.0, gt=0.0)
    goal_search_radius_m: float = Field(3.0, ge=0.0)


class FollowerParams(_Strict):
    """Pure pursuit -> (v, w), within speed and acceleration limits; stuck detection and recovery."""

    max_linear: float = Field(1.0, gt=0.0, le=5.0)
    max_angular: float = Field(1.0, gt=0.0, le=5.0)
    max_linear_accel: float = Field(1.0, gt=0.0)
    max_angular_accel: float = Field(2.0, gt=0.0)
    lookahead_m: float = Field(1.5, gt=0.0)
    goal_tolerance_m: float = Field(0.5, gt=0.0)
    slowdown_radius_m: float = Field(1.5, ge=0.0)
    min_slowdown_fraction: float = Field(0.25, ge=0.0, le=1.0)
    turn_in_place_deg: float = Field(50.0, gt=0.0, le=180.0)
    turn_exit_deg: float = Field(20.0, gt=0.0, le=180.0)
    angular_gain: float = Field(1.5, gt=0.0)
    min_turn_speed: float = Field(0.2, ge=0.0)
    stuck_window_s: float = Field(4.0, gt=0.0)
    stuck_min_progress_m: float = Field(0.3, ge=0.0)
    stuck_min_command: float = Field(0.15, ge=0.0)
    recovery_backup_s: float = Field(1.5, ge=0.0)
    recovery_backup_speed: float = Field(0.3, ge=0.0)
    recovery_rotate_s: float = Field(2.0, ge=0.0)
    recovery_rotate_speed: float = Field(0.7, ge=0.0)
    spin_speed: float = Field(0.6, gt=0.0)

    @model_validator(mode="after")
    def _hysteresis(self) -> FollowerParams:
        if self.turn_exit_deg > self.turn_in_place_deg:
            raise ValueError("turn_exit_deg must not exceed turn_in_place_deg")
        return self


class NodeParams(_Strict):
    """The Zenoh node: rates, lockstep and freshness."""

    control_rate_hz: float = Field(10.0, gt=0.0, le=200.0)
    # Wall clock: a new heading starts a cycle at once (the tick restarts from it) instead of
    # waiting up to a control period; lockstep answers every frame anyway.
    cycle_on_heading: bool = True
    grid_rate_hz: float = Field(1.0, gt=0.0, le=50.0)
    state_rate_hz: float = Field(2.0, gt=0.0, le=50.0)
    grid_publish_window_m: float = Field(60.0, ge=2.0, le=400.0)
    odom_timeout_s: float = Field(0.5, gt=0.0)
    camera_lost_stop_s: float = Field(0.25, gt=0.0)
    # Wall clock: no depth frame yet is a zero command too; false only for an RGB-only camera.
    require_depth: bool = True
    lockstep_input_timeout_s: float = Field(10.0, gt=0.0)
    seq_buffer: int = Field(8, ge=1, le=256)
    reid_timeout_s: float = Field(0.3, gt=0.0)
    lockstep_reid_timeout_s: float = Field(5.0, gt=0.0)
    publish_path_points: int = Field(200, ge=2, le=10000)
    publish_frontiers: int = Field(200, ge=0, le=1024)
    target_timeout_s: float = Field(1.0, gt=0.0)
    target_max_seq_lag: int = Field(5, ge=0)
    heading_timeout_s: float = Field(2.0, gt=0.0)
    perception_lost_stop_s: float = Field(5.0, gt=0.0)


class OutageParams(_Strict):
    """Perception outage: crawl on the stored heading, then hold still (outage.py)."""

    crawl_after_frames: int = Field(5, ge=1, le=1000)
    crawl_speed_mps: float = Field(0.3, ge=0.0, le=5.0)
    hold_after_s: float = Field(2.0, gt=0.0)


class PlannerConfig(_Strict):
    grid: GridParams = GridParams()
    frontier: FrontierParams = FrontierParams()
    selection: SelectionParams = SelectionParams()
    fsm: FsmParams = FsmParams()
    target_depth: TargetDepthParams = TargetDepthParams()
    path: PathParams = PathParams()
    follower: FollowerParams = FollowerParams()
    node: NodeParams = NodeParams()
    outage: OutageParams = OutageParams()

    def with_fsm(self, **changes: Any) -> PlannerConfig:
        """A copy with FSM fields changed (CLI ablation switches), validated again."""
        try:
            fsm = FsmParams.model_validate({**self.fsm.model_dump(), **changes})
        except ValidationError as exc:
            raise config_error("planner.fsm", exc) from None
        return self.model_copy(update={"fsm": fsm})


def load(cfg: dict[str, Any]) -> PlannerConfig:
    return section(cfg, "planner", PlannerConfig)
