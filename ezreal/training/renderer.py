"""The renderer: what the encoders are trained and calibrated on, and how it is drawn.

The one module of training that touches the simulator (services/base_driver/sim, imported
lazily: MuJoCo loads only when a frame is drawn), so the perception service imports nothing from
another service and needs no MuJoCo at run time. Its contract:

- `frame_plan(DataParams, ...)` -> plan items (plain dicts: seed, kind, distance, bearing and, for
  the special views, scenario / distractor_m / shown), deterministic in the seed;
- a `Renderer` turns one item into one labelled frame: {"rgb": HxWx3 uint8, "labels": HxW uint8
  class ids of `class_names()`, "truth": the simulator's ground truth, "K": intrinsics, **item};
  `render` is the simulator's; another source (real images with masks) only needs the same shape;
- `class_names()`, `target_kinds()`, `camera_hfov_deg()`: the label vocabulary and the camera the
  frames come from.

Used by training (compact.py, clip.py), `ezreal perception calibrate` / `calibrate-reid` and the
range benchmark's target-absent views (distractor_view).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

Renderer = Callable[[dict[str, Any]], dict[str, Any]]


def class_names() -> list[str]:
    """The segmentation classes, by id: a label image's values index this list."""
    from services.base_driver.sim import CLASS_NAMES

    return list(CLASS_NAMES)


def target_kinds() -> dict[str, Any]:
    """The simulator's target kinds (name -> kind: prompts, radius, colours)."""
    from services.base_driver.sim import TARGET_KINDS

    return dict(TARGET_KINDS)


def camera_hfov_deg() -> float:
    """Horizontal field of view of the rendered frames (the simulator's camera)."""
    from services.base_driver.sim import SimConfig

    cam = SimConfig().camera
    return math.degrees(2 * math.atan(math.tan(math.radians(cam.effective_vfov_deg) / 2) * cam.width / cam.height))


SCENARIO_FRAMES = ("short", "long", "mixed")  # scenario worlds of the training frames (DataParams.scenario_every)



@dataclass
class DataParams:
    n_frames: int = 360
    n_holdout: int = 48
    seed: int = 0
    holdout_seed_offset: int = 100_000
    d_min: float = 10.0
    d_max: float = 150.0
    bearing_margin_deg: float = 4.0
    negative_every: int = 6
    random_boxes: int = 48
    target_boost: float = 4.0
    scenario_every: int = 0  # 0: open snapshot worlds only (the shipped weights)
    scenario_seed_offset: int = 50_000
    # Share of frames whose distance is redrawn uniformly in [far_min, d_max] (0: the shipped
    # log-uniform draw only): far targets are the ones the shipped encoder misses.
    far_share: float = 0.0
    far_min: float = 100.0
    # Kind -> its own far share, at least far_share (empty: every kind far_share, the shipped
    # weights). The extra frames come from a stream of their own, so the other kinds' frames and the
    # frames of this kind far_share already redrew stay exactly as they were. Why: the statue is the
    # one kind still missed at 150 m (docs/results_range.md), and 100-150 m statues are a tenth of
    # the frames.
    far_share_by_kind: dict[str, float] = field(default_factory=dict)
    # Share of frames whose distance is redrawn uniformly in [the kind's closest snapshot distance,
    # near_max] (0: off, the shipped weights): the last metres of an approach, where a statue fills
    # three quarters of the view and an encoder trained from 10 m on no longer recognises it.
    near_share: float = 0.0
    near_max: float = 10.0
    # Every N-th frame (0: off) looks at a target-coloured distractor from 4-40 m instead: the close
    # red ball / striped pole / kiosk a navigating robot passes and the prompt must not fire on.
    distractor_every: int = 0
    distractor_range_m: tuple[float, float] = (4.0, 40.0)
    # Distractor pixels count x this in a tile's label, as target pixels count x target_boost (1: off,
    # the shipped weights). Why: with the target boosted alone, a tile with a few target-coloured
    # pixels is labelled the target when they are the target's and background when they are a
    # kiosk's, so colour is what the labels teach; the close library-coloured kiosk then fires the
    # library prompt (range bench, 10 m: 8 of 16 views). Boosted too, the kiosk's tiles say "a small
    # object", the caption the prompt's softmax competes with.
    distractor_boost: float = 1.0
    # The boosts fall with a tile's area (False: every tile x the full boost, the shipped weights):
    # a tile's factor is 1 + (boost - 1) x fine-tile area / its area, so a fine tile keeps x25 and a
    # coarse tile (16 fine tiles) gets x2.5. Why: x25 on a coarse tile labels a mostly-grass tile
    # "the library" when a strip of a close library's wall runs along its top edge; a kiosk 10 m
    # away puts the same strip there, and the library prompt fired on exactly those tiles (range
    # bench, 10 m: the firing coarse tile ~90 % ground, ~10 % kiosk). Labels only, like the boosts.
    # Measured: no fewer false detections and worse at 150 m, since the kiosk fires through the
    # fusion from its fine tiles (docs/results_range.md "Where the kiosk fires").
    boost_by_area: bool = False
    # Per frame with the target in view, this many extra fine-tile-sized boxes (size +-15 %) placed
    # so that a random target pixel falls anywhere inside them (0: off, the shipped weights). Why: a
    # 150 m statue sits in one or two fixed fine tiles per frame, always in whatever position the
    # grid gave it; these are more positives of the rarest kind of tile, at every alignment.
    target_crops: int = 0
    # Compact checkpoints whose hard negatives join the training tiles (empty: off, the shipped
    # weights): tiles a teacher scores >= hard_negative_min_score under a kind whose label says it is
    # not there, each added hard_negative_repeat more times (ezreal/training/hard_negatives.py). Why:
    # the false detections are systematic; mined by the st weights they fell 92 -> 73 and 72 -> 54
    # views on two seeds (docs/results_range.md). Tiles and labels after the cache, like the boosts.
    hard_negatives: tuple[str, ...] = ()
    hard_negative_repeat: int = 4
    hard_negative_min_score: float = 0.5
    levels: list[tuple[int, int]] = field(default_factory=lambda: [(8, 12), (4, 6), (2, 3)])



