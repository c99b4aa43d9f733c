"""`ezreal perceive IMAGE --prompt TEXT`: run the perception pipeline on one image or sim snapshot.

Prints every level's scores, the fused coarse scores, the anchor, the camera-frame bearing
(degrees, positive to the left) and the visibility state; --json prints one object instead,
--overlay writes the image with the fine tiles coloured by score on the absolute 0..1 scale of
`ezreal view` (a colour bar with its numbers below), the coarse fused scores, the prompt and the
visibility above, and the anchor box unless the target is occluded. Without --camera-info (or a
snapshot truth.json that holds the camera) the intrinsics come from perception.direction.default_vfov_deg
(60 deg vertical, the simulator's camera), square pixels, principal point at the image centre.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from ezreal.common import UsageError, add_config_arguments, nonblank


def register(sub: argparse._SubParsersAction) -> None:
    from services.perception.cli import add_pipeline_arguments

    p = sub.add_parser("perceive", help="run perception on one image or sim snapshot folder",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("image", metavar="IMAGE", help="an image file, or a `ezreal sim snapshot` folder")
    p.add_argument("--prompt", default=None,
                   help="text naming the target (default for a snapshot: the target kind's first prompt)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--overlay", default=None, metavar="OUT.png",
                   help="write a PNG: tiles coloured on the absolute 0..1 saliency scale, prompt, anchor")
    p.add_argument("--camera-info", default=None, metavar="FILE",
                   help="JSON with K (9 numbers) + width + height, or fx, fy, cx, cy, width, height")
    add_pipeline_arguments(p)
    add_config_arguments(p)
    p.set_defaults(func=run)


def _default_prompt(frame: Any) -> str | None:
    t = frame.truth
    for key in ("prompt", "target_prompt"):
        if isinstance(t.get(key), str):
            return t[key]
    if isinstance(t.get("prompts"), list) and t["prompts"]:
        return str(t["prompts"][0])
    if frame.aux.target_kind:
        return frame.aux.target_kind.replace("_", " ")
    return None


def _sim_class_names() -> list[str]:
    """Label names of a snapshot whose truth.json does not list them: the simulator's own table."""
    try:
        from services.base_driver.sim import CLASS_NAMES
    except ImportError:
        return []
    return list(CLASS_NAMES)


def truth_bearing_deg(truth: dict[str, Any]) -> float | None:
    """The snapshot's true camera-frame bearing in degrees (truth.json stores degrees)."""
    for key in ("target_bearing_camera_deg", "bearing_camera_deg", "target_bearing_camera"):
        v = truth.get(key)
        if isinstance(v, (int, float)):
            return float(v)
    return None


def run(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from services.perception.cli import apply_arguments
    from services.perception.config import load
    from services.perception.encoders import check_name, make_encoder
    from services.perception.encoders.base import UngroundablePrompt
    from services.perception.frames import load_frame, read_camera_info
    from services.perception.overlay import draw_overlay
    from services.perception.pipeline import Options, Pipeline
    from shared.config import load_config
    from shared.geometry import CameraIntrinsics

    prompt_arg = nonblank("--prompt", args.prompt)
    pc = apply_arguments(load(load_config(args.config, args.overrides)), args)
    check_name(pc.encoder)
    torch.set_num_threads(pc.torch_threads)
    cv2.setNumThreads(pc.torch_threads)
    try:
        frame = load_frame(args.image)
    except (FileNotFoundError, OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    if frame.aux.labels is not None and not frame.aux.classes:
        frame.aux.classes = _sim_class_names()
    h, w = frame.rgb.shape[:2]
    if args.camera_info:
        try:
            K = read_camera_info(args.camera_info)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UsageError(f"--camera-info {args.camera_info}: {exc}") from None
    elif frame.intrinsics is not None:
        K = frame.intrinsics
    else:
        K = CameraIntrinsics.from_vfov(w, h, pc.direction.default_vfov_deg)
    prompt = prompt_arg or _default_prompt(frame)
    if not prompt:
        raise UsageError("--prompt is required for a plain image")
    pipe = Pipeline(make_encoder(pc.encoder, pc), Options.from_config(pc, pc.encoder, impl=pc.impl))
    try:
        res = pipe.run(frame.rgb, prompt, K, frame.aux)
    except UngroundablePrompt as exc:
        raise UsageError(f"--prompt: {exc}") from None
    out: dict[str, Any] = {
        "image": str(args.image), "prompt": prompt, "encoder": pipe.encoder.name, "impl": pc.impl,
        "bearing_deg": math.degrees(res.bearing_camera), "visibility": res.visibility,
        "anchor": list(res.anchor), "anchor_pixel": list(res.anchor_pixel), "anchor_score": res.anchor_score,
        "fills_view": res.fills_view,
        "levels": [{"rows": r, "cols": c, "raw": np.round(raw, 5).tolist(), "fused": np.round(f, 5).tolist()}
                   for (r, c), raw, f in zip(res.levels, res.raw, res.fused, strict=True)],
        "stats": [{"level": s.level, "mu": s.mu, "sigma": s.sigma, "r": s.r, "max": s.max, "passed": s.passed}
                  for s in res.stats],
        "timing_ms": {k: round(v, 2) for k, v in res.timing.items()},
        "camera": {"width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy},
    }
    tb = truth_bearing_deg(frame.truth)
    if tb is not None:
        tile_deg = math.degrees(K.hfov) / res.levels[-1][1]
        out["truth"] = {"target_bearing_camera_deg": tb, "error_deg": out["bearing_deg"] - tb,
                        "coarse_tile_deg": tile_deg, "within_one_coarse_tile": abs(out["bearing_deg"] - tb) <= tile_deg,
                        **{k: frame.truth[k] for k in ("target_kind", "distance_m", "visible_px")
                           if k in frame.truth}}
    if args.overlay:
        cv2.imwrite(args.overlay, cv2.cvtColor(draw_overlay(frame.rgb, res, prompt), cv2.COLOR_RGB2BGR))
        out["overlay"] = args.overlay
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['image']}  prompt {prompt!r}  encoder {out['encoder']}  impl {pc.impl}")
    for i, lv in enumerate(out["levels"]):
        print(f"level {i} ({lv['rows']}x{lv['cols']}) raw scores:")
        for row in lv["raw"]:
            print("   " + " ".join(f"{v:7.3f}" for v in row))
    print("fused coarse scores s3':")
    for row in out["levels"][-1]["fused"]:
        print("   " + " ".join(f"{v:7.3f}" for v in row))
    print(f"anchor tile (row, col) = {tuple(res.anchor)}  pixel ({res.anchor_pixel[0]:.1f}, {res.anchor_pixel[1]:.1f})"
          f"  score {res.anchor_score:.3f}")
    print(f"bearing (camera, +left) = {out['bearing_deg']:+.2f} deg")
    for s in res.stats:
        print(f"  level {s.level}: mu {s.mu:.4f} sigma {s.sigma:.4f} r {s.r:.3f} max {s.max:.4f}"
              f" -> {'pass' if s.passed else 'fail'}")
    print(f"visibility = {res.visibility}   fills_view = {res.fills_view}")
    if "truth" in out:
        t = out["truth"]
        print(f"truth: bearing {t['target_bearing_camera_deg']:+.2f} deg, error {t['error_deg']:+.2f} deg "
              f"(one coarse tile = {t['coarse_tile_deg']:.1f} deg)")
    print(f"time {res.timing['total_ms']:.1f} ms (model forward {res.timing.get('forward_ms', 0.0):.1f} ms)")
    return 0
