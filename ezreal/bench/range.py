"""`ezreal bench range`: long-range perception, the paper's e_avg ablation (method §10a).

For each target kind and each distance (10, 25, 50, 100, 150 m) M views are rendered in simulated
snapshot worlds, each from its own world seed (own layout, distractors in the target's colours,
the other target kinds as landmarks), with the target's bearing stratified across the camera's
FOV and a per-view lighting draw. Every view is rendered ONCE; every encoder and every variant
(full, no-pyramid, no-amplification, no-fusion, refined) then runs the shipped perception core
(services/perception/pipeline.py) on that same frame. The tiles are encoded once per frame and
encoder (FrameCache): the variants differ only after the encoder, so this changes no result.

Metric: e_avg = mean penalised angular error in degrees: the wrapped |bearing_hat - bearing_truth|
when the view is "detected" (visibility visible or partial = the paper's "some level passes"), 180
when not. Rules and their reasons: ezreal/eval/range_eval.py.

Decisions, each an option: distance is measured to the near edge of the target's footprint
(--distance-from); the clear corridor the world generator keeps along the line of sight is
narrowed (--corridor-m) so buildings, trees and shrubs can partly hide the target; a view where
less than --min-visible-fraction of the target's in-frame part is unoccluded is redrawn from
another seed (it has no right answer). Lighting: per view the world's sun is turned (azimuth, elevation), scaled and
tinted, the ambient fill scaled, and the camera's exposure varied (ezreal/eval/range_eval.py Lighting);
--lighting 0 keeps the simulator's own light rig.

False detections: every target view gets one target-absent twin at the same distance under the
same prompt (--negatives: the camera turned away, another target kind's world, a target-coloured
distractor; ezreal/eval/range_eval.py plan_negatives), and the report gives the false-detection rate
beside the detection rate. --render-cache DIR keeps every rendered view so that candidate encoders
are compared on the very same frames without re-rendering. OUT/range_<D>m.png shows the missed and
the hardest detected views at the farthest distance (--gallery-encoder). The report's "threshold
frontier" says what the thresholds alone could buy on these views (ezreal/eval/threshold_frontier.py,
from each row's per-level r and sigma): whether a miss of the goals is the encoder's or the thresholds'.

Writes OUT/range.md (e_avg per encoder/variant and distance beside the paper's numbers, detection
and false-detection rates, the threshold frontier, per-target figures), OUT/range.csv (one row per view per
encoder per variant, with §4's per-level r and sigma, the anchor tile's own raw score and its
fine tiles' raw scores), OUT/range.png
(e_avg against distance, one line per variant, one panel per encoder) and OUT/range.json, the object
--json prints (written and printed before the picture: a plotting error is only a warning).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import pickle
import statistics
import sys
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ezreal import progress
from ezreal.argtypes import fraction, non_negative, positive
from ezreal.eval import range_eval as rev
from ezreal.eval import threshold_frontier
from ezreal.eval.figures import save_figure
from ezreal.eval.provenance import git_commit

# World seeds disjoint from the compact encoder's training (0..), held-out (100_000..) and calibration
# (200_000..) frames and from the tests' (900_000..): the benchmark never scores a training image.
SEED_START = 300_000
REDRAW_STRIDE = 50_000        # redraw k of a view uses seed + k * stride
DEFAULT_CORRIDOR_M = 3.0


def register(sub: argparse._SubParsersAction) -> None:
    from ezreal.common import add_config_arguments

    p = sub.add_parser("range", help="long-range perception: e_avg per distance, encoder and ablation",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--views", type=int, default=8, help="views per target kind and distance, M (default %(default)s)")
    p.add_argument("--distances", default=",".join(f"{d:g}" for d in rev.DISTANCES_M),
                   help="comma list of distances in m (default %(default)s)")
    p.add_argument("--targets", default="", help="comma list of target kinds (default: every kind the sim has)")
    p.add_argument("--encoders", default="compact,oracle",
                   help="comma list of compact, oracle, hf:<folder-or-cached-name> (default %(default)s)")
    p.add_argument("--variants", default=",".join(rev.VARIANTS), help="comma list (default %(default)s)")
    p.add_argument("--seed-start", type=int, default=SEED_START, help="first world seed (default %(default)s)")
    p.add_argument("--lighting", type=non_negative, default=1.0,
                   help="strength of the per-view lighting draw (sun, ambient, exposure), 0 = the sim's own "
                        "(default %(default)s)")
    p.add_argument("--corridor-m", type=positive, default=DEFAULT_CORRIDOR_M,
                   help="half-width of the clear corridor along the line of sight, m; the generator's own "
                        "value keeps occluders out entirely (default %(default)s, min 2)")
    p.add_argument("--min-visible-fraction", type=fraction, default=0.25,
                   help="redraw a view when less than this share of the target's in-frame part is "
                        "unoccluded (default %(default)s)")
    p.add_argument("--max-redraws", type=int, default=6, help="redraws per view before keeping it anyway")
    p.add_argument("--distance-from", choices=("edge", "centre"), default="edge",
                   help="measure distance to the footprint's near edge or its centre (default %(default)s)")
    p.add_argument("--negatives", default=",".join(rev.NEGATIVE_ROLES),
                   help="target-absent twin per view, kinds cycled: comma list of turned, other, distractor; "
                        "'none' = no negatives (default %(default)s)")
    p.add_argument("--render-cache", type=Path, default=None, metavar="DIR",
                   help="keep rendered views here and reuse them (compare encoders on the same frames)")
    p.add_argument("--gallery-encoder", default=None,
                   help="encoder whose missed / hardest detected views at the farthest distance are drawn in "
                        "OUT/range_<D>m.png (default: the first encoder other than oracle)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (one GL context each; default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch/OpenCV threads per process (default %(default)s)")
    p.add_argument("--out", type=Path, default=Path("out/bench_range"), help="output folder (default %(default)s)")
    p.add_argument("--tiny", action="store_true",
                   help="CI smoke configuration: one view per distance, one target kind")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    add_config_arguments(p)
    p.set_defaults(func=_run)


# --- one frame, many variants ------------------------------------------------------------------


class FrameCache:
    """Wraps an encoder so one frame's tiles are encoded once for all variants.

    The variants change only fusion, direction and which levels exist; the tile embeddings of a
    frame are the same for all of them (every encoder is deterministic per tile, in eval mode). The
    first call of a frame encodes every tile asked for; a later call on the SAME image object whose
    boxes are all known (the full pyramid again, or the no-pyramid variant's coarse level, a subset)
    is served from the cache. Any other call goes to the encoder.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.name = inner.name
        self.score_mode = inner.score_mode
        self.timing: dict[str, float] = {"preprocess_ms": 0.0, "forward_ms": 0.0}
        self.hits = 0
        self.misses = 0
        self.new_frame(None)

    def __getattr__(self, item: str) -> Any:  # input_size, background, ... as the encoder has them
        return getattr(self.inner, item)

    def new_frame(self, image: np.ndarray | None) -> None:
        self._image = image
        self._emb: np.ndarray | None = None
        self._index: dict[tuple[int, int, int, int], int] = {}

    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: Any = None) -> np.ndarray:
        keys = [tuple(int(v) for v in b) for b in np.asarray(boxes)]
        if self._emb is not None and image is self._image:
            idx = [self._index.get(k) for k in keys]
            if all(i is not None for i in idx):
                self.hits += 1
                self.timing = {"preprocess_ms": 0.0, "forward_ms": 0.0}
                return self._emb[np.asarray(idx, dtype=np.int64)]
        self.misses += 1
        emb = self.inner.encode_tiles(image, boxes, aux)
        self.timing = dict(self.inner.timing)
        self._image, self._emb = image, emb
        self._index = {k: i for i, k in enumerate(keys)}
        return emb

    def encode_text(self, prompt: str) -> np.ndarray:
        return self.inner.encode_text(prompt)

    def score(self, emb: np.ndarray, prompt: str, aux: Any = None) -> np.ndarray:
        return self.inner.score(emb, prompt, aux)


