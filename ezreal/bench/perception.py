"""`ezreal bench perception`: cost of the full 126-tile pyramid per encoder at 640x480.

Per encoder: ms/frame (median), frames/s, tiles/s, and the share of the frame spent outside the
model forward (cutting, resizing, normalising, scoring, fusion, direction, visibility). Beside each
image encoder, the same frame's tiles through the reference implementation's per-tile path (PIL
crop + resize + per-tile float normalisation) for comparison with the batched OpenCV path.

Entries: `compact` (the shipped weights), `compact-nchw` (the same weights in the plain NCHW layout
instead of channels-last: `nhwc_vs_nchw` on `compact` is the ratio, one run), `compact-glibc-default`
(the compact entry in a child process with glibc's malloc defaults, EZREAL_MALLOC_TUNING=0:
`tuned_vs_glibc_default` on `compact`, and each entry's `minor_faults_per_frame`; shared/allocator.py
says why), `oracle` (segmentation
counting), `hf-vit-b32`: a locally built, randomly initialised checkpoint with ViT-B/32's shape (no
download; built once into --hf-dir), and `hf-vit-b32-dense`: the same checkpoint through `--impl
dense` (one whole-frame pass, tiles pooled from patch tokens; encoders/dense.py), timed in the same
run so that `dense_vs_tiles` (tile ms / dense ms) compares like with like. Speed does not depend on
the weights. --hf-dir may name a real checkpoint (e.g. openai/clip-vit-base-patch32 saved locally).
Every entry is timed after its own warm-up frames (WARMUP: 3 for compact and oracle, 1 for each hf
entry), so no entry's figure carries the first forward's one-off cost.
--json prints one object keyed by entry name, each with at least `frames_per_s` and
`non_model_share` (0..1), plus `machine`: a one-thread fp32 GEMM rate measured at the start
(GFLOP/s), so a run on a loaded machine shows as one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from shared import allocator

# the compact entry once more, in a child process that keeps glibc's malloc defaults
GLIBC_DEFAULT = "compact-glibc-default"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perception", help="perception pyramid cost per encoder (ms/frame, tiles/s)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=int, default=30, help="timed frames for compact and oracle (default %(default)s)")
    p.add_argument("--hf-frames", type=int, default=2,
                   help="timed frames for the ViT-B/32-shaped hf entry; 0 skips it (default %(default)s)")
    p.add_argument("--hf-dir", default=os.path.join(tempfile.gettempdir(), "ezreal-clip-vit-b32-random"),
                   help="where the random ViT-B/32-shaped checkpoint is built once (default %(default)s)")
    p.add_argument("--dense-frames", type=int, default=5,
                   help="timed frames for the hf-vit-b32-dense entry (default %(default)s)")
    p.add_argument("--encoders", default=f"compact,compact-nchw,{GLIBC_DEFAULT},oracle,hf-vit-b32,hf-vit-b32-dense",
                   help=f"comma-separated subset of compact, compact-nchw, {GLIBC_DEFAULT} (compact in a child "
                        "process with glibc's malloc defaults, shared/allocator.py), oracle, hf-vit-b32, "
                        "hf-vit-b32-dense (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch/OpenCV threads (default %(default)s: one core)")
    p.add_argument("--device", default=None, metavar="DEV",
                   help="hf entries: cpu, cuda, cuda:N or auto (default: perception.hf.device, cpu)")
    p.add_argument("--precision", choices=["float32", "bfloat16", "float16"], default=None,
                   help="hf entries: autocast precision (default: perception.hf.precision, float32)")
    p.add_argument("--width", type=int, default=640, help="frame width in pixels (default %(default)s)")
    p.add_argument("--height", type=int, default=480, help="frame height in pixels (default %(default)s)")
    from ezreal.common import add_config_arguments

    add_config_arguments(p)  # e.g. --set perception.compact.weights=<candidate> to time a candidate's architecture
    p.set_defaults(func=run)


def _frame(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 255 // w), (yy * 255 // h), ((xx + yy) * 127 // (w + h))], -1).astype(np.int16)
    img = np.clip(img + rng.integers(-20, 20, img.shape), 0, 255).astype(np.uint8)
    labels = np.zeros((h, w), np.uint8)
    labels[h // 4:h // 2, w // 8:w // 5] = 7
    return img, labels


def _time_encoder(pipe: Any, img: np.ndarray, aux: Any, frames: int, warmup: int) -> dict[str, float]:
    from shared.geometry import CameraIntrinsics

    K = CameraIntrinsics.from_vfov(img.shape[1], img.shape[0], 60.0)
    prompt = "a red water tower"
    for _ in range(warmup):
        pipe.run(img, prompt, K, aux)
    tot, fwd, pre = [], [], []
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(frames):
        t0 = time.perf_counter()
        res = pipe.run(img, prompt, K, aux)
        tot.append((time.perf_counter() - t0) * 1e3)
        fwd.append(res.timing.get("forward_ms", 0.0))
        pre.append(res.timing.get("preprocess_ms", 0.0))
    faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / max(frames, 1)
    ms = statistics.median(tot)
    n_tiles = pipe.spec.n_tiles
    share = statistics.median([(t - f) / t for t, f in zip(tot, fwd, strict=True)])
    return {"ms_per_frame": ms, "frames_per_s": 1e3 / ms, "tiles_per_s": n_tiles * 1e3 / ms,
            "forward_ms": statistics.median(fwd), "preprocess_ms": statistics.median(pre),
            "non_model_share": share, "frames": frames, "tiles": n_tiles,
            "minor_faults_per_frame": faults}


def _glibc_default_child(args: argparse.Namespace) -> dict[str, Any]:
    """The compact entry in a child process with glibc's malloc defaults (EZREAL_MALLOC_TUNING=0): the
    allocator is chosen at process start, so the untuned figure needs a process of its own."""
    cmd = [sys.executable, "-m", "ezreal.cli", "bench", "perception", "--json", "--encoders", "compact",
           "--frames", str(args.frames), "--threads", str(args.threads),
           "--width", str(args.width), "--height", str(args.height)]
    if args.config:
        cmd += ["--config", args.config]
    for o in args.overrides:
        cmd += ["--set", o]
    env = {**os.environ, allocator.ENV: "0"}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{GLIBC_DEFAULT}: the child run failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    child = json.loads(done.stdout.strip().splitlines()[-1])
    return {**child["compact"], "malloc": child["machine"]["malloc"]}


def _median_ms(work: Any, repeats: int) -> float:
    """Median wall time of `repeats` calls of work(), in ms."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        work()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _pil_path(enc: Any, img: np.ndarray, boxes: np.ndarray, size: int, repeats: int) -> dict[str, float]:
    """Per-tile PIL preprocessing of the same tiles (the reference approach) vs the batched path."""
    from services.perception.encoders.preprocessing import pil_reference

    mean = enc.mean if hasattr(enc, "mean") else (0.5,) * 3
    std = enc.std if hasattr(enc, "std") else (0.25,) * 3
    return {"pil_preprocess_ms": _median_ms(lambda: pil_reference(img, boxes, size, mean, std), repeats)}


