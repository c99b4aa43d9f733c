"""Encoder backends behind one interface (base.Encoder): `compact`, `oracle`, `hf:<name-or-folder>`
(crop per tile, or with impl "dense" one whole-frame pass: dense.py).

A name that is not an encoder, or a checkpoint that cannot be loaded, is a ConfigError naming it
(`check_name` checks what it can without loading anything, before a service opens its session;
make_encoder turns a failed load into one), so `ezreal run perception` and `ezreal perceive`
fail in one line instead of a transformers traceback.
"""

from __future__ import annotations

from pathlib import Path

from services.perception.encoders.base import Encoder, FrameAux
from shared.config import ConfigError

KNOWN = "compact, oracle or hf:<name-or-folder>"


def _path_like(target: str) -> bool:
    """A folder rather than a hub name: hub names are `name` or `org/name`, never /, ., ~ first."""
    return target.startswith(("/", ".", "~")) or target.count("/") > 1


def check_name(name: str) -> None:
    """ConfigError unless `name` can name an encoder: compact, oracle, or hf: with a hub name or an
    existing folder (whether a hub name is in the local cache shows only when it loads)."""
    if name in ("compact", "oracle"):
        return
    if name.startswith("hf:") and name[3:].strip():
        target = name[3:]
        if _path_like(target) and not Path(target).expanduser().is_dir():
            raise ConfigError(f"encoder {name!r}: no folder {target} (give a CLIP folder holding config.json, "
                              f"the weights, vocab.json and merges.txt, or a hub name already in the local cache)")
        return
    raise ConfigError(f"unknown encoder {name!r}: use {KNOWN}")


def check_impl(name: str, impl: str) -> None:
    """ConfigError unless encoder `name` can run implementation `impl`: the dense pass pools a ViT's
    patch tokens, so only hf: (CLIP ViT) checkpoints have it."""
    if impl == "dense" and not name.startswith("hf:"):
        raise ConfigError(f"config field perception.impl: 'dense' needs an hf:<folder> CLIP encoder, not {name!r}")


def make_encoder(name: str, pc) -> Encoder:  # pc: services.perception.config.PerceptionConfig
    """Build the encoder a config/CLI name asks for; weights load here (call it lazily, in setup)."""
    check_name(name)
    check_impl(name, pc.impl)
    try:
        enc = _make(name, pc)
    except (OSError, RuntimeError, ValueError) as exc:  # missing or unreadable weights, an uncached hub name
        raise ConfigError(f"encoder {name!r} cannot be loaded: {str(exc).strip().splitlines()[0]}") from None
    enc.bg_exclude_cos = pc.background_exclude_cos
    return enc


def _make(name: str, pc) -> Encoder:
    from shared.config import REPO_ROOT

    if name == "compact":
        from services.perception.encoders.compact import CompactEncoder

        w = Path(pc.compact.weights)
        return CompactEncoder(w if w.is_absolute() else REPO_ROOT / w, score_mode=pc.compact.score_mode)
    if name == "oracle":
        from services.perception.encoders.oracle import OracleEncoder

        return OracleEncoder()
    if name.startswith("hf:") and len(name) > 3:
        from services.perception.encoders.hf import HFEncoder

        if pc.impl == "dense":
            from services.perception.encoders.dense import DenseHFEncoder

            return DenseHFEncoder(name[3:], scale=pc.dense.scale, last_block=pc.dense.last_block,
                                  score_mode=pc.hf.score_mode, background=pc.hf.background_captions,
                                  local_files_only=pc.hf.local_files_only, device=pc.hf.device,
                                  precision=pc.hf.precision)
        return HFEncoder(name[3:], score_mode=pc.hf.score_mode, background=pc.hf.background_captions,
                         batch_size=pc.hf.batch_size, local_files_only=pc.hf.local_files_only, device=pc.hf.device,
                         precision=pc.hf.precision)
    raise ConfigError(f"unknown encoder {name!r}: use {KNOWN}")


__all__ = ["Encoder", "FrameAux", "check_impl", "check_name", "make_encoder"]
