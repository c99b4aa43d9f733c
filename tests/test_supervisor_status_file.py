"""supervisor.json is replaced whole: its readers (`ezreal up`'s stop, the deploy tests) poll it while
the supervisor rewrites it every 0.3 s, and a clean-clone CI run once read it half-written
(test_swap_rolls_back_and_status_shows_a_crash_loop: KeyError 'memory')."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ezreal.ops.supervisor import write_status


def test_a_status_write_cut_short_leaves_the_last_whole_document(tmp_path, monkeypatch):
    path = tmp_path / "supervisor.json"
    write_status(path, {"services": {"memory": {"state": "running"}}})
    real_write_text = Path.write_text

    def half_then_fail(self: Path, text: str, *args, **kwargs) -> int:
        real_write_text(self, text[: len(text) // 2], *args, **kwargs)
        raise OSError("no space left on device")

    monkeypatch.setattr(Path, "write_text", half_then_fail)
    with pytest.raises(OSError):
        write_status(path, {"services": {"memory": {"state": "stopped"}, "planner": {"state": "running"}}})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"services": {"memory": {"state": "running"}}}
    write_status(path, {"services": {}})
    assert json.loads(path.read_text()) == {"services": {}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["supervisor.json"]
