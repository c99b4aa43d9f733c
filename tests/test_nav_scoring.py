"""The navigation benchmark's event rules (ezreal.eval.episode), found in review: an occlusion that
begins after the planner stopped is no failed recovery, one sighting is credited to one event only,
"seen through" means the planner was pursuing as the target went, a resume keeps the rows of its
own settings, and a run that recorded nothing is a fault, not a failure (version 2); a "partial"
detection at the true bearing is a re-observation, as in the paper's binary rule, and a stored
episode's trace lets any of these rules be applied again (version 3)."""

from __future__ import annotations

import json

from ezreal.eval.episode import (
    SCORING_VERSION,
    EpisodeLog,
    ScoringConfig,
    Step,
    log_from_files,
    rescored,
    score,
    steps_as_dicts,
    trace_as_dict,
)
from ezreal.eval.nav_report import event_details

DT = 0.1


def _log(hidden: list[tuple[float, float]], seen: list[tuple[float, float]], states: list[tuple[float, str]],
         until: float, seen_as: str = "visible") -> EpisodeLog:
    """A robot at the origin looking at a target 50 m east: ground truth hides it in `hidden`
    windows, perception reports it `seen_as` (bearing right) in `seen` windows, the planner's
    state changes at `states`."""
    log = EpisodeLog(scenario="short", seed=1)
    state = None
    for k in range(round(until / DT) + 1):
        t = round(k * DT, 6)
        px = 0 if any(a <= t < b for a, b in hidden) else 100
        log.steps.append(Step(seq=k, t=t, x=0.1 * k, y=0.0, yaw=0.0, target=(50.0, 0.0, 0.0), distance=50.0,
                              visible_px=px, collisions=0))
        log.perception[k] = (seen_as if any(a <= t < b for a, b in seen) else "occluded", 0.0)
        for ts, st in states:
            if abs(ts - t) < DT / 2 and st != state:
                log.transitions.append({"seq": k, "t": t, "from": state, "to": st, "reason": ""})
                state = st
        log.states[k] = state
    return log


def _events(result: dict) -> list[tuple[float, bool]]:
    return [(round(e["start_t"], 3), e["recovered"]) for e in result["invisibility_events"]]


def test_an_occlusion_after_the_planner_stopped_is_not_an_event():
    """ARRIVED at 5 s; the episode keeps 2 s of settle, in which the target hides from 5.5 s:
    before, a successful episode counted that as an unrecovered event (RSR 0)."""
    log = _log(hidden=[(5.5, 8.0)], seen=[(0.0, 5.5)], states=[(0.0, "PURSUE"), (5.0, "ARRIVED")], until=7.0)
    r = score(log, ScoringConfig())
    assert r["invisibility_events"] == [] and r["rsr"] is None and r["scoring_version"] == SCORING_VERSION


def test_one_sighting_is_credited_to_one_event_only():
    """Hidden 2-3 s, visible 3-4 s but missed (perception lost, planner searching), hidden 4-5 s,
    re-observed at 5 s: before, both events counted as recovered at 5 s."""
    states = [(0.0, "PURSUE"), (2.1, "MAINTAIN"), (5.0, "PURSUE")]
    log = _log(hidden=[(2.0, 3.0), (4.0, 5.0)], seen=[(0.0, 2.0), (5.0, 9.0)], states=states, until=9.0)
    r = score(log, ScoringConfig())
    assert _events(r) == [(2.0, False), (4.0, True)]
    assert r["rsr"] == 0.5 and r["invisibility_events"][1]["recovery_t"] == 5.0


