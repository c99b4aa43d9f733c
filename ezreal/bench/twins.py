"""`ezreal bench twins`: are a target's false detections pixel twins of the target itself?

Triage for `ezreal bench range`'s false detections: an encoder that fires on a tile which is the
target's own picture again (a distractor built from the target's flat colours, seen closer) is
doing its job; no weights can fix that view, only other evidence can. The rule and its threshold:
ezreal/eval/tile_twins.py.

Steps, on the very views `bench range` plans (same --views, --seed-start, --lighting and
--plan-distances, every target kind planned so the world seeds match; --render-cache reuses its
frames):
1. References: the finest-level tiles that the target fills (>= --min-fraction of its label) in
   the target's own views at --reference-distances, cut as the encoder cuts them.
2. For scale: each reference's distance to the references of the other views (percentiles).
3. Queries: every finest-level tile of each target-absent view of that target at --distances,
   scored by the encoder under the view's prompt, and its twin distance to the references.
4. Per view: the best-scoring tile (its score, its dominant class, its share of look-alike pixels,
   i.e. of a target-coloured distractor, its twin distance); how many tiles are twins (within
   --twin-rms); the closest tile (distance, score, class); "twins alone": the §4 state of the view
   if only its twins carried evidence, each scored as the encoder scores the target tile it copies,
   everything else 0 (anything but "occluded" means no weights that keep the target's own tile can
   clear the view); and, with --range-csv, whether the range run called the view detected (full
   variant).

Writes OUT/twins.md, OUT/twins.json (the object --json prints; per view also the twin tiles and
where the closest one's original is) and OUT/twins.png (up to four views that twins alone fire:
the frame with its twins outlined, the closest twin beside the target's tile it copies).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ezreal import progress
from ezreal.argtypes import fraction, non_negative, positive
from ezreal.eval.figures import save_figure


def register(sub: argparse._SubParsersAction) -> None:
    from ezreal.bench.range import DEFAULT_CORRIDOR_M, SEED_START
    from ezreal.common import add_config_arguments

    p = sub.add_parser("twins", help="are a target's false detections pixel twins of the target itself?",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", required=True, help="target kind whose false detections are looked at")
    p.add_argument("--encoder", default="compact", help="compact or hf:<folder> (default %(default)s)")
    p.add_argument("--distances", default="10,25", help="distances of the target-absent views, m (default %(default)s)")
    p.add_argument("--reference-distances", default="10,25,50,100,150",
                   help="distances of the target's own views the references come from (default %(default)s)")
    p.add_argument("--min-fraction", type=fraction, default=0.9,
                   help="share of a reference tile the target must fill (default %(default)s)")
    p.add_argument("--twin-rms", type=non_negative, default=None, metavar="RMS",
                   help="a tile this close to a reference (RMS, 0-255 per channel) is a twin "
                        "(default ezreal/eval/tile_twins.py TWIN_RMS)")
    p.add_argument("--range-csv", type=Path, default=None, metavar="FILE",
                   help="a `bench range` run's range.csv on these views: mark which were detected (full variant)")
    p.add_argument("--plan-distances", default="10,25,50,100,150",
                   help="as bench range --distances: the distances it planned, which fix the world seeds "
                        "(default %(default)s)")
    p.add_argument("--views", type=int, default=8,
                   help="as bench range: views per kind and distance (default %(default)s)")
    p.add_argument("--seed-start", type=int, default=SEED_START, help="as bench range (default %(default)s)")
    p.add_argument("--lighting", type=non_negative, default=1.0, help="as bench range (default %(default)s)")
    p.add_argument("--corridor-m", type=positive, default=DEFAULT_CORRIDOR_M,
                   help="as bench range (default %(default)s)")
    p.add_argument("--min-visible-fraction", type=fraction, default=0.25, help="as bench range (default %(default)s)")
    p.add_argument("--max-redraws", type=int, default=6, help="as bench range (default %(default)s)")
    p.add_argument("--distance-from", choices=("edge", "centre"), default="edge", help="as bench range")
    p.add_argument("--render-cache", type=Path, default=None, metavar="DIR",
                   help="bench range's render cache: reuse its frames")
    p.add_argument("--out", type=Path, default=Path("out/bench_twins"), help="output folder (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    add_config_arguments(p)
    p.set_defaults(func=_run)


def _floats(option: str, s: str) -> list[float]:
    try:
        out = [float(x) for x in s.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{option} {s!r} is not a comma list of numbers") from None
    if not out:
        raise ValueError(f"{option} names no distance")
    return out


def detected_views(path: Path, target: str) -> dict[tuple[str, float, int], bool]:
    """(role, distance, view index) -> detected, from a range run's full-variant rows of `target`."""
    out = {}
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            if r["variant"] == "full" and r["target"] == target:
                out[(r["role"], float(r["distance_m"]), int(r["view"]))] = r["detected"] == "True"
    if not out:
        raise ValueError(f"{path}: no full-variant rows of target {target!r}")
    return out


