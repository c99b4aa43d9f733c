"""Encoder backends behind one interface (base.Encoder): `compact`, `oracle`, `hf:<name-or-folder>`."""

from __future__ import annotations

from services.perception.encoders.base import Encoder, FrameAux


def make_encoder(name: str, pc) -> Encoder:  # pc: services.perception.config.PerceptionConfig
    """Build the encoder a config/CLI name asks for; weights load here (call it lazily, in setup)."""
    enc = _make(name, pc)
    enc.bg_exclude_cos = pc.background_exclude_cos
    return enc


def _make(name: str, pc) -> Encoder:
    from shared.config import REPO_ROOT

    if name == "compact":
        from pathlib import Path

        from services.perception.encoders.compact import CompactEncoder

        w = Path(pc.compact.weights)
        return CompactEncoder(w if w.is_absolute() else REPO_ROOT / w, score_mode=pc.compact.score_mode)
    if name == "oracle":
        from services.perception.encoders.oracle import OracleEncoder

        return OracleEncoder()
    if name.startswith("hf:") and len(name) > 3:
        from services.perception.encoders.hf import HFEncoder

        return HFEncoder(name[3:], score_mode=pc.hf.score_mode, background=pc.hf.background_captions,
                         batch_size=pc.hf.batch_size, local_files_only=pc.hf.local_files_only)
    raise ValueError(f"unknown encoder {name!r}: use compact, oracle or hf:<name-or-folder>")


__all__ = ["Encoder", "FrameAux", "make_encoder"]