def _resize_modes(img: np.ndarray, boxes: np.ndarray, size: int, repeats: int = 30) -> dict[str, float]:
    """Tile cutting alone in each resize mode on the same tiles (the median of `repeats`): what a
    checkpoint trained with --resize octave saves per frame over area, before any such weights exist."""
    from services.perception.encoders.preprocessing import RESIZES, TileBatcher

    out: dict[str, float] = {}
    for mode in RESIZES:
        tb = TileBatcher(size, mode)
        tb.cut(img, boxes)  # the buffer is allocated once, outside the timing
        out[f"cut_{mode}_ms"] = _median_ms(lambda tb=tb: tb.cut(img, boxes), repeats)
    out["octave_vs_area_cut"] = out["cut_area_ms"] / out["cut_octave_ms"]
    return out


def _gemm_gflops(threads: int, n: int = 1024, repeats: int = 5) -> float:
    """Best-of-`repeats` fp32 n x n matmul rate (GFLOP/s): the machine's state during this run."""
    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 / best / 1e9


def _hf_folder(args: argparse.Namespace, log: Any) -> Path:
    from services.perception.encoders.hf_local import VIT_B32, build_random_clip

    folder = Path(args.hf_dir)
    if not (folder / "config.json").is_file():
        log(f"building a random ViT-B/32-shaped CLIP checkpoint in {folder} (once) ...")
        build_random_clip(folder, VIT_B32)
    return folder


# Warm-up frames per entry before timing. Found in review: the tile-path hf entry had none, so its
# first timed frame carried the one-off costs (first forward's allocations and kernel selection, the
# prompt's text encoding) and with the default --hf-frames 2 the median was the mean of a cold and a
# warm frame, while hf-vit-b32-dense warmed up once: `dense_vs_tiles` did not compare like with like.
WARMUP = {"compact": 3, "compact-nchw": 3, "oracle": 3, "hf-vit-b32": 1, "hf-vit-b32-dense": 1}
MIN_SIDE = 32   # pixels: a frame smaller than this has no pyramid worth timing


