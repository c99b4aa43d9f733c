"""trajectory.png: a top-down picture of one episode.

Obstacles come from the world spec (footprints, ezreal/eval/world_view.py), the path from the
simulator's ground-truth poses, coloured by the planner's behaviour state; stretches where the
target was hidden (fewer than scoring.min_visible_px true target pixels) get a wide grey band under
the path; keyframes are crosses; the target is a star, and the dashed line bounds where the
episode counts as a success (within scoring.success_radius_m of the target's footprint).

Rules the picture review asked for, kept by draw_trajectory() and its test: every drawn artist
carries a label and the legend is built from those labels (so no mark goes unexplained and no
legend entry describes a style that is not drawn: the "target hidden" entry is the band's own
style); the scenario's gates (kind "gate", from the primitives' role) have their own colour, apart
from buildings, since a gate is what the robot drives through. The legend sits outside the axes so
it never covers the path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon

from ezreal.eval.episode import EpisodeLog, _state_at

STATE_COLOURS = {
    "IDLE": "#999999", "PURSUE": "#1f77b4", "MAINTAIN": "#ff7f0e", "ACTIVE_SEARCH": "#d62728",
    "FALLBACK": "#9467bd", "ARRIVED": "#2ca02c", "TIMEOUT": "#000000", None: "#bbbbbb",
}
FOOTPRINT_COLOURS = {
    "building": "#8c8c8c", "gate": "#8c564b", "billboard": "#c49c94", "vegetation": "#98df8a",
    "distractor": "#ffbb78", "target": "#e377c2",
}
FOOTPRINT_LABELS = {
    "building": "building", "gate": "scenario gate (driven through)", "billboard": "billboard",
    "vegetation": "vegetation", "distractor": "distractor", "target": "target footprint",
}
OTHER_COLOUR = "#cccccc"
HIDDEN_STYLE = {"color": "#444444", "linewidth": 9.0, "alpha": 0.3, "solid_capstyle": "round"}
HIDDEN_LABEL = "target hidden (grey band)"


def _runs(values: list) -> list[tuple[int, int, object]]:
    """(first, last, value) of each run of equal consecutive values: one line per run, not per step."""
    out: list[tuple[int, int, object]] = []
    for k, v in enumerate(values):
        if out and out[-1][2] == v:
            out[-1] = (out[-1][0], k, v)
        else:
            out.append((k, k, v))
    return out


def distance_field(xs: np.ndarray, ys: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """(len(ys), len(xs)) distance of each grid point to the nearest convex polygon, 0 inside: the
    same measure as world_view.distance_to_polygons (the scorer's), vectorised over the grid."""
    pts = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    best = np.full(len(pts), np.inf)
    for poly in polygons:
        a, b = poly, np.roll(poly, -1, axis=0)
        ab = b - a                                             # (E, 2)
        ap = pts[:, None, :] - a[None]                         # (P, E, 2)
        t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(axis=1)
        cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
        inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
        best = np.minimum(best, np.where(inside, 0.0, d))
    return best.reshape(len(ys), len(xs))


def success_outline(polygons: list[np.ndarray], radius: float, step: float = 0.25) -> list[np.ndarray]:
    """Outline(s) of the success region: points within `radius` of the target's footprint. A circle
    round the target's centre would be wrong for a large target (a library is reached at its wall,
    tens of metres from its centre), so the picture draws what the scorer measures."""
    import contourpy

    pts = np.concatenate(polygons)
    lo, hi = pts.min(axis=0) - radius - 2 * step, pts.max(axis=0) + radius + 2 * step
    xs, ys = np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step)
    return list(contourpy.contour_generator(xs, ys, distance_field(xs, ys, polygons)).lines(radius))