@dataclass
class Rendered:
    """One rendered view and its ground truth (camera frame, degrees)."""

    rgb: np.ndarray
    labels: np.ndarray
    K: Any
    bearing_truth_deg: float
    visible_px: int | None
    visible_fraction: float | None      # the sim's truth: in the frame and unoccluded
    unoccluded_fraction: float | None   # of the in-frame part, the unoccluded share (redraw rule)
    seed: int
    redraws: int
    render_s: float


def _field(truth: Any, *names: str) -> Any:
    """A truth field whether the simulator returns a dict or a dataclass (first name present)."""
    d = truth if isinstance(truth, dict) else (asdict(truth) if is_dataclass(truth) else vars(truth))
    for n in names:
        if n in d and d[n] is not None:
            return d[n]
    return None


def apply_exposure(rgb: np.ndarray, exposure: float) -> np.ndarray:
    """The camera's exposure: every pixel x gain, clipped (identity at 1)."""
    if exposure == 1.0:
        return rgb
    return np.clip(rgb.astype(np.float32) * exposure + 0.5, 0, 255).astype(np.uint8)


def apply_scene_lighting(model: Any, data: Any, light: rev.Lighting) -> None:
    """Scale, tint and turn the world's lights in a freshly built model (before its first render).

    The sun is the model's first directional light; the headlight is MuJoCo's camera-attached
    fill. Segmentation ignores lighting, so the labels and the truth do not change.
    """
    import mujoco

    hl = model.vis.headlight
    hl.ambient[:] = np.clip(np.asarray(hl.ambient) * light.ambient, 0.0, 1.0)
    hl.diffuse[:] = np.clip(np.asarray(hl.diffuse) * light.ambient, 0.0, 1.0)
    if model.nlight == 0:
        return
    tint = np.array([1.0 + light.warmth, 1.0, 1.0 - light.warmth])
    model.light_diffuse[0] = np.clip(model.light_diffuse[0] * light.sun * tint, 0.0, 1.0)
    if light.azimuth_deg is not None and light.elevation_deg is not None:
        az, el = math.radians(light.azimuth_deg), math.radians(light.elevation_deg)
        model.light_dir[0] = [-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el)]
    mujoco.mj_kinematics(model, data)   # the scene reads the lights' world directions from data


def unoccluded_fraction(sim: Any) -> float | None:
    """Of the target's sample points that fall inside the image, the share no world geom hides.

    The sim's truth.target_visible_fraction counts points outside the frame as not visible too, so
    a 29 m water tower seen from 15 m (its tank above the frame) reads 0.26 although nothing hides
    it. The redraw rule is about occlusion, so it uses the in-frame share, from the same ray
    sampler (services/base_driver/sim/visibility.py) through public parts of the simulator.
    """
    from services.base_driver.sim.mjcf import ROBOT_BODY
    from services.base_driver.sim.scenarios import target_sampler
    from services.base_driver.sim.visibility import VisibilityProbe

    probe = VisibilityProbe(sim.model, sim.data, target_sampler(sim.spec, sim.cfg),
                            exclude_body=sim.model.body(ROBOT_BODY).id)
    T_wc = sim.camera_pose()
    pts, on, vis = probe.sample(T_wc.t)
    pc = T_wc.inverse().apply(pts)
    K = sim.intrinsics
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K.fx * pc[:, 0] / z + K.cx
        v = K.fy * pc[:, 1] / z + K.cy
    inside = (z > 0) & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height) & on
    n = int(inside.sum())
    return float((vis & inside).sum()) / n if n else None


def render_view(view: rev.View, sim_cfg: Any, distance_from: str, min_visible_fraction: float,
                max_redraws: int) -> Rendered:
    """Render a planned view; redraw from another seed while the target is mostly hidden."""
    from services.base_driver.sim import TARGET_KINDS, Simulator, snapshot_world

    if view.negative:
        return render_negative(view, sim_cfg, distance_from, max_redraws)
    t0 = time.perf_counter()
    radius = TARGET_KINDS[view.target].radius_m
    dist = rev.snapshot_distance_m(view.distance_m, radius, distance_from)
    last_error: Exception | None = None
    for k in range(max_redraws + 1):
        seed = view.seed + k * REDRAW_STRIDE
        spec = snapshot_world(seed, view.target, dist, view.bearing_deg, cfg=sim_cfg)
        try:
            sim = Simulator(spec, sim_cfg)
        except RuntimeError as exc:   # e.g. the start pose touches a geom: draw another world
            last_error = exc
            continue
        try:
            if not view.lighting.is_identity:
                apply_scene_lighting(sim.model, sim.data, view.lighting)
            fr = sim.render(segmentation=True)
            truth = sim.truth(fr.labels)
            unocc = unoccluded_fraction(sim)
            rgb, labels, K = np.ascontiguousarray(fr.rgb).copy(), np.ascontiguousarray(fr.labels).copy(), sim.intrinsics
        finally:
            sim.close()
        bearing = math.degrees(float(_field(truth, "target_bearing_camera")))
        frac = _field(truth, "target_visible_fraction")
        px = _field(truth, "target_visible_px")
        if unocc is None and px is not None:   # no sample point in the frame: judge by the pixels
            unocc = 1.0 if px > 0 else 0.0
        if unocc is None or unocc >= min_visible_fraction or k == max_redraws:
            return Rendered(apply_exposure(rgb, view.lighting.exposure), labels, K, bearing,
                            None if px is None else int(px), None if frac is None else float(frac),
                            unocc, seed, k, time.perf_counter() - t0)
    raise RuntimeError(f"view {view.target}/{view.distance_m:g} m/{view.index}: no usable world in "
                       f"{max_redraws + 1} draws (last: {last_error})")


