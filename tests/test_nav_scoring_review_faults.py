"""Faults found in a review of the navigation benchmark's scoring and reporting (ezreal.eval.nav_report,
the report part of ezreal.bench.nav): each test fails on the code before the fix. Every input is
built synthetically; no episode runs (the one test that goes through the run loop fakes
run_episode, as tests/test_bench_nav.py's interrupt tests do)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from ezreal.eval.nav_report import aggregate, by_duration, markdown, paired


def _row(method: str, scenario: str, seed: int, success: bool, **extra: object) -> dict:
    return {"method": method, "scenario": scenario, "seed": seed, "fault": None, "success": success,
            "events": 1, "recovered": 1, "recovery_paths_m": [5.0], "sim_time_s": 60.0, "collisions": 0,
            "end_reason": "planner ARRIVED: depth at anchor 3.0 m", "final_distance_m": 3.0, **extra}


def _today() -> dict:
    """The settings a row must carry to count as done for today's configuration."""
    from ezreal.bench.nav import _settings

    return _settings(argparse.Namespace(encoder="compact", max_sim_time=180.0, config=None, overrides=[]))


def _report(tmp_path: Path, capsys: pytest.CaptureFixture, *extra: str, seeds: int = 2,
            methods: str = "full") -> tuple[int, dict, str]:
    from ezreal.cli import main

    rc = main(["bench", "nav", "--report-only", "--json", "--seeds", str(seeds), "--scenarios", "short",
               "--methods", methods, "--out", str(tmp_path), *extra])
    out, err = capsys.readouterr()
    return rc, (json.loads(out.splitlines()[-1]) if rc == 0 else {}), err


