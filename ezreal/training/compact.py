"""Train the compact encoder on the simulator's own renderings: `ezreal perception train`.

Reproducible from one command and a seed. Steps:

1. Data (renderer.py: frame_plan, render): `n_frames` snapshot worlds (the simulator's snapshot_world),
   target kinds cycled, distance drawn log-uniformly in [d_min, d_max] (10-150 m), camera bearing
   uniform across the FOV, with the sim's own distractors (target colours on other shapes). Every
   `negative_every`-th frame turns the target out of view (bearing 70-180 deg) so the model also
   sees frames without it. Distances below the simulator's closest snapshot distance for a kind
   (footprint radius + robot length + 1 m) are clamped to it. Held-out frames use seeds offset
   by `holdout_seed_offset`, never trained on. With `scenario_every` > 0, every that-many-th frame
   is instead taken on the straight approach of a short/long/mixed scenario world (its gates,
   arches and walls at a few metres: what an episode shows and open snapshots never do), at a
   random point along the approach, looking toward the target +- half the FOV; scenario seeds are
   offset by `scenario_seed_offset`, away from the benchmark's (1..) and held-out ones.
2. Tiles (tiles_of_frame): every tile of the 8x12 / 4x6 / 2x3 pyramid, plus `random_boxes` random
   boxes per frame (sizes between a fine and a coarse tile) for robustness to alignment (with
   `target_crops` > 0 also that many fine-tile-sized boxes around random target pixels), each
   resized to the model's input exactly as the encoder does at run time (TileBatcher, in the
   run's resize mode, which the checkpoint records), and where it was cut (its box: with coords
   "row" the tower also gets each pixel's frame row, preprocessing.row_plane). A tile's
   label is its pixel class histogram from segmentation, with target-kind pixels boosted x
   `target_boost` (a tile a quarter covered by the target counts as the target): small far targets
   still dominate their fine tiles' labels. With `hard_negatives` (teacher checkpoints), the tiles
   a teacher fires on under a kind their label says is absent are then added again
   (hard_negatives.py: score, mine, repeat), after the cache.
3. Loss (CLIP-style contrastive): per batch one caption is drawn per class (the target kinds'
   prompt lists, background captions "a building", "a tree", "the sky", "grass"...); logits =
   scale * <image, caption>; soft cross-entropy against the label distribution. Every caption of a
   class is pulled to the same images, so the class's prompts cluster in text space.
4. Report (weights/): compact.pt, training.csv (loss per epoch), loss.png, heldout.json (tile
   accuracy, bearing error per distance through the full pipeline, data parameters and seeds).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ezreal import progress
from ezreal.training.hard_negatives import mine_teachers, with_repeats
from ezreal.training.renderer import (
    DataParams,
    camera_hfov_deg,
    class_names,
    frame_plan,
    min_distances,
    render,
    target_kinds,
)
from services.perception.encoders.compact import CompactCLIP, Vocabulary, input_channels, save_checkpoint
from services.perception.encoders.preprocessing import COORDS, Normalizer, TileBatcher, row_plane
from services.perception.pyramid import PyramidSpec

# Captions of the non-target classes (names as in the simulator's CLASS_NAMES). The first caption of
# every class is its background caption for softmax scoring.
CLASS_CAPTIONS: dict[str, list[str]] = {
    "sky": ["the sky", "sky", "a blue sky", "the empty sky above the horizon"],
    "ground": ["grass", "the ground", "a grass field", "flat green ground"],
    "building": ["a building", "a house", "an office building", "a grey block building"],
    "billboard": ["a billboard", "an advertising billboard", "a sign board", "a large sign"],
    "vegetation": ["a tree", "trees", "a shrub", "green bushes"],
    "distractor": ["a small object", "a pole", "a kiosk", "a small red thing"],
    "robot": ["a robot", "the robot"],
}
MEAN = (0.5, 0.5, 0.5)
STD = (0.25, 0.25, 0.25)


@dataclass
class TrainParams:
    epochs: int = 12
    batch: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-4
    input_size: int = 32
    dim: int = 64
    channels: tuple[int, int, int] = (24, 48, 96)
    word_dim: int = 64
    pool: str = "avg"          # "avgmax": average + max pool head (encoders/compact.py)
    exposure_aug: float = 0.0  # > 0: per-tile exposure gain exp(U(-0.7, 0.3) * this) and haze (0 = shipped)
    seed: int = 0
    threads: int = 1
    # NHWC tensors for the image tower: ~1.3x faster steps on this CPU (oneDNN's NHWC convolutions),
    # but not bit-identical to NCHW, so off by default: the shipped weights' commands reproduce them.
    channels_last: bool = False
    # how tiles are resized to input_size (preprocessing.RESIZES); stored in the checkpoint as
    # arch.resize so that run time feeds the model the pixels it was trained on. "octave": ~4x less
    # preprocessing than the default "area" (the shipped weights' mode).
    resize: str = "area"
    # extra input planes (preprocessing.COORDS): "row" adds each pixel's frame row, stored in the
    # checkpoint as arch.coords; "none" is the shipped RGB-only tower. Measured: not better than it on
    # the range bench's threshold frontier (docs/results_range.md "Where the kiosk fires").
    coords: str = "none"


# --- data ---------------------------------------------------------------------------------------


def label_histograms(labels: np.ndarray, boxes: np.ndarray, n_classes: int) -> np.ndarray:
    out = np.zeros((len(boxes), n_classes), np.float32)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        h = np.bincount(labels[y0:y1, x0:x1].ravel(), minlength=n_classes)[:n_classes].astype(np.float32)
        out[i] = h / max(h.sum(), 1.0)
    return out


def boosted(hist: np.ndarray, target_classes: list[int], boost: float | list[float],
            tile_scale: np.ndarray | None = None) -> np.ndarray:
    """Boosted classes' mass x boost (capped at 1 in total), the rest rescaled to fill the remainder.
    `boost` is one factor for all of `target_classes` or one per class, in their order. With
    `tile_scale` (one value in [0, 1] per tile) a tile's factor is 1 + (boost - 1) x its scale."""
    h = hist.copy()
    t = np.zeros(h.shape[1], bool)
    t[target_classes] = True
    factor = np.ones(h.shape[1], np.float32)
    factor[target_classes] = boost
    per_tile = factor[None, t]
    if tile_scale is not None:
        per_tile = 1.0 + (per_tile - 1.0) * np.asarray(tile_scale, np.float32)[:, None]
    tm = np.minimum(h[:, t] * per_tile, 1.0)
    s = tm.sum(axis=1, keepdims=True)
    tm = np.where(s > 1.0, tm / np.maximum(s, 1e-9), tm)
    rest = h[:, ~t]
    rs = rest.sum(axis=1, keepdims=True)
    left = 1.0 - tm.sum(axis=1, keepdims=True)
    h[:, t] = tm
    h[:, ~t] = np.where(rs > 0, rest / np.maximum(rs, 1e-9) * left, 0.0)
    z = h.sum(axis=1, keepdims=True)
    return h / np.maximum(z, 1e-9)