def check_args(args: argparse.Namespace) -> None:
    """Reject arguments that make no sense with one line naming the flag (rc 2 via ezreal.cli).

    Found in review: --frames 0 ended in statistics.StatisticsError, --threads 0 in torch's
    RuntimeError and --width 0 in a ValueError from the camera model, each as a traceback."""
    from ezreal.common import UsageError

    if args.frames < 1:
        raise UsageError(f"--frames: must be >= 1, got {args.frames}")
    for flag, value in (("--hf-frames", args.hf_frames), ("--dense-frames", args.dense_frames)):
        if value < 0:
            raise UsageError(f"{flag}: must be >= 0 (0 skips the entry), got {value}")
    if args.threads < 1:
        raise UsageError(f"--threads: must be >= 1, got {args.threads}")
    for flag, value in (("--width", args.width), ("--height", args.height)):
        if value < MIN_SIDE:
            raise UsageError(f"{flag}: must be >= {MIN_SIDE} pixels, got {value}")
    wanted = [e.strip() for e in args.encoders.split(",") if e.strip()]
    if not wanted:
        raise UsageError("--encoders: name at least one entry")
    unknown = [e for e in wanted if e not in WARMUP and e != GLIBC_DEFAULT]
    if unknown:
        raise UsageError(f"--encoders: unknown entry {unknown[0]!r} (known: {', '.join([*WARMUP, GLIBC_DEFAULT])})")
    if len(set(wanted)) != len(wanted):
        raise UsageError(f"--encoders: an entry is named twice in {args.encoders!r}")


