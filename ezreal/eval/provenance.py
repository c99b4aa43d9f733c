"""Which code produced a result: benchmark tables carry the commit they were measured at."""

from __future__ import annotations

import subprocess

from shared.config import REPO_ROOT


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