def min_distances(kinds: list[str]) -> dict[str, float]:
    """The closest a snapshot may stand to each kind (the simulator's rule in snapshot_world:
    footprint radius + robot length + 1 m); nearer draws are clamped to it."""
    from services.base_driver.sim import TARGET_KINDS, SimConfig

    length = SimConfig().robot.length_m
    return {k: math.ceil((TARGET_KINDS[k].radius_m + length + 1.0) * 100) / 100 for k in kinds}



def frame_plan(p: DataParams, holdout: bool, kinds: list[str], hfov_deg: float,
               min_distance: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """Deterministic list of (seed, kind, distance, bearing) to render."""
    n = p.n_holdout if holdout else p.n_frames
    base = p.seed + (p.holdout_seed_offset if holdout else 0)
    rng = random.Random(f"ezreal-compact-data/{base}/{holdout}")
    half = hfov_deg / 2.0 - p.bearing_margin_deg
    plan = []
    # Separate streams for the far and near redraws, so far_share = near_share = 0 leaves the
    # shipped plan untouched.
    frng = random.Random(f"ezreal-compact-far/{base}/{holdout}")
    nrng = random.Random(f"ezreal-compact-near/{base}/{holdout}")
    krng = random.Random(f"ezreal-compact-far-kind/{base}/{holdout}")
    for i in range(n):
        kind = kinds[i % len(kinds)]
        d = math.exp(rng.uniform(math.log(p.d_min), math.log(p.d_max)))
        if p.far_share > 0 and frng.random() < p.far_share:
            d = frng.uniform(p.far_min, p.d_max)
        elif not holdout and kind in p.far_share_by_kind and p.far_share < 1.0 \
                and krng.random() < (p.far_share_by_kind[kind] - p.far_share) / (1.0 - p.far_share):
            # the rest of the kind's share, among the frames far_share left: P(far) = its share (the
            # held-out frames keep far_share, so candidates stay comparable on them)
            d = krng.uniform(p.far_min, p.d_max)
        closest = (min_distance or {}).get(kind, 0.0)
        if p.near_share > 0 and nrng.random() < p.near_share and closest < p.near_max:
            d = nrng.uniform(closest, p.near_max)
        d = max(d, closest)
        negative = p.negative_every > 0 and i % p.negative_every == p.negative_every - 1
        b = rng.uniform(70.0, 180.0) * rng.choice((-1, 1)) if negative else rng.uniform(-half, half)
        plan.append({"seed": base + i, "kind": kind, "distance": round(d, 2), "bearing": round(b, 2),
                     "negative": negative})
    if p.scenario_every > 0 and not holdout:
        srng = random.Random(f"ezreal-compact-scenario/{base}")
        for i in range(p.scenario_every - 1, n, p.scenario_every):
            plan[i] = {"seed": base + p.scenario_seed_offset + i, "kind": plan[i]["kind"],
                       "scenario": SCENARIO_FRAMES[(i // p.scenario_every) % len(SCENARIO_FRAMES)],
                       "along": round(srng.uniform(0.05, 1.0), 3), "bearing": round(srng.uniform(-half, half), 2),
                       # every other one stands this far before a gate: the close-up walls episodes stop at
                       "before_gate_m": round(srng.uniform(2.0, 15.0), 2) if (i // p.scenario_every) % 2 else None,
                       "distance": None, "negative": False}
    if p.distractor_every > 0 and not holdout:
        drng = random.Random(f"ezreal-compact-distractor/{base}")
        lo, hi = p.distractor_range_m
        for i in range(p.distractor_every // 2, n, p.distractor_every):
            if plan[i].get("scenario"):
                continue
            plan[i] = {**plan[i], "distractor_m": round(drng.uniform(lo, hi), 2),
                       "bearing": round(drng.uniform(-half, half), 2), "negative": True}
    return plan



def distractor_view(seed: int, kind: str, distance_m: float, bearing_deg: float, cfg: Any,
                    world_distance_m: float = 60.0) -> Any:
    """A Simulator standing `distance_m` from one of the snapshot world's distractors (target
    colours on another shape), the distractor at `bearing_deg` in the camera. The world is
    snapshot_world(seed, kind, world_distance_m); distractors and approach angles are tried in a
    seeded order until a pose inside the world and free of geoms is found (RuntimeError if none).

    Why: the prompt must not fire on a red ball on a pole a few metres away; open snapshots show
    distractors only incidentally, and mostly far."""
    import dataclasses

    from services.base_driver.sim import Simulator, snapshot_world
    from shared.geometry import SE2

    spec = snapshot_world(seed, kind, world_distance_m, 0.0, cfg=cfg)  # 60 m is beyond every kind's closest
    rng = random.Random(f"ezreal-distractor-view/{seed}/{kind}/{distance_m:.3f}")
    spots = sorted({(round(pr.pos[0], 3), round(pr.pos[1], 3)) for pr in spec.primitives if pr.role == "distractor"})
    rng.shuffle(spots)
    hx, hy = spec.size_m[0] / 2 - 2.0, spec.size_m[1] / 2 - 2.0
    for dx, dy in spots:
        for _ in range(6):
            th = rng.uniform(-math.pi, math.pi)
            x, y = dx - distance_m * math.cos(th), dy - distance_m * math.sin(th)
            if abs(x) > hx or abs(y) > hy:
                continue
            pose = SE2(x, y, th - math.radians(bearing_deg))
            try:
                return Simulator(dataclasses.replace(spec, start_pose=pose), cfg)
            except RuntimeError:
                continue
    raise RuntimeError(f"no free pose {distance_m} m from a distractor in world {seed}/{kind}")



def scenario_view(item: dict[str, Any], cfg: Any) -> Any:
    """The scenario world of `item` with the robot placed `along` (a fraction) of its straight
    approach, or `before_gate_m` before its first gate's face, turned `bearing` degrees off the
    target's direction. A pose inside a gate's wall or pillar is moved back toward the start in
    1.5 m steps until it is free."""
    import dataclasses

    from services.base_driver.sim import Simulator, generate_world
    from shared.geometry import SE2

    spec = generate_world(item["seed"], item["scenario"], item["kind"], cfg)
    s = spec.start_pose
    tx, ty, _ = spec.target_position
    heading = math.atan2(ty - s.y, tx - s.x)
    along = item["along"] * spec.approach_length_m
    if item.get("before_gate_m") is not None and spec.gates:
        gate = spec.gates[0]
        along = max(0.0, gate.along_m - gate.depth_m / 2 - item["before_gate_m"])
    while True:
        pose = SE2(s.x + along * math.cos(heading), s.y + along * math.sin(heading),
                   heading + math.radians(item["bearing"]))
        try:
            return Simulator(dataclasses.replace(spec, start_pose=pose), cfg)
        except RuntimeError:
            if along <= 0.0:
                raise
            along = max(0.0, along - 1.5)



def render(item: dict[str, Any]) -> dict[str, Any]:
    """Render one planned snapshot: rgb, labels, depth, truth, intrinsics."""
    from services.base_driver.sim import SimConfig, Simulator, snapshot_world

    cfg = SimConfig()
    if item.get("scenario"):
        sim = scenario_view(item, cfg)
    elif item.get("distractor_m") is not None:
        sim = distractor_view(item["seed"], item["kind"], item["distractor_m"], item["bearing"], cfg)
    elif item.get("shown"):  # another kind's world (the prompt stays item["kind"]'s)
        dist = max(item["distance"], min_distances([item["shown"]])[item["shown"]])
        sim = Simulator(snapshot_world(item["seed"], item["shown"], dist, item["bearing"], cfg=cfg), cfg)
    else:
        sim = Simulator(snapshot_world(item["seed"], item["kind"], item["distance"], item["bearing"], cfg=cfg), cfg)
    try:
        fr = sim.render(segmentation=True)
        truth = sim.truth(fr.labels)
        truth = truth if isinstance(truth, dict) else asdict(truth)
        return {"rgb": fr.rgb.copy(), "labels": fr.labels.copy(), "truth": truth, "K": sim.intrinsics, **item}
    finally:
        sim.close()
