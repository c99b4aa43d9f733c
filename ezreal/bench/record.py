"""`ezreal bench record`: what recording costs. In one run:

1. a short lockstep episode (simulated driver, perception, memory, planner in this process) is
   recorded: its file size per minute of sim time, per stream (every stream the episode carries);
2. that episode's frames are played back on the bus at the camera rate (one frame's messages, as
   recorded, every 1/camera_hz s), in alternating phases without and with an `ezreal record`
   process subscribed: the recorder's CPU (from /proc, % of one core, while recording only) and the
   delivery latency (put -> receive, per message, in this process) of large payloads (camera/rgb,
   camera/depth) and small ones (odom, clock, cmd_vel, ...), as medians and 95th percentiles, and
   their ratio with / without recording.

Latency is measured on a loaded machine alongside whatever else runs; the alternating phases put
both conditions under the same load. Linux only (/proc).
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict, deque
from pathlib import Path

from ezreal.argtypes import seconds
from ezreal.ops.procstat import cpu_seconds, nearest_rank

BIG = {"camera/rgb", "camera/depth", "camera/rgb_jpeg", "camera/segmentation"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="recording overhead: recorder CPU, latency added, MB per minute",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim-seconds", type=seconds, default=3.0,
                   help="sim seconds of the recorded episode (default %(default)s)")
    p.add_argument("--phase-s", type=seconds, default=8.0, help="seconds of each phase (default %(default)s)")
    p.add_argument("--rounds", type=int, default=2, help="off/on phase pairs (default %(default)s)")
    p.add_argument("--compression", choices=["lz4", "zstd", "none"], default="lz4",
                   help="the recorder's chunk compression (default %(default)s)")
    p.add_argument("--out", type=Path, default=None, help="keep the recordings in this folder (default: a temp folder)")
    p.add_argument("--json", action="store_true", help="print one JSON object of named figures")
    p.set_defaults(func=_run)


class _Latency:
    """Put times by the player, receive times by a subscriber; paired per stream in order (one key,
    reliable: Zenoh keeps the order)."""

    def __init__(self) -> None:
        self.put: dict[str, deque[float]] = defaultdict(deque)
        self.got: dict[str, list[float]] = defaultdict(list)
        self.lock = threading.Lock()

    def on_put(self, stream: str) -> None:
        with self.lock:
            self.put[stream].append(time.perf_counter())

    def on_sample(self, stream: str) -> None:
        t = time.perf_counter()
        with self.lock:
            q = self.put.get(stream)
            if q:
                self.got[stream].append((t - q.popleft()) * 1e3)

    def take(self) -> dict[str, list[float]]:
        with self.lock:
            out, self.got = self.got, defaultdict(list)
            self.put = defaultdict(deque)
        return out


def _run(args: argparse.Namespace) -> int:
    if not sys.platform.startswith("linux"):
        from ezreal.common import UsageError

        raise UsageError("the recording benchmark reads /proc: Linux only")
    from ezreal.recording.episode import record_episode
    from ezreal.recording.player import Player
    from ezreal.recording.reader import read_all, summarize
    from ezreal.recording.schedule import lockstep_plan
    from shared.testing import LocalGraph

    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ezreal-bench-record-"))
    work.mkdir(parents=True, exist_ok=True)
    robot = "bench"
    with LocalGraph() as graph:
        t0 = time.monotonic()
        ep = record_episode(graph, work / "episode.mcap", work, robot=robot, sim_s=args.sim_seconds)
        episode_wall = time.monotonic() - t0
        info = summarize(ep.path)
        per_min = 60.0 / ep.sim_s
        size = {"file_mb_per_sim_min": round(info["file_bytes"] / 1e6 * per_min, 1),
                "payload_mb_per_sim_min": round(sum(c["bytes"] for c in info["channels"]) / 1e6 * per_min, 1),
                "by_stream_mb_per_sim_min": {c["stream"]: round(c["bytes"] / 1e6 * per_min, 2)
                                             for c in info["channels"]},
                "episode_frames": ep.frames, "episode_wall_s": round(episode_wall, 1)}
        messages, _ = read_all(ep.path)
        frames = [f.messages for f in lockstep_plan(messages).frames]
        from services.base_driver.sim import SimConfig

        period = 1.0 / SimConfig().node.camera_hz
        lat = _Latency()
        sub_session = graph.session()
        prefix = f"ezreal/{robot}/"
        sub = sub_session.declare_subscriber(f"ezreal/{robot}/**",
                                             lambda s: lat.on_sample(str(s.key_expr)[len(prefix):]))
        player = Player(graph.session(), robot)
        put = player.put

        def timed_put(msg) -> None:
            lat.on_put(msg.stream)
            put(msg)

        player.put = timed_put  # type: ignore[method-assign]
        player.wait_subscribers({x.stream for f in frames for x in f}, 10)
        phases = []
        try:
            for r in range(args.rounds):
                for recording in (False, True):
                    phases.append(_phase(graph, player, lat, frames, period, args, work, r, recording, summarize))
        finally:
            player.close()
            sub.undeclare()
    figures = _figures(size, phases, period, args)
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        _print(figures)
    return 0


def _phase(graph, player, lat, frames, period, args, work, r, recording, summarize) -> dict:
    proc = None
    out = work / f"phase{r}.mcap"
    if recording:
        proc = subprocess.Popen([sys.executable, "-m", "ezreal.cli", "record", "--robot", "bench", "--profile", "test",
                                 "--connect", graph.endpoint, "--out", str(out), "--compression", args.compression,
                                 "--wait", "30"], stderr=subprocess.PIPE, text=True)
        proc.stderr.readline()  # "recording ..." once subscribed
        time.sleep(0.5)
    lat.take()
    cpu0 = cpu_seconds(proc.pid) if proc else 0.0
    start = time.monotonic()
    n = 0
    while time.monotonic() - start < args.phase_s:
        for msg in frames[n % len(frames)]:
            player.put(msg)
        n += 1
        time.sleep(max(0.0, start + n * period - time.monotonic()))
    wall = time.monotonic() - start
    time.sleep(0.3)
    got = lat.take()
    phase = {"recording": recording, "frames": n, "wall_s": round(wall, 2),
             "big_ms": [x for s, v in got.items() if s in BIG for x in v],
             "small_ms": [x for s, v in got.items() if s not in BIG for x in v]}
    if proc is not None:
        phase["recorder_cpu_s"] = cpu_seconds(proc.pid) - cpu0
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
        s = summarize(out)
        phase.update(recorded=s["messages"], dropped=s["recorder"].get("dropped"), file_mb=s["file_bytes"] / 1e6)
    return phase


def _figures(size: dict, phases: list[dict], period: float, args) -> dict:
    def stats(key: str, recording: bool) -> dict:
        xs = [x for p in phases if p["recording"] == recording for x in p[key]]
        return {"p50": round(statistics.median(xs), 3) if xs else None, "p95": round(nearest_rank(xs, 0.95), 3),
                "n": len(xs)}

    lat = {c: {k: stats(k, c == "with") for k in ("big_ms", "small_ms")} for c in ("without", "with")}
    ratio = {k: {q: round(lat["with"][k][q] / lat["without"][k][q], 2) if lat["without"][k][q] else None
                 for q in ("p50", "p95")} for k in ("big_ms", "small_ms")}
    on = [p for p in phases if p["recording"]]
    cpu = sum(p["recorder_cpu_s"] for p in on) / sum(p["wall_s"] for p in on)
    return {"size": size, "camera_hz": round(1 / period, 2), "phase_s": args.phase_s, "rounds": args.rounds,
            "compression": args.compression,
            "recorder_cpu_pct_of_one_core": round(100 * cpu, 1),
            "recorded_mb_per_min": round(sum(p["file_mb"] for p in on) / sum(p["wall_s"] for p in on) * 60, 1),
            "recorder_dropped": sum(p["dropped"] or 0 for p in on),
            "latency_ms": lat, "latency_ratio_with_over_without": ratio,
            "frames_per_phase": [p["frames"] for p in phases]}


def _print(f: dict) -> None:
    s = f["size"]
    print(f"episode ({s['episode_frames']} frames): {s['file_mb_per_sim_min']} MB per sim minute on disk "
          f"({f['compression']}), {s['payload_mb_per_sim_min']} MB of payload")
    for k, v in sorted(s["by_stream_mb_per_sim_min"].items(), key=lambda kv: -kv[1]):
        print(f"  {k:<22} {v:>8.2f} MB/min")
    print(f"playback at {f['camera_hz']} Hz, {f['rounds']} x (off, on) phases of {f['phase_s']} s:")
    print(f"  recorder CPU: {f['recorder_cpu_pct_of_one_core']} % of one core, {f['recorded_mb_per_min']} MB/min "
          f"written, {f['recorder_dropped']} dropped")
    for k, name in (("big_ms", "images/depth"), ("small_ms", "small messages")):
        a, b, r = f["latency_ms"]["without"][k], f["latency_ms"]["with"][k], f["latency_ratio_with_over_without"][k]
        print(f"  latency {name:<15} without p50 {a['p50']} ms p95 {a['p95']} ms | with p50 {b['p50']} ms "
              f"p95 {b['p95']} ms | ratio p50 {r['p50']} p95 {r['p95']}")