def render_negative(view: rev.View, sim_cfg: Any, distance_from: str, max_redraws: int) -> Rendered:
    """Render a target-absent twin (role turned / other / distractor); redraw from another seed while
    any pixel of the prompted kind is in view (another world's landmark, the library's corner).
    visible_px holds the prompted kind's pixel count: 0 unless every draw showed some."""
    from ezreal.training.renderer import distractor_view
    from services.base_driver.sim import LABEL, TARGET_KINDS, Simulator, snapshot_world

    t0 = time.perf_counter()
    last: Rendered | None = None
    for k in range(max_redraws + 1):
        seed = view.seed + k * REDRAW_STRIDE
        try:
            if view.role == "distractor":
                sim = distractor_view(seed, view.target, view.distance_m, view.bearing_deg, sim_cfg)
            else:
                kind = view.shown if view.role == "other" else view.target
                dist = rev.snapshot_distance_m(view.distance_m, TARGET_KINDS[kind].radius_m, distance_from)
                sim = Simulator(snapshot_world(seed, kind, dist, view.bearing_deg, cfg=sim_cfg), sim_cfg)
        except (RuntimeError, ValueError):   # no free pose / too close for that kind: another world
            continue
        try:
            if not view.lighting.is_identity:
                apply_scene_lighting(sim.model, sim.data, view.lighting)
            fr = sim.render(segmentation=True)
            rgb, labels, K = np.ascontiguousarray(fr.rgb).copy(), np.ascontiguousarray(fr.labels).copy(), sim.intrinsics
        finally:
            sim.close()
        px = int((labels == LABEL[view.target]).sum())
        last = Rendered(apply_exposure(rgb, view.lighting.exposure), labels, K, math.nan, px, None, None, seed, k,
                        time.perf_counter() - t0)
        if px == 0:
            return last
    if last is None:
        raise RuntimeError(f"negative view {view.role} {view.target}/{view.distance_m:g} m/{view.index}: "
                           f"no usable world in {max_redraws + 1} draws")
    return last


def cached_render(view: rev.View, sim_cfg: Any, settings: dict[str, Any]) -> Rendered:
    """render_view through the optional on-disk cache (settings["render_cache"]), keyed by everything
    the frame depends on: the view, the sim config and the redraw rules."""
    args = (view, sim_cfg, settings["distance_from"], settings["min_visible_fraction"], settings["max_redraws"])
    folder = settings.get("render_cache")
    if not folder:
        return render_view(*args)
    key = json.dumps({"format": 1, "view": asdict(view), "sim": sim_cfg.model_dump(mode="json"),
                      "distance_from": settings["distance_from"], "min_visible": settings["min_visible_fraction"],
                      "max_redraws": settings["max_redraws"]}, sort_keys=True, default=str)
    path = Path(folder) / f"{hashlib.sha1(key.encode()).hexdigest()[:24]}.pkl.z"
    if path.is_file():
        r = _load_cached(path)
        if r is not None:
            r.render_s = 0.0
            return r
    r = render_view(*args)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{id(r)}")
    tmp.write_bytes(zlib.compress(pickle.dumps(r, protocol=pickle.HIGHEST_PROTOCOL), 3))
    tmp.replace(path)
    return r


def _load_cached(path: Path) -> Rendered | None:
    """A cached view, or None (the caller renders it afresh and overwrites the entry) when the file
    is unreadable or does not hold a well-formed Rendered.

    Found in review: a truncated or corrupt entry (a run killed mid-write by another tool, a full
    disk) ended the whole benchmark with zlib.error, and a pickle of another shape would have been
    scored as if it were the view."""
    try:
        r = pickle.loads(zlib.decompress(path.read_bytes()))
    except Exception as exc:  # zlib.error, UnpicklingError, EOFError, AttributeError, ...: not a view
        print(f"bench range: re-rendering the unreadable cached view {path.name} ({type(exc).__name__})",
              file=sys.stderr)
        return None
    ok = (isinstance(r, Rendered) and isinstance(r.rgb, np.ndarray) and r.rgb.ndim == 3 and r.rgb.shape[2] == 3
          and isinstance(r.labels, np.ndarray) and r.labels.shape == r.rgb.shape[:2])
    if not ok:
        print(f"bench range: re-rendering the malformed cached view {path.name}", file=sys.stderr)
        return None
    return r