def _write(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "episodes.jsonl"
    path.write_text("".join(x + "\n" for x in lines))
    return path


@pytest.mark.parametrize(("flag", "value"), [("--seeds", "0"), ("--seeds", "-3"), ("--jobs", "0"),
                                             ("--seed-start", "-1")])
def test_a_count_that_makes_no_sense_is_refused_naming_its_flag(tmp_path, capsys, flag, value):
    """Before: --seeds 0 reported an empty table with exit 0, --jobs 0 ran one job, a negative
    --seed-start was passed on."""
    from ezreal.cli import main

    assert main(["bench", "nav", "--report-only", "--out", str(tmp_path), flag, value]) == 2
    assert f"argument {flag}: '{value}' must be at least" in capsys.readouterr().err
    assert not (tmp_path / "nav.md").exists()


def test_repeat_0_is_refused_before_rescore_rewrites_the_rows(tmp_path, capsys):
    """Before: --repeat 0 was refused only after --rescore had rewritten episodes.jsonl (and dropped
    its cut line)."""
    from ezreal.cli import main

    path = _write(tmp_path, [json.dumps({**_row("full", "short", 1, True), **_today()}), '{"method": "fu'])
    before = path.read_text()
    assert main(["bench", "nav", "--rescore", "--repeat", "0", "--out", str(tmp_path)]) == 2
    assert "argument --repeat: '0' must be at least 1" in capsys.readouterr().err
    assert path.read_text() == before


@pytest.mark.parametrize(("flag", "value", "said"), [("--methods", "full,full", "more than once"),
                                                     ("--scenarios", "shrot", "unknown scenario 'shrot'"),
                                                     ("--scenarios", ",", "--scenarios is empty"),
                                                     ("--methods", "full,nope", "unknown method 'nope'")])
def test_a_name_list_that_makes_no_sense_is_refused_naming_its_flag(tmp_path, capsys, flag, value, said):
    """Before: --methods full,full planned each episode twice and printed every cell twice; an
    unknown or empty --scenarios reported an empty table with exit 0."""
    from ezreal.cli import main

    argv = ["bench", "nav", "--report-only", "--out", str(tmp_path), "--seeds", "1", flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert flag in err and said in err
    assert not (tmp_path / "nav.md").exists()


def test_the_scenarios_accepted_are_the_simulators():
    from ezreal.bench.nav import KNOWN_SCENARIOS
    from services.base_driver.sim.scenarios import SCENARIOS

    assert set(KNOWN_SCENARIOS) == set(SCENARIOS)


def test_a_line_cut_by_a_kill_is_counted_in_the_report(tmp_path, capsys):
    """Before: the cut line was skipped without a word, so the table silently had one episode less."""
    good = json.dumps({**_row("full", "short", 1, True), **_today()})
    cut = json.dumps({**_row("full", "short", 2, True), **_today()})[:57]
    _write(tmp_path, [good, cut])
    rc, figures, err = _report(tmp_path, capsys)
    assert rc == 0 and figures["episodes"] == 1 and figures["pending"] == 1
    assert figures["unreadable_lines"] == 1
    assert "1 line(s) of episodes.jsonl unreadable" in (tmp_path / "nav.md").read_text()
    assert "unreadable" in err


def test_a_row_that_lacks_what_the_tables_read_is_left_out_not_a_crash(tmp_path, capsys):
    """Before: a parsed row without `events` (or with recovery paths that do not match its recovered
    count) raised KeyError in one cell and the whole report was lost."""
    rows = [{**_row("full", "short", 1, True), **_today()}]
    partial = {k: v for k, v in rows[0].items() if k not in ("events", "recovered")}
    rows.append({**partial, "seed": 2})
    rows.append({**rows[0], "seed": 3, "recovery_paths_m": []})
    _write(tmp_path, [json.dumps(r) for r in rows])
    rc, figures, _ = _report(tmp_path, capsys, seeds=3)
    assert rc == 0
    assert figures["episodes"] == 1
    assert figures["unscorable_rows"] == ["full/short/2", "full/short/3"]
    assert "2 stored row(s) lack what the tables read" in (tmp_path / "nav.md").read_text()


def test_a_seed_stored_as_a_float_is_not_a_second_episode(tmp_path, capsys):
    """Before: the key was the seed as stored, so seed 1 and 1.0 were two rows of the table."""
    a = {**_row("full", "short", 1, True), **_today()}
    b = {**a, "seed": 1.0, "success": False}
    _write(tmp_path, [json.dumps(a), json.dumps(b), json.dumps({**a, "seed": float("inf")}),
                      json.dumps({**a, "seed": 1.5})])
    rc, figures, _ = _report(tmp_path, capsys, seeds=1)
    assert rc == 0
    (cell,) = figures["cells"]
    assert cell["episodes"] == 1 and cell["sr"][0] == 0.0  # the last row of the episode
    assert figures["unreadable_lines"] == 2  # seeds inf and 1.5: no episode was run with them


def test_a_row_appended_after_a_cut_line_is_kept(tmp_path, capsys, monkeypatch):
    """Before: the first row a resumed run appended went onto the cut line, and the joined line was
    unreadable: the episode it finished was lost (and ran again on the next resume)."""
    import ezreal.eval.episode_runner as runner
    from ezreal.bench.nav import _load
    from ezreal.cli import main

    monkeypatch.setattr(runner, "run_episode", lambda spec, out, stop=None: {
        "success": True, "final_distance_m": 2.0, "sim_time_s": 60.0, "collisions": 0, "steps": 600,
        "invisibility_events": [], "state_transitions": [], "scoring_version": 3})
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps({**_row("full", "short", 1, True), **_today()})[:40])  # no newline: cut
    assert main(["bench", "nav", "--json", "--seeds", "1", "--scenarios", "short", "--methods", "full",
                 "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert list(_load(path)) == ["full/short/1"]
    assert len(path.read_text().splitlines()) == 2  # the cut line, then the new row on its own line


def test_rescore_keeps_lines_it_cannot_read_and_survives_lines_that_are_no_row(tmp_path, capsys):
    """Before: --rescore deleted a cut line from the file without a word, and a line that parsed
    but was no row ([1, 2], or an object without a method) crashed it."""
    from ezreal.cli import main

    good = json.dumps({**_row("full", "short", 1, True), **_today(), "scoring_version": 3})
    strange = ['{"method": "full", "scen', "[1, 2]", '{"seed": 1}']
    path = _write(tmp_path, [good, *strange])
    assert main(["bench", "nav", "--rescore", "--json", "--seeds", "1", "--scenarios", "short",
                 "--methods", "full", "--out", str(tmp_path)]) == 0
    assert "3 unreadable line(s) kept as they were" in capsys.readouterr().err
    assert path.read_text().splitlines() == [good, *strange]


def test_episodes_of_other_settings_are_not_paired():
    """Before: with --any-settings, the same scenario and seed run under another digest (another
    world or stack) was paired with the reference as if it were the same episode."""
    rows = [_row("full", "short", k, True, settings_digest="aaaa") for k in (1, 2, 3)]
    rows += [_row("fixed-heading", "short", 1, False, settings_digest="aaaa"),
             _row("fixed-heading", "short", 2, False, settings_digest="bbbb"),
             _row("fixed-heading", "short", 3, False, settings_digest="bbbb")]
    (fh,) = paired(rows, ["full", "fixed-heading"])
    assert fh["episodes"] == 1 and fh["reference_only"] == 1 and fh["other_settings"] == 2
    text = markdown(aggregate(rows, ["full", "fixed-heading"], ["short"]), pairs=[fh])
    assert "Not paired: episodes the two methods ran under different settings (fixed-heading 2)" in text


def test_any_settings_says_loudly_when_the_rows_mix_settings(tmp_path, capsys):
    """Before: rows from before the digest all counted as digest "None", so a table pooling a 180 s
    and a 120 s budget was reported as one setting."""
    legacy = {"encoder": "compact", "config": None, "overrides": []}
    rows = [{**_row("full", "short", k, True), **legacy, "max_sim_time_s": 180.0} for k in (1, 2)]
    rows += [{**_row("fixed-heading", "short", k, True), **legacy, "max_sim_time_s": 120.0} for k in (1, 2)]
    _write(tmp_path, [json.dumps(r) for r in rows])
    rc, figures, _ = _report(tmp_path, capsys, "--any-settings", methods="full,fixed-heading")
    assert rc == 0 and figures["episodes"] == 4
    text = (tmp_path / "nav.md").read_text()
    assert "**Mixed settings: the cells pool episodes run under 2 settings" in text
    assert "budget 120 s (2 rows)" in text and "budget 180 s (2 rows)" in text
    assert figures["paired"][0]["episodes"] == 0 and figures["paired"][0]["other_settings"] == 2


def test_an_occlusion_of_40_steps_is_binned_as_4_s():
    """Before: a duration is a difference of sim stamps, 3.9999999999999964 s for some 4.0 s
    occlusions, which landed in the "0-4 s" bin."""
    k = next(k for k in range(2000) if round((k + 40) * 0.1, 6) - round(k * 0.1, 6) < 4.0)
    d = round((k + 40) * 0.1, 6) - round(k * 0.1, 6)
    assert d < 4.0
    rows = [{"method": "full", "event_durations_s": [d], "event_recovered": [True], "event_open": [False]}]
    bins = by_duration(rows, ["full"])
    assert [b["events"] for b in bins] == [0, 1, 0]


def test_leaders_say_when_they_rank_over_unequal_episode_sets():
    """Before: an interim table ranked the full method's 3 episodes against an ablation's 2
    without saying so (docs/data's v3 table: 60 against 46)."""
    rows = [_row("full", "short", k, True) for k in (1, 2, 3)] + [_row("no-fusion", "short", k, True) for k in (1, 2)]
    text = markdown(aggregate(rows, ["full", "no-fusion"], ["short"]))
    assert "**Ranked over unequal episode sets: short (full 3, no-fusion 2)" in text
    even = markdown(aggregate(rows[:2] + rows[3:], ["full", "no-fusion"], ["short"]))
    assert "unequal episode sets" not in even
