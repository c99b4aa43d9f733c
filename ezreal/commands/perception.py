"""`ezreal perception train|calibrate`: build the compact encoder and its visibility thresholds.

train      render sim frames, train the compact CLIP-style encoder, write weights + report
           (services/perception/weights: compact.pt, training.csv, loss.png, heldout.json).
calibrate  render labelled sim frames (visible / occluded, from segmentation) and pick per-level
           visibility thresholds for an encoder; writes a JSON + markdown report and prints the
           config snippet for perception.visibility.thresholds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from ezreal.common import add_config_arguments

WEIGHTS_DIR = "services/perception/weights"
CALIBRATION_SEED_OFFSET = 200_000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perception", help="train the compact encoder / calibrate visibility thresholds",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ps = p.add_subparsers(dest="perception_command", metavar="ACTION", required=True)

    t = ps.add_parser("train", help="train the compact encoder on simulator renderings (one seed = one result)")
    t.add_argument("--seed", type=int, default=0, help="data + training seed (default %(default)s)")
    t.add_argument("--frames", type=int, default=360, help="training frames to render (default %(default)s)")
    t.add_argument("--holdout", type=int, default=48, help="held-out frames, unseen seeds (default %(default)s)")
    t.add_argument("--epochs", type=int, default=12, help="training epochs (default %(default)s)")
    t.add_argument("--input-size", type=int, default=32, help="tile input size in px (default %(default)s)")
    t.add_argument("--threads", type=int, default=1, help="torch threads (default %(default)s)")
    t.add_argument("--scenario-every", type=int, default=0, metavar="N",
                   help="take every N-th training frame on the approach of a short/long/mixed scenario world "
                        "(gates, close-up walls) instead of an open snapshot; 0 = off, as the shipped weights")
    t.add_argument("--out", default=WEIGHTS_DIR, help="output folder (default %(default)s)")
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
    c.add_argument("--out", default=None, metavar="FILE.json",
                   help=f"report path (default {WEIGHTS_DIR}/calibration_<encoder>.json, + .md)")
    add_config_arguments(c)
    c.set_defaults(func=_calibrate)


def _train(args: argparse.Namespace) -> int:
    from services.perception.train_compact import DataParams, TrainParams, run

    if args.scenario_every < 0:
        print("ezreal perception train: --scenario-every must be >= 0", file=sys.stderr)
        return 2
    dp = DataParams(n_frames=args.frames, n_holdout=args.holdout, seed=args.seed, scenario_every=args.scenario_every)
    tp = TrainParams(epochs=args.epochs, input_size=args.input_size, seed=args.seed, threads=args.threads)
    t0 = time.time()
    report = run(Path(args.out), dp, tp, Path(args.cache) if args.cache else None)
    print(json.dumps({k: report[k] for k in ("fine_tile_accuracy", "target_tile_recall", "mean_err_deg",
                                             "bearing_by_distance", "final_loss")}, indent=2))
    print(f"done in {time.time() - t0:.0f} s; weights and report in {args.out}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np
    import torch

    from services.base_driver.sim import CLASS_NAMES, TARGET_KINDS, SimConfig
    from services.perception import calibration
    from services.perception.config import encoder_kind, load
    from services.perception.encoders import make_encoder
    from services.perception.encoders.base import FrameAux
    from services.perception.pipeline import Options, Pipeline
    from services.perception.train_compact import DataParams, frame_plan, min_distances, render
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
    dp = DataParams(n_frames=args.frames, seed=args.seed + CALIBRATION_SEED_OFFSET, negative_every=2)
    samples, skipped = [], 0
    t0 = time.time()
    kinds = sorted(TARGET_KINDS)
    for item in frame_plan(dp, False, kinds, hfov, min_distances(kinds)):
        fr = render(item)
        px = int(fr["truth"].get("target_visible_px", 0))
        if 0 < px < args.min_visible_px:
            skipped += 1
            continue
        prompt = TARGET_KINDS[item["kind"]].prompts[0]
        aux = FrameAux(labels=fr["labels"], classes=list(CLASS_NAMES), target_kind=item["kind"])
        res = pipe.run(fr["rgb"], prompt, fr["K"], aux)
        samples.append(calibration.Sample([s.r for s in res.stats], [s.sigma for s in res.stats], px > 0,
                                          {**{k: item[k] for k in ("seed", "kind", "distance", "bearing")},
                                           "visible_px": px}))
    report: dict[str, Any] = calibration.calibrate(samples)
    kind = encoder_kind(args.encoder)
    report.update(encoder=args.encoder, skipped_ambiguous=skipped, min_visible_px=args.min_visible_px,
                  seeds=[dp.seed, dp.seed + args.frames - 1], stats_on=pc.visibility.stats_on,
                  seconds=round(time.time() - t0, 1),
                  command=f"ezreal perception calibrate --encoder {args.encoder} --frames {args.frames} "
                          f"--seed {args.seed}",
                  config_snippet=calibration.json5_snippet(kind, report),
                  frames=[{**s.meta, "r": np.round(s.r, 4).tolist(), "sigma": np.round(s.sigma, 5).tolist()}
                          for s in samples])
    out = Path(args.out or f"{WEIGHTS_DIR}/calibration_{kind}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    out.with_suffix(".md").write_text(_markdown(report))
    print(_markdown(report))
    print(f"report: {out} (+ .md)")
    return 0


def _markdown(rep: dict[str, Any]) -> str:
    lines = [f"# Visibility calibration: {rep['encoder']}", "",
             f"`{rep['command']}`: {rep['n_frames']} frames ({rep['n_visible']} visible, {rep['n_occluded']} "
             f"occluded; {rep['skipped_ambiguous']} with 1..{rep['min_visible_px'] - 1} target px left out), "
             f"statistics on the {rep['stats_on']} maps.", "",
             "| level | w_r | w_sigma | precision | recall | F1 |", "|---|---:|---:|---:|---:|---:|"]
    for lv in rep["levels"]:
        lines.append(f"| {lv['level']} | {lv['r']} | {lv['sigma']} | {lv['precision']:.3f} | {lv['recall']:.3f} "
                     f"| {lv['f1']:.3f} |")
    for k, v in rep.items():
        if k.startswith("rule_"):
            lines.append(f"| {k} | | | {v['precision']:.3f} | {v['recall']:.3f} | {v['f1']:.3f} |")
    lines += ["", f"Config: `{rep['config_snippet']}`", ""]
    return "\n".join(lines)
