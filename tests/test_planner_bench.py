"""`ezreal bench planner --json` prints one object with the issue's keys (a short run)."""

from __future__ import annotations

import json

from ezreal.cli import main


def test_bench_planner_json(capsys):
    assert main(["bench", "planner", "--json", "--frames", "4", "--repeats", "1"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["cycle_ms_small"] > 0 and fig["cycle_ms_large"] > 0
    assert fig["explored_m2_large"] >= 400 * 400 * 0.99