def run(args: argparse.Namespace) -> int:
    import cv2
    import torch

    check_args(args)

    from services.perception.config import load
    from services.perception.encoders import make_encoder
    from services.perception.encoders.base import FrameAux
    from services.perception.pipeline import Options, Pipeline
    from shared.config import load_config

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    pc = load(load_config(args.config, args.overrides))
    img, labels = _frame(args.height, args.width)
    wanted = [e.strip() for e in args.encoders.split(",") if e.strip()]
    out: dict[str, Any] = {}
    log = (lambda *a: None) if args.json else print
    machine = {"gemm_gflops_1024": _gemm_gflops(args.threads), "threads": args.threads,
               "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0], "malloc": allocator.state}
    log(f"machine: fp32 GEMM {machine['gemm_gflops_1024']:.1f} GFLOP/s on {args.threads} thread(s), "
        f"load average {machine['load_avg_1min']:.1f} on {machine['cpus']} CPUs")
    device, precision = args.device or pc.hf.device, args.precision or pc.hf.precision
    for name in wanted:
        aux, impl = None, None
        if name == GLIBC_DEFAULT:
            log(f"{name}: the compact entry in a child process with glibc's malloc defaults ...")
            out[name] = _glibc_default_child(args)
            continue
        if name in ("compact", "compact-nchw"):  # -nchw: the same weights in the layout used before
            enc = make_encoder("compact", pc)
            enc.set_channels_last(name == "compact")
            size, frames, warm = enc.input_size, args.frames, WARMUP[name]
        elif name == "oracle":
            enc = make_encoder("oracle", pc)
            aux = FrameAux(labels=labels, classes=["sky"] * 7 + ["water_tower"], target_kind="water_tower")
            size, frames, warm = None, args.frames, WARMUP[name]
        elif name == "hf-vit-b32":
            if args.hf_frames <= 0:
                continue
            from services.perception.encoders.hf import HFEncoder

            enc = HFEncoder(str(_hf_folder(args, log)), device=device, precision=precision)
            size, frames, warm = enc.image_size, args.hf_frames, WARMUP[name]
        elif name == "hf-vit-b32-dense":
            if args.dense_frames <= 0:
                continue
            from services.perception.encoders.dense import DenseHFEncoder

            impl = "dense"
            enc = DenseHFEncoder(str(_hf_folder(args, log)), scale=pc.dense.scale, last_block=pc.dense.last_block,
                                 device=device, precision=precision)
            size, frames, warm = None, args.dense_frames, WARMUP[name]
        else:
            raise SystemExit(f"unknown encoder entry {name!r}")
        kind = f"hf:{args.hf_dir}" if name.startswith("hf") else name.removesuffix("-nchw")
        pipe = Pipeline(enc, Options.from_config(pc, kind, impl=impl))
        log(f"{name}: timing {frames} frame(s) at {args.width}x{args.height}, {pipe.spec.n_tiles} tiles ...")
        rec = _time_encoder(pipe, img, aux, frames, warm)
        if size is not None:
            boxes, _ = pipe.spec.flat_boxes(args.height, args.width)
            rec.update(_pil_path(enc, img, boxes, size, repeats=3 if name == "hf-vit-b32" else 10))
            rec["pil_ms_per_frame"] = rec["ms_per_frame"] - rec["preprocess_ms"] + rec["pil_preprocess_ms"]
            rec["pil_non_model_share"] = 1.0 - rec["forward_ms"] / rec["pil_ms_per_frame"]
            if name == "compact":
                rec.update(_resize_modes(img, boxes, size), resize=enc.resize)
        rec["encoder"] = enc.name
        rec["threads"] = args.threads
        if name.startswith("hf"):
            rec.update(device=str(enc.device), precision=enc.precision)
        if impl == "dense":
            rec.update(impl="dense", patch_grid=list(enc.grid), last_block=enc.last_block, scale=enc.scale)
        out[name] = rec
    if "compact" in out and "compact-nchw" in out:
        out["compact"]["nhwc_vs_nchw"] = out["compact-nchw"]["ms_per_frame"] / out["compact"]["ms_per_frame"]
    if "compact" in out and GLIBC_DEFAULT in out:
        out["compact"]["tuned_vs_glibc_default"] = out[GLIBC_DEFAULT]["ms_per_frame"] / out["compact"]["ms_per_frame"]
    if "hf-vit-b32" in out and "hf-vit-b32-dense" in out:
        out["hf-vit-b32-dense"]["dense_vs_tiles"] = (out["hf-vit-b32"]["ms_per_frame"]
                                                     / out["hf-vit-b32-dense"]["ms_per_frame"])
    out["machine"] = machine
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"\n{'encoder':<12} {'ms/frame':>9} {'frames/s':>9} {'tiles/s':>9} {'forward ms':>11} {'non-model':>10}"
          f" {'prep ms':>8} {'PIL prep ms':>12} {'PIL non-model':>14}")
    for name, r in out.items():
        if name == "machine":
            continue
        pil = ""
        if "pil_preprocess_ms" in r:
            pil = f"{r['pil_preprocess_ms']:12.1f} {100 * r['pil_non_model_share']:13.1f}%"
        print(f"{name:<12} {r['ms_per_frame']:9.1f} {r['frames_per_s']:9.2f} {r['tiles_per_s']:9.0f}"
              f" {r['forward_ms']:11.1f} {100 * r['non_model_share']:9.1f}% {r['preprocess_ms']:8.1f} {pil}")
    print(f"(threads={args.threads}; 'non-model' = share of the frame outside the model forward; "
          "PIL = the same tiles through per-tile PIL resize + normalise)")
    if "nhwc_vs_nchw" in out.get("compact", {}):
        print(f"compact, channels-last (shipped) vs plain NCHW layout, same run: "
              f"{out['compact']['nhwc_vs_nchw']:.2f}x faster per frame")
    if "tuned_vs_glibc_default" in out.get("compact", {}):
        c, d = out["compact"], out[GLIBC_DEFAULT]
        print(f"compact, malloc {machine['malloc']} vs glibc's defaults (child process, same frames): "
              f"{c['tuned_vs_glibc_default']:.2f}x faster per frame; minor page faults per frame "
              f"{c['minor_faults_per_frame']:.0f} against {d['minor_faults_per_frame']:.0f}")
    if "octave_vs_area_cut" in out.get("compact", {}):
        c = out["compact"]
        print(f"compact tile cutting alone, same tiles: area {c['cut_area_ms']:.2f} ms, "
              f"octave {c['cut_octave_ms']:.2f} ms ({c['octave_vs_area_cut']:.1f}x less); "
              f"these weights use {c['resize']!r}")
    if "dense_vs_tiles" in out.get("hf-vit-b32-dense", {}):
        d = out["hf-vit-b32-dense"]
        print(f"dense vs tiles (ViT-B/32 shape, same run): {d['dense_vs_tiles']:.1f}x faster; "
              f"patch grid {d['patch_grid'][0]}x{d['patch_grid'][1]}, last block {d['last_block']!r}")
    return 0
