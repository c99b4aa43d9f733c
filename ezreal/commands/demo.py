"""`ezreal demo`: the main job. One closed-loop simulated episode, end to end.

Starts the router and the four services as separate processes (simulated driver in lockstep,
perception with the compact encoder, memory, planner), publishes the goal, runs until the planner
reports ARRIVED or TIMEOUT (or the simulated time limit), then writes DIR/result.json and
DIR/trajectory.png and prints a summary. Exits 0 whether the robot arrived or not; non-zero only
when the system itself failed (a service crashed or never came up).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ezreal.argtypes import seconds
from ezreal.common import UsageError, add_config_arguments, nonblank


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run one closed-loop simulated episode (the main job)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=1, help="world seed (default %(default)s)")
    p.add_argument("--scenario", choices=["open", "short", "long", "mixed"], default="open",
                   help="occlusion along the approach: none, ~3 s, ~8 s, several (default %(default)s)")
    p.add_argument("--target", default=None, metavar="KIND",
                   help="target kind (water_tower, library, radio_mast, statue); default: chosen by the seed")
    p.add_argument("--prompt", default=None, help="text prompt; default: the target kind's first prompt")
    p.add_argument("--encoder", default="compact", help="perception encoder: compact, oracle or hf:<name-or-folder>")
    p.add_argument("--memory-impl", default="fused", choices=["fused", "fixed-heading", "latest"],
                   help="memory implementation (default %(default)s)")
    p.add_argument("--max-sim-time", type=seconds, default=240.0, help="episode time budget in sim seconds")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default %(default)s)")
    p.add_argument("--record", nargs="?", type=Path, const=Path("run.mcap"), default=None, metavar="FILE",
                   help="also record every stream into an MCAP file (default name OUT/run.mcap; a relative "
                        "FILE is under --out); see `ezreal record info` and `ezreal replay`")
    add_config_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ezreal import progress
    from ezreal.eval.episode_runner import EpisodeSpec, SystemFault, run_episode
    from ezreal.eval.trajectory_plot import write_trajectory_png
    from services.base_driver.sim.targets import TARGET_KINDS
    from services.perception.encoders import check_name
    from shared.config import load_config

    prompt = nonblank("--prompt", args.prompt)
    if args.target is not None and args.target not in TARGET_KINDS:
        raise UsageError(f"--target {args.target!r}: not a target kind (known: {', '.join(sorted(TARGET_KINDS))})")
    check_name(args.encoder)
    load_config(args.config, args.overrides)  # a bad key fails here, not in five service logs
    spec = EpisodeSpec(seed=args.seed, scenario=args.scenario, prompt=prompt, target_kind=args.target,
                       encoder=args.encoder, memory_impl=args.memory_impl, max_sim_time_s=args.max_sim_time,
                       config=args.config, overrides=args.overrides,
                       record=None if args.record is None else args.out / args.record)
    with progress.bar(spec.max_sim_time_s, "demo", "sim s", log_every_s=5.0,
                      bar_format="{desc}: {n:.1f}/{total:.0f} sim s |{bar}| {elapsed}{postfix}") as sim_time:
        def show(t: float, line: str) -> None:
            sim_time.set_postfix_str(line, refresh=False)
            sim_time.update(min(t, sim_time.total) - sim_time.n)

        try:
            result = run_episode(spec, args.out, show)
        except SystemFault as exc:
            sim_time.write(f"ezreal demo: system fault: {exc}", file=sys.stderr)
            return 3
    write_trajectory_png(args.out, spec, result)
    summary = {k: result.get(k) for k in ("success", "final_distance_m", "path_length_m", "sim_time_s",
                                          "collisions", "end_reason", "rsr", "rpl_m", "target_kind", "prompt")}
    summary["events"] = len(result.get("invisibility_events", []))
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'result.json'} and {args.out / 'trajectory.png'}"
          + (f" and {spec.record}" if spec.record else ""))
    return 0