class Evaluator:
    """Every encoder x variant pipeline, built once per process; evaluates one rendered view."""

    def __init__(self, encoders: Sequence[str], variants: Sequence[str], pc: Any, threads: int = 1) -> None:
        import dataclasses

        import cv2
        import torch

        from services.perception.encoders import make_encoder
        from services.perception.pipeline import Options, Pipeline

        torch.set_num_threads(max(1, threads))
        cv2.setNumThreads(max(1, threads))
        self.variants = list(variants)
        self.caches: dict[str, FrameCache] = {}
        self.pipes: dict[str, dict[str, Any]] = {}
        for name in encoders:
            cache = FrameCache(make_encoder(name, pc))
            base = Options.from_config(pc, name)
            # "full" is the paper's configuration whatever the config file's ablation switches say.
            base = dataclasses.replace(base, pyramid=True, amplification=True, hierarchical=True, refined=False)
            self.caches[name] = cache
            self.pipes[name] = {v: Pipeline(cache, dataclasses.replace(base, **rev.VARIANTS[v])) for v in self.variants}

    def evaluate(self, view: rev.View, r: Rendered) -> tuple[list[dict[str, Any]], dict[str, dict[str, float]]]:
        from services.base_driver.sim import CLASS_NAMES
        from services.perception.encoders.base import FrameAux

        aux = FrameAux(labels=r.labels, classes=list(CLASS_NAMES), target_kind=view.target)
        rows, timing = [], {}
        for name, pipes in self.pipes.items():
            cache = self.caches[name]
            cache.new_frame(r.rgb)
            t_enc = time.perf_counter()
            first_ms = None
            # "full" first when present so its run is the uncached one that the frame rate reports.
            order = sorted(pipes, key=lambda v: v != "full")
            for variant in order:
                t0 = time.perf_counter()
                res = pipes[variant].run(r.rgb, view.prompt, r.K, aux)
                if first_ms is None:
                    first_ms = (time.perf_counter() - t0) * 1e3
                hat = math.degrees(res.bearing_camera)
                det = rev.is_detected(res.visibility)
                neg = view.negative
                rows.append({
                    "encoder": name, "variant": variant, "target": view.target, "distance_m": view.distance_m,
                    "view": view.index, "role": view.role, "shown_kind": view.shown or view.target,
                    "target_absent": (r.visible_px == 0) if neg else False,
                    "seed": r.seed, "redraws": r.redraws, "prompt": view.prompt,
                    "bearing_planned_deg": view.bearing_deg,
                    "bearing_truth_deg": None if neg else round(r.bearing_truth_deg, 4),
                    "bearing_hat_deg": round(hat, 4), "visibility": res.visibility, "detected": det,
                    "abs_error_deg": None if neg else round(rev.angle_error_deg(hat, r.bearing_truth_deg), 4),
                    "penalised_error_deg": (None if neg else
                                            round(rev.penalised_error_deg(hat, r.bearing_truth_deg, det), 4)),
                    "anchor_row": res.anchor[0], "anchor_col": res.anchor[1],
                    "anchor_score": round(res.anchor_score, 5),
                    # §4's per-level evidence, finest first (threshold_frontier reads them)
                    "level_r": ";".join(f"{st.r:.5g}" for st in res.stats),
                    "level_sigma": ";".join(f"{st.sigma:.5g}" for st in res.stats),
                    # the anchor tile's own raw score and its fine tiles' raw scores, best first: whether
                    # a detection rests on one fine tile (a far target) or on many, and whether the
                    # tile that sees the whole of it agrees (docs/results_range.md, the kiosk)
                    "anchor_raw": round(float(res.raw[-1][res.anchor]), 5),
                    "anchor_fine_scores": ";".join(f"{x:.4g}" for x in res.target_box_scores),
                    "target_visible_px": r.visible_px,
                    "target_visible_fraction": None if r.visible_fraction is None else round(r.visible_fraction, 4),
                    "target_unoccluded_fraction": (None if r.unoccluded_fraction is None
                                                   else round(r.unoccluded_fraction, 4)),
                    **{f"light_{k}": v for k, v in asdict(view.lighting).items()},
                })
            timing[name] = {"all_variants_s": time.perf_counter() - t_enc, "full_ms": first_ms or 0.0}
        return rows, timing


# --- process pool ------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _settings(args: argparse.Namespace, encoders: list[str], variants: list[str]) -> dict[str, Any]:
    return {"config": args.config, "overrides": list(args.overrides), "encoders": encoders, "variants": variants,
            "threads": args.threads, "corridor_m": args.corridor_m, "distance_from": args.distance_from,
            "min_visible_fraction": args.min_visible_fraction, "max_redraws": args.max_redraws,
            "render_cache": str(args.render_cache) if args.render_cache else None}


def _configs(settings: dict[str, Any]) -> tuple[Any, Any]:
    """(perception config, sim config) from the same config files the services read."""
    from services.base_driver.sim import SimConfig
    from services.perception.config import load
    from shared.config import load_config, section

    cfg = load_config(settings["config"], settings["overrides"])
    pc = load(cfg)
    sim_cfg = section(cfg, "sim", SimConfig)
    if settings["corridor_m"] is not None:
        world = sim_cfg.world.model_copy(update={"corridor_half_width_m": max(2.0, float(settings["corridor_m"]))})
        sim_cfg = sim_cfg.model_copy(update={"world": world})
    return pc, sim_cfg


def _init_worker(settings: dict[str, Any]) -> None:
    import os

    from shared.allocator import keep_freed_memory

    keep_freed_memory()  # a spawned worker does not pass through ezreal.cli's main
    os.environ.setdefault("MUJOCO_GL", "egl")
    pc, sim_cfg = _configs(settings)
    _WORKER.update(settings=settings, sim_cfg=sim_cfg,
                   evaluator=Evaluator(settings["encoders"], settings["variants"], pc, settings["threads"]))


def _work(view: rev.View) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    r = cached_render(view, _WORKER["sim_cfg"], _WORKER["settings"])
    rows, timing = _WORKER["evaluator"].evaluate(view, r)
    return rows, {"render_s": r.render_s, "redraws": r.redraws, "encoders": timing}