def area_scale(boxes: np.ndarray, fine_area: float) -> np.ndarray:
    """Per tile, a fine tile's area over its own, at most 1 (DataParams.boost_by_area)."""
    b = np.asarray(boxes, np.float64)
    area = np.maximum((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]), 1.0)
    return np.minimum(fine_area / area, 1.0).astype(np.float32)


def target_crop_boxes(labels: np.ndarray, target_classes: list[int], n: int, fine_size: tuple[int, int],
                      rng: np.random.Generator, min_px: int = 20) -> np.ndarray:
    """`n` boxes of about a fine tile (w, h) +- 15 %, each around a random target pixel placed at a
    uniformly random spot inside the box, clipped to the frame; none when the target shows fewer
    than `min_px` pixels (DataParams.target_crops says why)."""
    ys, xs = np.nonzero(np.isin(labels, target_classes))
    if n <= 0 or len(xs) < min_px:
        return np.zeros((0, 4), np.int64)
    h, w = labels.shape
    pick = rng.integers(0, len(xs), n)
    scale = rng.uniform(0.85, 1.15, n)
    bw = np.clip(np.rint(fine_size[0] * scale), 2, w).astype(np.int64)
    bh = np.clip(np.rint(fine_size[1] * scale), 2, h).astype(np.int64)
    x0 = np.clip(xs[pick] - np.floor(rng.random(n) * bw).astype(np.int64), 0, w - bw)
    y0 = np.clip(ys[pick] - np.floor(rng.random(n) * bh).astype(np.int64), 0, h - bh)
    return np.stack([x0, y0, x0 + bw, y0 + bh], 1)


