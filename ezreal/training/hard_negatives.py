"""Hard-negative mining: `ezreal perception train --hard-negatives TEACHER`.

Why: most of the range bench's false detections are systematic, not seed noise (two seeds share 58
of their 92 and 72 false-detection views, docs/results_range.md), so more of the same data does not
remove them; showing the student the very tiles a trained encoder fires on does. Steps:

1. Score (`teacher_scores`): a teacher (a compact checkpoint) scores every training tile under each
   target kind's first caption, with the softmax over the background captions it uses at run time.
2. Mine (`mine`): a tile is a hard negative for kind c when the teacher scores it >= `min_score`
   while its label gives c < `LABEL_MAX`. A pixel twin of one of c's own filled tiles (label >=
   `FILLED`, within `TWIN_RMS`, the rule of `ezreal bench twins`) is left out: the kiosk's flat brick
   is the library wall's picture, and punishing it would punish the library.
3. Repeat (`with_repeats`): each hard negative is added `repeat` more times to the training data.

Several teachers give the union of their hard negatives: the second round of mining keeps the
first round's tiles and adds what the first round's student still fires on. The mining runs on the
cached tiles after labelling, like the label boosts, so it never enters the tile cache's key.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ezreal.eval.tile_twins import TWIN_RMS, nearest_rms

# A hard negative's label gives the kind less than this: the tile shows (almost) none of it.
LABEL_MAX = 0.05
# A tile the kind fills: its twins are the kind's own picture.
FILLED = 0.99


@dataclass(frozen=True)
class KindMined:
    """One teacher's mining for one kind: tiles scored >= min_score among the kind's negatives, how
    many of them were twins of its filled tiles, and how many were kept."""

    kind: str
    prompt: str
    scored: int
    twins: int
    kept: int
    filled: int


def teacher_checkpoint(path: str | Path) -> Path:
    """A compact checkpoint file, or a weights folder holding compact.pt (what `train --out` writes)."""
    p = Path(path)
    if p.is_dir():
        p = p / "compact.pt"
    if not p.is_file():
        raise FileNotFoundError(f"{path}: no compact checkpoint (give a compact.pt or a folder holding one)")
    return p


def check_teacher(path: str | Path, input_size: int, resize: str) -> Path:
    """The teacher's checkpoint, if it can score tiles cut for a student of `input_size` px and
    `resize` mode (ValueError naming what differs): checked before any frame renders."""
    from services.perception.encoders.compact import load_checkpoint

    ck = teacher_checkpoint(path)
    try:
        arch = load_checkpoint(ck)[2]["arch"]
    except Exception as exc:
        raise ValueError(f"{path}: not a compact checkpoint ({exc})") from exc
    size, mode = int(arch["input_size"]), str(arch.get("resize", "area"))
    if (size, mode) != (input_size, resize):
        raise ValueError(f"{path}: its tiles are {size} px '{mode}', the student's {input_size} px '{resize}' "
                         "(the teacher scores the student's cached tiles)")
    return ck


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def teacher_scores(teacher: Any, tiles: np.ndarray, prompts: Sequence[str], resize: str,
                   boxes: np.ndarray | None = None, image_height: int | None = None) -> np.ndarray:
    """(N, len(prompts)) teacher scores of the cut training tiles. The tiles must be cut as the
    teacher was trained (size and resize mode), else its scores say nothing about run time."""
    if teacher.resize != resize:
        raise ValueError(f"teacher {teacher.name}: trained on '{teacher.resize}' tiles, these are '{resize}'")
    emb = teacher.encode_cut(tiles, boxes, image_height)
    return np.stack([teacher.score(emb, p) for p in prompts], axis=1) if prompts else np.zeros((len(tiles), 0))


def mine(scores: np.ndarray, labels: np.ndarray, tiles: np.ndarray, kind_classes: Sequence[int],
         min_score: float, twin_rms: float = TWIN_RMS) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """(N,) bool: the hard negatives of any kind; per kind (scored, twins, kept, filled).

    scores (N, K): the teacher's score of every tile under kind k's prompt; labels (N, C): the
    tiles' label distributions; kind_classes[k]: kind k's column in labels."""
    hard = np.zeros(len(labels), bool)
    counts = []
    for k, c in enumerate(kind_classes):
        cand = np.flatnonzero((scores[:, k] >= min_score) & (labels[:, c] < LABEL_MAX))
        filled = np.flatnonzero(labels[:, c] >= FILLED)
        dist, _ = nearest_rms(tiles[cand], tiles[filled])
        keep = cand[dist > twin_rms]
        hard[keep] = True
        counts.append((len(cand), len(cand) - len(keep), len(keep), len(filled)))
    return hard, counts


def with_repeats(hard: np.ndarray, repeat: int, *arrays: np.ndarray | None) -> list[np.ndarray | None]:
    """Each array with the rows `hard` marks appended `repeat` more times (None stays None)."""
    idx = np.repeat(np.flatnonzero(hard), repeat)
    return [None if a is None else np.concatenate([a, a[idx]]) for a in arrays]


def mine_teachers(teachers: Sequence[str | Path], tiles: np.ndarray, labels: np.ndarray, kinds: Sequence[str],
                  class_names: Sequence[str], captions: Sequence[Sequence[str]], resize: str, min_score: float,
                  boxes: np.ndarray | None = None, image_height: int | None = None, log: Any = print
                  ) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The union of every teacher's hard negatives, and a report per teacher (its checksum and
    per-kind counts) for heldout.json."""
    from services.perception.encoders.compact import CompactEncoder

    classes = [list(class_names).index(k) for k in kinds]
    prompts = [captions[c][0] for c in classes]
    union = np.zeros(len(labels), bool)
    report = []
    for path in teachers:
        ck = teacher_checkpoint(path)
        teacher = CompactEncoder(ck)
        scores = teacher_scores(teacher, tiles, prompts, resize, boxes, image_height)
        hard, counts = mine(scores, labels, tiles, classes, min_score)
        per_kind = [KindMined(kind, prompt, *n) for kind, prompt, n in zip(kinds, prompts, counts, strict=True)]
        for km in per_kind:
            log(f"hard negatives of {ck} for {km.kind} ({km.prompt!r}): {km.scored} scored >= {min_score:g}, "
                f"{km.twins} of them twins of its {km.filled} filled tiles, {km.kept} kept")
        new = int((hard & ~union).sum())
        union |= hard
        report.append({"teacher": str(ck), "sha256": sha256(ck), "hard": int(hard.sum()), "new": new,
                       "kinds": [asdict(km) for km in per_kind]})
    return union, report