def evaluate_views(views: Sequence[rev.View], settings: dict[str, Any], jobs: int = 1,
                   progress: Callable[[int, int], None] | None = None
                   ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Rows and per-view timings of every view, in plan order, in this process or in `jobs` workers."""
    results: list[tuple[list[dict[str, Any]], dict[str, Any]] | None] = [None] * len(views)
    if jobs <= 1:
        _init_worker(settings)
        for i, v in enumerate(views):
            results[i] = _work(v)
            if progress:
                progress(i + 1, len(views))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(settings,)) as pool:
            futs = {pool.submit(_work, v): i for i, v in enumerate(views)}
            for n, fut in enumerate(as_completed(futs), 1):
                results[futs[fut]] = fut.result()
                if progress:
                    progress(n, len(views))
    rows = [row for res in results if res for row in res[0]]
    timings = [res[1] for res in results if res]
    return rows, timings


# --- outputs -----------------------------------------------------------------------------------


def cost_summary(timings: Sequence[dict[str, Any]], encoders: Sequence[str], n_variants: int) -> dict[str, Any]:
    """Render cost and, per encoder, the full pipeline's frame rate and the cost of all variants."""
    out: dict[str, Any] = {}
    if timings:
        # Found in review: a view served from --render-cache carries render_s 0 (cached_render), and
        # those zeros were averaged in: with half the views cached the render cost read half of what
        # a render costs and the rate twice. The render figures are over the views rendered here.
        r = [t["render_s"] for t in timings if t["render_s"] > 0]
        out["render_s_per_view"] = statistics.mean(r) if r else None
        out["render_views_per_s"] = len(r) / sum(r) if r else None
        out["cached_views"] = len(timings) - len(r)
        out["redraws"] = sum(t["redraws"] for t in timings)
    for e in encoders:
        full = [t["encoders"][e]["full_ms"] for t in timings if e in t["encoders"]]
        allv = [t["encoders"][e]["all_variants_s"] for t in timings if e in t["encoders"]]
        if not full:
            continue
        med = statistics.median(full)
        out[e] = {"full_ms_median": med, "frames_per_s": 1e3 / med if med > 0 else None,
                  "all_variants_s_per_view": statistics.mean(allv),
                  "views_per_s_all_variants": len(allv) / sum(allv) if sum(allv) > 0 else None,
                  "variants": n_variants}
    return out


def _cell(cells: Sequence[dict[str, Any]], enc: str, var: str, dist: float) -> dict[str, Any] | None:
    return next((c for c in cells if c["encoder"] == enc and c["variant"] == var and c["distance_m"] == dist), None)


def _f(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _pct(share: float) -> str:
    """A share in %, with a decimal below 1 % so one hit in 200 does not print as 0."""
    p = 100.0 * share
    return f"{p:.1f}" if 0.0 < p < 1.0 else f"{p:.0f}"


def _variant_rows(cells: Sequence[dict[str, Any]], encoders: Sequence[str], variants: Sequence[str],
                  distances: Sequence[float], fmt: Any) -> list[str]:
    """One table row per encoder and variant: `fmt(cell)` per distance, "–" where there is no cell."""
    rows = []
    for enc in encoders:
        for var in variants:
            txt = []
            for d in distances:
                c = _cell(cells, enc, var, d)
                txt.append("–" if not c else fmt(c))
            rows.append(f"| {enc} | {var} | {' | '.join(txt)} |")
    return rows


def markdown(cells: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]], encoders: Sequence[str],
             variants: Sequence[str], distances: Sequence[float], meta: dict[str, Any]) -> str:
    """The tables of range.md: ours beside the paper's, detection rates, per-target full-method e_avg."""
    dh = " | ".join(f"{d:g} m" for d in distances)
    sep = "|---" * (len(distances) + 3) + "|"
    paper_cols = [rev.DISTANCES_M.index(d) if d in rev.DISTANCES_M else None for d in distances]
    out = ["# Long-range perception: e_avg (deg) by distance", "",
           f"Command: `{meta['command']}`  ", f"Commit: {meta.get('commit', 'unknown')}  ",
           f"Views per target kind and distance: {meta['views']}; target kinds: "
           f"{', '.join(meta['targets'])}; {meta['n_views']} rendered views ({meta.get('n_negative', 0)} "
           f"target-absent); wall time {meta['wall_s']:.0f} s.", "",
           "Cell = ours (paper). e_avg = mean over views of |bearing error| if detected (visibility visible or "
           "partial), 180 if not. Paper: its CLIP pipeline on its own images (method §10a); it has no refined variant.",
           "", f"| encoder | variant | {dh} | mean |", sep]
    for enc in encoders:
        for var in variants:
            vals, txt = [], []
            for d, pc in zip(distances, paper_cols, strict=True):
                c = _cell(cells, enc, var, d)
                v = c["e_avg"] if c else None
                vals.append(v)
                paper = rev.PAPER_E_AVG.get(var)
                ps = f" ({paper[pc]:.1f})" if paper is not None and pc is not None else ""
                txt.append(_f(v) + ps)
            mean = statistics.mean(vals) if vals and all(v is not None for v in vals) else None
            out.append(f"| {enc} | {rev.VARIANT_LABELS.get(var, var)} | {' | '.join(txt)} | {_f(mean)} |")
        best = [rev.best_variant(cells, enc, d) or "–" for d in distances]
        out.append(f"| {enc} | *lowest e_avg* | {' | '.join(best)} | |")
    out += ["", "95 % intervals of e_avg (normal approximation over views, clipped to [0, 180]; "
            "rough below ~10 views):", "",
            f"| encoder | variant | {dh} |", "|---" * (len(distances) + 2) + "|"]
    out += _variant_rows(cells, encoders, variants, distances,
                         lambda c: "–" if c["e_avg_ci"][0] is None
                         else f"[{c['e_avg_ci'][1]:.1f}, {c['e_avg_ci'][2]:.1f}]")
    out += ["", "Detection rate % (visible or partial) / mean error over detected views (deg):", "",
            f"| encoder | variant | {dh} |", "|---" * (len(distances) + 2) + "|"]
    out += _variant_rows(cells, encoders, variants, distances,
                         # Found in review: a cell with target-absent views only (no target view at
                         # that distance) has no detection rate and crashed the report in _pct(None).
                         lambda c: "–" if c["detection_rate"][0] is None
                         else f"{_pct(c['detection_rate'][0])} / {_f(c['error_detected_deg'])}")
    if any(c.get("n_negative") for c in cells):
        out += ["", "False detections % on target-absent views (the same prompt; detected = visible or partial), "
                "and the number of such views per cell; by kind of view for the full method below:", "",
                f"| encoder | variant | {dh} |", "|---" * (len(distances) + 2) + "|"]
        out += _variant_rows(cells, encoders, variants, distances,
                             lambda c: "–" if c["false_detection_rate"][0] is None
                             else f"{_pct(c['false_detection_rate'][0])} (n {c['n_negative']})")
        roles = [ro for ro in rev.NEGATIVE_ROLES if any(r.get("role") == ro for r in rows)]
        out += ["", f"| encoder | view kind | {dh} |", "|---" * (len(distances) + 2) + "|"]
        for enc in encoders:
            for ro in roles:
                txt = []
                for d in distances:
                    det = [r["detected"] for r in rows if r["encoder"] == enc and r["variant"] == "full"
                           and r.get("role") == ro and r.get("target_absent") and r["distance_m"] == d]
                    txt.append("–" if not det else f"{_pct(sum(det) / len(det))} (n {len(det)})")
                out.append(f"| {enc} | {ro} | {' | '.join(txt)} |")
        skipped = sum(1 for r in rows if r.get("role", rev.TARGET_ROLE) != rev.TARGET_ROLE
                      and not r.get("target_absent"))
        if skipped:
            out.append(f"\n{skipped} negative rows still showed the prompted kind after every redraw and are "
                       "left out of the rates.")
        out += frontier_lines(rows, encoders, meta.get("thresholds", {}), distances)
    targets = list(dict.fromkeys(r["target"] for r in rows))
    pos = [r for r in rows if r.get("role", rev.TARGET_ROLE) == rev.TARGET_ROLE]
    out += ["", "Per target kind, full method / refined direction: detection % / e_avg (deg) / false detections % "
            "(target-absent views under that kind's prompt):", "",
            f"| encoder | target | variant | {dh} |", "|---" * (len(distances) + 3) + "|"]
    for enc in encoders:
        for t in targets:
            for var in [v for v in ("full", "refined") if v in variants]:
                txt = []
                for d in distances:
                    sel = [r for r in pos if r["encoder"] == enc and r["variant"] == var and r["target"] == t
                           and r["distance_m"] == d]
                    neg = [r["detected"] for r in rows if r["encoder"] == enc and r["variant"] == var
                           and r["target"] == t and r["distance_m"] == d and r.get("target_absent")]
                    if not sel:
                        txt.append("–")
                        continue
                    fd = f" / {_pct(sum(neg) / len(neg))}" if neg else ""
                    txt.append(f"{_pct(sum(r['detected'] for r in sel) / len(sel))} / "
                               f"{_f(rev.e_avg(r['penalised_error_deg'] for r in sel))}{fd}")
                out.append(f"| {enc} | {t} | {var} | {' | '.join(txt)} |")
    out += ["", "Full method, e_avg per target kind (deg):", "",
            f"| encoder | target | {dh} |", "|---" * (len(distances) + 2) + "|"]
    for enc in encoders:
        for t in targets:
            txt = []
            for d in distances:
                pen = [r["penalised_error_deg"] for r in pos if r["encoder"] == enc and r["variant"] == "full"
                       and r["target"] == t and r["distance_m"] == d]
                txt.append(_f(rev.e_avg(pen)))
            out.append(f"| {enc} | {t} | {' | '.join(txt)} |")
    out += ["", "Visibility thresholds used, (w_r, w_sigma) per level, finest first (config "
            "perception.visibility.thresholds): "
            + "; ".join(f"{e} {[tuple(round(v, 4) for v in t) for t in th]}"
                        for e, th in meta.get("thresholds", {}).items())]
    cost = meta["cost"]
    render_ms = None if cost.get("render_s_per_view") is None else cost["render_s_per_view"] * 1e3
    out += ["", "Cost (this machine): render "
            f"{_f(render_ms, 0)} ms/view (incl. world generation; over the views rendered in this run, "
            f"{cost.get('cached_views', 0)} more from --render-cache), "
            f"{cost.get('redraws', 0)} redraws of mostly hidden targets."]
    for enc in encoders:
        c = cost.get(enc)
        if c:
            out.append(f"- {enc}: full pipeline {_f(c['frames_per_s'], 1)} frames/s "
                       f"({_f(c['full_ms_median'], 1)} ms median); all {c['variants']} variants "
                       f"{_f(c['all_variants_s_per_view'] * 1e3, 1)} ms/view (tiles encoded once per frame)")
    return "\n".join(out) + "\n"


