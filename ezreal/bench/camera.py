"""`ezreal bench camera`: what the camera service costs, frame in -> camera/rgb out, at 640x480@30.

The service runs as its own process (as on the robot), fed by librealsense's rs.software_device:
frames are injected into the SDK at `--fps` and go the real path (sensors, syncer, rs.align,
depth units -> metres, the node, Zenoh through a router on loopback) to a subscriber in this
process. Each frame carries its number in its first pixels, so the subscriber knows which injection
it answers; CLOCK_MONOTONIC is one clock for both processes.

Figures (after `--warmup` frames):
- latency inject -> camera/rgb received: p50 / p95 / max (ms), and the share inside the SDK and the
  source (inject -> the frame handed to the node: syncer, align, conversion);
- delivered: frames received of frames injected;
- CPU of the camera process per frame (ms, user + system, from /proc/<pid>/stat) and as % of one
  core at the rate; the injecting thread runs in that process too (a memcpy per frame), so this
  slightly overstates the service. `--jpeg` subscribes camera/rgb_jpeg as well (remote perception:
  one JPEG encode per frame more).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import threading
import time
from typing import Any

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("camera", help="camera service latency (frame in -> camera/rgb out) and CPU per frame",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=int, default=300, help="timed frames (default %(default)s)")
    p.add_argument("--warmup", type=int, default=30, help="frames before timing starts (default %(default)s)")
    p.add_argument("--width", type=int, default=640, help="frame width (default %(default)s)")
    p.add_argument("--height", type=int, default=480, help="frame height (default %(default)s)")
    p.add_argument("--fps", type=int, default=30, help="injection rate (default %(default)s)")
    p.add_argument("--jpeg", action="store_true", help="also subscribe camera/rgb_jpeg (the remote-link copy)")
    p.set_defaults(func=run)


def _stamp_pixels(rgb: np.ndarray, k: int) -> None:
    rgb[0, 0] = (k & 0xFF, (k >> 8) & 0xFF, (k >> 16) & 0xFF)


def _frame_number(rgb: np.ndarray) -> int:
    r, g, b = (int(c) for c in rgb[0, 0])
    return r | (g << 8) | (b << 16)


def _proc_cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc/<pid>/stat."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _child(endpoint: str, robot: str, w: int, h: int, fps: int, total: int, start: Any, out: Any) -> None:
    """The camera process: a software D4xx, the camera node on its own session, and the injector."""
    import zenoh

    from services.camera.config import CameraConfig, NodeSettings, RealSenseSettings
    from services.camera.node import CameraNode
    from services.camera.sources.realsense import RealSenseSource
    from services.camera.testing import Intrinsics, SoftwareD4xx
    from shared.runner import run_in_session
    from shared.testing import session_config

    intr = Intrinsics(w, h, 0.9 * w, 0.9 * w, w / 2, h / 2)
    cam = SoftwareD4xx(intr, intr)
    settings = RealSenseSettings(width=w, height=h, fps=fps)
    cfg = CameraConfig(realsense=settings, node=NodeSettings(stall_timeout_ms=5000))
    node = CameraNode(cfg, lambda: RealSenseSource(settings, device=cam.dev))
    handed: dict[int, float] = {}
    node.on_published = lambda seq, arrived: handed.__setitem__(seq, arrived)
    stop = threading.Event()
    session = zenoh.open(session_config("client", [], [endpoint]))
    t = threading.Thread(target=run_in_session, args=(node, session, robot, stop), daemon=True)
    t.start()
    start.wait(30)
    rng = np.random.default_rng(0)
    base_rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    z16 = (rng.uniform(300, 20000, (h, w))).astype(np.uint16)
    injected: list[float] = []
    next_t = time.monotonic()
    for k in range(total):
        rgb = base_rgb.copy()
        _stamp_pixels(rgb, k)
        injected.append(time.monotonic())
        cam.inject(z16, rgb)
        next_t += 1.0 / fps
        time.sleep(max(0.0, next_t - time.monotonic()))
    time.sleep(0.5)
    stop.set()
    t.join(10)
    session.close()
    out.put({"injected": injected, "handed": handed})


def sdk_latencies_ms(received: dict[int, tuple[float, int | None]], handed: dict[int, float],
                     injected: list[float], warmup: int) -> list[float]:
    """The SDK's own share per timed frame: the camera node's hand-off time of the seq the frame
    was published with, minus its injection. By the message's own seq: counting received frames
    misnumbers every frame after one lost on the way and paired a later hand-off with an earlier
    injection (-31 ms in CI)."""
    out = []
    for k in sorted(k for k in received if k >= warmup):
        at = handed.get(received[k][1])
        if at is not None:
            out.append(1000 * (at - injected[k]))
    return out


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def run(args: argparse.Namespace) -> int:
    try:
        import pyrealsense2  # noqa: F401
    except ImportError as exc:
        raise SystemExit(f"ezreal bench camera: pyrealsense2 is not usable ({exc}); make install") from None
    from shared import messages as m
    from shared.bus import Bus
    from shared.health import HealthCounters
    from shared.testing import LocalGraph

    log = (lambda *a: None) if args.json else print
    robot = "benchcam"
    total = args.warmup + args.frames
    received: dict[int, tuple[float, int | None]] = {}  # frame number -> (arrival, the message's seq)
    lock = threading.Lock()
    ctx = mp.get_context("spawn")
    with LocalGraph() as graph:
        bus = Bus(graph.session(), robot, HealthCounters("bench", "camera"))

        def on_rgb(msg: Any) -> None:
            now = time.monotonic()
            if isinstance(msg, m.Image):
                with lock:
                    received.setdefault(_frame_number(msg.to_array()), (now, msg.seq))

        bus.subscribe("camera/rgb", depth=1, on_message=on_rgb)
        jpeg_n = [0]
        if args.jpeg:
            bus.subscribe("camera/rgb_jpeg", depth=1, on_message=lambda msg: jpeg_n.__setitem__(0, jpeg_n[0] + 1))
        start, out = ctx.Event(), ctx.Queue()
        proc = ctx.Process(target=_child, args=(graph.endpoint, robot, args.width, args.height, args.fps, total,
                                                start, out), daemon=True)
        proc.start()
        log(f"camera process pid {proc.pid}: software D4xx {args.width}x{args.height}@{args.fps}, "
            f"{args.warmup} + {args.frames} frames ...")
        time.sleep(3.0)  # the child imports, opens its device and session
        start.set()
        warm_end = time.monotonic() + args.warmup / args.fps
        time.sleep(max(0.0, warm_end - time.monotonic()))
        cpu0, t0 = _proc_cpu_s(proc.pid), time.monotonic()
        time.sleep(args.frames / args.fps)
        cpu1, t1 = _proc_cpu_s(proc.pid), time.monotonic()
        result = out.get(timeout=60)
        proc.join(15)
        bus.close()
    injected, handed = result["injected"], result["handed"]
    timed = range(args.warmup, total)
    lat = [1000 * (received[k][0] - injected[k]) for k in timed if k in received]
    sdk = sdk_latencies_ms(received, handed, injected, args.warmup)
    n_timed = sum(1 for k in received if k >= args.warmup)
    cpu_ms = 1000 * (cpu1 - cpu0) / max(1, round((t1 - t0) * args.fps))
    report = {
        "resolution": f"{args.width}x{args.height}", "fps": args.fps, "frames_injected": args.frames,
        "frames_received": n_timed, "latency_ms_p50": round(_pct(lat, 50), 2),
        "latency_ms_p95": round(_pct(lat, 95), 2), "latency_ms_max": round(max(lat), 2) if lat else None,
        "sdk_source_ms_p50": round(_pct(sdk, 50), 2), "cpu_ms_per_frame": round(cpu_ms, 2),
        "cpu_percent_of_core": round(100 * (cpu1 - cpu0) / (t1 - t0), 1), "jpeg": args.jpeg,
        "jpeg_frames": jpeg_n[0] if args.jpeg else None, "cpu_count": os.cpu_count(),
        "latency_ms_mean": round(statistics.fmean(lat), 2) if lat else None,
    }
    if args.json:
        print(json.dumps(report))
        return 0
    log(f"delivered {n_timed} of {args.frames} timed frames")
    log(f"latency inject -> camera/rgb received: p50 {report['latency_ms_p50']:.2f} ms, "
        f"p95 {report['latency_ms_p95']:.2f} ms, max {report['latency_ms_max']:.2f} ms "
        f"(inside the SDK and source, p50 {report['sdk_source_ms_p50']:.2f} ms)")
    log(f"camera process CPU: {report['cpu_ms_per_frame']:.2f} ms per frame, "
        f"{report['cpu_percent_of_core']:.1f} % of one core at {args.fps} fps"
        + (" (with the JPEG copy)" if args.jpeg else ""))
    return 0