def cut_tiles(batcher: Any, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The tiles of `boxes` as the encoder cuts them, in an array of their own: a TileBatcher hands
    back one reused buffer, which the next frame with as many boxes overwrites."""
    return np.array(batcher.cut(image, boxes), copy=True)


def _dominant(labels: np.ndarray, box: np.ndarray, names: list[str]) -> tuple[str, float]:
    x0, y0, x1, y1 = (int(v) for v in box)
    counts = np.bincount(labels[y0:y1, x0:x1].ravel(), minlength=len(names))
    k = int(counts.argmax())
    return names[k], float(counts[k] / max(1, counts.sum()))


class References:
    """The target's own tiles (pixels as the encoder sees them, embeddings, the view each came from)
    and their distances to one another across views; `query` measures a target-absent view against
    them."""

    def __init__(self, tiles: np.ndarray, embeddings: np.ndarray, groups: np.ndarray,
                 views: list[Any] | None = None) -> None:
        from ezreal.eval.tile_twins import nearest_rms

        self.tiles, self.embeddings, self.groups = tiles, embeddings, groups
        self.views = views or []  # the view of each group, for naming where a twin's original is
        own, _ = nearest_rms(tiles, tiles, groups, groups)
        self.own_rms = own[np.isfinite(own)]
        self._scores: dict[str, np.ndarray] = {}

    @staticmethod
    def collect(views: list[Any], render: Any, encoder: Any, batcher: Any, fine: np.ndarray, label: int,
                min_fraction: float, tick: Any) -> References | None:
        """The tiles that `label` fills in each view; None when no view has one."""
        from ezreal.eval.tile_twins import filled_tiles

        tiles, embs, groups, kept = [], [], [], []
        for v in views:
            r = render(v)
            keep = filled_tiles(r.labels, fine, label, min_fraction)
            if keep.any():
                tiles.append(cut_tiles(batcher, r.rgb, fine[keep]))
                embs.append(np.array(encoder.encode_tiles(r.rgb, fine[keep])))
                groups += [len(kept)] * int(keep.sum())
                kept.append(v)
            tick()
        if not tiles:
            return None
        return References(np.concatenate(tiles), np.concatenate(embs), np.array(groups), kept)

    def scores(self, encoder: Any, prompt: str) -> np.ndarray:
        """What the encoder gives the target's own tiles under `prompt` (cached per prompt)."""
        if prompt not in self._scores:
            self._scores[prompt] = encoder.score(self.embeddings, prompt)
        return self._scores[prompt]

    def query(self, r: Any, prompt: str, encoder: Any, batcher: Any, fine: np.ndarray, twin_rms: float,
              options: Any, names: list[str], lookalike: int) -> dict[str, Any]:
        """One target-absent frame `r` (rgb, labels): its best tile, its twins, its closest tile."""
        from ezreal.eval.tile_twins import nearest_rms, twins_alone_state

        scores = encoder.score(encoder.encode_tiles(r.rgb, fine), prompt)
        d, near_ref = nearest_rms(cut_tiles(batcher, r.rgb, fine), self.tiles)
        twins = d <= twin_rms
        ideal = np.where(twins, self.scores(encoder, prompt)[np.maximum(near_ref, 0)], 0.0)
        best, near = int(np.argmax(scores)), int(np.argmin(d))
        cls, frac = _dominant(r.labels, fine[best], names)
        ncls, nfrac = _dominant(r.labels, fine[near], names)
        x0, y0, x1, y1 = (int(v) for v in fine[best])
        src = self.views[self.groups[near_ref[near]]] if self.views and near_ref[near] >= 0 else None
        return {"best_tile": best, "best_score": round(float(scores[best]), 4), "best_class": cls,
                "best_class_fraction": round(frac, 3),
                "best_distractor_fraction": round(float((r.labels[y0:y1, x0:x1] == lookalike).mean()), 3),
                "best_twin_rms": round(float(d[best]), 2), "twin_tiles": int(twins.sum()),
                "twins_alone": twins_alone_state(ideal, options.levels, options),
                "twin_tile_indices": [int(i) for i in np.flatnonzero(twins)],
                "closest_tile": near, "closest_rms": round(float(d[near]), 2),
                "closest_score": round(float(scores[near]), 4), "closest_class": ncls,
                "closest_class_fraction": round(nfrac, 3), "closest_reference": int(near_ref[near]),
                "closest_reference_view": None if src is None else {"distance_m": src.distance_m, "view": src.index}}


def _run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from ezreal.bench import range as rb
    from ezreal.eval.provenance import git_commit
    from ezreal.eval.tile_twins import TWIN_RMS
    from services.base_driver.sim import CLASS_NAMES, LABEL, TARGET_KINDS
    from services.perception.encoders import make_encoder
    from services.perception.encoders.preprocessing import TileBatcher
    from services.perception.pipeline import Options
    from services.perception.pyramid import PyramidSpec

    def err(msg: str) -> int:
        print(f"ezreal bench twins: {msg}", file=sys.stderr)
        return 2

    if args.target not in TARGET_KINDS:
        return err(f"unknown target kind {args.target!r} (known: {', '.join(sorted(TARGET_KINDS))})")
    if not 0.0 < args.min_fraction <= 1.0:
        return err(f"--min-fraction {args.min_fraction} must be in (0, 1]")
    if args.views < 1:
        return err("--views must be >= 1")
    twin_rms = TWIN_RMS if args.twin_rms is None else args.twin_rms
    try:
        planned_d = _floats("--plan-distances", args.plan_distances)
        distances = _floats("--distances", args.distances)
        ref_distances = _floats("--reference-distances", args.reference_distances)
        for option, ds in (("--distances", distances), ("--reference-distances", ref_distances)):
            extra = sorted(set(ds) - set(planned_d))
            if extra:
                raise ValueError(f"{option}: {', '.join(f'{d:g}' for d in extra)} m is not among --plan-distances "
                                 f"{args.plan_distances} (bench range's --distances, which fix the world seeds)")
        fired = detected_views(args.range_csv, args.target) if args.range_csv else None
    except (OSError, ValueError, KeyError) as exc:
        return err(str(exc))
    settings = {"config": args.config, "overrides": list(args.overrides), "encoders": [args.encoder],
                "variants": ["full"], "threads": 1, "corridor_m": args.corridor_m, "distance_from": args.distance_from,
                "min_visible_fraction": args.min_visible_fraction, "max_redraws": args.max_redraws,
                "render_cache": str(args.render_cache) if args.render_cache else None}
    try:
        pc, sim_cfg = rb._configs(settings)
        encoder = make_encoder(args.encoder, pc)
        options = Options.from_config(pc, args.encoder)
    except ValueError as exc:  # ConfigError: a field the user must fix
        return err(str(exc))
    cam = sim_cfg.camera
    planned = rb.planned_views(cam, sorted(TARGET_KINDS), planned_d, args.views, args.seed_start, args.lighting)
    refs_v = [v for v in planned if v.target == args.target and not v.negative and v.distance_m in ref_distances]
    negs_v = [v for v in planned if v.target == args.target and v.negative and v.distance_m in distances]
    fine = PyramidSpec(tuple(tuple(lv) for lv in pc.levels)).boxes(cam.height, cam.width)[0].reshape(-1, 4)
    # Distances in the encoder's own input space (its cut and resize; 48 px for one without), with a
    # batcher of our own: the encoder's is refilled by every frame it encodes.
    own = getattr(encoder, "batcher", None)
    batcher = TileBatcher(own.size, own.resize) if own is not None else TileBatcher(48)
    render = lambda v: rb.cached_render(v, sim_cfg, settings)  # noqa: E731
    with progress.bar(len(refs_v) + len(negs_v), "bench twins", "view", disable=args.json) as shown:
        refs = References.collect(refs_v, render, encoder, batcher, fine, LABEL[args.target], args.min_fraction,
                                  lambda: shown.update(1))
        if refs is None:
            return err(f"no tile of {args.target}'s own views at {args.reference_distances} m is "
                       f">= {args.min_fraction:g} {args.target}: lower --min-fraction or add distances")
        if not len(refs.own_rms):
            return err("the references come from one view only: no distances between views "
                       "(more --views or distances)")
        rows = []
        for v in negs_v:
            row = refs.query(render(v), v.prompt, encoder, batcher, fine, twin_rms, options, list(CLASS_NAMES),
                             LABEL["distractor"])
            rows.append({"role": v.role, "distance_m": v.distance_m, "view": v.index, "prompt": v.prompt,
                         "detected": None if fired is None else fired.get((v.role, v.distance_m, v.index)), **row})
            shown.update(1)
    summary = _summary(rows, twin_rms, refs.own_rms, len(refs.tiles), args, distances)
    summary["commit"] = git_commit()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "twins.json").write_text(json.dumps({**summary, "views": rows}, indent=1))
    (args.out / "twins.md").write_text(markdown(summary, rows))
    if args.json:
        print(json.dumps(summary), flush=True)
    # The numbers first, the picture last: a plotting error costs only the picture (a warning).
    by_key = {(v.role, v.distance_m, v.index): v for v in negs_v}
    save_figure(lambda path: picture(rows, by_key, render, refs, batcher, fine, args.target, path),
                args.out / "twins.png")
    if not args.json:
        print((args.out / "twins.md").read_text())
        print(f"wrote {args.out / 'twins.md'}, twins.json, twins.png")
    return 0