def test_a_stored_result_rescored_matches_scoring_it_afresh():
    """The rules applied to what the old scorer stored (both events recovered at the one sighting,
    and an event in the settle after ARRIVED) give what score() gives now."""
    states = [(0.0, "PURSUE"), (2.1, "MAINTAIN"), (5.0, "PURSUE"), (9.0, "ARRIVED")]
    log = _log(hidden=[(2.0, 3.0), (4.0, 5.0), (9.5, 12.0)], seen=[(0.0, 2.0), (5.0, 9.5)], states=states,
               until=11.0)
    fresh = score(log, ScoringConfig())
    old = {**fresh, "scoring_version": None, "invisibility_events": [
        {"start_t": 2.0, "end_t": 3.0, "duration_s": 1.0, "recovered": True, "recovery_t": 5.0, "recovery_path_m": 0.3},
        *fresh["invisibility_events"][1:],
        {"start_t": 9.5, "end_t": None, "duration_s": 1.5, "recovered": False, "recovery_t": None,
         "recovery_path_m": None}]}
    again = rescored(old)  # the result alone: its own events, so version 2 at most
    assert again["invisibility_events"] == fresh["invisibility_events"]
    assert (again["rsr"], again["rpl_m"], again["scoring_version"]) == (fresh["rsr"], fresh["rpl_m"], 2)
    assert rescored(again) is again  # nothing more a result alone can give
    with_trace = rescored(again, log)
    assert with_trace["invisibility_events"] == fresh["invisibility_events"]
    assert with_trace["scoring_version"] == SCORING_VERSION
    assert rescored(with_trace, log) is with_trace  # already under today's rules: left alone


def test_a_partial_detection_at_the_true_bearing_is_a_re_observation():
    """Traced in short-8: a radio mast 37 m away came back into view, perception found it only in
    its fine tiles ("partial", bearing 0.5 deg off) and the planner turned back to PURSUE on it.
    The paper's binary rule calls that visible; version 2 asked for the coarse level and counted
    the event as not recovered."""
    states = [(0.0, "PURSUE"), (2.4, "MAINTAIN"), (4.2, "PURSUE")]
    log = _log(hidden=[(2.0, 4.0)], seen=[(0.0, 2.0), (4.2, 6.0)], states=states, until=6.0, seen_as="partial")
    r = score(log, ScoringConfig())
    assert _events(r) == [(2.0, True)] and r["invisibility_events"][0]["recovery_t"] == 4.2


def test_a_v2_result_with_its_trace_is_rescored_by_todays_rules():
    """What `rescored(result, log)` adds over the result alone: a v2 result whose event was missed
    only because the sighting was "partial" is recovered under v3, through bench nav --rescore too."""
    states = [(0.0, "PURSUE"), (2.4, "MAINTAIN"), (4.2, "PURSUE")]
    log = _log(hidden=[(2.0, 4.0)], seen=[(0.0, 2.0)], states=states, until=6.0)
    for k, st in enumerate(log.steps):
        if st.t >= 4.2 - 1e-9:
            log.perception[k] = ("partial", 0.0)
    fresh = score(log, ScoringConfig())
    v2 = {**fresh, "scoring_version": 2, "rsr": 0.0,
          "invisibility_events": [{**fresh["invisibility_events"][0], "recovered": False, "recovery_t": None,
                                   "recovery_path_m": None}]}
    assert rescored(v2) is v2  # the result alone cannot see the partial sighting
    again = rescored(v2, log)
    assert (_events(again), again["rsr"], again["scoring_version"]) == ([(2.0, True)], 1.0, SCORING_VERSION)


def test_partial_sightings_count_as_having_seen_the_target():
    """Events count only after the robot first saw the target; under v3 a "partial" first sighting
    counts too, so an occlusion after it is an event (v2 counted none)."""
    log = _log(hidden=[(2.0, 4.0)], seen=[(0.0, 2.0)], states=[(0.0, "PURSUE"), (2.4, "MAINTAIN")], until=6.0,
               seen_as="partial")
    assert _events(score(log, ScoringConfig())) == [(2.0, False)]


def test_a_table_over_mixed_scoring_versions_says_so():
    from ezreal.eval.nav_report import versions_line

    assert versions_line({"3": 60}) == "Scored under version 3 (60 rows)."
    older = versions_line({"3": 1, "None": 4})
    assert older.startswith("**Mixed scoring: version 1 (unrecorded) (4 rows), version 3 (1 rows)")
    assert versions_line({"2": 120, "3": 60}).startswith("**Mixed scoring: version 2 (120 rows), version 3 (60 rows)")


