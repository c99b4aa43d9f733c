"""The `base_driver.failsafe` configuration: the fail-safe contract every base driver keeps.

One section for the simulated and the Scout driver alike (defaults and their reasons in
config/defaults/base_driver.json5, docs/base_driver.md "Fail-safe contract"), so "how soon does the
robot stop when its commander dies" has one answer, not one per driver. The Scout section
(scout/config.py) and the sim section validate the rest of their keys themselves.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from shared import keys
from shared.config import section

# The Scout-Mini's own communication timeout (vendor docs): a host watchdog at or above it adds nothing.
BASE_CMD_TIMEOUT_S = 0.5

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class FailsafeConfig(BaseModel):
    """When a base driver refuses to move, and how hard the base brakes when it does."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cmd_timeout_s: Annotated[float, Field(gt=0.0, lt=BASE_CMD_TIMEOUT_S, allow_inf_nan=False)] = 0.25
    commander_role: str = "planner"
    stop_on_bus_loss: bool = True
    stop_decel_mps2: Pos = 2.5
    stop_angular_decel_rps2: Pos = 5.0
    brake_check_lag_s: NonNeg = 0.1
    brake_check_tolerance_mps: NonNeg = 0.1

    @field_validator("commander_role")
    @classmethod
    def _role_is_a_key_chunk(cls, v: str) -> str:
        if v:
            keys.alive_pattern("robot", v)  # raises ValueError on wildcards, '/', spaces ...
        return v

    @property
    def stop_decel(self) -> tuple[float, float]:
        """(linear m/s^2, angular rad/s^2) of a fail-safe stop."""
        return (self.stop_decel_mps2, self.stop_angular_decel_rps2)


class _BaseDriverSection(BaseModel):
    """The `base_driver` section as this module sees it: `failsafe` validated, the rest left to its owners."""

    model_config = ConfigDict(extra="allow")
    failsafe: FailsafeConfig = FailsafeConfig()


def load_failsafe_config(cfg: dict[str, Any]) -> FailsafeConfig:
    """Validate base_driver.failsafe; a bad value raises ConfigError naming base_driver.failsafe.<field>."""
    return section(cfg, "base_driver", _BaseDriverSection).failsafe