def frontier_lines(rows: Sequence[dict[str, Any]], encoders: Sequence[str], thresholds: dict[str, Any],
                   distances: Sequence[float]) -> list[str]:
    """The threshold frontier (ezreal/eval/threshold_frontier.py) of each encoder's full method: what
    any scaling of its sigma thresholds could buy on these views. A diagnostic, not a calibration."""
    out = ["", f"Threshold frontier (full method; a diagnostic on these very views, never thresholds to ship): "
           f"the best detection at {distances[-1]:g} m that any per-level scaling (x0.8-2.6) of the sigma "
           "thresholds reaches with false detections within the cap at every distance. Short of a goal here, "
           "no threshold meets it: the encoder must change.", "",
           f"| encoder | false detections cap | sigma thresholds | detection at {distances[-1]:g} m % | "
           f"false detections % {'/'.join(f'{d:g}' for d in distances)} m |", "|---|---|---|---|---|"]
    for enc in encoders:
        sel = [r for r in rows if r["encoder"] == enc and r["variant"] == "full" and r.get("level_sigma")
               and (r.get("target_absent") or r.get("role", rev.TARGET_ROLE) == rev.TARGET_ROLE)]
        if enc not in thresholds or not sel:
            continue
        try:
            found = threshold_frontier.frontier(
                np.array([[float(v) for v in r["level_r"].split(";")] for r in sel]),
                np.array([[float(v) for v in r["level_sigma"].split(";")] for r in sel]),
                thresholds[enc], np.array([bool(r.get("target_absent")) for r in sel]),
                np.array([r["distance_m"] for r in sel]), distances[-1])
        except ValueError as e:
            out.append(f"| {enc} | – | {e} | | |")
            continue
        for f in found:
            cap = "as calibrated" if f["cap"] is None else f"<= {_pct(f['cap'])} %"
            if f["thresholds"] is None:
                out.append(f"| {enc} | {cap} | none keeps within it | – | – |")
                continue
            fa = "/".join(_pct(v) for v in f["false_rate_by_distance"].values())
            out.append(f"| {enc} | {cap} | {' / '.join(f'{ws:.4f}' for _, ws in f['thresholds'])} | "
                       f"{_pct(f['detection_far'])} | {fa} |")
    return out


CSV_FIELDS = ["encoder", "variant", "target", "distance_m", "view", "role", "shown_kind", "target_absent",
              "seed", "redraws", "prompt",
              "bearing_planned_deg", "bearing_truth_deg", "bearing_hat_deg", "visibility", "detected",
              "abs_error_deg", "penalised_error_deg", "anchor_row", "anchor_col", "anchor_score",
              "level_r", "level_sigma", "anchor_raw", "anchor_fine_scores",
              "target_visible_px", "target_visible_fraction", "target_unoccluded_fraction",
              *(f"light_{k}" for k in rev.Lighting.__dataclass_fields__)]


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def plot(cells: Sequence[dict[str, Any]], encoders: Sequence[str], variants: Sequence[str],
         distances: Sequence[float], path: Path) -> None:
    """e_avg against distance: one panel per encoder, one line per variant, the paper's dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(encoders), figsize=(5.2 * len(encoders), 4.2), dpi=110, squeeze=False)
    colours = {v: f"C{i}" for i, v in enumerate(rev.VARIANTS)}
    # Variants often coincide (the oracle's ablations pick the same tile): shrinking markers keep
    # every line visible where they overlap.
    markers = {v: (m, 9 - 1.2 * i) for i, (v, m) in enumerate(zip(rev.VARIANTS, "osD^v", strict=True))}
    for ax, enc in zip(axes[0], encoders, strict=True):
        for var in variants:
            ys = [(_cell(cells, enc, var, d) or {}).get("e_avg") for d in distances]
            pts = [(d, y) for d, y in zip(distances, ys, strict=True) if y is not None]
            if pts:
                m, ms = markers.get(var, ("o", 5))
                ax.plot(*zip(*pts, strict=True), "-", marker=m, ms=ms, color=colours.get(var),
                        label=rev.VARIANT_LABELS.get(var, var))
            paper = rev.PAPER_E_AVG.get(var)
            if paper is not None:
                ax.plot(rev.DISTANCES_M, paper, "--", color=colours.get(var), alpha=0.45, lw=1)
        ax.set_title(enc)
        ax.set_xlabel("distance to target (m)")
        ax.set_ylabel("e_avg (deg, 180 = not detected)")
        ax.set_ylim(0, 185)
        ax.set_xticks(list(distances))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, title="solid: ours, dashed: paper", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def figures(cells: Sequence[dict[str, Any]], encoders: Sequence[str], variants: Sequence[str],
            distances: Sequence[float]) -> dict[str, Any]:
    """The --json object's core: e_avg, its interval and the detection rate per encoder/variant/distance."""
    def table(key: Callable[[dict[str, Any]], Any]) -> dict[str, Any]:
        return {e: {v: {f"{d:g}": (key(c) if (c := _cell(cells, e, v, d)) else None) for d in distances}
                    for v in variants} for e in encoders}

    return {"e_avg": table(lambda c: c["e_avg"]),
            "e_avg_ci": table(lambda c: [c["e_avg_ci"][1], c["e_avg_ci"][2]]),
            "detection_rate": table(lambda c: c["detection_rate"][0]),
            "false_detection_rate": table(lambda c: c["false_detection_rate"][0]),
            "n_negative": table(lambda c: c["n_negative"]),
            "error_detected_deg": table(lambda c: c["error_detected_deg"]),
            "n": table(lambda c: c["n"]),
            "paper_e_avg": {v: dict(zip([f"{d:g}" for d in rev.DISTANCES_M], p, strict=True))
                            for v, p in rev.PAPER_E_AVG.items()}}