def test_a_partial_detection_at_a_wrong_bearing_is_not_a_re_observation():
    states = [(0.0, "PURSUE"), (2.4, "MAINTAIN"), (4.2, "PURSUE")]
    log = _log(hidden=[(2.0, 4.0)], seen=[(0.0, 2.0)], states=states, until=6.0)
    for k, st in enumerate(log.steps):
        if st.t >= 4.2:
            log.perception[k] = ("partial", 0.6)  # 34 deg off: something else
    assert _events(score(log, ScoringConfig())) == [(2.0, False)]


def test_an_episode_folder_holds_the_whole_log():
    """steps.json + trace.json + result.json give back the log the episode was scored from."""
    states = [(0.0, "PURSUE"), (2.1, "MAINTAIN"), (5.0, "PURSUE"), (9.0, "ARRIVED")]
    log = _log(hidden=[(2.0, 3.0), (4.0, 5.0)], seen=[(0.0, 2.0), (5.0, 9.5)], states=states, until=10.0,
               seen_as="partial")
    log.heading = {k: ("fused", 3) for k in log.perception}
    result = score(log, ScoringConfig())
    again = log_from_files(json.loads(json.dumps(steps_as_dicts(log))), json.loads(json.dumps(trace_as_dict(log))),
                           json.loads(json.dumps(result)))
    assert (again.steps, again.perception, again.states, again.heading) == (log.steps, log.perception, log.states,
                                                                            log.heading)
    assert score(again, ScoringConfig()) == result


def test_seen_through_needs_the_planner_pursuing_as_the_target_went():
    result = {"sim_time_s": 60.0,
              "invisibility_events": [
                  {"start_t": 10.0, "end_t": 14.0, "duration_s": 4.0, "recovered": True},   # began in MAINTAIN
                  {"start_t": 30.0, "end_t": 35.0, "duration_s": 5.0, "recovered": True},   # pursued throughout
                  {"start_t": 40.0, "end_t": 44.0, "duration_s": 4.0, "recovered": True}],  # noticed at 40.2
              "state_transitions": [
                  {"t": 0.0, "from": None, "to": "PURSUE"}, {"t": 8.0, "from": "PURSUE", "to": "MAINTAIN"},
                  {"t": 15.0, "from": "MAINTAIN", "to": "PURSUE"}, {"t": 40.2, "from": "PURSUE", "to": "MAINTAIN"},
                  {"t": 44.5, "from": "MAINTAIN", "to": "PURSUE"}]}
    assert event_details(result)["seen_through"] == 1  # before: 2 (the one begun in MAINTAIN too)


def test_a_resume_keeps_the_rows_of_its_own_settings(tmp_path):
    from ezreal.bench.nav import _load, plan_episodes

    a = {"method": "full", "scenario": "short", "seed": 1, "encoder": "compact", "max_sim_time_s": 180.0,
         "repeat": 1}
    b = {**a, "max_sim_time_s": 240.0}
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps(a) + "\n" + json.dumps(b) + "\n")
    settings = {"encoder": "compact", "max_sim_time_s": 180.0}
    done, todo = plan_episodes(_load(path, settings=settings), ["full"], ["short"], range(1, 2), settings)
    assert list(done) == ["full/short/1"] and todo == []  # before: b hid a, and a ran again


def test_an_episode_that_recorded_no_step_is_a_fault(monkeypatch, tmp_path):
    """A wall-clock timeout or a simulator that never stepped is the system's failure: it must stay
    out of SR, as faults do, and run again on a resume."""
    import argparse

    import ezreal.eval.episode_runner as runner
    from ezreal.bench.nav import _one

    monkeypatch.setattr(runner, "run_episode", lambda spec, out, stop=None: {
        "success": False, "error": "no simulator steps recorded"})
    args = argparse.Namespace(encoder="compact", max_sim_time=180.0, config=None, overrides=[], out=tmp_path)
    row = _one("full", "short", 1, args, {}, "abc")
    assert row["fault"] == "no simulator steps recorded" and row["events"] == 0


