"""The `base_driver.scout` configuration: every tunable of the Scout-Mini driver and its emulator.

Defaults and their explanations live in config/defaults/base_driver.json5; this model validates
them (unknown keys are errors, so a typo never silently keeps a default) and cross-checks the
values that only make sense together, e.g. a speed limit the DBC cannot encode, or a watchdog
longer than the base's own 500 ms timeout (which would make the host watchdog pointless).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import can
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.base_driver.config import BASE_CMD_TIMEOUT_S, FailsafeConfig
from shared.config import ConfigError, section

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]

# The DBC's 0x111 ranges (scout_mini_v2.dbc); config limits may not exceed what the wire can carry.
DBC_MAX_LINEAR = 3.0
DBC_MAX_ANGULAR = 2.5235


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CanConfig(_Strict):
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = Field(default=500_000, gt=0)
    send_timeout_s: NonNeg = 0.005
    max_frames_per_tick: int = Field(default=400, ge=1)

    @field_validator("interface")
    @classmethod
    def _known_interface(cls, v: str) -> str:
        if v not in can.interfaces.VALID_INTERFACES:
            raise ValueError(f"unknown python-can interface {v!r}; one of {sorted(can.interfaces.VALID_INTERFACES)}")
        return v


class ControlConfig(_Strict):
    """The CAN side's timing. The cmd_vel watchdog is part of the fail-safe contract of every driver:
    base_driver.failsafe.cmd_timeout_s (services/base_driver/config.py), below the base's own 500 ms."""

    period_s: Annotated[float, Field(gt=0.0, le=0.1)] = 0.02
    handshake_retry_s: Pos = 0.1
    control_mode_dlc: Literal[1, 8] = 8
    link_timeout_s: Pos = 0.5
    shutdown_zero_frames: int = Field(default=5, ge=1, le=50)
    shutdown_frame_spacing_s: NonNeg = 0.02
    standby_on_shutdown: bool = False


class LimitsConfig(_Strict):
    max_linear_mps: Annotated[float, Field(gt=0.0, le=DBC_MAX_LINEAR)] = 1.0
    max_angular_rps: Annotated[float, Field(gt=0.0, le=DBC_MAX_ANGULAR)] = 1.0
    max_linear_accel: Pos = 1.0
    max_linear_decel: Pos = 2.0
    max_angular_accel: Pos = 2.0
    max_angular_decel: Pos = 4.0


class RecoveryConfig(_Strict):
    backoff_initial_s: Pos = 0.5
    backoff_max_s: Pos = 5.0
    backoff_reset_s: Pos = 10.0
    max_consecutive_send_errors: int = Field(default=3, ge=1)
    fault_hold_s: Pos = 2.0
    handshake_fault_after_s: Pos = 1.0

    @model_validator(mode="after")
    def _ordered(self) -> RecoveryConfig:
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError(f"backoff_max_s {self.backoff_max_s} < backoff_initial_s {self.backoff_initial_s}")
        return self


class OdometryConfig(_Strict):
    source: Literal["auto", "wheel", "motion_state"] = "auto"
    track_width_m: Pos = 0.49
    max_jump_m: Pos = 0.5
    gap_reset_s: Pos = 0.2
    wheel_stale_s: Pos = 0.5
    frame_id: str = "odom"


class PublishConfig(_Strict):
    odom_period_s: Pos = 0.02
    status_period_s: Pos = 0.2


class EmulatorConfig(_Strict):
    tick_period_s: Annotated[float, Field(gt=0.0, le=0.02)] = 0.01
    fast_period_s: Pos = 0.02
    system_state_period_s: Pos = 0.1
    cmd_timeout_s: Pos = BASE_CMD_TIMEOUT_S
    max_linear_accel: Pos = 1.5
    max_angular_accel: Pos = 3.0
    battery_voltage: NonNeg = 26.4
    track_width_m: Pos = 0.49
    restart_silence_s: NonNeg = 0.3
    start_in_rc: bool = False


class ScoutConfig(_Strict):
    can: CanConfig = CanConfig()
    control: ControlConfig = ControlConfig()
    limits: LimitsConfig = LimitsConfig()
    recovery: RecoveryConfig = RecoveryConfig()
    odometry: OdometryConfig = OdometryConfig()
    publish: PublishConfig = PublishConfig()
    emulator: EmulatorConfig = EmulatorConfig()


class BaseDriverSection(BaseModel):
    """The `base_driver` section. Only `scout` is validated here; other drivers (sim) own their keys."""

    model_config = ConfigDict(extra="allow")
    scout: ScoutConfig = ScoutConfig()


def load_scout_config(cfg: dict[str, Any]) -> ScoutConfig:
    """Validate base_driver.scout; a bad value raises ConfigError naming base_driver.scout.<field>."""
    return section(cfg, "base_driver", BaseDriverSection).scout


def check_failsafe(scout: ScoutConfig, failsafe: FailsafeConfig) -> None:
    """The values that only make sense together: a watchdog shorter than one CAN period cannot be kept."""
    if failsafe.cmd_timeout_s < scout.control.period_s:
        raise ConfigError(f"config field base_driver.failsafe.cmd_timeout_s: {failsafe.cmd_timeout_s} is shorter "
                          f"than base_driver.scout.control.period_s {scout.control.period_s}")