def picture(rows: list[dict[str, Any]], views: dict[tuple[str, float, int], Any], render: Any, refs: References,
            batcher: Any, fine: np.ndarray, target: str, path: Path, most: int = 4) -> None:
    """Up to `most` views that twins alone fire (detected ones first): each frame with its twin
    tiles outlined (magenta) and its best tile (yellow), and below it the closest twin beside the
    target's tile it copies, as the encoder sees both. No view fired by twins: no picture."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    picks = sorted((r for r in rows if r["twins_alone"] != "occluded"),
                   key=lambda r: (not r["detected"], r["distance_m"], r["view"]))[:most]
    if not picks:
        return
    fig, axes = plt.subplots(2, len(picks), figsize=(4.0 * len(picks), 6.0), dpi=90, squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2]})
    for ax in axes.ravel():
        ax.axis("off")
    for i, row in enumerate(picks):
        frame = render(views[(row["role"], row["distance_m"], row["view"])])
        top, bottom = axes[0][i], axes[1][i]
        top.imshow(frame.rgb)
        for k, colour in [(k, "magenta") for k in row["twin_tile_indices"]] + [(row["best_tile"], "yellow")]:
            x0, y0, x1, y1 = (int(v) for v in fine[k])
            top.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor=colour, linewidth=1.2))
        det = {True: "detected", False: "not detected", None: ""}[row["detected"]]
        top.set_title(f"{row['role']} {row['distance_m']:g} m #{row['view']} {det}\n{row['twin_tiles']} twins, "
                      f"alone: {row['twins_alone']}", fontsize=9)
        src = row["closest_reference_view"] or {}
        k = row["closest_tile"]
        gap = np.full((refs.tiles.shape[1], 4, 3), 255, np.uint8)
        pair = np.concatenate([cut_tiles(batcher, frame.rgb, fine[k:k + 1])[0], gap,
                               refs.tiles[row["closest_reference"]]], 1)
        bottom.imshow(pair, interpolation="nearest")
        bottom.set_title(f"its tile (score {row['closest_score']:.2f}) | {target} "
                         f"{src.get('distance_m', 0):g} m #{src.get('view', '?')}: {row['closest_rms']:.2f} RMS",
                         fontsize=8)
    fig.suptitle(f"pixel twins of the {target} in its target-absent views (magenta: twins, yellow: best tile)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _summary(rows: list[dict[str, Any]], twin_rms: float, own: np.ndarray, n_refs: int, args: argparse.Namespace,
             distances: list[float]) -> dict[str, Any]:
    cells = []
    for d in distances:
        for role in sorted({r["role"] for r in rows}):
            sel = [r for r in rows if r["distance_m"] == d and r["role"] == role]
            if not sel:
                continue
            det = [r for r in sel if r["detected"]]
            cells.append({"distance_m": d, "role": role, "views": len(sel),
                          "with_twins": sum(r["twin_tiles"] > 0 for r in sel),
                          "detected_on_lookalike": (sum(r["best_distractor_fraction"] > 0 for r in det)
                                                    if args.range_csv else None),
                          "twins_alone_fire": sum(r["twins_alone"] != "occluded" for r in sel),
                          "detected": len(det) if args.range_csv else None,
                          "detected_with_twins": sum(r["twin_tiles"] > 0 for r in det) if args.range_csv else None,
                          "median_best_twin_rms": round(statistics.median(r["best_twin_rms"] for r in sel), 2)})
    return {"target": args.target, "references": n_refs, "twin_rms": twin_rms,
            "reference_own_rms_p10_p50_p90": [round(float(x), 2) for x in np.percentile(own, [10, 50, 90])],
            "min_fraction": args.min_fraction, "cells": cells}


def markdown(summary: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    p10, p50, p90 = summary["reference_own_rms_p10_p50_p90"]
    out = [f"# Pixel twins of {summary['target']} (ezreal bench twins, {summary['commit'] or 'no commit'})", "",
           f"{summary['references']} reference tiles (finest level, >= {summary['min_fraction']:g} "
           f"{summary['target']}); their RMS distance to the nearest reference of another view (0-255 per "
           f"channel): p10 {p10}, median {p50}, p90 {p90}. A tile of a target-absent view within "
           f"{summary['twin_rms']:g} RMS of a reference is a twin: the target's own picture, which an encoder "
           "that finds the target must score as the target.", "",
           "| distance m | role | views | views with a twin tile | detected | detected, with a twin tile | "
           "detected, best tile on a look-alike | twins alone fire | median twin RMS of the best tile |",
           "|---|---|---|---|---|---|---|---|---|"]
    for c in summary["cells"]:
        det = "–" if c["detected"] is None else c["detected"]
        dt = "–" if c["detected_with_twins"] is None else c["detected_with_twins"]
        la = "–" if c["detected_on_lookalike"] is None else c["detected_on_lookalike"]
        out.append(f"| {c['distance_m']:g} | {c['role']} | {c['views']} | {c['with_twins']} | {det} | {dt} | {la} | "
                   f"{c['twins_alone_fire']} | {c['median_best_twin_rms']} |")
    out += ["", "| distance m | role | view | detected | best tile: score / class (share) / look-alike share / "
            "twin RMS | twin tiles | twins alone | closest tile: RMS / score / class (share) |",
            "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        det = "–" if r["detected"] is None else ("yes" if r["detected"] else "no")
        out.append(f"| {r['distance_m']:g} | {r['role']} | {r['view']} | {det} | {r['best_score']:.2f} / "
                   f"{r['best_class']} ({r['best_class_fraction']:.2f}) / {r['best_distractor_fraction']:.2f} / "
                   f"{r['best_twin_rms']} | {r['twin_tiles']} | {r['twins_alone']} | "
                   f"{r['closest_rms']} / {r['closest_score']:.2f} / {r['closest_class']} "
                   f"({r['closest_class_fraction']:.2f}) |")
    return "\n".join(out) + "\n"
