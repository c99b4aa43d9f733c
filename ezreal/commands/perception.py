"""`ezreal perception train|calibrate`: build the compact encoder and its visibility thresholds.

train      render sim frames, train the compact CLIP-style encoder, write weights + report
           (services/perception/weights: compact.pt, training.csv, loss.png, heldout.json).
calibrate  render labelled sim frames (visible / occluded, from segmentation) and pick per-level
           visibility thresholds for an encoder; writes a JSON + markdown report and prints the
           config snippet for perception.visibility.thresholds.
calibrate-reid
           render the same target across distances and views against what the anchor lands on
           otherwise (turned away, before a gate, another target kind under the prompt) and report
           the re-ID ROC of both descriptors (target region, coarse tile) with the chosen
           memory.reid.min_consistency.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ezreal import progress
from ezreal.argtypes import fraction
from ezreal.common import add_config_arguments

if TYPE_CHECKING:
    from ezreal.training.renderer import DataParams

WEIGHTS_DIR = "services/perception/weights"
# Where results go unless --out says otherwise: never over the shipped weights and reports (a
# training or calibration run is an experiment until someone decides to ship it).
OUT_DIR = "out/perception"
CALIBRATION_SEED_OFFSET = 200_000
REID_SEED_OFFSET = 300_000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perception", help="train the compact encoder / calibrate visibility thresholds",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ps = p.add_subparsers(dest="perception_command", metavar="ACTION", required=True)

    t = ps.add_parser("train", help="train the compact encoder on simulator renderings (one seed = one result)")
    t.add_argument("--arch", choices=("compact", "clip-vit"), default="compact",
                   help="compact: the CNN + bag-of-words encoder (compact.pt); clip-vit: a small transformers "
                        "CLIPModel saved with save_pretrained, loadable as hf:<out> (ezreal/training/clip.py) "
                        "(default %(default)s)")
    t.add_argument("--seed", type=int, default=0, help="data + training seed (default %(default)s)")
    t.add_argument("--frames", type=int, default=360, help="training frames to render (default %(default)s)")
    t.add_argument("--holdout", type=int, default=48, help="held-out frames, unseen seeds (default %(default)s)")
    t.add_argument("--epochs", type=int, default=None, help="training epochs (default 12 compact, 8 clip-vit)")
    t.add_argument("--input-size", type=int, default=32, help="tile input size in px (default %(default)s)")
    t.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s)")
    t.add_argument("--scenario-every", type=int, default=0, metavar="N",
                   help="take every N-th training frame on the approach of a short/long/mixed scenario world "
                        "(gates, close-up walls) instead of an open snapshot; 0 = off, as the shipped weights")
    t.add_argument("--far-share", type=fraction, default=0.0,
                   help="share of frames whose distance is redrawn uniformly in 100-150 m (default %(default)s)")
    t.add_argument("--far-share-kind", action="append", default=[], metavar="KIND=SHARE",
                   help="this kind's own far share, at least --far-share (repeatable; e.g. statue=0.7): "
                        "more 100-150 m frames of one kind, the other kinds' frames unchanged")
    t.add_argument("--near-share", type=fraction, default=0.0,
                   help="share of frames whose distance is redrawn uniformly between the kind's closest snapshot "
                        "distance and 10 m: the end of an approach (default %(default)s)")
    t.add_argument("--distractor-every", type=int, default=0, metavar="N",
                   help="every N-th frame looks at a target-coloured distractor from --distractor-range "
                        "(hard negative); 0 = off (default)")
    t.add_argument("--distractor-range", default="4,40", metavar="LO,HI",
                   help="the distractor frames' distance range in m, 0 < LO < HI (default %(default)s; e.g. 4,15 "
                        "for the close kiosks and balls the prompt fired on in the range bench)")
    t.add_argument("--target-crops", type=int, default=0, metavar="N",
                   help="per frame with the target in view, N extra fine-tile-sized boxes around random target "
                        "pixels (more positives of small far targets at every alignment); 0 = off (default)")
    t.add_argument("--target-boost", type=float, default=4.0,
                   help="target-kind pixels count x this in a tile's label (default %(default)s)")
    t.add_argument("--distractor-boost", type=float, default=1.0,
                   help="distractor pixels count x this in a tile's label, as target pixels do x --target-boost: "
                        "the look-alikes' tiles say 'a small object' (default %(default)s = off; reuses a --cache "
                        "of any value)")
    t.add_argument("--boost-by-area", action="store_true",
                   help="the target and distractor boosts fall with a tile's area: 1 + (B - 1) x fine-tile area / "
                        "tile area (a coarse tile x2.5 for B = 25), so a grass tile with a strip of wall along its "
                        "edge is not labelled the target; labels only (reuses a --cache holding tile boxes)")
    t.add_argument("--hard-negatives", action="append", default=[], metavar="TEACHER",
                   help="a compact checkpoint (or weights folder) whose hard negatives join the training tiles: "
                        "tiles it scores >= --hard-negative-min-score under a kind the label says is absent, "
                        "pixel twins of the kind's own tiles left out; repeatable (the union: mine again with "
                        "the last student); the teacher's input size and resize must be the student's; reuses "
                        "a --cache (default: off)")
    t.add_argument("--hard-negative-repeat", type=int, default=4, metavar="N",
                   help="each hard negative is added N more times, N >= 1 (default %(default)s)")
    t.add_argument("--hard-negative-min-score", type=float, default=0.5, metavar="S",
                   help="the teacher's score from which a negative tile is hard, in (0, 1) (default %(default)s)")
    t.add_argument("--pool", choices=("avg", "avgmax"), default="avg",
                   help="image tower head: global average, or average + max (keeps small far targets) "
                        "(default %(default)s)")
    t.add_argument("--exposure-aug", type=float, default=0.0,
                   help="strength of the per-tile exposure + haze augmentation; 0 = off (default)")
    t.add_argument("--channels-last", action="store_true",
                   help="train the image tower on NHWC tensors: ~1.3x faster steps, not bit-identical to the "
                        "default NCHW (off: the shipped weights' commands reproduce them)")
    t.add_argument("--resize", choices=("area", "octave"), default="area",
                   help="how tiles are resized to the input size: area (per tile, as the shipped weights) or "
                        "octave (the frame halved by box filtering, then bilinear per tile: ~4x less "
                        "preprocessing); stored in the checkpoint (default %(default)s)")
    t.add_argument("--coords", choices=("none", "row"), default="none",
                   help="extra input plane: row = each pixel's frame row, so the tower knows where a tile stands "
                        "against the horizon (a close kiosk from a far library); stored in the checkpoint; "
                        "needs tiles cached with their boxes (default %(default)s)")
    t.add_argument("--out", default=f"{OUT_DIR}/<arch>",
                   help=f"output folder (default %(default)s; the shipped weights live in {WEIGHTS_DIR})")
    t.add_argument("--cache", default=None, metavar="DIR",
                   help="keep the rendered training tiles here and reuse them on a rerun with the same data params")
    t.set_defaults(func=_train)

    c = ps.add_parser("calibrate", help="pick per-level visibility thresholds from labelled sim frames")
    c.add_argument("--encoder", default="compact", help="compact, oracle or hf:<folder> (default %(default)s)")
    c.add_argument("--frames", type=int, default=160, help="frames to render (default %(default)s)")
    c.add_argument("--seed", type=int, default=0,
                   help=f"seed; frames use seeds seed+{CALIBRATION_SEED_OFFSET}.. (default %(default)s)")
    c.add_argument("--min-visible-px", type=int, default=30,
                   help="a frame is 'visible' with at least this many target pixels (default %(default)s)")
    c.add_argument("--negatives", default="turned,other,distractor,gate",
                   help="kinds of target-absent frames, cycled over the half of the frames without the target: "
                        "turned (away), other (target kind under this prompt), distractor (4-40 m), gate "
                        "(2-15 m before a scenario gate); 'turned' alone = the shipped calibration "
                        "(default %(default)s)")
    c.add_argument("--level-f1-slack", type=float, default=0.05,
                   help="every level keeps its own F1 within this of its own optimum while the combined rule "
                        "is tuned; inf = the unconstrained ascent of the shipped calibration (default %(default)s)")
    c.add_argument("--far-share", type=fraction, default=0.0,
                   help="share of the frames redrawn at 100-150 m, as in training (default %(default)s: "
                        "log-uniform 10-150 m only, where a 150 m target is one frame in seven)")
    c.add_argument("--max-false-rate", type=fraction, default=None,
                   help="cap on the combined rule's false-positive rate over the target-absent frames "
                        "(default: none)")
    c.add_argument("--render-cache", default=None, metavar="DIR",
                   help="keep the rendered frames here and reuse them (calibrate several encoders on one set)")
    c.add_argument("--out", default=None, metavar="FILE.json",
                   help=f"report path (default {OUT_DIR}/calibration_<encoder>.json, + .md)")
    add_config_arguments(c)
    c.set_defaults(func=_calibrate)

    r = ps.add_parser("calibrate-reid", help="re-identification ROC per descriptor and the chosen threshold")
    r.add_argument("--encoder", default="compact", help="compact, oracle or hf:<folder> (default %(default)s)")
    r.add_argument("--worlds", type=int, default=24, help="simulator worlds, kinds in turn (default %(default)s)")
    r.add_argument("--seed", type=int, default=0,
                   help=f"seed; worlds use seeds seed+{REID_SEED_OFFSET}.. (default %(default)s)")
    r.add_argument("--rule", choices=["youden", "far"], default="youden",
                   help="threshold rule: youden = max TAR - FAR; far = lowest threshold with FAR <= --max-far "
                        "(default %(default)s)")
    r.add_argument("--max-far", type=fraction, default=0.05,
                   help="the largest false-accept rate allowed: rule far's bound, or with --rule youden the "
                        "report's other rule (default %(default)s)")
    r.add_argument("--out", default=None, metavar="FILE.json",
                   help=f"report path (default {OUT_DIR}/reid_<encoder>.json, + .md)")
    add_config_arguments(r)
    r.set_defaults(func=_calibrate_reid)


def _train(args: argparse.Namespace) -> int:
    from ezreal.training.compact import TrainParams, run

    if args.epochs is not None and args.epochs < 1:
        print("ezreal perception train: --epochs must be >= 1", file=sys.stderr)
        return 2
    args.out = args.out.replace("<arch>", args.arch)
    if args.arch == "clip-vit":
        return _train_clip(args)
    args.epochs = args.epochs or 12
    if args.exposure_aug < 0:
        print("ezreal perception train: --exposure-aug must be >= 0", file=sys.stderr)
        return 2
    dp = _data_params(args)
    if dp is None or not _teachers_fit(dp, args.input_size, args.resize):
        return 2
    tp = TrainParams(epochs=args.epochs, input_size=args.input_size, seed=args.seed, threads=args.threads,
                     pool=args.pool, exposure_aug=args.exposure_aug, channels_last=args.channels_last,
                     resize=args.resize, coords=args.coords)
    t0 = time.time()
    report = run(Path(args.out), dp, tp, Path(args.cache) if args.cache else None)
    print(json.dumps({k: report[k] for k in ("fine_tile_accuracy", "target_tile_recall", "mean_err_deg",
                                             "bearing_by_distance", "final_loss")}, indent=2))
    print(f"done in {time.time() - t0:.0f} s; weights and report in {args.out}")
    return 0


def _data_params(args: argparse.Namespace) -> DataParams | None:
    """The frame options both architectures share, checked (None after a one-line error on stderr)."""
    from ezreal.training.renderer import DataParams

    if args.scenario_every < 0 or args.distractor_every < 0 or args.target_crops < 0 \
            or not 0.0 <= args.far_share <= 1.0 \
            or args.target_boost < 1.0 or args.distractor_boost < 1.0 \
            or not 0.0 <= args.near_share <= 1.0 - args.far_share:
        print("ezreal perception train: need --scenario-every, --distractor-every, --target-crops >= 0, "
              "--far-share in [0, 1], "
              "--near-share in [0, 1 - far-share], --target-boost >= 1, --distractor-boost >= 1", file=sys.stderr)
        return None
    if args.hard_negative_repeat < 1 or not 0.0 < args.hard_negative_min_score < 1.0:
        print(f"ezreal perception train: need --hard-negative-repeat >= 1 (got {args.hard_negative_repeat}) and "
              f"--hard-negative-min-score in (0, 1) (got {args.hard_negative_min_score:g})", file=sys.stderr)
        return None
    by_kind = _far_share_by_kind(args.far_share_kind, args.far_share)
    distractor_range = _distractor_range(args.distractor_range)
    if by_kind is None or distractor_range is None:
        return None
    return DataParams(n_frames=args.frames, n_holdout=args.holdout, seed=args.seed,
                      scenario_every=args.scenario_every, far_share=args.far_share, near_share=args.near_share,
                      distractor_every=args.distractor_every, target_boost=args.target_boost,
                      target_crops=args.target_crops, far_share_by_kind=by_kind,
                      distractor_range_m=distractor_range, distractor_boost=args.distractor_boost,
                      boost_by_area=args.boost_by_area, hard_negatives=tuple(args.hard_negatives),
                      hard_negative_repeat=args.hard_negative_repeat,
                      hard_negative_min_score=args.hard_negative_min_score)


def _teachers_fit(dp: DataParams, input_size: int, resize: str) -> bool:
    """Every --hard-negatives teacher exists and scores tiles cut as the student's (else a one-line
    error naming it, before any frame renders)."""
    from ezreal.training.hard_negatives import check_teacher

    for teacher in dp.hard_negatives:
        try:
            check_teacher(teacher, input_size, resize)
        except (OSError, ValueError) as exc:
            print(f"ezreal perception train: --hard-negatives {exc}", file=sys.stderr)
            return False
    return True


def _distractor_range(text: str) -> tuple[float, float] | None:
    """--distractor-range LO,HI, checked (None after a one-line error naming the value)."""
    lo_hi = text.split(",")
    try:
        lo, hi = (float(v) for v in lo_hi)
    except ValueError:
        lo = hi = -1.0
    if len(lo_hi) != 2 or not 0.0 < lo < hi < math.inf:
        print(f"ezreal perception train: --distractor-range {text!r}: need LO,HI in metres with 0 < LO < HI",
              file=sys.stderr)
        return None
    return lo, hi


def _far_share_by_kind(items: list[str], far_share: float) -> dict[str, float] | None:
    """--far-share-kind KIND=SHARE items, checked (None after a one-line error naming the item)."""
    from ezreal.training.renderer import target_kinds

    known, out = target_kinds(), {}
    for item in items:
        kind, _, value = item.partition("=")
        try:
            share = float(value)
        except ValueError:
            share = -1.0
        if kind not in known or not far_share <= share <= 1.0 or kind in out:
            print(f"ezreal perception train: --far-share-kind {item!r}: need KIND=SHARE once per kind, KIND one of "
                  f"{', '.join(sorted(known))}, SHARE in [--far-share, 1]", file=sys.stderr)
            return None
        out[kind] = share
    return out


def _train_clip(args: argparse.Namespace) -> int:
    """--arch clip-vit: the compact trainer's data options that change its frames apply as well;
    the CNN-only ones (--pool, --exposure-aug, --input-size, --channels-last, --resize, --coords) do not."""
    from ezreal.training.clip import ClipTrainParams, run

    if args.pool != "avg" or args.exposure_aug != 0.0 or args.input_size != 32 or args.channels_last \
            or args.resize != "area" or args.coords != "none" or args.hard_negatives:
        print("ezreal perception train: --pool, --exposure-aug, --input-size, --channels-last, --resize, --coords "
              "and --hard-negatives are for --arch compact", file=sys.stderr)
        return 2
    dp = _data_params(args)
    if dp is None:
        return 2
    tp = ClipTrainParams(epochs=args.epochs or 8, seed=args.seed, threads=args.threads)
    t0 = time.time()
    report = run(Path(args.out), dp, tp, Path(args.cache) if args.cache else None)
    print(json.dumps({k: report[k] for k in ("paths", "final_loss", "weights_bytes", "parameters")}, indent=2))
    print(f"done in {time.time() - t0:.0f} s; checkpoint (load it as hf:{args.out}) and report in {args.out}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np
    import torch

    from ezreal.training.renderer import DataParams, frame_plan, min_distances, render
    from services.base_driver.sim import CLASS_NAMES, LABEL, TARGET_KINDS, SimConfig
    from services.perception import calibration
    from services.perception.config import encoder_kind, load
    from services.perception.encoders import make_encoder
    from services.perception.encoders.base import FrameAux
    from services.perception.pipeline import Options, Pipeline
    from shared.config import load_config

    pc = load(load_config(args.config, args.overrides))
    torch.set_num_threads(pc.torch_threads)
    cv2.setNumThreads(pc.torch_threads)
    enc = make_encoder(args.encoder, pc)
    opts = Options.from_config(pc, args.encoder)
    opts.fills_view_score = None  # calibrate the §4 statistics alone
    pipe = Pipeline(enc, opts)
    cam = SimConfig().camera
    hfov = math.degrees(2 * math.atan(math.tan(math.radians(cam.effective_vfov_deg) / 2) * cam.width / cam.height))
    if not 0.0 <= args.far_share <= 1.0:
        print("ezreal perception calibrate: need --far-share in [0, 1]", file=sys.stderr)
        return 2
    dp = DataParams(n_frames=args.frames, seed=args.seed + CALIBRATION_SEED_OFFSET, negative_every=2,
                    far_share=args.far_share)
    samples, skipped = [], 0
    t0 = time.time()
    kinds = sorted(TARGET_KINDS)
    roles = [] if args.negatives.strip() in ("", "none") else [r.strip() for r in args.negatives.split(",") if r]
    try:
        plan = calibration.hard_negative_plan(frame_plan(dp, False, kinds, hfov, min_distances(kinds)), roles,
                                              kinds, hfov / 2 - dp.bearing_margin_deg, dp.seed)
    except ValueError as exc:
        print(f"ezreal perception calibrate: {exc}", file=sys.stderr)
        return 2
    if not args.level_f1_slack >= 0 or (args.max_false_rate is not None and not 0 <= args.max_false_rate <= 1):
        print("ezreal perception calibrate: need --level-f1-slack >= 0 and --max-false-rate in [0, 1]",
              file=sys.stderr)
        return 2
    for item in progress.each(plan, "calibration frames", "frame"):
        fr = _cached(render, item, args.render_cache)
        # The prompted kind's own pixels: in another kind's world the truth counts that world's target.
        px = int((fr["labels"] == LABEL[item["kind"]]).sum())
        if 0 < px < args.min_visible_px:
            skipped += 1
            continue
        prompt = TARGET_KINDS[item["kind"]].prompts[0]
        aux = FrameAux(labels=fr["labels"], classes=list(CLASS_NAMES), target_kind=item["kind"])
        res = pipe.run(fr["rgb"], prompt, fr["K"], aux)
        samples.append(calibration.Sample([s.r for s in res.stats], [s.sigma for s in res.stats], px > 0,
                                          {**{k: item.get(k) for k in ("seed", "kind", "distance", "bearing", "role")},
                                           "visible_px": px}))
    report: dict[str, Any] = calibration.calibrate(samples, level_f1_slack=args.level_f1_slack,
                                                   max_false_rate=args.max_false_rate)
    report["by_role"] = _by_role(samples, report)
    kind = encoder_kind(args.encoder)
    report.update(encoder=args.encoder, skipped_ambiguous=skipped, min_visible_px=args.min_visible_px,
                  seeds=[dp.seed, dp.seed + args.frames - 1], stats_on=pc.visibility.stats_on,
                  seconds=round(time.time() - t0, 1),
                  command=f"ezreal perception calibrate --encoder {args.encoder} --frames {args.frames} "
                          f"--seed {args.seed} --negatives {args.negatives or 'none'} "
                          f"--level-f1-slack {args.level_f1_slack:g}"
                          + (f" --far-share {args.far_share:g}" if args.far_share else "")
                          + (f" --max-false-rate {args.max_false_rate:g}" if args.max_false_rate is not None else ""),
                  config_snippet=calibration.json5_snippet(kind, report),
                  frames=[{**s.meta, "r": np.round(s.r, 4).tolist(), "sigma": np.round(s.sigma, 5).tolist()}
                          for s in samples])
    _write_report(Path(args.out or f"{OUT_DIR}/calibration_{kind}.json"), report, _markdown(report))
    return 0


def _write_report(out: Path, report: dict[str, Any], markdown: str) -> None:
    """A calibration's JSON report, its markdown twin beside it, and the markdown on stdout."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(markdown)
    print(markdown)
    print(f"report: {out} (+ .md)")