def test_rescore_rewrites_the_stored_rows_and_results(tmp_path, capsys):
    from ezreal.cli import main

    states = [(0.0, "PURSUE"), (2.1, "MAINTAIN"), (5.0, "PURSUE"), (9.0, "ARRIVED")]
    log = _log(hidden=[(2.0, 3.0), (9.5, 12.0)], seen=[(0.0, 2.0), (5.0, 9.5)], states=states, until=11.0)
    fresh = score(log, ScoringConfig())
    old = {**fresh, "scoring_version": None,
           "invisibility_events": [*fresh["invisibility_events"],
                                   {"start_t": 9.5, "end_t": None, "duration_s": 1.5, "recovered": False,
                                    "recovery_t": None, "recovery_path_m": None}]}
    from ezreal.bench.nav import _scored_fields, _settings

    settings = _settings(argparse_ns())
    rows = []
    # seed 1's folder has its trace, seed 2's is from before trace.json, seed 3's trace is cut
    for seed in (1, 2, 3):
        folder = tmp_path / "episodes" / "full" / f"short-{seed}"
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps(old))
        if seed in (1, 3):
            (folder / "steps.json").write_text(json.dumps(steps_as_dicts(log)))
            (folder / "trace.json").write_text(json.dumps(trace_as_dict(log))[: None if seed == 1 else 40])
        rows.append({"method": "full", "scenario": "short", "seed": seed, "fault": None, **_scored_fields(old),
                     **settings, "commit": "abc", "repeat": 1})
    assert rows[0]["events"] == 2
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    rc = main(["bench", "nav", "--rescore", "--json", "--seeds", "3", "--scenarios", "short", "--methods", "full",
               "--out", str(tmp_path)])
    assert rc == 0
    stored = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [(r["events"], r["recovered"], r["scoring_version"]) for r in stored] == [(1, 1, SCORING_VERSION),
                                                                                     (1, 1, 2), (1, 1, 2)]
    for seed, version in ((1, SCORING_VERSION), (2, 2), (3, 2)):
        folder = tmp_path / "episodes" / "full" / f"short-{seed}"
        assert json.loads((folder / "result.json").read_text())["scoring_version"] == version
    out = capsys.readouterr()
    assert "1 stored row(s) rescored under scoring version 3, 2 without a readable trace.json" in out.err
    assert json.loads(out.out.splitlines()[-1])["scoring_versions"] == {"2": 2, "3": 1}
    assert "**Mixed scoring" in (tmp_path / "nav.md").read_text()


def argparse_ns():
    import argparse

    return argparse.Namespace(encoder="compact", max_sim_time=180.0, config=None, overrides=[])


def test_rescore_leaves_a_malformed_stored_result_as_it_was(tmp_path, capsys):
    """Found in review of the v3 change: rescored() had moved out of the try that guarded it, so a
    result.json whose events lack a field crashed `bench nav --rescore` for every other row."""
    from ezreal.bench.nav import _scored_fields, _settings
    from ezreal.cli import main

    folder = tmp_path / "episodes" / "full" / "short-1"
    folder.mkdir(parents=True)
    stored = {"success": True, "final_distance_m": 3.0, "sim_time_s": 60.0, "invisibility_events": []}
    bad = {**stored, "invisibility_events": [{"start_t": 1.0}]}
    (folder / "result.json").write_text(json.dumps(bad))
    row = {"method": "full", "scenario": "short", "seed": 1, "fault": None, **_scored_fields(stored),
           **_settings(argparse_ns()), "commit": "abc", "repeat": 1}
    (tmp_path / "episodes.jsonl").write_text(json.dumps(row) + "\n")
    rc = main(["bench", "nav", "--rescore", "--json", "--seeds", "1", "--scenarios", "short", "--methods", "full",
               "--out", str(tmp_path)])
    assert rc == 0
    assert "1 without their own result.json left as they were" in capsys.readouterr().err
    assert json.loads((tmp_path / "episodes.jsonl").read_text()) == row