def gallery(rows: Sequence[dict[str, Any]], views: Sequence[rev.View], settings: dict[str, Any], encoder: str,
            distance: float, path: Path, hardest: int = 4, max_missed: int = 8) -> None:
    """The missed and the `hardest` detected (largest error) target views of `encoder` (full method)
    at `distance`: each frame with the truth (green) and estimated (red) bearing, over a 4x crop of
    the target. Views are re-rendered (from --render-cache when given): the rows keep no pixels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.base_driver.sim import LABEL

    sel = [r for r in rows if r["encoder"] == encoder and r["variant"] == "full" and r["distance_m"] == distance
           and r.get("role", rev.TARGET_ROLE) == rev.TARGET_ROLE]
    by_t: dict[str, list[dict[str, Any]]] = {}
    for r in sel:
        if not r["detected"]:
            by_t.setdefault(r["target"], []).append(r)
    # Round-robin over the target kinds, so every kind's misses show, not only the first kind's.
    missed = [g[i] for i in range(max((len(g) for g in by_t.values()), default=0)) for g in by_t.values()
              if i < len(g)][:max_missed]
    n_missed = sum(len(g) for g in by_t.values())
    det = sorted((r for r in sel if r["detected"]), key=lambda r: -float(r["abs_error_deg"]))[:hardest]
    picks = [(r, "missed") for r in missed] + [(r, "detected") for r in det]
    if not picks:
        return
    by_key = {(v.target, v.distance_m, v.index): v for v in views if not v.negative}
    _, sim_cfg = _configs(settings)
    cols = min(4, len(picks))
    vrows = math.ceil(len(picks) / cols)
    fig, axes = plt.subplots(2 * vrows, cols, figsize=(4.0 * cols, 5.6 * vrows), dpi=90, squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2] * vrows})
    for ax in axes.ravel():
        ax.axis("off")
    for i, (row, what) in enumerate(picks):
        view = by_key[(row["target"], row["distance_m"], row["view"])]
        r = cached_render(view, sim_cfg, settings)
        K = r.K
        top, bot = axes[2 * (i // cols)][i % cols], axes[2 * (i // cols) + 1][i % cols]
        top.imshow(r.rgb)
        for b, c in ((r.bearing_truth_deg, "lime"), (float(row["bearing_hat_deg"]), "red")):
            u = K.cx - K.fx * math.tan(math.radians(b))
            top.axvline(u, color=c, lw=1.2, alpha=0.8)
        err = "" if what == "missed" else f", error {float(row['abs_error_deg']):.1f} deg"
        top.set_title(f"{row['target']} {distance:g} m: {what} ({row['visibility']}{err})\n"
                      f"'{row['prompt']}', {r.visible_px} target px", fontsize=8)
        ys, xs = np.nonzero(r.labels == LABEL[row["target"]])
        if len(xs):
            cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
            half = max(24, int(max(xs.max() - xs.min(), ys.max() - ys.min()) * 0.9))
            x0, x1 = int(max(0, cx - half * 1.33)), int(min(K.width, cx + half * 1.33))
            y0, y1 = int(max(0, cy - half)), int(min(K.height, cy + half))
            top.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="yellow", lw=1))
            bot.imshow(r.rgb[y0:y1, x0:x1], interpolation="nearest")
            bot.set_title("crop around the target", fontsize=7)
    fig.suptitle(f"{encoder}, full method, {distance:g} m: {len(missed)} of the {n_missed} missed and the "
                 f"{len(det)} hardest detected of {len(sel)} views (green: truth, red: estimate)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.975))
    fig.savefig(path)
    plt.close(fig)


# --- command -----------------------------------------------------------------------------------


def _list(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def _command_line(args: argparse.Namespace, targets: list[str], distances: list[float], encoders: list[str],
                  variants: list[str]) -> str:
    """The resolved configuration as a command that reproduces it (after --tiny has been applied)."""
    parts = ["ezreal bench range", f"--views {args.views}", f"--targets {','.join(targets)}",
             f"--distances {','.join(f'{d:g}' for d in distances)}", f"--encoders {','.join(encoders)}"]
    if variants != list(rev.VARIANTS):
        parts.append(f"--variants {','.join(variants)}")
    parts += [f"--seed-start {args.seed_start}", f"--lighting {args.lighting:g}", f"--corridor-m {args.corridor_m:g}",
              f"--min-visible-fraction {args.min_visible_fraction:g}", f"--distance-from {args.distance_from}"]
    if args.negatives != ",".join(rev.NEGATIVE_ROLES):
        parts.append(f"--negatives {args.negatives or 'none'}")
    if args.jobs != 1:
        parts.append(f"--jobs {args.jobs}")
    parts += [f"--config {args.config}"] if args.config else []
    parts += [f"--set {o}" for o in args.overrides]
    return " ".join(parts)


def planned_views(cam: Any, targets: Sequence[str], distances: Sequence[float], views: int, seed_start: int,
                  lighting: float, negative_roles: Sequence[str] = rev.NEGATIVE_ROLES) -> list[rev.View]:
    """Every view the benchmark renders, target views then their target-absent twins, for camera
    `cam`: the one plan that `bench range` and `bench twins` share, so their world seeds agree."""
    from services.base_driver.sim import TARGET_KINDS

    half_fov = math.degrees(math.atan(math.tan(math.radians(cam.effective_vfov_deg) / 2) * cam.width / cam.height))
    out = rev.plan_views(targets, distances, views, seed_start, half_fov,
                         {t: TARGET_KINDS[t].prompts for t in targets}, lighting_strength=lighting)
    return out + rev.plan_negatives(out, sorted(TARGET_KINDS), negative_roles)


def _twice(items: Sequence[Any]) -> Any:
    """The first item named more than once, or None."""
    seen: set[Any] = set()
    for x in items:
        if x in seen:
            return x
        seen.add(x)
    return None


def check_args(args: argparse.Namespace, targets: Sequence[str], distances: Sequence[float],
               encoders: Sequence[str], variants: Sequence[str]) -> str | None:
    """The one line naming the flag of the first argument that makes no sense, or None.

    Found in review: --distances -10 or nan got as far as the world generator and failed there with
    a message that named neither the flag nor the distance given ("distance -5.0 m" after the
    footprint radius was added); --distances 50,50 (or a target kind named twice) planned every view
    of that cell twice with the same bearings and prompts and reported n doubled, so the intervals
    were computed on twice the views there were; --max-redraws -1 failed on the first view as "no
    usable world in 0 draws"; --jobs 0 and --threads 0 ran as 1 while the reported command said 0.
    """
    for d in distances:
        if not math.isfinite(d) or d <= 0:
            return f"--distances: every distance must be a finite number > 0 m, got {d:g}"
    if (d := _twice([round(x, 3) for x in distances])) is not None:   # plan_views keys worlds on :.3f
        return f"--distances: {d:g} m is named twice (each view would be counted twice)"
    for flag, items in (("--targets", targets), ("--encoders", encoders), ("--variants", variants)):
        if (x := _twice(items)) is not None:
            return f"{flag}: {x!r} is named twice"
    if args.max_redraws < 0:
        return f"--max-redraws: must be >= 0, got {args.max_redraws}"
    if args.jobs < 1:
        return f"--jobs: must be >= 1, got {args.jobs}"
    if args.threads < 1:
        return f"--threads: must be >= 1, got {args.threads}"
    return None


def _run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    t_start = time.monotonic()
    from services.base_driver.sim import TARGET_KINDS, SimConfig

    def err(msg: str) -> None:
        print(f"ezreal bench range: {msg}", file=sys.stderr)

    targets = _list(args.targets) or sorted(TARGET_KINDS)
    if args.tiny:
        args.views = 1
        targets = targets[:1] if args.targets else ["water_tower"]
    try:
        distances = [float(d) for d in _list(args.distances)]
    except ValueError:
        err(f"--distances {args.distances!r} is not a comma list of numbers")
        return 2
    encoders, variants = _list(args.encoders), _list(args.variants)
    for t in targets:
        if t not in TARGET_KINDS:
            err(f"unknown target kind {t!r} (known: {', '.join(sorted(TARGET_KINDS))})")
            return 2
    for v in variants:
        if v not in rev.VARIANTS:
            err(f"unknown variant {v!r} (known: {', '.join(rev.VARIANTS)})")
            return 2
    if args.views < 1 or not distances or not encoders or not variants:
        err("need --views >= 1 and at least one distance, encoder and variant")
        return 2
    problem = check_args(args, targets, distances, encoders, variants)
    if problem:
        err(problem)
        return 2
    settings = _settings(args, encoders, variants)
    try:
        pc, sim_cfg = _configs(settings)
        from services.perception.pipeline import Options

        thresholds = {e: [list(t) for t in Options.from_config(pc, e).thresholds] for e in encoders}
    except ValueError as exc:  # ConfigError: the user's to read, not a traceback
        err(str(exc))
        return 2
    cam = sim_cfg.camera if isinstance(sim_cfg, SimConfig) else SimConfig().camera
    neg_roles = [] if args.negatives.strip() in ("", "none") else _list(args.negatives)
    bad = [ro for ro in neg_roles if ro not in rev.NEGATIVE_ROLES]
    if bad:
        err(f"unknown negative view kind {bad[0]!r} (known: {', '.join(rev.NEGATIVE_ROLES)}, or none)")
        return 2
    views = planned_views(cam, targets, distances, args.views, args.seed_start, args.lighting, neg_roles)
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    log(f"bench range: {len(views)} views ({len(targets)} target kinds x {len(distances)} distances x {args.views}"
        f", {sum(v.negative for v in views)} of them target-absent), "
        f"encoders {', '.join(encoders)}, {len(variants)} variants, {args.jobs} job(s)")
    with progress.bar(len(views), "bench range", "view", disable=args.json) as shown:
        try:
            rows, timings = evaluate_views(views, settings, args.jobs, lambda n, _total: shown.update(n - shown.n))
        except (RuntimeError, ValueError) as exc:  # missing weights, a prompt the encoder cannot read, ...
            err(str(exc))
            return 2
    cells = rev.aggregate(rows)
    cost = cost_summary(timings, encoders, len(variants))
    wall = time.monotonic() - t_start
    meta = {"command": _command_line(args, targets, distances, encoders, variants),
            "views": args.views, "targets": targets, "n_views": len(views),
            "n_negative": sum(v.negative for v in views), "wall_s": wall, "cost": cost,
            "commit": git_commit(), "thresholds": thresholds}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "range.md").write_text(markdown(cells, rows, encoders, variants, distances, meta))
    write_csv(rows, args.out / "range.csv")
    summary = {**figures(cells, encoders, variants, distances), "views": sum(not v.negative for v in views),
               "negative_views": sum(v.negative for v in views),
               "views_per_cell": args.views, "targets": targets, "distances_m": distances,
               "cost": cost, "wall_s": round(wall, 2), "commit": meta["commit"], "thresholds": thresholds,
               "command": meta["command"], "out": str(args.out)}
    (args.out / "range.json").write_text(json.dumps(summary, indent=1))
    # The numbers first, the picture last: a plotting error costs only the picture (a warning).
    if args.json:
        print(json.dumps(summary), flush=True)
    save_figure(lambda p: plot(cells, encoders, variants, distances, p), args.out / "range.png")
    g_enc = args.gallery_encoder or next((e for e in encoders if e != "oracle"), encoders[0])
    far = max(distances)
    if g_enc in encoders and "full" in variants:
        save_figure(lambda p: gallery(rows, views, settings, g_enc, far, p), args.out / f"range_{far:g}m.png")
    if not args.json:
        print((args.out / "range.md").read_text())
        for e in encoders:
            c = cost.get(e, {})
            print(f"{e}: {_f(c.get('frames_per_s'), 1)} frames/s (full pipeline), "
                  f"{_f(c.get('views_per_s_all_variants'), 1)} views/s with all {len(variants)} variants")
        print(f"render: {_f(cost.get('render_views_per_s'), 1)} views/s; wall {wall:.0f} s")
        print(f"wrote {args.out / 'range.md'}, range.csv, range.json, range.png")
    return 0