def _cached(render: Any, item: dict[str, Any], folder: str | None) -> dict[str, Any]:
    """render(item), through an on-disk cache keyed by the item when `folder` is given: the frames do
    not depend on the encoder, so every candidate is calibrated on the same set for one render cost."""
    import hashlib
    import pickle
    import zlib

    if not folder:
        return render(item)
    key = hashlib.sha1(json.dumps({"format": 1, **item}, sort_keys=True, default=str).encode()).hexdigest()[:24]
    path = Path(folder) / f"{key}.pkl.z"
    if path.is_file():
        return pickle.loads(zlib.decompress(path.read_bytes()))
    fr = render(item)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(zlib.compress(pickle.dumps(fr, protocol=pickle.HIGHEST_PROTOCOL), 3))
    tmp.replace(path)
    return fr


def _by_role(samples: list[Any], report: dict[str, Any]) -> dict[str, Any]:
    """Per kind of frame: how many, how many show the target, and how often each combined rule fires."""
    th = [(lv["r"], lv["sigma"]) for lv in report["levels"]]
    out: dict[str, Any] = {}
    for s in samples:
        passes = [r > t[0] and sg > t[1] for r, sg, t in zip(s.r, s.sigma, th, strict=True)]
        d = out.setdefault(s.meta.get("role") or "target", {"n": 0, "visible": 0, "any_level": 0, "coarse": 0})
        d["n"] += 1
        d["visible"] += int(s.visible)
        d["any_level"] += int(any(passes))
        d["coarse"] += int(passes[-1])
    return out