def tiles_of_frame(rgb: np.ndarray, labels: np.ndarray, p: DataParams, input_size: int, n_classes: int,
                   rng: np.random.Generator, resize: str = "area", target_classes: list[int] | None = None,
                   crop_rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A frame's tiles at `input_size`, their class histograms and their (x0, y0, x1, y1) boxes."""
    h, w = rgb.shape[:2]
    boxes, _ = PyramidSpec(tuple(tuple(lv) for lv in p.levels)).flat_boxes(h, w)
    (rf, cf), (rc, cc) = p.levels[0], p.levels[-1]
    if p.random_boxes:
        bw = rng.integers(w // cf, w // cc + 1, p.random_boxes)
        bh = rng.integers(h // rf, h // rc + 1, p.random_boxes)
        x0 = (rng.random(p.random_boxes) * (w - bw)).astype(np.int64)
        y0 = (rng.random(p.random_boxes) * (h - bh)).astype(np.int64)
        boxes = np.concatenate([boxes, np.stack([x0, y0, x0 + bw, y0 + bh], 1)])
    if p.target_crops and target_classes:
        if crop_rng is None:
            raise ValueError("target_crops needs its own crop_rng (the random boxes' stream stays as it was)")
        boxes = np.concatenate([boxes, target_crop_boxes(labels, target_classes, p.target_crops,
                                                         (w // cf, h // rf), crop_rng)])
    tiles = TileBatcher(input_size, resize).cut(rgb, boxes).copy()
    return tiles, label_histograms(labels, boxes, n_classes), boxes


def captions_by_class(class_names: list[str], target_kinds: dict[str, Any]) -> list[list[str]]:
    out = []
    for name in class_names:
        if name in target_kinds:
            out.append(list(target_kinds[name].prompts))
        else:
            out.append(CLASS_CAPTIONS.get(name, [name.replace("_", " ")]))
    return out


# --- training -----------------------------------------------------------------------------------


def train(tiles: np.ndarray, labels: np.ndarray, captions: list[list[str]], tp: TrainParams,
          log: Any = print, boxes: np.ndarray | None = None, image_height: int | None = None
          ) -> tuple[CompactCLIP, Vocabulary, list[dict[str, float]]]:
    """The contrastive training loop; `boxes` and `image_height` (where each tile was cut) are
    needed only for coords "row", whose plane is appended after the colour augmentations."""
    import torch

    if tp.coords not in COORDS:
        raise ValueError(f"coords {tp.coords!r} is not one of {', '.join(COORDS)}")
    if tp.coords == "row" and (boxes is None or image_height is None or len(boxes) != len(tiles)):
        raise ValueError("coords 'row' needs every tile's box and the frames' height")
    torch.manual_seed(tp.seed)
    torch.set_num_threads(tp.threads)
    rng = np.random.default_rng(tp.seed)
    vocab = Vocabulary.build([c for cs in captions for c in cs])
    model = CompactCLIP(len(vocab.tokens), tp.dim, tuple(tp.channels), tp.word_dim, tp.pool,
                        input_channels(tp.coords))
    fmt = torch.channels_last if tp.channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)
    opt, sched = one_cycle(model, tp, len(tiles))
    norm = Normalizer(MEAN, STD)
    # One tokenised copy of every caption; each step picks one caption per class.
    enc = [[vocab.encode([c])[:2] for c in cs] for cs in captions]
    y_all = torch.from_numpy(labels)
    arng = np.random.default_rng(tp.seed + 1)  # augmentation stream: exposure_aug = 0 keeps the shipped one
    history = []
    for epoch in range(tp.epochs):
        model.train()
        order = rng.permutation(len(tiles))
        stats = ContrastiveEpoch()
        for idx, x in flipped_batches(tiles, order, tp.batch, rng, norm):
            x = x * (1.0 + 0.1 * torch.randn(len(x), 3, 1, 1)) + 0.1 * torch.randn(len(x), 3, 1, 1)
            if tp.exposure_aug > 0:
                x = exposure_haze(x, arng, tp.exposure_aug)
            if tp.coords == "row":
                x = torch.cat([x, row_plane(boxes[idx], image_height, tp.input_size)], 1)
            x = x.contiguous(memory_format=fmt)
            picks = [cs[rng.integers(len(cs))] for cs in enc]
            ids = torch.cat([p[0] for p in picks])
            offs = torch.tensor(np.cumsum([0] + [len(p[0]) for p in picks[:-1]]), dtype=torch.long)
            img = model.encode_image(x)
            txt = model.encode_text(ids, offs)
            stats.step(model.logit_scale.exp().clamp(max=100.0) * img @ txt.T, y_all[idx], opt, sched)
        history.append(stats.close(epoch, tp.epochs, model.logit_scale.exp().item(), log))
    return model.eval(), vocab, history


def one_cycle(model: Any, tp: Any, n_tiles: int) -> tuple[Any, Any]:
    """AdamW under a one-cycle schedule over all of training (both trainers)."""
    import torch

    opt = torch.optim.AdamW(model.parameters(), lr=tp.lr, weight_decay=tp.weight_decay)
    steps = tp.epochs * math.ceil(n_tiles / tp.batch)
    return opt, torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=tp.lr, total_steps=steps, pct_start=0.15)


def flipped_batches(tiles: np.ndarray, order: np.ndarray, batch: int, rng: np.random.Generator, norm: Any) -> Any:
    """(indices, normalised tensor) per batch in `order`, each batch mirrored left-right with
    probability 1/2 (a target seen from either side is the same target). One rng draw per batch,
    taken when the batch is asked for: the caller's draws between batches keep their order."""
    for i in range(0, len(order), batch):
        idx = order[i:i + batch]
        x = tiles[idx]
        if rng.random() < 0.5:
            x = x[:, :, ::-1]
        yield idx, norm(np.ascontiguousarray(x))


class ContrastiveEpoch:
    """One epoch of the soft contrastive loss both trainers use (compact here, the CLIP of clip.py):
    logits of tiles against one caption per class, cross-entropy against each tile's label
    distribution, one optimiser and scheduler step per batch; and the epoch's record."""

    def __init__(self) -> None:
        self.total, self.n, self.correct, self.t0 = 0.0, 0, 0, time.time()

    def step(self, logits: Any, y: Any, opt: Any, sched: Any) -> None:
        import torch

        loss = -(y * torch.log_softmax(logits, dim=1)).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        self.total += loss.item() * len(y)
        self.n += len(y)
        self.correct += int((logits.argmax(1) == y.argmax(1)).sum())

    def close(self, epoch: int, epochs: int, logit_scale: float, log: Any) -> dict[str, float]:
        rec = {"epoch": epoch + 1, "loss": self.total / self.n, "train_acc": self.correct / self.n,
               "seconds": time.time() - self.t0, "logit_scale": logit_scale}
        log(f"epoch {epoch + 1}/{epochs}: loss {rec['loss']:.4f} acc {rec['train_acc']:.3f} ({rec['seconds']:.1f} s)")
        return rec


def exposure_haze(x: Any, rng: np.random.Generator, strength: float) -> Any:
    """Per tile an exposure gain g (pixel' = g pixel) and, for a third of the tiles, haze (a blend
    toward a pale grey-blue). In normalised space (x = (p - 0.5) / 0.25): g x + 2 (g - 1), and
    (1 - h) x + h (c - 0.5) / 0.25. Why: the range benchmark's darker views (sun x exposure < 0.7)
    score worst, and far targets are the ones haze washes out."""
    import torch

    n = len(x)
    g = torch.from_numpy(np.exp(rng.uniform(-0.7, 0.3, n) * strength).astype(np.float32)).view(n, 1, 1, 1)
    x = g * x + 2.0 * (g - 1.0)
    h = rng.uniform(0.0, 0.35 * strength, n) * (rng.random(n) < 1 / 3)
    hz = torch.from_numpy(h.astype(np.float32)).view(n, 1, 1, 1)
    haze = torch.tensor([(0.72 - 0.5) / 0.25, (0.76 - 0.5) / 0.25, (0.82 - 0.5) / 0.25]).view(1, 3, 1, 1)
    return (1.0 - hz) * x + hz * haze


def write_loss_plot(history: list[dict[str, float]], path: Path, title: str = "compact encoder training") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot([h["epoch"] for h in history], [h["loss"] for h in history], marker="o")
    ax.set_xlabel("epoch")
    ax.set_ylabel("contrastive loss (soft CE)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def cache_key(dp: DataParams, input_size: int, kinds: list[str], resize: str = "area") -> str:
    """What the cached tiles depend on. Options added after caches existed (target_crops, resize,
    far_share_by_kind) stay out of the key at their defaults, so a cache written before them still matches;
    distractor_boost, boost_by_area and the hard-negative options never enter it (they weigh or
    repeat the cached tiles, they do not change them)."""
    data_key = asdict(dp)
    data_key.pop("distractor_boost")  # labels only: the cache holds the unboosted histograms
    data_key.pop("boost_by_area")
    for mined in ("hard_negatives", "hard_negative_repeat", "hard_negative_min_score"):
        data_key.pop(mined)  # added to the cached tiles, not part of them
    if not dp.target_crops:
        data_key.pop("target_crops")
    if not dp.far_share_by_kind:
        data_key.pop("far_share_by_kind")
    key_fields = {"data": data_key, "input": input_size, "min_distance": min_distances(kinds)}
    if resize != "area":
        key_fields["resize"] = resize
    return json.dumps(key_fields, sort_keys=True)


@dataclass
class TileSet:
    """The training tiles, their class histograms, and where each was cut: `boxes` (x0, y0, x1, y1)
    in frames of `image_height` rows; None for a cache written before boxes were kept."""

    tiles: np.ndarray
    hists: np.ndarray
    boxes: np.ndarray | None
    image_height: int | None


def training_tiles(dp: DataParams, input_size: int, kinds: list[str], hfov: float, cache: Path | None,
                   log: Any = print, resize: str = "area", need_boxes: bool = False) -> TileSet:
    """The training frames' tiles at `input_size` and their label histograms, cached under `cache`
    keyed by the data parameters: both trainers (compact here, clip.py) reuse one cache. A cache
    without the tiles' boxes is re-rendered when `need_boxes` (the row plane is computed from them)."""
    CLASS_NAMES = class_names()
    key = cache_key(dp, input_size, kinds, resize)
    if cache is not None and (cache / "train.npz").is_file() and (cache / "key.json").read_text() == key:
        z = np.load(cache / "train.npz")
        if "boxes" in z.files or not need_boxes:
            log(f"loaded {len(z['tiles'])} cached tiles from {cache}")
            if "boxes" not in z.files:
                return TileSet(z["tiles"], z["hists"], None, None)
            return TileSet(z["tiles"], z["hists"], z["boxes"], int(z["image_height"]))
        log(f"the cache in {cache} has no tile boxes (written before they were kept): rendering again")
    rng = np.random.default_rng(dp.seed)
    crop_rng = np.random.default_rng([dp.seed, 1])  # its own stream: target_crops leaves the random boxes alone
    target_classes = [CLASS_NAMES.index(k) for k in kinds]
    all_t, all_h, all_b, heights = [], [], [], set()
    for item in progress.each(frame_plan(dp, False, kinds, hfov, min_distances(kinds)), "training frames", "frame"):
        fr = render(item)
        t, h, b = tiles_of_frame(fr["rgb"], fr["labels"], dp, input_size, len(CLASS_NAMES), rng, resize,
                                 target_classes, crop_rng)
        all_t.append(t)
        all_h.append(h)
        all_b.append(b)
        heights.add(fr["rgb"].shape[0])
    if len(heights) != 1:
        raise RuntimeError(f"training frames of several heights {sorted(heights)}: the row plane needs one")
    out = TileSet(np.concatenate(all_t), np.concatenate(all_h), np.concatenate(all_b).astype(np.int32),
                  heights.pop())
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(cache / "train.npz", tiles=out.tiles, hists=out.hists, boxes=out.boxes,
                 image_height=np.int64(out.image_height))
        (cache / "key.json").write_text(key)
    return out


@dataclass
class TrainingData:
    """What both trainers train on: the tiles, their boosted label distributions, one caption list
    per class, and the simulator facts the held-out evaluation needs."""

    tiles: np.ndarray
    labels: np.ndarray
    captions: list[list[str]]
    class_names: list[str]
    kinds: list[str]
    hfov: float
    seconds: float  # rendering (or loading the cache) and tiling
    boxes: np.ndarray | None = None  # where each tile was cut (TileSet)
    image_height: int | None = None
    hard_negatives: list[dict[str, Any]] | None = None  # per teacher (hard_negatives.mine_teachers)


def training_data(dp: DataParams, input_size: int, cache: Path | None, log: Any = print,
                  resize: str = "area", need_boxes: bool = False) -> TrainingData:
    """The training frames' tiles at `input_size`, labelled (target pixels boosted) and captioned."""
    names, kinds_by_name = class_names(), target_kinds()
    kinds = sorted(kinds_by_name)
    hfov = camera_hfov_deg()
    t0 = time.time()
    ts = training_tiles(dp, input_size, kinds, hfov, cache, log, resize, need_boxes or dp.boost_by_area)
    tiles, hists = ts.tiles, ts.hists
    seconds = time.time() - t0
    boosted_classes, boosts = [names.index(k) for k in kinds], [dp.target_boost] * len(kinds)
    if dp.distractor_boost != 1.0:
        boosted_classes, boosts = [*boosted_classes, names.index("distractor")], [*boosts, dp.distractor_boost]
    scale = None
    if dp.boost_by_area:
        # the pyramid's coarse tiles of every frame reach its right edge: the largest x1 is its width
        (rows, cols) = dp.levels[0]
        scale = area_scale(ts.boxes, (float(ts.boxes[:, 2].max()) / cols) * (ts.image_height / rows))
    labels = boosted(hists, boosted_classes, boosts, scale)
    captions = captions_by_class(names, kinds_by_name)
    boxes, mined = ts.boxes, None
    if dp.hard_negatives:
        t1 = time.time()
        hard, mined = mine_teachers(dp.hard_negatives, tiles, labels, kinds, names, captions, resize,
                                    dp.hard_negative_min_score, ts.boxes, ts.image_height, log)
        tiles, labels, boxes = with_repeats(hard, dp.hard_negative_repeat, tiles, labels, ts.boxes)
        log(f"{int(hard.sum())} hard negatives x{dp.hard_negative_repeat} added to {len(hists)} tiles "
            f"({time.time() - t1:.0f} s)")
        seconds = time.time() - t0
    return TrainingData(tiles, labels, captions, names, kinds, hfov, seconds, boxes, ts.image_height, mined)


def write_history(history: list[dict[str, float]], out_dir: Path, title: str = "compact encoder training") -> None:
    """training.csv (one row per epoch) and loss.png beside the weights."""
    with open(out_dir / "training.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(history[0]))
        wr.writeheader()
        wr.writerows(history)
    write_loss_plot(history, out_dir / "loss.png", title)


def run(out_dir: Path, dp: DataParams, tp: TrainParams, cache: Path | None = None, log: Any = print
        ) -> dict[str, Any]:
    """Generate (or load cached) data, train, evaluate on held-out frames, write weights + report."""
    import torch

    torch.set_num_threads(tp.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = training_data(dp, tp.input_size, cache, log, tp.resize, need_boxes=tp.coords != "none")
    tiles, captions = data.tiles, data.captions
    t1 = time.time()
    model, vocab, history = train(tiles, data.labels, captions, tp, log, data.boxes, data.image_height)
    t_train = time.time() - t1
    meta = {
        "arch": {"input_size": tp.input_size, "dim": tp.dim, "channels": list(tp.channels), "word_dim": tp.word_dim,
                 "pool": tp.pool, "resize": tp.resize, "coords": tp.coords},
        "mean": list(MEAN), "std": list(STD), "class_names": list(data.class_names), "captions": captions,
        "background_captions": [cs[0] for cs in captions if cs],
        "train": {"data": asdict(dp), "train": asdict(tp), "tiles": len(tiles),
                  **({"hard_negatives": data.hard_negatives} if data.hard_negatives else {})},
    }
    weights = out_dir / "compact.pt"
    save_checkpoint(weights, model, vocab, meta)
    write_history(history, out_dir)
    report = evaluate(weights, dp, data.kinds, data.hfov, log)
    report.update(data_seconds=round(data.seconds, 1), train_seconds=round(t_train, 1), tiles=len(tiles),
                  data=asdict(dp), train=asdict(tp), final_loss=history[-1]["loss"],
                  weights_bytes=weights.stat().st_size,
                  command=train_command(dp, tp))
    if data.hard_negatives:
        report["hard_negatives"] = data.hard_negatives
    (out_dir / "heldout.json").write_text(json.dumps(report, indent=2))
    return report


def _flags(opts: list[tuple[str, Any, Any]]) -> list[str]:
    """`--flag value` for every (flag, value, default) whose value is not the default."""
    return [f"{flag} {v:g}" if isinstance(v, float) else f"{flag} {v}" for flag, v, dv in opts if v != dv]


def data_flags(dp: DataParams) -> list[str]:
    """The frame options of `ezreal perception train` that differ from the defaults (both trainers)."""
    d0 = DataParams()
    per_kind = [f"--far-share-kind {kind}={share:g}" for kind, share in sorted(dp.far_share_by_kind.items())]
    lo, hi = dp.distractor_range_m
    distractor_range = [f"--distractor-range {lo:g},{hi:g}"] if (lo, hi) != tuple(d0.distractor_range_m) else []
    return (_flags([("--scenario-every", dp.scenario_every, d0.scenario_every),
                    ("--far-share", dp.far_share, d0.far_share)])
            + per_kind
            + _flags([("--near-share", dp.near_share, d0.near_share),
                      ("--distractor-every", dp.distractor_every, d0.distractor_every)])
            + distractor_range
            + _flags([("--target-crops", dp.target_crops, d0.target_crops),
                      ("--target-boost", dp.target_boost, d0.target_boost),
                      ("--distractor-boost", dp.distractor_boost, d0.distractor_boost)])
            + (["--boost-by-area"] if dp.boost_by_area else [])
            + [f"--hard-negatives {t}" for t in dp.hard_negatives]
            + (_flags([("--hard-negative-repeat", dp.hard_negative_repeat, d0.hard_negative_repeat),
                       ("--hard-negative-min-score", dp.hard_negative_min_score, d0.hard_negative_min_score)])
               if dp.hard_negatives else []))


def train_command(dp: DataParams, tp: TrainParams) -> str:
    """The `ezreal perception train` line that reproduces these parameters (non-defaults only)."""
    parts = [f"ezreal perception train --seed {dp.seed} --frames {dp.n_frames} --epochs {tp.epochs}"]
    t0 = TrainParams()
    parts += data_flags(dp)
    parts += _flags([("--input-size", tp.input_size, t0.input_size), ("--pool", tp.pool, t0.pool),
                     ("--exposure-aug", tp.exposure_aug, t0.exposure_aug), ("--resize", tp.resize, t0.resize),
                     ("--coords", tp.coords, t0.coords)])
    if tp.channels_last:
        parts.append("--channels-last")
    return " ".join(parts)


def evaluate(weights: Path, dp: DataParams, kinds: list[str], hfov: float, log: Any = print) -> dict[str, Any]:
    """Held-out frames (unseen seeds): fine-tile class accuracy and the pipeline's bearing error."""
    from services.perception.encoders.compact import CompactEncoder
    from services.perception.pipeline import Options, Pipeline

    CLASS_NAMES = class_names()
    enc = CompactEncoder(weights)
    pipe = Pipeline(enc, Options(levels=tuple(tuple(lv) for lv in dp.levels),
                                 thresholds=((math.inf, math.inf),) * len(dp.levels)))
    tile_deg = hfov / dp.levels[-1][1]
    rows, acc_n, acc_ok, tgt_n, tgt_ok = [], 0, 0, 0, 0
    spec = PyramidSpec(tuple(tuple(lv) for lv in dp.levels))
    for item in progress.each(frame_plan(dp, True, kinds, hfov, min_distances(kinds)), "held-out frames", "frame"):
        fr = render(item)
        boxes, sl = spec.flat_boxes(*fr["rgb"].shape[:2])
        fine = boxes[sl[0]]
        hist = label_histograms(fr["labels"], fine, len(CLASS_NAMES))
        emb = enc.encode_tiles(fr["rgb"], fine)
        txt = np.stack([enc.encode_text(c) for c in enc.background])
        pred = (emb @ txt.T).argmax(1)
        truth_cls = hist.argmax(1)
        acc_n += len(pred)
        acc_ok += int((pred == truth_cls).sum())
        is_t = np.isin(truth_cls, [CLASS_NAMES.index(k) for k in kinds])
        tgt_n += int(is_t.sum())
        tgt_ok += int((pred[is_t] == truth_cls[is_t]).sum())
        if item["negative"]:
            continue
        prompt = enc.meta["captions"][CLASS_NAMES.index(item["kind"])][0]
        res = pipe.run(fr["rgb"], prompt, fr["K"])
        tb = fr["truth"].get("target_bearing_camera")
        if tb is None:
            continue
        err = abs(math.degrees(res.bearing_camera) - math.degrees(tb))
        rows.append({"distance": item["distance"], "kind": item["kind"], "err_deg": err,
                     "visible_px": int(fr["truth"].get("target_visible_px", 0))})
    bins = [(0, 10), (10, 20), (20, 40), (40, 70), (70, 110), (110, 151)]
    by_d = {}
    for lo, hi in bins:
        e = [r["err_deg"] for r in rows if lo <= r["distance"] < hi]
        if e:
            by_d[f"{lo}-{hi}m"] = {"n": len(e), "mean_err_deg": float(np.mean(e)),
                                   "within_one_coarse_tile": float(np.mean([x <= tile_deg for x in e]))}
    report = {
        "heldout_frames": dp.n_holdout, "fine_tile_accuracy": acc_ok / max(acc_n, 1),
        "target_tile_recall": tgt_ok / max(tgt_n, 1), "target_tiles": tgt_n,
        "bearing_by_distance": by_d, "coarse_tile_deg": tile_deg,
        "mean_err_deg": float(np.mean([r["err_deg"] for r in rows])) if rows else None,
        "frames": rows,
    }
    log(f"held-out: fine-tile accuracy {report['fine_tile_accuracy']:.3f}, target-tile recall "
        f"{report['target_tile_recall']:.3f}, mean bearing error {report['mean_err_deg']}")
    return report
