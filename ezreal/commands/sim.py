"""`ezreal sim ...`: simulator tools that need no bus.

`ezreal sim snapshot` renders one frame of a seeded world with the target at a given distance and
camera bearing and writes what a perception developer needs to check it by eye and by number.
`ezreal sim world` prints a generated world's summary (target, start, measured occlusion).
`ezreal sim replay` re-renders a recorded episode's view at a given time (debugging a failure).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ezreal.argtypes import finite, non_negative, positive
from ezreal.common import UsageError, add_config_arguments

# One colour per class label (RGB), for seg.png; the legend on its right names them.
SEG_COLOURS = [
    (135, 190, 235), (90, 120, 60), (150, 150, 150), (240, 200, 40), (30, 140, 40), (220, 90, 220),
    (40, 40, 40), (230, 30, 30), (180, 110, 60), (250, 130, 30), (60, 200, 200),
]


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("sim", help="simulator tools: snapshot a frame, describe a world",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sim_sub = parser.add_subparsers(dest="sim_command", metavar="TOOL", required=True)

    snap = sim_sub.add_parser("snapshot", help="render one frame with the target at a distance and bearing",
                              description="Render one frame of a seeded open world and write rgb.png, "
                                          "depth.npy, seg.png (+labels.npy) and truth.json to --out.")
    snap.add_argument("--seed", type=int, default=0, help="world seed (default %(default)s)")
    snap.add_argument("--target", default="water_tower",
                      help="target kind: water_tower, library, radio_mast, statue (default %(default)s)")
    snap.add_argument("--distance", type=positive, default=150.0,
                      help="robot (base_link) to target centre in the ground plane, m (default %(default)s)")
    snap.add_argument("--bearing", type=finite, default=0.0,
                      help="target bearing in the camera, degrees, positive = left (default %(default)s)")
    snap.add_argument("--out", required=True, help="output folder (created if missing)")
    add_config_arguments(snap)
    snap.set_defaults(func=_snapshot)

    replay = sim_sub.add_parser(
        "replay", help="re-render a recorded episode's view at a time, as a snapshot folder",
        description="Rebuild a recorded episode's world (its result.json: seed, scenario, target) and render "
                    "the view from its pose nearest --t (steps.json) into a snapshot folder; `ezreal perceive "
                    "OUT --overlay o.png` then shows what perception made of it. Pass the --config/--set the "
                    "episode ran with (bench nav stores them in episodes.jsonl).")
    replay.add_argument("--episode", required=True, help="episode folder (ezreal demo --out, bench nav episodes/...)")
    replay.add_argument("--t", type=non_negative, required=True, help="sim time (s); the nearest recorded step is used")
    replay.add_argument("--out", required=True, help="output folder (created if missing)")
    add_config_arguments(replay)
    replay.set_defaults(func=_replay)

    world = sim_sub.add_parser("world", help="generate a world and print its summary as JSON",
                               description="Generate a world and print target, start and measured occlusion.")
    world.add_argument("--seed", type=int, default=0, help="world seed (default %(default)s)")
    world.add_argument("--scenario", default="open", choices=["open", "short", "long", "mixed"],
                       help="occlusion scenario (default %(default)s)")
    world.add_argument("--target", default=None, help="target kind (default: drawn from the seed)")
    add_config_arguments(world)
    world.set_defaults(func=_world)


def _colourise(labels, class_names: list[str]):
    """Colour image of the labels with a legend column on the right (class index, name)."""
    import cv2
    import numpy as np

    palette = np.array(SEG_COLOURS + [(255, 255, 255)] * max(0, len(class_names) - len(SEG_COLOURS)), np.uint8)
    img = palette[labels]
    h = img.shape[0]
    legend = np.full((h, 170, 3), 255, np.uint8)
    row = max(14, min(28, h // max(1, len(class_names))))
    for i, name in enumerate(class_names):
        y = 4 + i * row
        if y + row > h:
            break
        cv2.rectangle(legend, (6, y), (6 + row - 6, y + row - 6), tuple(int(c) for c in palette[i]), -1)
        cv2.putText(legend, f"{i} {name}", (row + 6, y + row - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([img, legend], axis=1)


def _snapshot(args: argparse.Namespace) -> int:
    from services.base_driver.sim import TARGET_KINDS, Simulator, load_sim_config, snapshot_world
    from shared.config import load_config

    if args.target not in TARGET_KINDS:
        raise UsageError(f"unknown target {args.target!r}; kinds: {', '.join(TARGET_KINDS)}")
    cfg = load_sim_config(load_config(args.config, args.overrides))
    try:
        spec = snapshot_world(args.seed, args.target, args.distance, args.bearing, cfg)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    with Simulator(spec, cfg) as sim:
        report = write_frame(sim, spec, cfg, Path(args.out), {"seed": args.seed})
    print(f"wrote {args.out}/rgb.png depth.npy seg.png labels.npy truth.json: {spec.target_kind} at "
          f"{report['distance_m']:.1f} m, bearing {report['bearing_camera_deg']:.1f} deg, "
          f"{report['visible_px']} px visible")
    return 0


def write_frame(sim, spec, cfg, out: Path, header: dict) -> dict:
    """Render the simulator's current view into a snapshot folder (what `ezreal perceive DIR`
    reads): rgb.png, depth.npy, labels.npy, seg.png and truth.json, which is returned."""
    import cv2
    import numpy as np

    from services.base_driver.sim import CLASS_NAMES, TARGET_KINDS

    out.mkdir(parents=True, exist_ok=True)
    frame = sim.render(segmentation=True)
    truth = sim.truth(frame.labels)
    K = sim.intrinsics
    cv2.imwrite(str(out / "rgb.png"), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    np.save(out / "depth.npy", frame.depth)
    np.save(out / "labels.npy", frame.labels)
    cv2.imwrite(str(out / "seg.png"), cv2.cvtColor(_colourise(frame.labels, CLASS_NAMES), cv2.COLOR_RGB2BGR))
    pose = sim.pose()
    kind = TARGET_KINDS[spec.target_kind]
    mask = frame.labels == kind.label
    vs, us = np.nonzero(mask)
    report = {
        **header,
        "target_kind": spec.target_kind,
        "prompts": kind.prompts,
        "target_label": kind.label,
        "target_position": list(truth.target_position),
        "distance_m": truth.target_distance,
        "bearing_camera_deg": math.degrees(truth.target_bearing_camera),
        "bearing_world_deg": math.degrees(truth.target_bearing_world),
        "visible_px": truth.target_visible_px,
        "visible_fraction": truth.target_visible_fraction,
        "target_bbox_px": ([int(us.min()), int(vs.min()), int(us.max()), int(vs.max())] if len(us) else None),
        "target_depth_median_m": float(np.median(frame.depth[mask])) if len(us) else None,
        "robot_pose": {"x": float(pose.t[0]), "y": float(pose.t[1]), "yaw_deg": math.degrees(pose.yaw)},
        "camera": {"width": K.width, "height": K.height, "K": K.K.tolist(),
                   "hfov_deg": math.degrees(K.hfov), "vfov_deg": cfg.camera.effective_vfov_deg,
                   "T_base_camera": {"t": sim.T_base_camera.t.tolist(), "q_xyzw": sim.T_base_camera.q.tolist()}},
        "class_names": CLASS_NAMES,
        "files": {"rgb": "rgb.png", "depth": "depth.npy (float32 m, inf = sky)",
                  "seg": "seg.png (colours + legend)", "labels": "labels.npy (uint8 class per pixel)"},
    }
    (out / "truth.json").write_text(json.dumps(report, indent=2))
    return report


def _replay(args: argparse.Namespace) -> int:
    from services.base_driver.sim import Simulator, generate_world, load_sim_config
    from shared.config import load_config
    from shared.geometry import SE2

    folder = Path(args.episode)
    try:
        result = json.loads((folder / "result.json").read_text())
        steps = json.loads((folder / "steps.json").read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{folder} is not an episode folder (result.json + steps.json): {exc}") from None
    if not steps:
        raise UsageError(f"{folder}/steps.json has no steps")
    step = min(steps, key=lambda s: abs(s["t"] - args.t))
    cfg = load_sim_config(load_config(args.config, args.overrides))
    spec = generate_world(result["seed"], result["scenario"], result["target_kind"], cfg)
    with Simulator(spec, cfg) as sim:
        sim.teleport(SE2(step["x"], step["y"], step["yaw"]))
        header = {"seed": result["seed"], "scenario": result["scenario"], "episode": str(folder), "t": step["t"]}
        report = write_frame(sim, spec, cfg, Path(args.out), header)
    print(f"wrote {args.out}: {result['scenario']} seed {result['seed']} at t={step['t']:.1f} s, "
          f"{spec.target_kind} {report['distance_m']:.1f} m away, {report['visible_px']} px visible")
    return 0


def _world(args: argparse.Namespace) -> int:
    from services.base_driver.sim import TARGET_KINDS, generate_world, load_sim_config
    from shared.config import load_config

    if args.target is not None and args.target not in TARGET_KINDS:
        raise UsageError(f"unknown target {args.target!r}; kinds: {', '.join(TARGET_KINDS)}")
    cfg = load_sim_config(load_config(args.config, args.overrides))
    spec = generate_world(args.seed, args.scenario, args.target, cfg)
    s = spec.start_pose
    print(json.dumps({
        "seed": spec.seed, "scenario": spec.scenario, "target_kind": spec.target_kind,
        "target_position": spec.target_position, "start_pose": {"x": s.x, "y": s.y, "yaw_deg": math.degrees(s.yaw)},
        "start_distance_m": spec.start_distance_m, "approach_length_m": spec.approach_length_m,
        "occlusion_intervals_s": spec.occlusion_intervals, "gates": [g.__dict__ for g in spec.gates],
        "landmarks": spec.landmarks, "primitives": len(spec.primitives), "attempts": spec.attempts,
        "digest": spec.digest(),
    }, indent=2))
    return 0
