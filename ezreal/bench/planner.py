"""`ezreal bench planner`: planner cycle time at 640x480 depth, on a fresh map and a 400 m x 400 m one.

One cycle = grid update from one 640x480 depth image + window/inflation + frontier extraction +
selection + A* + pure pursuit (PlannerCore.integrate + PlannerCore.step), timed with perf_counter on
this machine. The robot follows a scripted path (so both runs see the same depth frames) through a
synthetic world of boxes, with a wall across the way that A* must plan around. The "large" run
starts from a map whose whole 400 m x 400 m area is already explored (the world's boxes rasterised as
occupied, the rest free), which is what a long episode leaves behind: the figure must not grow with
it. Depth rendering (synthetic.py) is done beforehand and not timed. Goal: <= 20 ms median.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np

from services.planner.config import PlannerConfig, load
from services.planner.core import PlannerCore
from services.planner.fsm import FsmInput, HeadingView, TargetView
from services.planner.synthetic import render_depth
from shared.config import load_config
from shared.geometry import SE2, CameraIntrinsics, camera_pose_in_base

EXPLORED_M = 400.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("planner", help="planner cycle time (grid + frontiers + selection + path), small vs 400 m map",
                       description=__doc__)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=int, default=60, help="timed cycles per map (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic world (default %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved runs per map (default %(default)s)")
    p.set_defaults(func=run)


def _world(seed: int) -> list[tuple[float, float, float, float, float, float]]:
    rng = np.random.default_rng(seed)
    boxes = [(12.0, -4.0, 0.0, 12.5, 4.0, 2.5), (20.0, 5.0, 0.0, 24.0, 9.0, 6.0), (6.0, -8.0, 0.0, 9.0, -5.0, 1.0)]
    half = EXPLORED_M / 2 - 5
    while len(boxes) < 600:
        x, y = rng.uniform(-half, half, 2)
        if -30 < x < 60 and abs(y) < 25:
            continue  # keep the benchmark's own neighbourhood as scripted above
        sx, sy, h = rng.uniform(0.5, 8.0), rng.uniform(0.5, 8.0), rng.uniform(0.5, 12.0)
        boxes.append((x, y, 0.0, x + sx, y + sy, h))
    return boxes


def _prefill(core: PlannerCore, boxes, center: tuple[float, float]) -> None:
    """Mark a 400 m x 400 m square around `center` explored: boxes occupied, the rest free."""
    grid = core.map
    grid.ensure_origin(center)
    assert grid.origin is not None
    res, (ox, oy) = grid.res, grid.origin
    n = round(EXPLORED_M / res)
    c0 = int((center[0] - EXPLORED_M / 2 - ox) / res)
    r0 = int((center[1] - EXPLORED_M / 2 - oy) / res)
    sl = (slice(max(r0, 0), min(r0 + n, grid.n)), slice(max(c0, 0), min(c0 + n, grid.n)))
    grid.known[sl] = True
    grid.logodds[sl] = grid.p.l_min
    for x0, y0, _z0, x1, y1, _z1 in boxes:
        ra, rb = int((y0 - oy) / res), math.ceil((y1 - oy) / res)
        ca, cb = int((x0 - ox) / res), math.ceil((x1 - ox) / res)
        grid.logodds[max(ra, 0):max(rb, 0), max(ca, 0):max(cb, 0)] = grid.p.l_max


def _frames(n: int, boxes, K: CameraIntrinsics):
    T_bc = camera_pose_in_base((0.25, 0.0, 0.55))
    near = [b for b in boxes if b[0] < 60 and b[3] > -30 and b[1] < 30 and b[4] > -30]
    out = []
    for k in range(n):
        pose = SE2(0.4 * k, 0.3 * math.sin(0.2 * k), 0.25 * math.sin(0.15 * k))
        c, sn = math.cos(pose.yaw), math.sin(pose.yaw)

        def in_view(bx, pose=pose, c=c, sn=sn) -> bool:  # any corner ahead of the camera, within 60 m
            corners = [(x, y) for x in (bx[0], bx[3]) for y in (bx[1], bx[4])]
            return any(0 < (x - pose.x) * c + (y - pose.y) * sn < 60 for x, y in corners)

        seen = [bx for bx in near if in_view(bx)]
        out.append((pose, render_depth(K, pose.to_se3().compose(T_bc), seen, far=300.0)))
    return T_bc, out


def _run(cfg: PlannerConfig, frames, T_bc, K, prefill=None, repeats: int = 1) -> dict[str, list[float]]:
    times: list[float] = []
    parts: dict[str, list[float]] = {"integrate_ms": [], "frontiers_ms": [], "selection_ms": [], "path_ms": []}
    explored = 0.0
    for _ in range(repeats):
        core = PlannerCore(cfg)
        if prefill is not None:
            _prefill(core, prefill, (0.0, 0.0))
        _episode(core, frames, T_bc, K, times, parts)
        explored = core.map.explored_cells() * core.map.res**2
    return {"cycle_ms": times, **parts, "explored_m2": [explored]}


def _episode(core: PlannerCore, frames, T_bc, K, times: list[float], parts: dict[str, list[float]]) -> None:
    target = (60.0, 0.0)
    for k, (pose, depth) in enumerate(frames):
        bearing = math.atan2(target[1] - pose.y, target[0] - pose.x)
        vis = "occluded" if 8 < k < 30 else "visible"  # exercise MAINTAIN (frontiers + A*) and PURSUE
        inp = FsmInput(now=0.1 * k, pose=pose, target=TargetView(vis, bearing),
                       heading=HeadingView(bearing, "fused", (0.0, 0.0)))
        t0 = time.perf_counter()
        core.integrate(depth, K, T_bc, pose.to_se3())
        t1 = time.perf_counter()
        out = core.step(inp)
        t2 = time.perf_counter()
        if k >= 2:  # the first cycles build caches
            times.append((t2 - t0) * 1e3)
            parts["integrate_ms"].append((t1 - t0) * 1e3)
            for key in ("frontiers_ms", "selection_ms", "path_ms"):
                parts[key].append(out.timings_ms[key])


def run(args: argparse.Namespace) -> int:
    cfg = load(load_config())
    K = CameraIntrinsics.from_vfov(640, 480, 60)
    boxes = _world(args.seed)
    T_bc, frames = _frames(max(args.frames, 3) + 2, boxes, K)
    # Interleaved repeats: on a shared machine a co-tenant's burst then hits both maps alike.
    runs: dict[str, dict[str, list[float]]] = {}
    for _ in range(args.repeats):
        for name, prefill in (("small", None), ("large", boxes)):
            r = _run(cfg, frames, T_bc, K, prefill)
            acc = runs.setdefault(name, {})
            for key, vals in r.items():
                acc.setdefault(key, []).extend(vals)

    def summary(r: dict[str, list[float]]) -> dict[str, float]:
        t = r["cycle_ms"]
        out = {"median": statistics.median(t), "p95": float(np.percentile(t, 95)), "max": max(t),
               "explored_m2": r["explored_m2"][-1]}
        out.update({k: statistics.median(r[k]) for k in ("integrate_ms", "frontiers_ms", "selection_ms", "path_ms")})
        return out

    small, large = summary(runs["small"]), summary(runs["large"])
    fig = {
        "cycle_ms_small": round(small["median"], 2),
        "cycle_ms_large": round(large["median"], 2),
        "cycle_ms_small_p95": round(small["p95"], 2),
        "cycle_ms_large_p95": round(large["p95"], 2),
        "cycle_ms_small_max": round(small["max"], 2),
        "cycle_ms_large_max": round(large["max"], 2),
        "integrate_ms_small": round(small["integrate_ms"], 2),
        "integrate_ms_large": round(large["integrate_ms"], 2),
        "frontiers_ms_small": round(small["frontiers_ms"], 2),
        "frontiers_ms_large": round(large["frontiers_ms"], 2),
        "path_ms_small": round(small["path_ms"], 2),
        "path_ms_large": round(large["path_ms"], 2),
        "explored_m2_small": round(small["explored_m2"]),
        "explored_m2_large": round(large["explored_m2"]),
        "depth": "640x480",
        "frames": args.frames,
        "repeats": args.repeats,
        "goal_ms": 20.0,
    }
    if args.json:
        print(json.dumps(fig))
    else:
        print(f"planner cycle at 640x480 depth, {args.frames} cycles x {args.repeats} runs per map "
              "(median / p95 / max ms):")
        for name in ("small", "large"):
            print(f"  {name:5s} map (explored {fig[f'explored_m2_{name}']:>9,} m^2): {fig[f'cycle_ms_{name}']:6.2f} / "
                  f"{fig[f'cycle_ms_{name}_p95']:6.2f} / {fig[f'cycle_ms_{name}_max']:6.2f}   "
                  f"(grid {fig[f'integrate_ms_{name}']:.2f}, frontiers {fig[f'frontiers_ms_{name}']:.2f}, "
                  f"path {fig[f'path_ms_{name}']:.2f})")
        print("  goal: <= 20 ms median, flat in map size")
    return 0
