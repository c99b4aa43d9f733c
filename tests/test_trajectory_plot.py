"""trajectory.png (ezreal/eval/trajectory_plot.py): every drawn mark has a legend entry, the "target
hidden" entry is drawn the way hidden stretches are, gates are coloured apart from buildings."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba

from ezreal.eval import trajectory_plot as tp
from ezreal.eval.episode import EpisodeLog, Step
from ezreal.eval.world_view import _box


def _episode() -> tuple[EpisodeLog, dict, list[tuple[np.ndarray, str]]]:
    log = EpisodeLog()
    n = 60
    for k in range(n):
        hidden = 20 <= k < 32  # one occlusion behind the gate
        log.steps.append(Step(seq=k, t=0.1 * k, x=float(k), y=0.2 * k, yaw=0.0, target=(70.0, 14.0, 0.0),
                              distance=70.0 - k, visible_px=0 if hidden else 500, collisions=0))
    log.states = {0: "PURSUE", 22: "MAINTAIN", 40: "PURSUE", 58: "ARRIVED"}
    result = {"scoring": {"min_visible_px": 20, "success_radius_m": 5.0},
              "keyframe_positions": [[1.0, 0.2], [10.0, 2.0], [30.0, 6.0]]}
    footprints = [(_box(25.0, 5.0, 1.0, 4.0, 0.0), "gate"), (_box(40.0, -10.0, 6.0, 6.0, 0.3), "building"),
                  (_box(50.0, 20.0, 1.0, 1.0, 0.0), "vegetation"), (_box(70.0, 14.0, 2.0, 2.0, 0.0), "target")]
    return log, result, footprints


def _drawn(ax) -> list:
    return [*ax.lines, *ax.patches, *ax.collections]


def test_every_drawn_artist_has_a_legend_entry():
    log, result, footprints = _episode()
    fig, ax = plt.subplots()
    tp.draw_trajectory(ax, log, result, footprints)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    handles, labels = ax.get_legend_handles_labels()
    artists = _drawn(ax)
    assert len(artists) == len(handles) and len(artists) > 10  # every artist is a legend handle ...
    for a in artists:
        assert not a.get_label().startswith("_") and a.get_label() in legend, a  # ... named in the legend
    assert len(legend) == len(set(labels))  # one entry per kind of mark
    for want in ("start", "target", "keyframes", "success: within 5 m of the target", tp.HIDDEN_LABEL, "path: PURSUE",
                 "path: MAINTAIN", tp.FOOTPRINT_LABELS["gate"], tp.FOOTPRINT_LABELS["building"]):
        assert want in legend
    plt.close(fig)


def test_hidden_entry_matches_the_hidden_band():
    log, result, footprints = _episode()
    fig, ax = plt.subplots()
    tp.draw_trajectory(ax, log, result, footprints)
    bands = [ln for ln in ax.lines if ln.get_label() == tp.HIDDEN_LABEL]
    assert len(bands) == 1  # the one hidden stretch, steps 20..32
    xs = bands[0].get_xdata()
    assert xs[0] == 20.0 and xs[-1] == 32.0
    entry = dict(zip([t.get_text() for t in ax.get_legend().get_texts()], ax.get_legend().legend_handles,
                     strict=True))[tp.HIDDEN_LABEL]
    for band in bands:
        assert entry.get_linewidth() == band.get_linewidth()
        assert to_rgba(entry.get_color(), entry.get_alpha()) == to_rgba(band.get_color(), band.get_alpha())
    # the path lines are thinner than the band: the band shows under them
    assert all(ln.get_linewidth() < bands[0].get_linewidth() for ln in ax.lines if ln.get_label().startswith("path"))
    plt.close(fig)


def test_gates_and_buildings_differ_and_a_gated_world_has_gates(tmp_path):
    log, result, footprints = _episode()
    fig, ax = plt.subplots()
    tp.draw_trajectory(ax, log, result, footprints)
    face = {p.get_label(): p.get_facecolor() for p in ax.patches if isinstance(p, matplotlib.patches.Polygon)}
    assert face[tp.FOOTPRINT_LABELS["gate"]] != face[tp.FOOTPRINT_LABELS["building"]]
    plt.close(fig)

    from ezreal.eval.world_view import footprints as world_footprints
    from services.base_driver.sim import generate_world

    world = generate_world(3, "short", "water_tower")
    kinds = [k for _, k in world_footprints(world)]
    assert "gate" in kinds and kinds.count("gate") == sum(p.role == "gate" for p in world.primitives)
    tp.plot_trajectory(log, result, world_footprints(world), tmp_path / "t.png", "title")
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_success_outline_is_the_footprint_grown_by_the_radius():
    square = tp.success_outline([_box(0.0, 0.0, 10.0, 10.0, 0.0)], 5.0)
    assert len(square) == 1
    line = square[0]
    # every outline point is 5 m from the 20 m square (the scorer's measure), not 5 m from its centre
    from ezreal.eval.world_view import distance_to_polygons

    d = [distance_to_polygons(x, y, [_box(0.0, 0.0, 10.0, 10.0, 0.0)]) for x, y in line[::7]]
    assert np.allclose(d, 5.0, atol=0.3)
    assert np.abs(line).max() == pytest.approx(15.0, abs=0.3)