def draw_trajectory(ax: Axes, log: EpisodeLog, result: dict, footprints: list[tuple[np.ndarray, str]]) -> None:
    """Draw the episode on `ax`, every artist labelled, and its legend (one entry per label)."""
    scoring = result.get("scoring", {})
    for poly, kind in footprints:
        ax.add_patch(Polygon(poly, closed=True, facecolor=FOOTPRINT_COLOURS.get(kind, OTHER_COLOUR),
                             edgecolor="black" if kind == "gate" else "none", linewidth=0.8, alpha=0.8,
                             label=FOOTPRINT_LABELS.get(kind, kind)))
    steps = log.steps
    if steps:
        xy = np.array([[s.x, s.y] for s in steps])
        min_px = scoring.get("min_visible_px", 20)
        # segment k runs from step k to k + 1 and takes step k's hidden flag and state
        hidden = [s.visible_px < min_px for s in steps[:-1]]
        for a, b, h in _runs(hidden):
            if h:
                ax.plot(xy[a:b + 2, 0], xy[a:b + 2, 1], zorder=2, label=HIDDEN_LABEL, **HIDDEN_STYLE)
        states = [_state_at(log.states, s.seq) for s in steps[:-1]]
        for a, b, st in _runs(states):
            ax.plot(xy[a:b + 2, 0], xy[a:b + 2, 1], color=STATE_COLOURS.get(st, STATE_COLOURS[None]),
                    linewidth=1.8, solid_capstyle="round", zorder=3, label=f"path: {st or 'no state yet'}")
        ax.plot(*xy[0], "o", color="black", markersize=7, zorder=4, label="start")
        tx, ty = steps[0].target[0], steps[0].target[1]
        ax.plot(tx, ty, "*", color="#e377c2", markersize=18, markeredgecolor="black", zorder=4, label="target")
        radius = scoring.get("success_radius_m", 5.0)
        label = f"success: within {radius:g} m of the target"
        targets = [poly for poly, kind in footprints if kind == "target"]
        if targets:  # the scorer measures to the footprint (Step.surface_distance)
            for line in success_outline(targets, radius):
                ax.plot(line[:, 0], line[:, 1], linestyle="--", color="#2ca02c", linewidth=1.2, zorder=3,
                        label=label)
        else:  # no footprint known: the scorer falls back to the centre distance
            ax.add_patch(Circle((tx, ty), radius, fill=False, linestyle="--", edgecolor="#2ca02c", label=label))
        kfs = np.array(result.get("keyframe_positions") or np.zeros((0, 2)))
        if len(kfs):
            ax.plot(kfs[:, 0], kfs[:, 1], "x", color="#17becf", markersize=3.5, alpha=0.6, zorder=1,
                    label="keyframes")
        pad = 15.0
        xs = np.concatenate([xy[:, 0], [tx]])
        ys = np.concatenate([xy[:, 1], [ty]])
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(ys.min() - pad, ys.max() + pad)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))  # one entry per label, first artist's style
    ax.legend(unique.values(), unique.keys(), loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
              framealpha=0.85)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)


def plot_trajectory(log: EpisodeLog, result: dict, footprints: list[tuple[np.ndarray, str]], out: Path,
                    title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(11, 8), dpi=110)
    draw_trajectory(ax, log, result, footprints)
    verdict = "SUCCESS" if result.get("success") else "FAILURE"
    dist = result.get("final_distance_m")
    ax.set_title(f"{title}\n{verdict}: final distance {dist:.1f} m, path {result.get('path_length_m', 0):.0f} m"
                 if dist is not None else title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def write_trajectory_png(out: Path, spec, result: dict) -> Path:
    """Re-generate the episode's world from its seed and draw the recorded run over it."""
    import json

    from ezreal.eval.episode import steps_from_dicts
    from ezreal.eval.episode_runner import episode_world
    from ezreal.eval.world_view import footprints

    world = episode_world(spec, result.get("target_kind"))
    log = EpisodeLog()
    log.steps = steps_from_dicts(json.loads((out / "steps.json").read_text()))
    for tr in result.get("state_transitions", []):
        log.states[tr["seq"]] = tr["to"]
    path = out / "trajectory.png"
    title = (f"seed {spec.seed}, scenario {spec.scenario}, target {result.get('target_kind')}: "
             f"\"{result.get('prompt')}\"")
    plot_trajectory(log, result, footprints(world), path, title)
    return path
