"""`ezreal bridge ros2`: our streams as ROS 2 topics (rmw_zenoh) on the same router, and back.

Runs the ros2_bridge role (services/ros2_bridge, docs/ros2.md) in this process until SIGINT/SIGTERM.
`--domain`, `--distro` and `--namespace` override ros2_bridge.domain / distro / namespace; `--teleop`
and `--goal` turn on the inbound routes (ROS 2 cmd_vel and goal), which are off by default. The
session gets Zenoh timestamping, which the TRANSIENT_LOCAL topics (map, tf_static) need. Under a
TLS profile the bridge presents the `ros2_bridge` certificate, or `ros2_teleop` with teleop on
(router-remote's ACL lets only that one put cmd_vel); --tls-identity overrides.
"""

from __future__ import annotations

import argparse

from ezreal.common import add_bus_arguments, add_config_arguments, zenoh_overrides


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bridge", help="bridge the robot to another middleware: `bridge ros2` (rmw_zenoh)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = p.add_subparsers(dest="bridge", metavar="KIND", required=True)
    r = bsub.add_parser("ros2", help="our streams as rmw_zenoh ROS 2 topics (RViz2, ros2 bag, teleop)",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--domain", type=int, default=None, metavar="N",
                   help="ROS_DOMAIN_ID of the ROS 2 graph, 0-232 (default: ros2_bridge.domain, 0)")
    r.add_argument("--distro", choices=["humble", "jazzy", "kilted"], default=None,
                   help="ROS 2 distribution on the other side: its type hashes are in the keys "
                        "(default: ros2_bridge.distro, jazzy)")
    r.add_argument("--namespace", default=None, metavar="NS",
                   help="ROS namespace of the robot's topics (default: ros2_bridge.namespace, else /<robot>)")
    r.add_argument("--teleop", action="store_true",
                   help="forward ROS 2 cmd_vel to the base while no planner runs (ros2_bridge.teleop.enabled)")
    r.add_argument("--goal", action="store_true", help="accept a std_msgs/String prompt on <ns>/goal")
    r.add_argument("--clock", choices=["wall", "sim"], default="wall",
                   help="time source for stamps of what comes in (default wall)")
    add_bus_arguments(r)
    add_config_arguments(r)
    r.set_defaults(func=_ros2)


def overrides(args: argparse.Namespace) -> list[str]:
    """The command-line choices as config overrides, after the user's own --set (so they win)."""
    import json

    out = list(args.overrides)
    if args.domain is not None:
        out.append(f"ros2_bridge.domain={args.domain}")
    if args.distro is not None:
        out.append(f"ros2_bridge.distro={args.distro}")
    if args.namespace is not None:
        out.append(f"ros2_bridge.namespace={json.dumps(args.namespace)}")
    if args.teleop:
        out.append("ros2_bridge.teleop.enabled=true")
    if args.goal:
        out.append("ros2_bridge.goal.enabled=true")
    return out


def _ros2(args: argparse.Namespace) -> int:
    from services.ros2_bridge.config import ros2_bridge_config
    from services.ros2_bridge.node import Ros2BridgeNode
    from shared.config import load_config
    from shared.runner import serve

    raw = load_config(args.config, overrides(args))
    cfg = ros2_bridge_config(raw)
    args.tls_identity = args.tls_identity or tls_identity(cfg.teleop.enabled)
    zo = zenoh_overrides(args)
    zo["settings"] = {**(zo.get("settings") or {}), "timestamping/enabled": True}
    return serve(Ros2BridgeNode(cfg, saliency_scale=saliency_scale(raw)), robot=args.robot, profile=args.profile,
                 zenoh_overrides=zo, clock_kind=args.clock, wait_s=args.wait)


def tls_identity(teleop: bool) -> str:
    """The certificate the bridge presents by default under a TLS profile: router-remote's ACL lets
    only `ros2_teleop` put our cmd_vel, so the bridge that may drive is a separate, deliberately
    issued identity (`ezreal certs generate --identities ros2_teleop`)."""
    return "ros2_teleop" if teleop else "ros2_bridge"


def saliency_scale(raw: dict) -> tuple[float, ...]:
    """The saliency image's full scale for the fusion perception runs with (the same config files):
    a perception with other bases or top_k fuses to other bounds, and a fixed default scale would
    clip or dim its image."""
    from services.perception.config import load as perception_config
    from services.ros2_bridge.convert import fused_full_scale

    pc = perception_config(raw)
    return fused_full_scale(len(pc.levels), pc.fusion.bases, pc.fusion.top_k, pc.fusion.amplification,
                            pc.fusion.hierarchical)
