"""Which code and settings produced a result: benchmark tables carry the commit they were measured
at, and resumable benchmarks the digest of the settings each stored result ran with."""

from __future__ import annotations

import hashlib
import json
import subprocess
from pathlib import Path
from typing import Any

from shared.config import REPO_ROOT

# Config strings naming files whose bytes decide results (weights, calibration reports): their
# content is part of the digest, so weights replaced under the same path are another setting.
_CONTENT_SUFFIXES = (".pt", ".pth", ".safetensors", ".bin", ".json", ".json5", ".npz")


def git_commit() -> str:
    """HEAD's short hash, '+dirty' when tracked files have changes; 'unknown' outside a checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO_ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def settings_digest(cfg: dict[str, Any]) -> str:
    """sha256 (16 hex digits) of a resolved configuration (shared.config.load_config: the defaults,
    the user file, EZREAL_SET and --set all applied) and of the files it names.

    Why the resolved configuration and not the arguments: `--set x=v` where v is the default runs
    what no override runs, while the same `[]` runs something else once a default changed or
    EZREAL_SET is exported; weights retrained in place keep their path. Only the effective settings
    decide whether a stored result can stand beside a new one."""
    h = hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode())
    for text in sorted(_file_strings(cfg)):
        path = Path(text) if Path(text).is_absolute() else REPO_ROOT / text
        if path.is_file():
            h.update(text.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:16]


def _file_strings(node: Any) -> set[str]:
    if isinstance(node, dict):
        return set().union(*(_file_strings(v) for v in node.values())) if node else set()
    if isinstance(node, list):
        return set().union(*(_file_strings(v) for v in node)) if node else set()
    return {node} if isinstance(node, str) and node.endswith(_CONTENT_SUFFIXES) else set()
