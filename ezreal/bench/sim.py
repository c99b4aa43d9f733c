"""`ezreal bench sim`: rendered frames per second of the simulated camera (RGB + metric depth).

The robot drives a gentle arc through a generated world so every frame differs. llvmpipe renders
with LP_NUM_THREADS threads (default 1 here: the figure is per core, as CI runs two simulators on
two cores); wall time and process CPU time are both reported, because a shared machine inflates
the wall figure while CPU time stays honest.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="simulator render rate (RGB + depth)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=200, help="frames to time after warm-up (default %(default)s)")
    p.add_argument("--seed", type=int, default=1, help="world seed (default %(default)s)")
    p.add_argument("--scenario", default="open", choices=["open", "short", "long", "mixed"],
                   help="world scenario (default %(default)s)")
    p.add_argument("--segmentation", action="store_true", help="also render the segmentation pass each frame")
    p.add_argument("--threads", type=int, default=1,
                   help="llvmpipe render threads (LP_NUM_THREADS; default %(default)s = one core)")
    p.add_argument("--json", action="store_true", help="print one JSON object of named figures")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    os.environ["LP_NUM_THREADS"] = str(args.threads)  # read when the GL context is created
    from services.base_driver.sim import SimConfig, Simulator, generate_world

    cfg = SimConfig()
    spec = generate_world(args.seed, args.scenario, None, cfg)
    dt = 1.0 / cfg.node.camera_hz
    wall, cpu, physics = [], [], []
    with Simulator(spec, cfg) as sim:
        for _ in range(5):  # warm-up: context, shader compilation, texture upload
            sim.render(segmentation=args.segmentation)
        for _ in range(args.frames):
            t = time.perf_counter()
            sim.step(0.8, 0.05, dt)
            physics.append(time.perf_counter() - t)
            t, c = time.perf_counter(), time.process_time()
            sim.render(segmentation=args.segmentation)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        w, h = cfg.camera.width, cfg.camera.height
        ngeom = sim.model.ngeom
    med_wall, med_cpu = statistics.median(wall), statistics.median(cpu)
    figures = {
        "frames_per_s": round(1.0 / med_wall, 1),
        "frames_per_cpu_s": round(1.0 / max(med_cpu, 1e-9), 1),
        "ms_per_frame_wall": round(med_wall * 1e3, 2),
        "ms_per_frame_cpu": round(med_cpu * 1e3, 2),
        "ms_per_frame_wall_p90": round(sorted(wall)[int(0.9 * (len(wall) - 1))] * 1e3, 2),
        "physics_ms_per_frame": round(statistics.median(physics) * 1e3, 3),
        "frames": args.frames, "width": w, "height": h, "segmentation": args.segmentation,
        "lp_num_threads": args.threads, "geoms": ngeom, "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
    }
    if args.json:
        print(json.dumps(figures))
    else:
        what = "RGB + depth" + (" + segmentation" if args.segmentation else "")
        print(f"{what} {w}x{h}, {ngeom} geoms, LP_NUM_THREADS={args.threads}, {args.frames} frames:")
        print(f"  {figures['frames_per_s']} frames/s wall (median {figures['ms_per_frame_wall']} ms, "
              f"p90 {figures['ms_per_frame_wall_p90']} ms)")
        print(f"  {figures['frames_per_cpu_s']} frames/CPU-s (median {figures['ms_per_frame_cpu']} CPU-ms)")
        print(f"  physics + collision {figures['physics_ms_per_frame']} ms per camera period")
    return 0
