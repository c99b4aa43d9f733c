"""Pure parts of the long-range perception benchmark (method §10a): error, penalty, plan, aggregation.

Kept apart from ezreal/bench/range.py (rendering, encoders, files) so the metric can be tested on
hand cases in milliseconds and reused by anything else that scores bearings.

The metric (paper): e_avg = mean over images of |theta_hat - theta| if the target was detected,
pi (180 deg) if not. Decisions the paper leaves open, taken here:

- "detected" = the pipeline's visibility state is "visible" or "partial", i.e. the paper's binary
  rule "visible iff some pyramid level passes its (r, sigma) test" (services/perception/visibility.py).
  A detected view with a wrong anchor still pays its full angular error (it is not re-labelled).
- the error is the horizontal (yaw) bearing error in the camera frame, wrapped to [0, 180] deg so a
  -179 vs +179 answer counts as 2 deg, not 358 deg.
- the truth is the simulator's bearing of the target's centre (services/base_driver/sim truth).

False detections: e_avg is measured only on views that show the target, so an encoder that says
"detected" everywhere is never penalised there. Each planned target view therefore gets a
target-absent twin at the same distance, under the same prompt (plan_negatives): the same world
with the camera turned away ("turned"), another target kind's world ("other"), or a view of a
target-coloured distractor ("distractor"). A twin that still shows the prompted kind's pixels is
redrawn by the benchmark; the false-detection rate is the share of twins called detected.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from ezreal.eval.stats import mean_ci, wilson
from services.perception.visibility import PAPER_VISIBLE

DISTANCES_M: tuple[float, ...] = (10.0, 25.0, 50.0, 100.0, 150.0)
PENALTY_DEG = 180.0
DETECTED_STATES = PAPER_VISIBLE
TARGET_ROLE = "target"
NEGATIVE_ROLES: tuple[str, ...] = ("turned", "other", "distractor")
TURNED_MIN_DEG = 75.0   # a turned-away view puts the target at least this far off the optical axis

# Variant -> the perception Options fields it changes (services/perception/pipeline.py). "full" is the
# paper-faithful configuration; "refined" is the project's extension (saliency-weighted centroid).
VARIANTS: dict[str, dict[str, bool]] = {
    "full": {},
    "no-pyramid": {"pyramid": False},
    "no-amplification": {"amplification": False},
    "no-fusion": {"hierarchical": False},
    "refined": {"refined": True},
}
VARIANT_LABELS: dict[str, str] = {
    "full": "full method",
    "no-pyramid": "w/o pyramid",
    "no-amplification": "w/o amplification",
    "no-fusion": "w/o hierarchical fusion",
    "refined": "refined direction (ext.)",
}

# The paper's ablation, e_avg in degrees at 10/25/50/100/150 m (method §10a). The paper has no
# refined-direction variant; its encoder is CLIP on real/sim images, not ours.
PAPER_E_AVG: dict[str, tuple[float, ...]] = {
    "full": (26.0, 30.5, 35.0, 42.5, 51.0),
    "no-pyramid": (25.4, 36.5, 60.0, 95.0, 130.0),
    "no-amplification": (26.5, 33.0, 50.5, 70.0, 100.5),
    "no-fusion": (27.0, 34.0, 42.0, 55.0, 70.5),
}


def angle_error_deg(a_deg: float, b_deg: float) -> float:
    """|a - b| wrapped to [0, 180]: bearings near +-180 deg must not count as a full turn apart."""
    d = (a_deg - b_deg + 180.0) % 360.0 - 180.0
    return abs(d)


def is_detected(state: str) -> bool:
    """The paper's binary rule on the project's three states: anything but "occluded"."""
    return state in DETECTED_STATES


def penalised_error_deg(bearing_hat_deg: float | None, bearing_truth_deg: float, detected: bool) -> float:
    """The per-image term of e_avg: the wrapped error if detected, 180 deg if not (or no estimate)."""
    if not detected or bearing_hat_deg is None or not math.isfinite(bearing_hat_deg):
        return PENALTY_DEG
    return angle_error_deg(bearing_hat_deg, bearing_truth_deg)


def e_avg(errors: Iterable[float]) -> float | None:
    """Mean penalised error; None for no images (a cell that was not measured, not a zero)."""
    vals = list(errors)
    return sum(vals) / len(vals) if vals else None


@dataclass(frozen=True)
class View:
    """One planned image: where the target stands in the camera and which world renders it."""

    target: str
    distance_m: float
    index: int
    seed: int
    bearing_deg: float
    prompt: str
    lighting: Lighting
    role: str = TARGET_ROLE   # "target", or a NEGATIVE_ROLES kind (target-absent)
    shown: str = ""           # role "other": the target kind whose world is rendered

    @property
    def negative(self) -> bool:
        return self.role != TARGET_ROLE


@dataclass(frozen=True)
class Lighting:
    """One view's light: the sun (direction, strength, colour), the ambient fill, camera exposure.

    The simulator's world has one directional sun and MuJoCo's headlight (the ambient fill); the
    benchmark scales and turns them per view, then applies an exposure gain to the whole image (the
    painted sky included, which no scene light reaches). Identity = the simulator's own lighting.
    """

    sun: float = 1.0            # x the sun's diffuse intensity
    ambient: float = 1.0        # x the headlight's ambient + diffuse (shadow-side brightness)
    azimuth_deg: float | None = None   # sun direction; None keeps the world's
    elevation_deg: float | None = None
    warmth: float = 0.0         # > 0 orange (evening), < 0 blue (morning): tints the sun
    exposure: float = 1.0       # x every pixel, clipped

    @property
    def is_identity(self) -> bool:
        return self == Lighting()


def bearings(m: int, half_fov_deg: float, margin_deg: float, rng: random.Random) -> list[float]:
    """m bearings stratified across the usable FOV (one per equal slot, jittered inside it), then
    shuffled: the views cover the whole image width, not a cluster near the centre."""
    half = max(half_fov_deg - margin_deg, 0.0)
    if m <= 0:
        return []
    width = 2.0 * half / m
    out = [-half + (i + rng.uniform(0.15, 0.85)) * width for i in range(m)]
    rng.shuffle(out)
    return [round(b, 3) for b in out]


def lighting(rng: random.Random, strength: float) -> Lighting:
    """A lighting draw around the simulator's own; strength 0 gives exactly the simulator's."""
    if strength <= 0:
        return Lighting()
    return Lighting(
        sun=round(math.exp(rng.uniform(-0.7, 0.3) * strength), 4),       # overcast ... bright noon
        ambient=round(math.exp(rng.uniform(-0.5, 0.3) * strength), 4),
        azimuth_deg=round(rng.uniform(0.0, 360.0), 2),
        elevation_deg=round(rng.uniform(15.0, 70.0), 2),                  # low evening ... high noon sun
        warmth=round(rng.uniform(-0.15, 0.15) * strength, 4),
        exposure=round(math.exp(rng.uniform(-0.35, 0.2) * strength), 4),   # under ... slightly over
    )


def plan_views(targets: Sequence[str], distances: Sequence[float], views: int, seed_start: int,
               half_fov_deg: float, prompts: dict[str, Sequence[str]], margin_deg: float = 6.0,
               lighting_strength: float = 1.0) -> list[View]:
    """Every (target, distance, view) with its own world seed: deterministic from seed_start.

    Seeds are seed_start + a running index, so no two views share a world (different layouts,
    occluders, distractors) and a rerun with the same arguments renders the same images. The
    prompt cycles through the target kind's prompt list (zero-shot wording varies per view).
    """
    out: list[View] = []
    k = 0
    for target in targets:
        for dist in distances:
            rng = random.Random(f"ezreal-bench-range/{seed_start}/{target}/{dist:.3f}")
            bs = bearings(views, half_fov_deg, margin_deg, rng)
            plist = list(prompts[target])
            for i in range(views):
                out.append(View(target, float(dist), i, seed_start + k, bs[i], plist[i % len(plist)],
                                lighting(rng, lighting_strength)))
                k += 1
    return out


def plan_negatives(views: Sequence[View], kinds: Sequence[str], roles: Sequence[str] = NEGATIVE_ROLES
                   ) -> list[View]:
    """One target-absent twin per planned view, its role cycling through `roles` in plan order.

    The twin keeps the view's distance, prompt, lighting and seed (the same world for "turned" and
    "distractor"); "turned" puts the target 75-180 deg off the axis, "other" renders the world of
    another kind (cycled) at that distance, "distractor" stands that far from a distractor with it
    at the view's bearing. Deterministic from the views.
    """
    out: list[View] = []
    for k, v in enumerate(views):
        if not roles:
            break
        role = roles[k % len(roles)]
        if role not in NEGATIVE_ROLES:
            raise ValueError(f"negative view kind {role!r}: use {', '.join(NEGATIVE_ROLES)}")
        rng = random.Random(f"ezreal-bench-range-negative/{v.seed}/{role}")
        bearing, shown = v.bearing_deg, ""
        if role == "turned":
            bearing = round(rng.uniform(TURNED_MIN_DEG, 180.0) * rng.choice((-1, 1)), 3)
        elif role == "other":
            others = [t for t in kinds if t != v.target]
            if not others:
                continue
            shown = others[(v.index + k) % len(others)]
        out.append(View(v.target, v.distance_m, v.index, v.seed, bearing, v.prompt, v.lighting, role, shown))
    return out


def snapshot_distance_m(distance_m: float, target_radius_m: float, measure: str = "edge") -> float:
    """Distance from the target's footprint centre that puts the camera `distance_m` away.

    "edge" (default) measures to the near edge of the footprint: the library's footprint has a 15 m
    half-extent, so "10 m from its centre" would put the camera inside the building; "centre" is the
    simulator's own snapshot convention.
    """
    if measure == "centre":
        return float(distance_m)
    if measure == "edge":
        return float(distance_m) + float(target_radius_m)
    raise ValueError(f"distance measure {measure!r}: use edge or centre")


def aggregate(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows (one per view x encoder x variant) -> one cell per (encoder, variant, distance).

    A cell holds e_avg with its 95 % normal interval (clipped to [0, 180]), the detection rate
    (Wilson interval), and the mean error over detected views only (so a low e_avg can be told
    apart from "always detected but imprecise" versus "precise when it fires").
    """
    keys: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    negs: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["encoder"], r["variant"], float(r["distance_m"]))
        if r.get("role", TARGET_ROLE) == TARGET_ROLE:
            keys.setdefault(key, []).append(r)
        elif r.get("target_absent", True):
            negs.setdefault(key, []).append(r)
    cells = []
    for key in dict.fromkeys([*keys, *negs]):
        enc, var, dist = key
        rs, ns = keys.get(key, []), negs.get(key, [])
        pen = [float(r["penalised_error_deg"]) for r in rs]
        det = [r for r in rs if r["detected"]]
        cells.append({
            "encoder": enc, "variant": var, "distance_m": dist, "n": len(rs),
            "e_avg": e_avg(pen), "e_avg_ci": _clipped(mean_ci(pen)),
            "detection_rate": wilson(len(det), len(rs)) if rs else (None, None, None),
            "error_detected_deg": e_avg(float(r["abs_error_deg"]) for r in det),
            **false_detections(ns),
        })
    return cells


