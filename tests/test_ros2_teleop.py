"""The teleop gate (services/ros2_bridge/teleop.py): ROS 2 drives only when enabled, never while a
planner token exists, clamped, and every refusal counted by reason."""

from __future__ import annotations

from services.ros2_bridge.teleop import TeleopGate

PLANNER = "ezreal/scout/alive/planner/default"


def test_disabled_forwards_nothing():
    g = TeleopGate(enabled=False, max_linear=1.0, max_angular=1.0)
    d = g.offer(0.5, 0.0)
    assert d.command is None and d.reason == "teleop disabled"
    assert g.refused == {"teleop disabled": 1} and g.forwarded == 0


def test_enabled_forwards_and_clamps():
    g = TeleopGate(enabled=True, max_linear=1.0, max_angular=0.5)
    assert g.offer(0.3, -0.2).command == (0.3, -0.2)
    assert g.offer(3.0, -2.0).command == (1.0, -0.5)
    assert (g.forwarded, g.clamped) == (2, 1)


def test_planner_presence_holds_the_drive_until_its_last_token_goes():
    g = TeleopGate(enabled=True, max_linear=1.0, max_angular=1.0)
    g.planner(PLANNER, True)
    g.planner(PLANNER + "2", True)
    assert g.offer(0.5, 0.0).reason == "planner holds the drive"
    g.planner(PLANNER, False)
    assert g.offer(0.5, 0.0).command is None  # another implementation's token is still there
    g.planner(PLANNER + "2", False)
    assert g.offer(0.5, 0.0).command == (0.5, 0.0)
    assert g.refused == {"planner holds the drive": 2}
    snap = g.snapshot()
    assert snap["planner_holds_drive"] is False and snap["forwarded"] == 1


def test_lease_held_elsewhere_refuses():
    g = TeleopGate(enabled=True, max_linear=1.0, max_angular=1.0)
    g.lease_refused = "role teleop is already served by teleop/ros2 (pid 1)"
    assert g.offer(0.1, 0.0).reason == "teleop lease held elsewhere"
    assert g.snapshot()["lease"].startswith("role teleop")


def test_the_base_gate_takes_a_forwarded_teleop_command_and_would_not_arbitrate_itself():
    """Why the bridge gates: the base's fail-safe core (services/base_driver/failsafe.py) drives on
    a `ros2_teleop` command, and while a planner is present it would take one too (it refuses only
    a *lost* commander's own commands), so planner and teleop would interleave without this gate."""
    from services.base_driver.config import FailsafeConfig
    from services.base_driver.failsafe import CommandGate
    from services.ros2_bridge.convert import TELEOP_SOURCE

    base = CommandGate(FailsafeConfig())
    base.commander(True, 0.0)                      # a planner is up
    assert base.command(0.4, 0.1, 0.1, source=TELEOP_SOURCE) is None
    assert base.verdict(0.15).command == (0.4, 0.1)  # the base alone would let teleop drive
    g = TeleopGate(enabled=True, max_linear=1.0, max_angular=1.0)
    g.planner(PLANNER, True)
    assert g.offer(0.4, 0.1).command is None       # the bridge does not forward it
    assert base.verdict(0.5).command is None       # and the base's watchdog drops what it held
