"""The `ros2_bridge` config section: domain, distribution, names, which routes run, teleop.

Defaults live in config/defaults/ros2_bridge.json5; this model validates them and any override
(`--set ros2_bridge.teleop.enabled=true`) before a session opens, so a typo or a namespace ROS would
refuse fails at start with the field named (extra="forbid": unknown keys are errors).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.ros2_bridge import names
from services.ros2_bridge.table import ROUTE_NAMES
from services.ros2_bridge.typestore import DISTROS
from shared.config import section


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TeleopParams(_Strict):
    """ROS 2 cmd_vel -> our cmd_vel (services/ros2_bridge/teleop.py): off unless enabled."""

    enabled: bool = False
    topic: str = "cmd_vel"
    type: Literal["twist", "twist_stamped"] = "twist"
    max_linear: Annotated[float, Field(gt=0.0, le=5.0)] = 1.0
    max_angular: Annotated[float, Field(gt=0.0, le=5.0)] = 1.5


class GoalParams(_Strict):
    """ROS 2 std_msgs/String -> goal (the prompt): off unless enabled."""

    enabled: bool = False
    topic: str = "goal"


class Ros2BridgeConfig(_Strict):
    domain: Annotated[int, Field(ge=0, le=232)] = 0
    distro: Literal["humble", "jazzy", "kilted"] = "jazzy"
    namespace: str = ""            # "" = /<robot>, made a ROS token (resolved_namespace)
    node_name: str = "ezreal_bridge"
    frame_prefix: str = ""
    image_stream: Literal["camera/rgb_jpeg", "camera/rgb"] = "camera/rgb_jpeg"
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 80
    routes: dict[str, bool] = Field(default_factory=lambda: dict.fromkeys(ROUTE_NAMES, True))
    teleop: TeleopParams = TeleopParams()
    goal: GoalParams = GoalParams()
    period_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05

    @field_validator("namespace")
    @classmethod
    def _namespace(cls, v: str) -> str:
        """One the user set is used as written or refused here (the error names the field): only
        the default, "", is derived from the robot's name (resolved_namespace)."""
        if not v.strip():
            return ""
        try:
            return names.namespace(v)
        except names.RosNameError as exc:
            raise ValueError(f"{exc}; leave it \"\" for one derived from the robot's name") from None

    @field_validator("node_name")
    @classmethod
    def _node(cls, v: str) -> str:
        return names.node_name(v)

    @field_validator("frame_prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        """tf2 refuses frame ids starting with '/' (a ROS 1 habit): with such a prefix every frame
        the bridge sends would be dropped by tf2 listeners and RViz, without an error here."""
        if v and not all(c.isalnum() or c in "_/" for c in v):
            raise ValueError(f"frame_prefix {v!r} must be letters, digits, '_' or '/'")
        if v.startswith("/"):
            raise ValueError(f"frame_prefix {v!r} must not start with '/': tf2 refuses frame ids that do "
                             f"(e.g. {v.lstrip('/') or 'scout/'!r})")
        return v

    @field_validator("routes")
    @classmethod
    def _routes(cls, v: dict[str, bool]) -> dict[str, bool]:
        unknown = sorted(set(v) - set(ROUTE_NAMES))
        if unknown:
            raise ValueError(f"unknown route(s) {', '.join(unknown)} (routes: {', '.join(ROUTE_NAMES)})")
        return {**dict.fromkeys(ROUTE_NAMES, True), **v}

    @model_validator(mode="after")
    def _topics(self) -> Ros2BridgeConfig:
        for t in (self.teleop.topic, self.goal.topic):
            names.resolve(t, "/")
        if self.distro not in DISTROS:
            raise ValueError(f"distro {self.distro!r}")
        return self

    def resolved_namespace(self, robot: str) -> str:
        """The namespace the bridge uses: the configured one, else /<robot> with the robot's name
        made a ROS token (names.ros_token: 'scout-2' -> /scout_2), since EZREAL accepts robot names
        ROS refuses and a default must never stop the bridge."""
        return self.namespace or names.namespace(names.ros_token(robot))


def ros2_bridge_config(cfg: dict[str, Any]) -> Ros2BridgeConfig:
    return section(cfg, "ros2_bridge", Ros2BridgeConfig)