def false_detections(negatives: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """False-detection rate (Wilson interval) over target-absent rows, overall and per role."""
    if not negatives:
        return {"n_negative": 0, "false_detection_rate": (None, None, None), "false_detection_by_role": {}}
    by_role: dict[str, list[bool]] = {}
    for r in negatives:
        by_role.setdefault(r["role"], []).append(bool(r["detected"]))
    return {"n_negative": len(negatives),
            "false_detection_rate": wilson(sum(bool(r["detected"]) for r in negatives), len(negatives)),
            "false_detection_by_role": {k: (sum(v) / len(v), len(v)) for k, v in by_role.items()}}


def _clipped(ci: tuple[float | None, float | None, float | None]) -> tuple[float | None, ...]:
    """A normal interval clipped to e_avg's range [0, 180]: with few views and the 180 penalty the
    raw interval spills past both ends, which no mean of values in [0, 180] can reach."""
    m, lo, hi = ci
    if m is None or lo is None or hi is None:
        return ci
    return m, max(0.0, lo), min(PENALTY_DEG, hi)


def best_variant(cells: Sequence[dict[str, Any]], encoder: str, distance: float) -> str | None:
    """The variant with the lowest e_avg in one (encoder, distance) column (ties: first in VARIANTS)."""
    cands = [c for c in cells if c["encoder"] == encoder and c["distance_m"] == distance and c["e_avg"] is not None]
    if not cands:
        return None
    order = list(VARIANTS)
    cands.sort(key=lambda c: (round(c["e_avg"], 6), order.index(c["variant"]) if c["variant"] in order else 99))
    return cands[0]["variant"]