def _markdown(rep: dict[str, Any]) -> str:
    lines = [f"# Visibility calibration: {rep['encoder']}", "",
             f"`{rep['command']}`: {rep['n_frames']} frames ({rep['n_visible']} visible, {rep['n_occluded']} "
             f"occluded; {rep['skipped_ambiguous']} with 1..{rep['min_visible_px'] - 1} target px left out), "
             f"statistics on the {rep['stats_on']} maps.", "",
             "| level | w_r | w_sigma | precision | recall | F1 | level's own best F1 |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for lv in rep["levels"]:
        lines.append(f"| {lv['level']} | {lv['r']} | {lv['sigma']} | {lv['precision']:.3f} | {lv['recall']:.3f} "
                     f"| {lv['f1']:.3f} | {lv.get('own_best_f1', '–')} |")
    for k, v in rep.items():
        if k.startswith("rule_"):
            lines.append(f"| {k} | | | {v['precision']:.3f} | {v['recall']:.3f} | {v['f1']:.3f} | |")
    if rep.get("by_role"):
        lines += ["", "Per kind of frame (any level passes = detected; coarse passes = 'visible'):", "",
                  "| frames | n | with target | any level passes | coarse passes |", "|---|---:|---:|---:|---:|"]
        for role, d in rep["by_role"].items():
            lines.append(f"| {role} | {d['n']} | {d['visible']} | {d['any_level']} | {d['coarse']} |")
    obj = rep.get("objective", {})
    if obj:
        lines += ["", f"Objective: combined-rule F1, each level within {obj['level_f1_slack']} of its own best F1"
                  + (f", false-positive rate <= {obj['max_false_rate']}" if obj.get("max_false_rate") is not None
                     else "") + f" (feasible: {obj['feasible']}); false-positive rate of the combined rule "
                  f"{obj['false_rate_any_level']:.3f}."]
    lines += ["", f"Config: `{rep['config_snippet']}`", ""]
    return "\n".join(lines)


# Where the views of one world stand (m): references are long-range clear sightings, as keyframes
# are; queries are later views, nearer and farther, of the same world.
REID_REFERENCE_M = (60.0, 90.0, 120.0)
REID_QUERY_M = (10.0, 20.0, 35.0, 150.0)
REID_MIN_TARGET_FRACTION = 0.1  # of the anchor's best fine tile: the anchor is on the target


def _reid_views(i: int, seed: int, kind: str, hfov: float) -> list[dict[str, Any]]:
    """The planned views of world i: references, queries, two turned away, one before a gate."""
    import random

    rng = random.Random(f"ezreal-reid/{seed}")
    half = hfov / 2 - 6.0
    views = [{"seed": seed, "kind": kind, "distance": d, "bearing": round(rng.uniform(-half, half), 2), "role": "ref"}
             for d in REID_REFERENCE_M]
    views += [{"seed": seed, "kind": kind, "distance": d, "bearing": round(rng.uniform(-half, half), 2),
               "role": "query"} for d in REID_QUERY_M]
    views += [{"seed": seed, "kind": kind, "distance": 40.0, "bearing": round(rng.uniform(80, 170) * s, 2),
               "role": "turned away"} for s in (-1, 1)]
    views.append({"seed": seed + 50_000, "kind": kind, "scenario": ("short", "long", "mixed")[i % 3],
                  "along": 0.5, "before_gate_m": round(rng.uniform(2.0, 12.0), 2), "bearing": 0.0,
                  "distance": None, "role": "before a gate"})
    return views


def _calibrate_reid(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from ezreal.training.renderer import min_distances, render
    from services.base_driver.sim import CLASS_NAMES, LABEL, TARGET_KINDS, SimConfig
    from services.perception import reid_calibration as rc
    from services.perception.config import encoder_kind, load
    from services.perception.encoders import make_encoder
    from services.perception.encoders.base import FrameAux
    from services.perception.pipeline import Options, Pipeline
    from shared.config import load_config

    if args.worlds < 2 or not 0.0 < args.max_far < 1.0:
        print("ezreal perception calibrate-reid: --worlds must be >= 2 and --max-far in (0, 1)", file=sys.stderr)
        return 2
    pc = load(load_config(args.config, args.overrides))
    torch.set_num_threads(pc.torch_threads)
    cv2.setNumThreads(pc.torch_threads)
    opts = Options.from_config(pc, args.encoder)
    opts.descriptor_source = "target"  # both descriptors from one run: the coarse one is in coarse_embeddings
    pipe = Pipeline(make_encoder(args.encoder, pc), opts)
    cam = SimConfig().camera
    hfov = math.degrees(2 * math.atan(math.tan(math.radians(cam.effective_vfov_deg) / 2) * cam.width / cam.height))
    kinds = sorted(TARGET_KINDS)
    near = min_distances(kinds)
    descriptors = ("target", "coarse")
    refs: dict[str, dict[str, list]] = {d: {} for d in descriptors}
    queries: dict[str, list] = {d: [] for d in descriptors}
    frames: list[tuple[str, str, dict[str, Any]]] = []  # (world, kind, rendered query frame) for look-alikes
    t0 = time.time()

    def describe(fr: dict[str, Any], kind: str) -> tuple[dict[str, Any], float]:
        prompt = TARGET_KINDS[kind].prompts[0]
        res = pipe.run(fr["rgb"], prompt, fr["K"], FrameAux(labels=fr["labels"], classes=list(CLASS_NAMES),
                                                             target_kind=kind))
        x0, y0, x1, y1 = (int(v) for v in res.target_boxes[0])
        tile = fr["labels"][y0:y1, x0:x1]
        on_target = float((tile == LABEL[fr["kind"]]).mean()) if tile.size else 0.0
        cols = pipe.spec.levels[-1][1]
        coarse = res.coarse_embeddings[res.anchor[0] * cols + res.anchor[1]]
        return {"target": res.descriptor, "coarse": coarse}, on_target

    for i in progress.each(range(args.worlds), "re-ID worlds", "world"):
        kind = kinds[i % len(kinds)]
        world = f"w{i}"
        seed = args.seed + REID_SEED_OFFSET + i
        for v in _reid_views(i, seed, kind, hfov):
            if v.get("distance") is not None:
                v["distance"] = max(v["distance"], near[kind])
            fr = render(v)
            desc, on_target = describe(fr, kind)
            meta = {k: v[k] for k in ("seed", "distance", "bearing") if v.get(k) is not None}
            meta.update(kind=kind, on_target=round(on_target, 3))
            if v["role"] == "ref":
                if on_target >= REID_MIN_TARGET_FRACTION:
                    for d in descriptors:
                        refs[d].setdefault(world, []).append(desc[d])
                continue
            if v["role"] == "query":
                frames.append((world, kind, fr))
            if 0.0 < on_target < REID_MIN_TARGET_FRACTION:
                continue  # the anchor grazes the target: neither the target nor something else
            positive = on_target >= REID_MIN_TARGET_FRACTION
            label = "same target" if positive else ("anchor off target" if v["role"] == "query" else v["role"])
            for d in descriptors:
                queries[d].append(rc.Query(world, desc[d], positive, label, meta))
    # Look-alikes: another world's target under this world's prompt, against this world's references.
    for i in range(args.worlds):
        world, kind = f"w{i}", kinds[i % len(kinds)]
        other = [(w, k, fr) for w, k, fr in frames if k != kind][i % 4::4][:2]
        for _w, k, fr in other:
            desc, _ = describe(fr, kind)
            for d in descriptors:
                queries[d].append(rc.Query(world, desc[d], False, "other target",
                                           {"kind": kind, "shown": k, "distance": fr.get("distance")}))
    reports = {d: rc.report(refs[d], queries[d], args.max_far, args.rule) for d in descriptors}
    kindname = encoder_kind(args.encoder)
    out = Path(args.out or f"{OUT_DIR}/reid_{kindname}.json")
    full = {"encoder": args.encoder, "descriptor_in_use": pc.descriptor.source, "worlds": args.worlds,
            "seeds": [args.seed + REID_SEED_OFFSET, args.seed + REID_SEED_OFFSET + args.worlds - 1],
            "references": {d: sum(len(v) for v in refs[d].values()) for d in descriptors},
            "seconds": round(time.time() - t0, 1), "descriptors": reports,
            "command": f"ezreal perception calibrate-reid --encoder {args.encoder} --worlds {args.worlds} "
                       f"--seed {args.seed} --rule {args.rule} --max-far {args.max_far}",  # both rules use it
            "queries": [{**q.meta, "class": q.kind, "positive": q.positive} for q in queries["target"]]}
    _write_report(out, full, _reid_markdown(full))
    return 0


def _rule_text(r: dict[str, Any]) -> str:
    if r["rule"] == "youden":
        return (f"the threshold maximises TAR - FAR (Youden); \"other rule\" = the lowest threshold with "
                f"FAR <= {r['max_far']}")
    return f"the threshold is the lowest with FAR <= {r['max_far']}; \"other rule\" = Youden (max TAR - FAR)"


def _reid_markdown(rep: dict[str, Any]) -> str:
    lines = [f"# Re-identification calibration: {rep['encoder']}", "",
             f"`{rep['command']}` ({rep['seconds']:.0f} s): {rep['worlds']} worlds, seeds {rep['seeds'][0]}.."
             f"{rep['seeds'][1]}. Accept iff consistency (max cosine with the world's reference descriptors) "
             f">= threshold; {_rule_text(rep['descriptors']['target'])}.",
             "", "| descriptor | references | positives | negatives | AUC | threshold | TAR | FAR | other rule: "
             "threshold (TAR, FAR) |", "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for d, r in rep["descriptors"].items():
        c, o = r["chosen"], r["other_rule"]
        lines.append(f"| {d}{' (in use)' if d == rep['descriptor_in_use'] else ''} | {rep['references'][d]} | "
                     f"{r['n_positive']} | {r['n_negative']} | {r['auc']:.3f} | {c['threshold']:.3f} | "
                     f"{c['tar']:.3f} | {c['far']:.3f} | {o['threshold']:.3f} ({o['tar']:.3f}, {o['far']:.3f}) |")
    lines += ["", "Accepted at the chosen threshold, per kind of query (target descriptor / coarse tile):", "",
              "| query | n | accepted (target) | median consistency (target) | accepted (coarse) | "
              "median consistency (coarse) |", "|---|---:|---:|---:|---:|---:|"]
    t, c = rep["descriptors"]["target"]["by_kind"], rep["descriptors"]["coarse"]["by_kind"]
    for k in t:
        def med(x):
            return "–" if x is None else f"{x:.3f}"
        lines.append(f"| {k} | {t[k]['n']} | {t[k]['accepted']} | {med(t[k]['median_consistency'])} | "
                     f"{c[k]['accepted']} | {med(c[k]['median_consistency'])} |")
    return "\n".join(lines) + "\n"
