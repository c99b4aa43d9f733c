"""`ezreal bench nav --tiny`: the navigation benchmark end to end (real services, lockstep)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ezreal.bench.nav import plan_episodes
from ezreal.eval.nav_report import (
    aggregate,
    by_duration,
    event_details,
    leaders,
    markdown,
    outcome,
    paired,
    recovery_entries,
)
from ezreal.eval.stats import bootstrap_mean_ci, mean_ci, sign_test_p, wilson


def test_wilson_and_mean_ci():
    p, lo, hi = wilson(8, 10)
    assert p == 0.8 and 0.44 < lo < 0.5 and 0.94 < hi < 0.97
    assert wilson(0, 0) == (None, None, None)
    m, lo, hi = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and lo < 2.0 < hi
    assert mean_ci([0.5, 40.0])[1] < 0.0  # why path lengths use the bootstrap below


def test_intervals_always_contain_their_value():
    # float rounding put wilson(k, k)'s upper bound at 0.9999999999999999 for 57 of these k (issue 20)
    for k in range(1, 201):
        p, lo, hi = wilson(k, k)
        assert p == 1.0 and lo <= p <= hi
        p, lo, hi = wilson(0, k)
        assert p == 0.0 and lo <= p <= hi
    for vals in ([0.1] * 3, [0.7] * 7, [180.0] * 50, [1e-3, 2e-3]):
        for ci in (bootstrap_mean_ci(vals), mean_ci(vals)):
            assert ci[1] <= ci[0] <= ci[2]


def test_error_bars_are_never_negative():
    from ezreal.eval.figures import error_bars

    assert error_bars(1.0, 0.8, 0.9999999999999999, 100.0) == (pytest.approx(20.0), 0.0)
    assert error_bars(None, None, None) == (0.0, 0.0) and error_bars(0.5, None, None) == (0.0, 0.0)


def test_a_report_at_100_and_0_percent_writes_every_file_and_prints_the_json(tmp_path, capsys):
    from ezreal.cli import main

    settings = {"encoder": "compact", "max_sim_time_s": 180.0, "config": None, "overrides": []}
    rows = [{**_row("full", "short", k, True), **settings} for k in range(1, 25)]  # 24 of 24: the crash
    rows += [{**_row("fixed-heading", "short", k, False, recovered=0), **settings} for k in range(1, 25)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    rc = main(["bench", "nav", "--report-only", "--json", "--seeds", "24", "--scenarios", "short",
               "--methods", "full,fixed-heading", "--out", str(tmp_path)])
    assert rc == 0
    figures = json.loads(capsys.readouterr().out)
    full = next(c for c in figures["cells"] if c["method"] == "full" and c["scenario"] == "short")
    assert full["sr"][0] == 1.0 and full["sr"][2] >= 1.0
    for name in ("nav.md", "nav.csv", "nav.json", "nav.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "nav.json").read_text()) == figures


def test_any_settings_reports_a_table_whose_configuration_changed_since(tmp_path, capsys):
    """A default added after a table ran changes today's settings digest, so the stored rows no
    longer count as done; --any-settings still reports them, and says they are of other settings."""
    from ezreal.cli import main

    old = {"encoder": "compact", "max_sim_time_s": 180.0, "config": None, "overrides": [],
           "settings_digest": "0123456789abcdef"}
    rows = [{**_row("full", "short", k, True), **old} for k in (1, 2)]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    args = ["bench", "nav", "--report-only", "--json", "--seeds", "2", "--scenarios", "short", "--methods", "full",
            "--out", str(tmp_path)]
    assert main(args) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["episodes"] == 0 and plain["pending"] == 2
    assert main([*args, "--any-settings"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["episodes"] == 2 and figures["pending"] == 0
    assert figures["settings_digests"] == {"0123456789abcdef": 2}
    assert figures["settings_digest_today"] != "0123456789abcdef"
    assert "**Rows run with settings other than today's configuration" in (tmp_path / "nav.md").read_text()
    run = ["bench", "nav", "--any-settings", "--seeds", "2", "--scenarios", "short", "--methods", "full",
           "--out", str(tmp_path)]
    assert main(run) == 2  # running episodes beside rows of other settings would mix two tables
    assert "only reports" in capsys.readouterr().err


def test_a_plotting_error_is_a_warning_after_the_figures(tmp_path, capsys, monkeypatch):
    from ezreal.bench import nav
    from ezreal.cli import main

    def broken(cells, path):
        raise ValueError("'yerr' must not contain negative values")

    monkeypatch.setattr(nav, "plot", broken)
    settings = {"encoder": "compact", "max_sim_time_s": 180.0, "config": None, "overrides": []}
    (tmp_path / "episodes.jsonl").write_text(json.dumps({**_row("full", "short", 1, True), **settings}) + "\n")
    rc = main(["bench", "nav", "--report-only", "--json", "--seeds", "1", "--scenarios", "short",
               "--methods", "full", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 0 and json.loads(out)["episodes"] == 1
    assert "could not write" in err and "nav.png" in err and "yerr" in err
    assert (tmp_path / "nav.md").exists() and not (tmp_path / "nav.png").exists()


def test_bootstrap_mean_ci_stays_inside_the_data_and_is_reproducible():
    skewed = [0.5, 0.7, 1.0, 1.2, 40.0]  # many short recoveries, one sprawl
    m, lo, hi = bootstrap_mean_ci(skewed)
    assert m == pytest.approx(8.68) and 0.5 <= lo < m < hi <= 40.0
    assert hi - m > m - lo  # the interval follows the skew
    assert bootstrap_mean_ci(skewed) == (m, lo, hi)
    assert bootstrap_mean_ci([21.8]) == (21.8, None, None)
    assert bootstrap_mean_ci([3.0, 3.0]) == (3.0, 3.0, 3.0)
    assert bootstrap_mean_ci([]) == (None, None, None)


def test_aggregate_pools_events_and_skips_faults():
    rows = [
        {"method": "full", "scenario": "short", "seed": 1, "fault": None, "success": True, "events": 2,
         "recovered": 1, "recovery_paths_m": [4.0], "sim_time_s": 50.0, "collisions": 0},
        {"method": "full", "scenario": "short", "seed": 2, "fault": None, "success": False, "events": 1,
         "recovered": 1, "recovery_paths_m": [6.0], "sim_time_s": 70.0, "collisions": 1},
        {"method": "full", "scenario": "short", "seed": 3, "fault": "crash", "success": None, "events": 0,
         "recovered": 0, "recovery_paths_m": [], "sim_time_s": None, "collisions": None},
    ]
    (cell,) = aggregate(rows, ["full"], ["short"])
    assert cell["episodes"] == 2 and cell["faults"] == 1 and cell["events"] == 3
    assert cell["rsr"][0] == pytest.approx(2 / 3) and cell["sr"][0] == 0.5 and cell["rpl_m"][0] == 5.0


def _row(method, scenario, seed, success, end="planner ARRIVED: depth at anchor 3.0 m", events=1, recovered=1):
    return {"method": method, "scenario": scenario, "seed": seed, "fault": None, "success": success,
            "events": events, "recovered": recovered, "recovery_paths_m": [5.0] * recovered, "sim_time_s": 60.0,
            "collisions": 0, "end_reason": end}


def test_outcomes_separate_false_arrivals_from_running_out_of_time():
    assert outcome(_row("full", "short", 1, True)) == "success"
    assert outcome(_row("full", "short", 1, False)) == "arrived short"
    assert outcome(_row("full", "short", 1, False, end="planner TIMEOUT: time budget of 180 s spent")) == "time budget"
    assert outcome(_row("full", "short", 1, False, end="sim time limit 180 s")) == "time budget"
    assert outcome({**_row("full", "short", 1, None), "fault": "router died"}) == "fault"


def test_leaders_and_the_pooled_row_beside_the_paper():
    rows = [_row("full", s, k, True) for s in ("short", "long") for k in range(10)]
    rows += [_row("no-fusion", s, k, k < 3, recovered=0) for s in ("short", "long") for k in range(10)]
    cells = aggregate(rows, ["full", "no-fusion"], ["short", "long"], pooled=True)
    assert [c["scenario"] for c in cells] == ["short", "long", "short", "long", "all", "all"]
    pooled = next(c for c in cells if c["method"] == "full" and c["scenario"] == "all")
    assert pooled["episodes"] == 20 and pooled["sr"][0] == 1.0
    lead = {r["scenario"]: r for r in leaders(cells)}
    assert lead["short"]["sr"]["methods"] == ["full"] and lead["short"]["sr"]["clear"]
    assert lead["all"]["rsr"]["methods"] == ["full"]
    assert lead["long"]["rpl_m"]["methods"] == ["full"]  # no-fusion recovered nothing: no RPL at all
    text = markdown(cells, ["abc1234"])
    assert "| full | all | 20 |" in text and "82.6 / 22.7 / 40.3" in text  # the paper's pooled ablation
    assert "90.5 / 10.1 / 42.0" in text and "abc1234" in text
    assert "| no-fusion | short | 3 | 7 | 0 | 0 | 0 |" in text  # outcome counts


def test_sign_test_is_exact_and_two_sided():
    assert sign_test_p(0, 0) is None  # no episode ends differently: nothing to test
    assert sign_test_p(1, 1) == 1.0
    assert sign_test_p(5, 0) == pytest.approx(2 / 32) == sign_test_p(0, 5)
    assert sign_test_p(1, 6) == pytest.approx(2 * (1 + 7) / 128)
    assert sign_test_p(3, 2) == 1.0  # capped: the two tails overlap


def test_paired_counts_the_episodes_that_end_differently_on_the_same_worlds():
    rows = [_row("full", s, k, not (s == "long" and k == 3)) for s in ("short", "long") for k in range(1, 6)]
    rows += [_row("no-fusion", s, k, s == "short" or k == 3) for s in ("short", "long") for k in range(1, 6)]
    rows += [_row("no-fusion", "mixed", 1, True)]  # the full method never ran it: not a pair
    rows += [{**_row("fixed-heading", "short", 1, None), "fault": "router died"},
             _row("fixed-heading", "short", 2, True)]
    (nf, fh) = paired(rows, ["full", "no-fusion", "fixed-heading"])
    assert (nf["episodes"], nf["both"], nf["reference_only"], nf["method_only"], nf["neither"]) == (10, 5, 4, 1, 0)
    assert nf["reference_only_episodes"] == ["long-1", "long-2", "long-4", "long-5"]
    assert nf["method_only_episodes"] == ["long-3"]
    assert nf["p"] == pytest.approx(sign_test_p(4, 1))
    assert fh["episodes"] == 1 and fh["p"] is None  # the faulted episode is no pair
    assert paired(rows, ["no-fusion", "fixed-heading"]) == []  # no reference method, no comparison
    short = paired(rows, ["full", "no-fusion"], listed=2)[0]
    assert short["reference_only_episodes"] == ["long-1", "long-2"] and short["reference_only"] == 4
    text = markdown(aggregate(rows, ["full", "no-fusion"], ["short", "long"]), pairs=[short])
    assert "| no-fusion | 10 | 5 | 4 | 1 | 0 | 0.375 | long-1, long-2 (+2 more) | long-3 |" in text


def test_a_single_recovery_prints_no_interval_and_leads_nothing_clearly():
    rows = [_row("full", "short", 1, True), _row("no-fusion", "short", 1, True, recovered=0),
            {**_row("no-fusion", "short", 2, True), "recovery_paths_m": [2.0]}]
    cells = aggregate(rows, ["full", "no-fusion"], ["short"])
    assert "| 2.0 [–] |" in markdown(cells)
    lead = leaders(cells)[0]["rpl_m"]
    assert lead["methods"] == ["no-fusion"] and not lead["clear"]  # one path length proves nothing


def test_event_details_find_occlusions_the_planner_never_noticed():
    result = {"sim_time_s": 90.0,
              "invisibility_events": [
                  {"start_t": 10.0, "end_t": 13.0, "duration_s": 3.0, "recovered": True},   # noticed
                  {"start_t": 30.0, "end_t": 42.0, "duration_s": 12.0, "recovered": True},  # seen through
                  {"start_t": 60.0, "end_t": None, "duration_s": 30.0, "recovered": False}],  # ends the episode
              "state_transitions": [
                  {"t": 10.4, "from": "PURSUE", "to": "MAINTAIN"}, {"t": 13.1, "from": "MAINTAIN", "to": "PURSUE"},
                  {"t": 61.0, "from": "PURSUE", "to": "MAINTAIN"}, {"t": 35.0, "from": "PURSUE", "to": "ARRIVED"}]}
    d = event_details(result)
    assert d == {"event_durations_s": [3.0, 12.0, 30.0], "event_recovered": [True, True, False],
                 "event_open": [False, False, True], "seen_through": 1}
    rows = [{"method": "full", **d}, {"method": "full", "fault": "crash", **d}]
    bins = by_duration(rows, ["full"])
    assert [b["events"] for b in bins] == [1, 0, 2]
    assert bins[2]["rsr"][0] == 0.5  # of the two > 10 s, one recovered; the faulted episode is left out
    # the 30 s one lasted only because the episode ended with the target hidden: apart, the other shows
    assert bins[2]["open"] == 1 and bins[2]["closed"] == 1 and bins[2]["rsr_closed"][0] == 1.0
    assert "ended: 100.0" in markdown(aggregate([_row("full", "short", 1, True)], ["full"], ["short"]), durations=bins)


def test_plan_is_seed_major_and_reruns_results_of_other_settings():
    settings = {"encoder": "compact", "max_sim_time_s": 180.0}
    stored = {"full/short/1": {"seed": 1, **settings},
              "full/short/2": {"seed": 2, "encoder": "compact", "max_sim_time_s": 240.0}}
    done, todo = plan_episodes(stored, ["full", "no-fusion"], ["short", "long"], range(1, 3), settings)
    assert list(done) == ["full/short/1"]
    assert todo[:3] == [("no-fusion", "short", 1), ("full", "long", 1), ("no-fusion", "long", 1)]
    assert ("full", "short", 2) in todo and len(todo) == 7


def _nav_args(*overrides: str, config: str | None = None):
    import argparse

    return argparse.Namespace(encoder="compact", max_sim_time=180.0, config=config, overrides=list(overrides))


def _stored_under(settings: dict) -> dict:
    return {"full/short/1": {"method": "full", "scenario": "short", "seed": 1, **settings}}


def test_an_episode_stored_under_another_ezreal_set_is_not_done(monkeypatch):
    """EZREAL_SET reaches every episode's services but was not part of the stored settings: a rerun
    without it counted the episodes run with it as done, one table from two configurations."""
    from ezreal.bench.nav import _settings

    monkeypatch.setenv("EZREAL_SET", "memory.keyframes.partial_seed=false")
    stored = _stored_under(_settings(_nav_args()))
    monkeypatch.delenv("EZREAL_SET")
    done, todo = plan_episodes(stored, ["full"], ["short"], range(1, 2), _settings(_nav_args()))
    assert not done and todo == [("full", "short", 1)]


def test_an_override_that_sets_the_default_is_the_same_setting():
    """The records of a run with `--set memory.keyframes.partial_seed=true` from before that became
    the default ran what a plain run runs now; matching on the arguments asked for a rerun (or a
    hand edit of the records)."""
    from ezreal.bench.nav import _settings
    from shared.config import load_config

    assert load_config()["memory"]["keyframes"]["partial_seed"] is True  # the case's premise
    stored = _stored_under(_settings(_nav_args("memory.keyframes.partial_seed=true")))
    done, _ = plan_episodes(stored, ["full"], ["short"], range(1, 2), _settings(_nav_args()))
    assert list(done) == ["full/short/1"]
    other = _stored_under(_settings(_nav_args("memory.keyframes.partial_seed=false")))
    assert not plan_episodes(other, ["full"], ["short"], range(1, 2), _settings(_nav_args()))[0]


def test_weights_retrained_in_place_are_another_setting(tmp_path):
    """Same path, other bytes: the episodes of the old weights must not stand in the new table."""
    import shutil

    from ezreal.bench.nav import _settings
    from shared.config import REPO_ROOT

    weights = tmp_path / "compact.pt"
    shutil.copy(REPO_ROOT / "services/perception/weights/compact.pt", weights)
    args = _nav_args(f"perception.compact.weights={weights}")
    stored = _stored_under(_settings(args))
    assert plan_episodes(stored, ["full"], ["short"], range(1, 2), _settings(args))[0]  # unchanged: done
    weights.write_bytes(weights.read_bytes() + b"retrained")
    assert not plan_episodes(stored, ["full"], ["short"], range(1, 2), _settings(args))[0]


def test_records_from_before_the_digest_match_on_their_arguments():
    """docs/data holds records without a digest; their tables must still rebuild with --report-only."""
    from ezreal.bench.nav import _settings

    legacy = {"encoder": "compact", "max_sim_time_s": 180.0, "config": None, "overrides": []}
    assert plan_episodes(_stored_under(legacy), ["full"], ["short"], range(1, 2), _settings(_nav_args()))[0]
    other = _stored_under({**legacy, "overrides": ["memory.keyframes.partial_seed=false"]})
    assert not plan_episodes(other, ["full"], ["short"], range(1, 2), _settings(_nav_args()))[0]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_recovery_entries_say_which_behaviours_an_ablation_could_have_changed():
    result = {"state_transitions": [
        {"t": 0.0, "from": None, "to": "PURSUE"}, {"t": 5.0, "from": "PURSUE", "to": "MAINTAIN"},
        {"t": 9.0, "from": "MAINTAIN", "to": "ACTIVE_SEARCH"}, {"t": 12.0, "from": "ACTIVE_SEARCH", "to": "MAINTAIN"},
        {"t": 20.0, "from": "MAINTAIN", "to": "FALLBACK"}, {"t": 30.0, "from": "FALLBACK", "to": "PURSUE"}]}
    assert recovery_entries(result) == {"MAINTAIN": 2, "ACTIVE_SEARCH": 1, "FALLBACK": 1}
    assert recovery_entries({}) == {"MAINTAIN": 0, "ACTIVE_SEARCH": 0, "FALLBACK": 0}
    searched = {**_row("full", "short", 1, True), "recovery_entries": recovery_entries(result)}
    quiet = {**_row("full", "short", 2, True), "recovery_entries": {"MAINTAIN": 3, "ACTIVE_SEARCH": 0, "FALLBACK": 0}}
    unrecorded = _row("full", "short", 3, True)  # a record from before the field: counted, not taken as 0
    (cell,) = aggregate([searched, quiet, unrecorded], ["full"], ["short"])
    assert cell["recovery_entries"] == {"MAINTAIN": 5, "ACTIVE_SEARCH": 1, "FALLBACK": 1}
    assert cell["searched"] == 1 and cell["recovery_recorded"] == 2
    assert "| full | short | 2 / 3 | 5 | 1 | 1 | 1 |" in markdown([cell])
    (old,) = aggregate([unrecorded], ["full"], ["short"])
    assert "recovery behaviours" not in markdown([old])  # nothing recorded: no table of zeros


def test_report_fills_old_rows_only_from_their_own_runs_folder(tmp_path):
    """Found in review: a row without event details took them from whatever result.json its folder
    held, though a later run with other settings replaces the folder (and a repeat's row read the
    first run's folder)."""
    from ezreal.bench.nav import _with_event_details

    result = {"final_distance_m": 3.0, "sim_time_s": 60.0,
              "invisibility_events": [{"start_t": 10.0, "end_t": 13.0, "duration_s": 3.0, "recovered": True}],
              "state_transitions": [{"t": 10.4, "from": "PURSUE", "to": "MAINTAIN"}]}
    folder = tmp_path / "episodes" / "full" / "short-1"
    folder.mkdir(parents=True)
    (folder / "result.json").write_text(json.dumps(result))
    row = {**_row("full", "short", 1, True), "final_distance_m": 3.0, "sim_time_s": 60.0}
    other_run = {**row, "final_distance_m": 40.0, "success": False}
    assert _with_event_details(other_run, tmp_path) == other_run
    filled = _with_event_details(row, tmp_path)
    assert filled["event_open"] == [False] and filled["recovery_entries"]["MAINTAIN"] == 1
    repeat = {**row, "repeat": 2}  # its own folder (repeat-2) holds nothing
    assert _with_event_details(repeat, tmp_path) == repeat


def test_tiny_nav_benchmark_runs_and_resumes(tmp_path):
    cmd = [sys.executable, "-m", "ezreal.cli", "bench", "nav", "--tiny", "--json", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=800)
    assert proc.returncode == 0, proc.stderr[-2000:]
    figures = json.loads(proc.stdout)
    assert figures["episodes"] == 2 and figures["faults"] == 0 and len(figures["commits"]) == 1
    assert {(c["method"], c["scenario"]) for c in figures["cells"]} == {("full", "short"), ("fixed-heading", "short")}
    for name in ("nav.md", "nav.csv", "nav.png", "episodes.jsonl"):
        assert (tmp_path / name).exists()
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)  # resumable: nothing to rerun
    assert again.returncode == 0 and "0 to run" in again.stderr
    # a longer plan over the same folder, reported without running: the two done, one pending
    wider = [sys.executable, "-m", "ezreal.cli", "bench", "nav", "--json", "--out", str(tmp_path), "--seeds", "1",
             "--scenarios", "short", "--methods", "full,fixed-heading,no-fusion", "--max-sim-time", "120",
             "--report-only"]
    report = subprocess.run(wider, capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr[-2000:]
    interim = json.loads(report.stdout)
    assert interim["episodes"] == 2 and interim["pending"] == 1
    assert "1 planned episodes are not run yet" in (tmp_path / "nav.md").read_text()


def test_bad_override_fails_before_any_episode(tmp_path):
    cmd = [sys.executable, "-m", "ezreal.cli", "bench", "nav", "--tiny", "--out", str(tmp_path),
           "--set", "planner.no_such_field=1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "planner.no_such_field" in proc.stderr
    assert not (tmp_path / "episodes.jsonl").exists()


# A bench whose episodes are stand-ins: each prints START, then waits ~20 s, polling the stop event
# as the real episode's loops do (run_episode's `stop`).
_FAKE_BENCH = """
import os, sys, time
import ezreal.eval.episode_runner as er

def fake(spec, out, progress=None, scoring=None, stop=None):
    os.write(1, f"START {spec.seed}\\n".encode())  # one write: the two jobs' lines do not interleave
    for _ in range(400):
        if stop is not None and stop.is_set():
            raise er.EpisodeInterrupted("stopped on request")
        time.sleep(0.05)
    return {"success": True}

er.run_episode = fake
from ezreal.cli import main
sys.exit(main(["bench", "nav", "--methods", "full", "--scenarios", "short", "--seeds", "6", "--jobs", "2",
               "--out", sys.argv[1]]))
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("sig", "inherited_ignore"), [("SIGINT", False), ("SIGTERM", False), ("SIGINT", True)],
                         ids=["SIGINT", "SIGTERM", "SIGINT-as-a-background-job"])
def test_an_interrupted_bench_stops_its_episodes_and_starts_no_more(tmp_path, sig, inherited_ignore):
    """Ctrl-C used to stop only the loop that records results: the pool went on running every queued
    episode (hours of work, none of it recorded); SIGTERM killed the bench and orphaned the running
    episodes' services. Now both stop within seconds, start nothing new, and exit 130.

    A bench started with `&` from a script (no job control) inherits SIGINT ignored, and Python keeps
    it ignored unless the program installs a handler: `kill -INT` then did nothing. CI runners start
    the tests that way, which is why the plain SIGINT case failed on clean clones and passed in a
    terminal; the third case starts the bench so on purpose."""
    import signal
    import subprocess
    import sys
    import time

    from shared.config import REPO_ROOT

    def start_as_launched() -> None:
        # Both ways are set explicitly, so the case does not depend on how pytest itself was started.
        signal.signal(signal.SIGINT, signal.SIG_IGN if inherited_ignore else signal.SIG_DFL)

    proc = subprocess.Popen([sys.executable, "-c", _FAKE_BENCH, str(tmp_path / "out")], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=start_as_launched)
    try:
        started = [proc.stdout.readline(), proc.stdout.readline()]  # the two jobs' first episodes
        assert all(line.startswith("START") for line in started), started
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=15)
        assert time.monotonic() - t0 < 10
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err[-2000:]
    assert "START" not in out  # no third episode began
    assert "interrupted" in err and "the same command resumes" in err
    jsonl = tmp_path / "out" / "episodes.jsonl"
    assert not jsonl.exists() or jsonl.read_text() == ""  # the stopped episodes are not recorded


# The same stand-in bench, with Ctrl-C landing while episodes are still being queued: the third
# submit raises KeyboardInterrupt, as a SIGINT does when it arrives there on a loaded machine.
_INTERRUPT_WHILE_QUEUEING = _FAKE_BENCH.replace("er.run_episode = fake\n", """er.run_episode = fake
import ezreal.bench.nav as nav
_submit, _count = nav.ThreadPoolExecutor.submit, [0]
def submit(self, *a, **k):
    _count[0] += 1
    if _count[0] == 3:
        time.sleep(0.3)  # the two submitted episodes have started
        raise KeyboardInterrupt
    return _submit(self, *a, **k)
nav.ThreadPoolExecutor.submit = submit
""")


@pytest.mark.timeout(120)
def test_ctrl_c_while_episodes_are_queued_stops_the_running_ones(tmp_path):
    """A SIGINT that landed while the bench was still submitting episodes escaped the handler: the
    pool then waited for every started episode to run to its end and the bench died with a
    traceback instead of exiting 130."""
    import subprocess
    import sys
    import time

    from shared.config import REPO_ROOT

    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", _INTERRUPT_WHILE_QUEUEING, str(tmp_path / "out")], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 12, "the started episodes ran to their end"
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert "interrupted" in proc.stderr
