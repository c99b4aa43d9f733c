"""`ezreal bench ros2`: what the ROS 2 bridge costs: latency it adds and CPU per message.

A router runs in this process and `ezreal bridge ros2` as its own process; a stand-in rmw_zenoh ROS 2
node (services/ros2_bridge/peer.py) subscribes the bridged topics, and a plain subscriber of our own
keys sits beside it. Our streams are published from this process in phases:

  odom      nav_msgs/Odometry (+ tf)              at 50 Hz
  image     640x480 JPEG -> CompressedImage       at 10 Hz
  depth     640x480 float32 -> Image 32FC1        at 10 Hz

Per phase: delivery latency put -> receive (arrival time, before any decoding) on our key directly
and on the bridged ROS 2 topic; "added" is the bridged minus the direct, p50 and p95. The bridge's
CPU (user + system, from /proc) over the phase, less its idle CPU measured first over the same
length, per message bridged. Everything shares this machine's cores with the publisher and the
subscribers; Linux only (/proc).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

from ezreal.argtypes import seconds
from ezreal.ops.procstat import cpu_seconds, nearest_rank

BASE_STAMP = 1000.0
PHASES = {"odom": ("odom", "/bench/odom", 50.0),
          "image": ("camera/rgb_jpeg", "/bench/camera/image_raw/compressed", 10.0),
          "depth": ("camera/depth", "/bench/camera/depth/image_raw", 10.0)}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ros2", help="ROS 2 bridge: latency added and CPU per message (odom 50 Hz, images 10 Hz)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--phase-s", type=seconds, default=10.0, help="seconds per phase (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object of named figures")
    p.set_defaults(func=_run)


def _messages(kind: str, k: int, rgb_jpeg: bytes | None, depth: np.ndarray):
    """Message k of a phase; its stamp identifies it on both sides (BASE_STAMP + k ms)."""
    import math

    from shared import messages as m

    stamp = BASE_STAMP + k * 1e-3
    if kind == "odom":
        return m.Odometry(stamp=stamp, frame_id="odom", seq=k, linear=0.5, angular=0.1,
                          pose=m.Pose(position=(0.01 * k, 0.0, 0.0), orientation=(0, 0, math.sin(0.1), math.cos(0.1))))
    if kind == "image":
        return m.Image(stamp=stamp, frame_id="camera_optical", seq=k, width=640, height=480, encoding="jpeg",
                       data=rgb_jpeg)
    return m.DepthImage(stamp=stamp, frame_id="camera_optical", seq=k, depth=depth)


def _index(stamp: float) -> int:
    return round((stamp - BASE_STAMP) * 1e3)


def _run(args: argparse.Namespace) -> int:
    if not sys.platform.startswith("linux"):
        from ezreal.common import UsageError

        raise UsageError("the ROS 2 bridge benchmark reads /proc: Linux only")
    import cv2

    from services.ros2_bridge.peer import Ros2Peer
    from shared import messages as m
    from shared.bus import Bus
    from shared.codec import decode
    from shared.health import HealthCounters
    from shared.testing import LocalGraph

    rng = np.random.default_rng(0)
    rgb = (rng.integers(0, 255, (480, 640, 3)) // 4 * 4).astype(np.uint8)
    rgb = cv2.GaussianBlur(rgb, (5, 5), 0)
    jpeg = m.Image.from_array(rgb, seq=0, stamp=0.0, jpeg_quality=80).data
    depth = rng.uniform(0.3, 20.0, (480, 640)).astype(np.float32)
    figures: dict = {"jpeg_bytes": len(jpeg), "depth_bytes": depth.nbytes, "phase_s": args.phase_s, "phases": {}}
    with LocalGraph() as graph:
        proc = subprocess.Popen([sys.executable, "-m", "ezreal.cli", "bridge", "ros2", "--robot", "bench",
                                 "--connect", graph.endpoint, "--mode", "client", "--wait", "30"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        peer = Ros2Peer(graph.endpoint, name="bench")
        bus = Bus(graph.session(), "bench", HealthCounters("bench", "pub"))
        direct = graph.session()
        try:
            rx = {kind: peer.subscribe(topic, timeout=60) for kind, (_s, topic, _hz) in PHASES.items()}
            got_direct: dict[str, dict[int, int]] = {k: {} for k in PHASES}
            lock = threading.Lock()
            for kind, (stream, _t, _hz) in PHASES.items():
                model = m.Odometry if kind == "odom" else m.Image if kind == "image" else m.DepthImage

                def on(sample, kind=kind, model=model) -> None:
                    t = time.time_ns()
                    msg = decode(sample.payload.to_bytes(), model)
                    with lock:
                        got_direct[kind][_index(msg.stamp)] = t
                direct.declare_subscriber(f"ezreal/bench/{stream}", on)
            pubs = {kind: bus.publisher(stream) for kind, (stream, _t, _hz) in PHASES.items()}
            deadline = time.monotonic() + 30
            while not all(p.has_subscribers() for p in pubs.values()) and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(1.0)
            c0 = cpu_seconds(proc.pid)
            time.sleep(args.phase_s)
            idle_cpu_per_s = (cpu_seconds(proc.pid) - c0) / args.phase_s
            figures["bridge_idle_cpu_pct_of_one_core"] = round(100 * idle_cpu_per_s, 2)
            for kind, (_stream, _topic, hz) in PHASES.items():
                figures["phases"][kind] = _phase(kind, hz, pubs[kind], rx[kind], got_direct[kind], lock, proc.pid,
                                                 idle_cpu_per_s, args.phase_s, jpeg, depth)
        finally:
            peer.close()
            proc.terminate()
            try:
                proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        _print(figures)
    return 0


def _phase(kind, hz, pub, rx, got_direct, lock, pid, idle_cpu_per_s, phase_s, jpeg, depth) -> dict:
    from services.ros2_bridge.convert import seconds

    with rx.lock:
        rx.messages.clear()
    put: dict[int, int] = {}
    n = int(phase_s * hz)
    c0 = cpu_seconds(pid)
    start = time.monotonic()
    for k in range(n):
        msg = _messages(kind, k, jpeg, depth)
        put[k] = time.time_ns()
        pub.put(msg)
        time.sleep(max(0.0, start + (k + 1) / hz - time.monotonic()))
    time.sleep(0.5)
    wall = time.monotonic() - start
    cpu = cpu_seconds(pid) - c0 - idle_cpu_per_s * wall
    with rx.lock:
        ros = {_index(seconds(msg.header.stamp)): t for msg, _s, _src, t in rx.messages}
    with lock:
        dct = dict(got_direct)
        got_direct.clear()
    lat_ros = [(t - put[k]) / 1e6 for k, t in ros.items() if k in put]
    lat_dir = [(t - put[k]) / 1e6 for k, t in dct.items() if k in put]
    both = [k for k in ros if k in dct and k in put]
    added = [(ros[k] - dct[k]) / 1e6 for k in both]

    def q(xs: list[float]) -> dict:
        return {"p50": round(statistics.median(xs), 3) if xs else None, "p95": round(nearest_rank(xs, 0.95), 3)}

    return {"rate_hz": hz, "sent": n, "bridged": len(ros), "direct": len(dct),
            "latency_direct_ms": q(lat_dir), "latency_bridged_ms": q(lat_ros), "added_ms": q(added),
            "bridge_cpu_ms_per_msg": round(1e3 * cpu / max(1, len(ros)), 3),
            "bridge_cpu_pct_of_one_core": round(100 * cpu / wall, 1)}


def _print(f: dict) -> None:
    print(f"bridge idle: {f['bridge_idle_cpu_pct_of_one_core']} % of one core; JPEG {f['jpeg_bytes'] / 1e3:.0f} kB, "
          f"depth {f['depth_bytes'] / 1e6:.2f} MB; {f['phase_s']} s per phase")
    for kind, p in f["phases"].items():
        print(f"  {kind:<6} {p['rate_hz']:>4.0f} Hz: {p['bridged']}/{p['sent']} bridged; latency direct p50 "
              f"{p['latency_direct_ms']['p50']} ms, bridged p50 {p['latency_bridged_ms']['p50']} ms; added p50 "
              f"{p['added_ms']['p50']} ms p95 {p['added_ms']['p95']} ms; "
              f"bridge CPU {p['bridge_cpu_ms_per_msg']} ms/msg "
              f"({p['bridge_cpu_pct_of_one_core']} % of one core)")
