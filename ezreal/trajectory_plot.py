"""trajectory.png: a top-down picture of one episode.

Obstacles come from the world spec (footprints), the path from the simulator's ground-truth poses,
coloured by the planner's behaviour state; stretches where the target was hidden are drawn thick
and dark; keyframes are crosses; the target is a star with its 5 m success circle.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, Polygon

from ezreal.episode import EpisodeLog, _state_at

STATE_COLOURS = {
    "IDLE": "#999999", "PURSUE": "#1f77b4", "MAINTAIN": "#ff7f0e", "ACTIVE_SEARCH": "#d62728",
    "FALLBACK": "#9467bd", "ARRIVED": "#2ca02c", "TIMEOUT": "#000000", None: "#bbbbbb",
}


def plot_trajectory(log: EpisodeLog, result: dict, footprints: list[tuple[np.ndarray, str]], out: Path,
                    title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    for poly, kind in footprints:
        colour = {"building": "#8c8c8c", "billboard": "#c49c94", "vegetation": "#98df8a",
                  "distractor": "#ffbb78", "target": "#e377c2"}.get(kind, "#cccccc")
        ax.add_patch(Polygon(poly, closed=True, facecolor=colour, edgecolor="none", alpha=0.8))
    steps = log.steps
    if steps:
        xy = np.array([[s.x, s.y] for s in steps])
        hidden = np.array([s.visible_px < result.get("scoring", {}).get("min_visible_px", 20) for s in steps])
        for k in range(len(steps) - 1):
            st = _state_at(log.states, steps[k].seq)
            ax.plot(xy[k:k + 2, 0], xy[k:k + 2, 1], color=STATE_COLOURS.get(st, "#bbbbbb"),
                    linewidth=4.0 if hidden[k] else 1.8, solid_capstyle="round",
                    alpha=0.55 if hidden[k] else 1.0)
        ax.plot(*xy[0], "o", color="black", markersize=7, label="start")
        tx, ty = steps[0].target[0], steps[0].target[1]
        ax.plot(tx, ty, "*", color="#e377c2", markersize=18, markeredgecolor="black", label="target")
        ax.add_patch(Circle((tx, ty), result.get("scoring", {}).get("success_radius_m", 5.0), fill=False,
                            linestyle="--", edgecolor="#2ca02c"))
        kfs = np.array(result.get("keyframe_positions") or np.zeros((0, 2)))
        if len(kfs):
            ax.plot(kfs[:, 0], kfs[:, 1], "x", color="#17becf", markersize=3.5, alpha=0.6, zorder=1,
                    label="keyframes")
        pad = 15.0
        xs = np.concatenate([xy[:, 0], [tx]])
        ys = np.concatenate([xy[:, 1], [ty]])
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(ys.min() - pad, ys.max() + pad)
    for state, colour in STATE_COLOURS.items():
        if state and state != "IDLE":
            ax.plot([], [], color=colour, linewidth=2.5, label=state)
    ax.plot([], [], color="#444444", linewidth=5, alpha=0.55, label="target hidden (thick)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    verdict = "SUCCESS" if result.get("success") else "FAILURE"
    dist = result.get("final_distance_m")
    ax.set_title(f"{title}\n{verdict}: final distance {dist:.1f} m, path {result.get('path_length_m', 0):.0f} m"
                 if dist is not None else title)
    ax.legend(loc="best", fontsize=7, framealpha=0.85)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
