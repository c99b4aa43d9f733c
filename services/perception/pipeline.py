"""The pure perception core: one image + an encoder + a prompt -> saliency, anchor, direction, visibility.

No I/O, no bus: the node, the `ezreal perceive` CLI, the calibration and the benchmarks all call
`Pipeline.run`, so they measure and ship the same code. Steps, each in its own module:

0. encoders     the prompt must be one the encoder can ground (closed vocabularies: compact, oracle),
                else UngroundablePrompt naming what it knows;
1. pyramid.py   tile boxes of every level, cut from the one image;
2. encoder      every tile of every level in ONE batch -> unit embeddings -> scores (>= 0); with
                impl "dense" (hf only) the tiles are pooled from one whole-frame pass instead
                (encoders/dense.py), behind the same interface;
3. fusion.py    s2', s3' (method §2), or the ablations;
4. direction.py anchor = argmax s3', its centre (or the refined centroid) -> camera ray, bearing;
5. visibility.py per-level r, sigma -> visible / partial / occluded (method §4);
6. the target's own region: the fine tiles under the anchor, best first (target_boxes, for the
   planner's arrival depth), and the re-ID descriptor from the best of them (target_descriptor).

`fills_view` (for the planner's ARRIVED test, with depth_at_anchor): the target fills the view when
at least `fills_view.fraction` of the finest tiles score >= the encoder's `fills_view.score`. A
target that fills the view flattens every level's score map, so its r and sigma fail the §4 test;
with `visibility.fills_view_overrides` the state is then "visible" rather than "occluded".
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from services.perception import direction, fusion, visibility
from services.perception.config import PerceptionConfig, encoder_kind
from services.perception.encoders import check_impl
from services.perception.encoders.base import Encoder, FrameAux
from services.perception.pyramid import PyramidSpec, children_block
from shared.config import ConfigError
from shared.geometry import CameraIntrinsics


@dataclass
class Options:
    """Everything the core needs from the config, resolved for one encoder."""

    levels: tuple[tuple[int, int], ...] = ((8, 12), (4, 6), (2, 3))
    pyramid: bool = True
    bases: tuple[float, ...] = (1.5, 1.5)
    top_k: tuple[int, ...] = (2, 1)
    amplification: bool = True
    hierarchical: bool = True
    refined: bool = False
    thresholds: tuple[tuple[float, float], ...] = ((1.1, 0.015),) * 3
    eps: float = 1e-6
    stats_on: str = "fused"
    partial_min_levels: int = 1
    fills_view_score: float | None = None
    fills_view_fraction: float = 0.4
    fills_view_overrides: bool = True
    min_tile_px: int = 4
    descriptor_source: str = "target"
    descriptor_tiles: int = 2

    @staticmethod
    def from_config(pc: PerceptionConfig, encoder_name: str, *, impl: str | None = None) -> Options:
        kind = encoder_kind(encoder_name)
        impl = impl or pc.impl
        check_impl(encoder_name, impl)  # before any session opens: dense is for hf: only
        th = pc.visibility.thresholds.get(kind)
        if th is None:
            raise ConfigError(f"config field perception.visibility.thresholds: no thresholds for encoder "
                              f"{kind!r} (have {sorted(pc.visibility.thresholds)}); run `ezreal perception calibrate`")
        if len(th) < len(pc.levels):
            raise ConfigError(f"config field perception.visibility.thresholds.{kind}: {len(th)} levels, "
                              f"the pyramid has {len(pc.levels)}")
        return Options(
            levels=tuple(tuple(lv) for lv in pc.levels), pyramid=impl != "whole-image",
            bases=tuple(pc.fusion.bases), top_k=tuple(pc.fusion.top_k),
            amplification=pc.fusion.amplification, hierarchical=pc.fusion.hierarchical,
            refined=pc.direction.refined, thresholds=tuple((t.r, t.sigma) for t in th),
            eps=pc.visibility.eps, stats_on=pc.visibility.stats_on,
            partial_min_levels=pc.visibility.partial_min_levels,
            fills_view_score=pc.fills_view.score.get(kind), fills_view_fraction=pc.fills_view.fraction,
            fills_view_overrides=pc.visibility.fills_view_overrides, min_tile_px=pc.min_tile_px,
            descriptor_source=pc.descriptor.source, descriptor_tiles=pc.descriptor.tiles,
        )


@dataclass
class Result:
    levels: list[tuple[int, int]]
    boxes: list[np.ndarray]
    raw: list[np.ndarray]
    fused: list[np.ndarray]
    anchor: tuple[int, int]
    anchor_box: np.ndarray
    centre_pixel: tuple[float, float]
    refined_pixel: tuple[float, float]
    anchor_pixel: tuple[float, float]          # the pixel the direction uses (centre or refined)
    anchor_score: float
    bearing_camera: float
    ray_camera: np.ndarray
    visibility: str
    stats: list[visibility.Stats]
    fills_view: bool
    best_fine_box: np.ndarray
    target_boxes: np.ndarray       # (16, 4) fine tiles under the anchor, best raw score first
    target_box_scores: np.ndarray  # (16,) their raw scores
    descriptor: np.ndarray
    coarse_embeddings: np.ndarray
    timing: dict[str, float] = field(default_factory=dict)


def visibility_state(raw: list[np.ndarray], fused: list[np.ndarray], options: Options,
                     thresholds: tuple[tuple[float, float], ...]
                     ) -> tuple[visibility.State, list[visibility.Stats], bool]:
    """(state, per-level stats, fills_view) of one frame's maps: §4 on the maps `stats_on` names,
    then the fills-view override. One function, so that a counterfactual (ezreal/eval/tile_twins.py)
    decides exactly as the shipped core does."""
    maps = fused if options.stats_on == "fused" else raw
    state, stats = visibility.evaluate(maps, thresholds, options.eps, options.partial_min_levels)
    fills = False
    if options.fills_view_score is not None:
        fills = bool(np.mean(raw[0] >= options.fills_view_score) >= options.fills_view_fraction)
        if fills and options.fills_view_overrides:
            state = "visible"
    return state, stats, fills


class Pipeline:
    def __init__(self, encoder: Encoder, options: Options | None = None) -> None:
        self.encoder = encoder
        self.options = options or Options()
        full = PyramidSpec(self.options.levels)
        self.spec = full if self.options.pyramid else full.coarsest_only()
        # The no-pyramid ablation keeps the coarse level's own thresholds.
        self.thresholds = (self.options.thresholds if self.options.pyramid
                           else (self.options.thresholds[len(full.levels) - 1],))
        self._grounded: set[tuple] = set()  # (prompt, target kind, classes) the encoder accepted

    def check_prompt(self, prompt: str, aux: FrameAux | None = None) -> None:
        """UngroundablePrompt unless the encoder can ground the prompt (step 0); checked once per
        prompt, target kind and class list (bounded: a stream of fuzzed goals cannot grow it)."""
        key = (prompt, aux.target_kind if aux else None, tuple(aux.classes) if aux else ())
        if key in self._grounded:
            return
        self.encoder.check_prompt(prompt, key[1], list(key[2]) or None)
        if len(self._grounded) >= 64:
            self._grounded.clear()
        self._grounded.add(key)

    def run(self, image: np.ndarray, prompt: str, K: CameraIntrinsics, aux: FrameAux | None = None) -> Result:
        o = self.options
        t0 = time.perf_counter()
        self.check_prompt(prompt, aux)
        h, w = image.shape[:2]
        boxes, slices = self.spec.flat_boxes(h, w, o.min_tile_px)
        per_level = [boxes[s].reshape(r, c, 4) for s, (r, c) in zip(slices, self.spec.levels, strict=True)]
        emb = self.encoder.encode_tiles(image, boxes, aux)
        scores = self.encoder.score(emb, prompt, aux)
        raw = [scores[s].reshape(r, c) for s, (r, c) in zip(slices, self.spec.levels, strict=True)]
        t_enc = time.perf_counter()

        fused = fusion.fuse_pyramid(raw, o.bases, o.top_k, o.amplification, o.hierarchical)
        top = len(raw) - 1
        anchor = direction.anchor_tile(fused[top])
        anchor_box = per_level[top][anchor]
        rows, cols = children_block(top, anchor[0], anchor[1], 0)
        fine_boxes, fine_scores = per_level[0][rows, cols], raw[0][rows, cols]
        order = np.argsort(-fine_scores.ravel(), kind="stable")  # best first, ties by position
        target_boxes = fine_boxes.reshape(-1, 4)[order]
        target_box_scores = fine_scores.ravel()[order]
        best_fine_box = target_boxes[0]
        centre = direction.box_centre(anchor_box)
        refined = direction.refined_pixel(fine_boxes, fine_scores) if top > 0 else centre
        pixel = refined if o.refined else centre
        ray = K.pixel_to_ray(*pixel)
        bearing = direction.bearing_camera(K, *pixel)

        state, stats, fills = visibility_state(raw, fused, o, self.thresholds)
        coarse = emb[slices[top]]
        descriptor = coarse[anchor[0] * self.spec.levels[top][1] + anchor[1]]
        if o.descriptor_source == "target" and top > 0:
            descriptor = target_descriptor(emb[slices[0]].reshape(*self.spec.levels[0], -1)[rows, cols].reshape(
                -1, emb.shape[1])[order[: o.descriptor_tiles]])
        t1 = time.perf_counter()
        timing = dict(self.encoder.timing)
        timing.update(encode_ms=(t_enc - t0) * 1e3, total_ms=(t1 - t0) * 1e3)
        timing["non_model_ms"] = timing["total_ms"] - timing.get("forward_ms", 0.0)
        return Result(
            levels=list(self.spec.levels), boxes=per_level, raw=raw, fused=fused, anchor=anchor,
            anchor_box=anchor_box, centre_pixel=centre, refined_pixel=refined, anchor_pixel=pixel,
            anchor_score=float(fused[top][anchor]), bearing_camera=bearing, ray_camera=ray, visibility=state,
            stats=stats, fills_view=fills, best_fine_box=best_fine_box, target_boxes=target_boxes,
            target_box_scores=target_box_scores.astype(np.float32), descriptor=descriptor.astype(np.float32),
            coarse_embeddings=coarse, timing=timing,
        )


def target_descriptor(embeddings: np.ndarray) -> np.ndarray:
    """The target's own region as one unit vector: the normalised mean of its best fine tiles'
    embeddings. A coarse tile of a far target is mostly sky and backdrop, so any two things in front
    of one backdrop looked alike to re-identification; the best fine tiles hold the target itself."""
    m = np.asarray(embeddings, dtype=np.float64).mean(axis=0)
    n = float(np.linalg.norm(m))
    return (m / n if n > 1e-12 else m).astype(np.float32)


def depth_at(depth: np.ndarray, box: np.ndarray, max_m: float, percentile: float, min_valid_fraction: float
             ) -> float | None:
    """Robust depth in a tile: a low percentile of its valid returns (the target is in front of
    what shows around it), None when too few pixels returned or it is beyond max_m."""
    x0, y0, x1, y1 = (int(v) for v in box)
    d = depth[y0:y1, x0:x1]
    valid = d[np.isfinite(d) & (d > 0)]
    if d.size == 0 or valid.size < min_valid_fraction * d.size:
        return None
    v = float(np.percentile(valid, percentile))
    return v if v <= max_m else None
