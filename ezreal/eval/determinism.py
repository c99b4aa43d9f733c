"""Do two runs of one lockstep episode agree? Pure: two episode folders' steps.json and result.json
in, one verdict out.

Lockstep promises that an episode depends on its seed and configuration only (docs/architecture.md):
every comparison between methods rests on that, since an ablation is read as "the full method's
path until its switch first matters". The check is strict: the same number of simulator steps,
every pose (x, y, yaw) equal bit for bit, and the same behaviour transitions (frame, time, states,
reason). Anything less is reported with where it starts, so a regression points at its frame.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

POSE_KEYS = ("seq", "t", "x", "y", "yaw")
TRANSITION_KEYS = ("seq", "t", "from", "to", "reason")


def _load(folder: Path) -> tuple[list[dict], list[dict]]:
    steps = json.loads((folder / "steps.json").read_text())
    result = json.loads((folder / "result.json").read_text())
    return steps, result.get("state_transitions", [])


def compare_steps(a: list[dict], b: list[dict]) -> dict[str, Any]:
    """First step whose pose differs (None if none within the common length) and the largest
    position difference over the common length (m)."""
    first = None
    worst = 0.0
    for i, (sa, sb) in enumerate(zip(a, b, strict=False)):
        if any(sa[k] != sb[k] for k in POSE_KEYS):
            if first is None:
                first = i
            worst = max(worst, math.hypot(sa["x"] - sb["x"], sa["y"] - sb["y"]))
    return {"steps": [len(a), len(b)], "first_pose_difference": first, "max_position_difference_m": worst}


def compare_transitions(a: list[dict], b: list[dict]) -> int | None:
    """Index of the first behaviour transition that differs (or is missing on one side), else None."""
    for i in range(max(len(a), len(b))):
        if i >= len(a) or i >= len(b) or any(a[i].get(k) != b[i].get(k) for k in TRANSITION_KEYS):
            return i
    return None


def compare_runs(first: Path, second: Path) -> dict[str, Any]:
    """The verdict on two runs of one episode: identical or where they part."""
    steps_a, tr_a = _load(first)
    steps_b, tr_b = _load(second)
    steps = compare_steps(steps_a, steps_b)
    tr = compare_transitions(tr_a, tr_b)
    identical = (steps["first_pose_difference"] is None and len(steps_a) == len(steps_b) and tr is None)
    return {"identical": identical, **steps, "first_transition_difference": tr,
            "transitions": [len(tr_a), len(tr_b)]}


def describe(verdict: dict[str, Any]) -> str:
    """One line for a table: 'identical' or where the runs part."""
    if verdict["identical"]:
        return "identical"
    parts = []
    if verdict["first_pose_difference"] is not None:
        parts.append(f"poses differ from step {verdict['first_pose_difference']} "
                     f"(up to {verdict['max_position_difference_m']:.3f} m)")
    if verdict["steps"][0] != verdict["steps"][1]:
        parts.append(f"steps {verdict['steps'][0]} vs {verdict['steps'][1]}")
    if verdict["first_transition_difference"] is not None:
        parts.append(f"transitions differ from #{verdict['first_transition_difference']}")
    return "; ".join(parts)
