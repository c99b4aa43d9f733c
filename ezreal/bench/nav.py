"""`ezreal bench nav`: navigation under dynamic visibility (the paper's Table, method §10b).

Scenarios short / long / mixed x K seeds x methods, each episode the real services over Zenoh in
lockstep (ezreal.eval.episode_runner), episodes in parallel. Resumable: one JSON line per finished
episode is appended to OUT/episodes.jsonl and a rerun skips what is there with the same effective
settings (encoder, budget, and the digest of the resolved configuration and the weights it names:
ezreal.eval.provenance.settings_digest). Writes OUT/nav.md,
OUT/nav.csv, OUT/nav.json (what --json prints) and OUT/nav.png: RSR, RPL (m), SR, mean time and
collisions, each with a 95 % CI. The numbers come first; a plotting error only warns.

--repeat N runs every planned episode N times in all (the extra runs in the episode's folder as
repeat-2, ..., with their own OUT/repeats.jsonl, out of the table) and reports per episode whether
the runs agree: same steps, poses bit for bit, same behaviour transitions (ezreal.eval.determinism).

Ctrl-C or SIGTERM stops it cleanly: no further episode starts, the running ones stop their services
within about a second and are left out (an episode's folder is emptied before its next run), what
finished is in OUT/episodes.jsonl, and it exits with 130; the same command resumes.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from ezreal import progress
from ezreal.argtypes import integer_at_least, seconds
from ezreal.common import add_config_arguments
from ezreal.eval.determinism import compare_runs, describe
from ezreal.eval.episode import SCORING_VERSION, EpisodeLog, log_from_files, rescored
from ezreal.eval.figures import save_figure
from ezreal.eval.nav_report import (
    aggregate,
    by_duration,
    event_details,
    mixed_settings_line,
    paired,
    plot,
    recovery_entries,
    split_scorable,
    write_outputs,
)
from ezreal.eval.provenance import git_commit, settings_digest

# Method -> how the stack is configured. Fixed-Heading: keep the last observed direction, no
# recovery behaviour (method §10b).
METHODS: dict[str, dict] = {
    "full": {"memory_impl": "fused", "planner_args": []},
    "fixed-heading": {"memory_impl": "fixed-heading", "planner_args": ["--no-active-search"]},
    "no-visibility": {"memory_impl": "fused", "planner_args": ["--no-visibility-detection"]},
    "no-fusion": {"memory_impl": "latest", "planner_args": []},
    "no-active-search": {"memory_impl": "fused", "planner_args": ["--no-active-search"]},
}
SCENARIOS = ("short", "long", "mixed")
# What the simulator can run (services/base_driver/sim/scenarios.SCENARIOS; kept here so the flags
# are checked before that module and its MuJoCo are imported): "open" has no occluder.
KNOWN_SCENARIOS = ("open", *SCENARIOS)


def _names(flag: str, value: str, known: tuple[str, ...] | dict) -> list[str]:
    """A comma list of known names, each once. Found in review: --methods full,full planned every
    episode twice (two runs at once in one folder) and printed duplicate rows; --scenarios shrot
    or an empty list reported an empty table with exit 0. ValueError names the flag."""
    names = [n for n in value.split(",") if n]
    if not names:
        raise ValueError(f"{flag} is empty (known: {', '.join(known)})")
    for n in names:
        if n not in known:
            what = flag.removeprefix("--").rstrip("s")
            raise ValueError(f"unknown {what} {n!r} in {flag} (known: {', '.join(known)})")
    if len(set(names)) < len(names):
        raise ValueError(f"{flag} names {sorted(n for n in set(names) if names.count(n) > 1)} more than once")
    return names


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("nav", help="navigation under dynamic visibility: RSR / RPL / SR per method",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma list (default %(default)s)")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma list of {', '.join(METHODS)}")
    # Found in review: --seeds 0 (or -3) planned no episode and wrote an empty table with exit 0,
    # --jobs 0 silently ran one job, a negative --seed-start reached the simulator's RNG, and
    # --repeat 0 was refused only after --rescore had rewritten the stored rows.
    p.add_argument("--seeds", type=integer_at_least(1), default=20, help="seeds per cell, K (default %(default)s)")
    p.add_argument("--seed-start", type=integer_at_least(0), default=1, help="first seed (default %(default)s)")
    p.add_argument("--jobs", type=integer_at_least(1), default=2, help="episodes in parallel (default %(default)s)")
    p.add_argument("--encoder", default="compact", help="perception encoder (default %(default)s)")
    p.add_argument("--max-sim-time", type=seconds, default=180.0,
                   help="episode budget in sim seconds (default %(default)s; the straight approach is 60-80 s)")
    p.add_argument("--out", type=Path, default=Path("out/bench_nav"), help="output folder (default %(default)s)")
    p.add_argument("--tiny", action="store_true",
                   help="CI smoke configuration: one seed, scenario short, methods full and fixed-heading")
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    p.add_argument("--report-only", action="store_true",
                   help="write the tables from the episodes already in OUT/episodes.jsonl, run none "
                        "(a long run's interim figures, while it goes on or after it was stopped)")
    p.add_argument("--any-settings", action="store_true",
                   help="with --report-only: report the stored rows whatever settings they ran with (the "
                        "last row of each episode), and list their settings digests beside today's; for a "
                        "table run at an earlier commit whose configuration has changed since")
    p.add_argument("--rescore", action="store_true",
                   help="re-derive the stored rows' events, RSR and RPL from their episodes' result.json "
                        "under today's scoring rules (ezreal.eval.episode.SCORING_VERSION), run no episode, "
                        "and write the tables (rows scored before the rules carry no scoring_version)")
    p.add_argument("--repeat", type=integer_at_least(1), default=1, metavar="N",
                   help="run every episode N times in all and report whether the runs agree bit for bit "
                        "(lockstep determinism; the extra runs are not part of the table; default 1)")
    add_config_arguments(p)  # e.g. the long-occlusion study: --set sim.scenario.long_range_s=[10.5,16]
    p.set_defaults(func=_run)


def _key(method: str, scenario: str, seed: int) -> str:
    return f"{method}/{scenario}/{seed}"


def _load(path: Path, with_repeat: bool = False, settings: dict | None = None) -> dict[str, dict]:
    """Stored rows by method/scenario/seed (and /repeat for OUT/repeats.jsonl): the last one of each,
    or, with `settings`, the last one run with them. Filtering after keeping the last row of any
    settings dropped a stored result whenever a row of another setting followed it in the file, so
    switching a setting back and forth re-ran episodes already stored (found in review)."""
    return _load_rows(path, with_repeat, settings)[0]


def _row_of(line: str) -> dict | None:
    """A stored line as a row with its key fields, or None (a line cut by a kill, or not a row)."""
    try:
        row = json.loads(line)
        _key(row["method"], row["scenario"], _seed(row["seed"]))
    except (ValueError, KeyError, TypeError):
        return None
    return {**row, "seed": _seed(row["seed"])}


def _seed(seed: object) -> int:
    """A stored seed as the int it was run as. Found in review: the key was the seed as stored, so
    1 and 1.0 (a row edited or written by another tool) were two episodes, both in the table."""
    if isinstance(seed, bool) or not isinstance(seed, int | float) or not math.isfinite(seed) or seed != int(seed):
        raise ValueError(f"seed {seed!r} is not an integer")
    return int(seed)


def _load_rows(path: Path, with_repeat: bool = False,
               settings: dict | None = None) -> tuple[dict[str, dict], int]:
    """`_load`'s rows and how many lines could not be read. Found in review: a line cut by a kill
    was skipped without a word, so a table could lose an episode and say nothing; the report now
    counts them (the episode itself runs again on a resume)."""
    done, unreadable = {}, 0
    if path.exists():
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            row = _row_of(line)
            if row is None:
                unreadable += 1
                continue
            key = _key(row["method"], row["scenario"], row["seed"])
            if settings is None or _same_settings(row, settings):
                done[f"{key}/{row.get('repeat', 1)}" if with_repeat else key] = row
    return done, unreadable


def _append_row(path: Path, row: dict) -> None:
    """Append one row as a line. Found in review: after a kill had cut the last line, the next
    run's first row was appended to that same line, and the joined line is unreadable, so an
    episode finished after every resume was lost (and ran again on the next one). A missing
    newline is written first."""
    with open(path, "a+b") as f:
        if f.seek(0, 2) > 0:
            f.seek(-1, 2)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps(row) + "\n").encode())


def _settings(args: argparse.Namespace) -> dict:
    """What besides method/scenario/seed decides an episode: a stored result counts as done only if
    it was run with the same settings (`_same_settings`), so a rerun with another budget, another
    configuration or retrained weights cannot mix two tables. `config` and `overrides` are kept as
    given, for the reader; `settings_digest` is what they resolved to."""
    from shared.config import load_config

    return {"encoder": args.encoder, "max_sim_time_s": args.max_sim_time, "config": args.config,
            "overrides": list(args.overrides),
            "settings_digest": settings_digest(load_config(args.config, args.overrides))}


# Matched by value in every record; a record with a digest is matched on it instead of its arguments.
_MATCHED = ("encoder", "max_sim_time_s")
_LEGACY_MATCHED = ("config", "overrides")  # records from before the digest (docs/data): as given


def _same_settings(record: dict, settings: dict) -> bool:
    fields = _MATCHED + (("settings_digest",) if "settings_digest" in record else _LEGACY_MATCHED)
    return all(record.get(f) == settings.get(f) for f in fields if f in settings)


def validate_config(config: str | None, overrides: list[str]) -> None:
    """Fail before the first episode, naming the field, rather than in every episode's services."""
    from services.base_driver.sim.config import load_sim_config
    from services.memory.config import memory_config
    from services.perception.config import load as perception_config
    from services.planner.config import load as planner_config
    from shared.config import load_config

    cfg = load_config(config, overrides)
    for check in (load_sim_config, memory_config, perception_config, planner_config):
        check(cfg)


def plan_episodes(stored: dict[str, dict], methods: list[str], scenarios: list[str], seeds: range,
                  settings: dict | None) -> tuple[dict[str, dict], list[tuple[str, str, int]]]:
    """(results that count as done, episodes still to run). Stored results run with other settings
    are not done (settings None: any stored result is; --any-settings reports them). Seed-major
    order: a run stopped part-way leaves every cell with (nearly) equal K."""
    done = {k: r for k, r in stored.items() if settings is None or _same_settings(r, settings)}
    todo = [(m, s, k) for k in seeds for s in scenarios for m in methods if _key(m, s, k) not in done]
    return done, todo


def _one(method: str, scenario: str, seed: int, args: argparse.Namespace, settings: dict, commit: str,
         repeat: int = 1, stop: threading.Event | None = None) -> dict | None:
    """One episode's row (stored with `settings`, the run's `_settings`), or None when `stop`
    interrupted it (nothing to record)."""
    from ezreal.eval.episode_runner import EpisodeInterrupted, EpisodeSpec, SystemFault, run_episode

    m = METHODS[method]
    spec = EpisodeSpec(seed=seed, scenario=scenario, encoder=args.encoder, memory_impl=m["memory_impl"],
                       planner_args=m["planner_args"], max_sim_time_s=args.max_sim_time, config=args.config,
                       overrides=list(args.overrides))
    out = _episode_dir(args.out, method, scenario, seed, repeat)
    t0 = time.monotonic()
    try:
        r = run_episode(spec, out, stop=stop)
        fault = r.get("error")  # no simulator step recorded: the system failed, not the navigation
    except EpisodeInterrupted:
        return None
    except SystemFault as exc:
        r, fault = {}, str(exc)[:500]
    return {"method": method, "scenario": scenario, "seed": seed, "fault": fault, **_scored_fields(r),
            "wall_s": round(time.monotonic() - t0, 1), **settings, "commit": commit, "repeat": repeat}


def _scored_fields(r: dict) -> dict:
    """A row's fields that come from the episode's result.json (what --rescore re-derives)."""
    events = r.get("invisibility_events", [])
    return {"success": r.get("success"), "final_distance_m": r.get("final_distance_m"),
            "sim_time_s": r.get("sim_time_s"), "path_length_m": r.get("path_length_m"),
            "collisions": r.get("collisions"), "events": len(events),
            "recovered": sum(1 for e in events if e["recovered"]),
            "recovery_paths_m": [e["recovery_path_m"] for e in events if e["recovered"]],
            "end_reason": r.get("end_reason"), **event_details(r), "recovery_entries": recovery_entries(r),
            "scoring_version": r.get("scoring_version")}


def rescore(out: Path) -> tuple[int, int, int, int]:
    """Rewrite OUT/episodes.jsonl's rows, and their episodes' result.json, under today's scoring
    rules (ezreal.eval.episode.rescored), running nothing: (rows now at today's version, rows
    whose folder has no readable trace and so reach version 2 only, rows left as they were because their
    folder holds no result.json, or another run's, lines that are no row). The file is replaced
    whole, atomically. Found in review: a line cut by a kill was deleted from the file without a
    word, and a line that parsed but was no row (no method, or not an object) crashed the rescore;
    both are kept as they were and counted."""
    path = out / "episodes.jsonl"
    if not path.exists():
        return 0, 0, 0, 0
    lines, changed, older, missing, unreadable = [], 0, 0, 0, 0
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        row = _row_of(line)
        if row is None:
            unreadable += 1
            lines.append(line)  # _load skips it, as before; the rescore keeps the evidence
            continue
        row = json.loads(line)  # as stored (a seed written 1.0 stays so)
        if not row.get("fault") and row.get("scoring_version") != SCORING_VERSION:
            folder = _episode_dir(out, row["method"], row["scenario"], _seed(row["seed"]), row.get("repeat", 1))
            try:
                stored = json.loads((folder / "result.json").read_text())
            except (OSError, ValueError):
                stored = None
            if not isinstance(stored, dict):
                stored = None
            if stored is not None:
                try:
                    log = _stored_log(folder, stored)
                except (OSError, ValueError, KeyError, TypeError):
                    log = None  # an unreadable trace: the result alone still gives version 2
                try:
                    result = rescored(stored, log)
                except (ValueError, KeyError, TypeError):
                    stored = None  # a malformed result.json: the row stays as it was
            # The folder holds the latest run of this episode: a row of another setting is not its own.
            if stored is None or (stored.get("final_distance_m"), stored.get("sim_time_s")) != \
                    (row.get("final_distance_m"), row.get("sim_time_s")):
                missing += 1
            else:
                (folder / "result.json").write_text(json.dumps(result, indent=2))
                row = {**row, **_scored_fields(result)}
                if result.get("scoring_version") == SCORING_VERSION:
                    changed += 1
                else:
                    older += 1
        lines.append(json.dumps(row))
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(x + "\n" for x in lines))
    tmp.replace(path)
    return changed, older, missing, unreadable


def _stored_log(folder: Path, result: dict) -> EpisodeLog | None:
    """The episode's full log where its folder has a trace (runs since scoring version 3), else
    None: such a result can be rescored only as far as its own events allow."""
    if not (folder / "trace.json").exists():
        return None
    return log_from_files(json.loads((folder / "steps.json").read_text()),
                          json.loads((folder / "trace.json").read_text()), result)


def _episode_dir(out: Path, method: str, scenario: str, seed: int, repeat: int = 1) -> Path:
    """An episode's folder; its repeated runs (--repeat) are folders inside it."""
    first = out / "episodes" / method / f"{scenario}-{seed}"
    return first if repeat == 1 else first / f"repeat-{repeat}"


def plan_repeats(stored: dict[str, dict], episodes: list[tuple[str, str, int]], repeat: int,
                 settings: dict) -> list[tuple[str, str, int, int]]:
    """The repeated runs (method, scenario, seed, r >= 2) not yet stored with these settings."""
    def done(key: str) -> bool:
        return key in stored and _same_settings(stored[key], settings)

    return [(m, s, k, r) for m, s, k in episodes for r in range(2, repeat + 1) if not done(f"{_key(m, s, k)}/{r}")]


def repeat_verdicts(out: Path, episodes: list[tuple[str, str, int]], repeat: int) -> list[dict]:
    """Each repeated run against the episode's first run, where both finished."""
    verdicts = []
    for m, s, k in episodes:
        for r in range(2, repeat + 1):
            a, b = _episode_dir(out, m, s, k), _episode_dir(out, m, s, k, r)
            if (a / "steps.json").exists() and (b / "steps.json").exists():
                verdicts.append({"method": m, "scenario": s, "seed": k, "repeat": r, **compare_runs(a, b)})
    return verdicts


def settings_line(digests: dict[str, int], today: str) -> str:
    """Which settings the rows of an --any-settings report ran with, beside today's configuration:
    rows of another digest are said loudly (a default changed since, or another --set)."""
    listed = ", ".join(f"{d} ({n} rows)" for d, n in sorted(digests.items()))
    if set(digests) <= {today}:
        return f"Settings digest {listed}: today's configuration."
    return (f"**Rows run with settings other than today's configuration ({today}): {listed}** "
            "(--any-settings; each row's commit and overrides are in episodes.jsonl).")


def _notes(unreadable: int, unscorable: list[dict], rows: list[dict]) -> list[str]:
    """What nav.md must say about the rows it could not use, and about rows of mixed settings."""
    notes = []
    if unreadable:
        notes.append(f"**{unreadable} line(s) of episodes.jsonl unreadable (cut by a kill, or no row): left out; "
                     "an episode with no other row counts as not run.**")
    if unscorable:
        listed = ", ".join(_key(r["method"], r["scenario"], r["seed"]) for r in unscorable[:8])
        notes.append(f"**{len(unscorable)} stored row(s) lack what the tables read, left out: {listed}"
                     + (f" (+{len(unscorable) - 8} more)" if len(unscorable) > 8 else "") + ".**")
    mixed = mixed_settings_line(rows)
    return notes + ([mixed] if mixed else [])


def repeat_markdown(verdicts: list[dict]) -> str:
    same = sum(v["identical"] for v in verdicts)
    lines = [f"## Determinism: {same} of {len(verdicts)} repeated runs identical to the first", "",
             "| method | scenario | seed | run | verdict |", "|---|---|---|---|---|"]
    lines += [f"| {v['method']} | {v['scenario']} | {v['seed']} | {v['repeat']} | {describe(v)} |" for v in verdicts]
    return "\n".join(lines) + "\n"


def _with_event_details(row: dict, out: Path) -> dict:
    """Rows from before an event detail or the recovery entries were recorded get them from the
    episode's result.json, where the folder holds this row's run (the same end), not another's."""
    if ("event_open" in row and "recovery_entries" in row) or row.get("fault"):
        return row
    path = _episode_dir(out, row["method"], row["scenario"], row["seed"], row.get("repeat", 1)) / "result.json"
    try:
        result = json.loads(path.read_text())
        if (result.get("final_distance_m"), result.get("sim_time_s")) != (row.get("final_distance_m"),
                                                                          row.get("sim_time_s")):
            return row
        filled = {} if "event_open" in row else event_details(result)
        if "recovery_entries" not in row:
            filled["recovery_entries"] = recovery_entries(result)
        return {**row, **filled}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return row


class SignalsAsInterrupt:
    """While active, SIGINT and SIGTERM in the main thread raise KeyboardInterrupt, so `kill` and
    `kill -INT` stop the bench as Ctrl-C does (services stopped, finished episodes kept) instead of
    killing it where it stands and orphaning the running episodes' services, which live in their own
    process groups. SIGINT is installed explicitly, as the services' runner and `ezreal record` do:
    a bench started as a background job of a script inherits SIGINT ignored, and Python then leaves
    it ignored, so `kill -INT` did nothing and the bench ran on for hours."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self) -> None:
        self.previous: dict = {}
        if threading.current_thread() is threading.main_thread():
            self.previous = {sig: signal.signal(sig, self._raise) for sig in self.SIGNALS}

    @staticmethod
    def _raise(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self.previous.items():  # None: a handler not set from Python
            signal.signal(sig, signal.SIG_DFL if previous is None else previous)


def _run(args: argparse.Namespace) -> int:
    if args.tiny:
        args.seeds, args.scenarios, args.methods = 1, "short", "full,fixed-heading"
        args.max_sim_time = min(args.max_sim_time, 120.0)
    try:  # every argument checked before anything is resolved, rewritten or run
        methods = _names("--methods", args.methods, METHODS)
        scenarios = _names("--scenarios", args.scenarios, KNOWN_SCENARIOS)
    except ValueError as exc:
        print(f"ezreal bench nav: {exc}", file=sys.stderr)
        return 2
    if args.any_settings and not (args.report_only or args.rescore):
        print("ezreal bench nav: --any-settings only reports (add --report-only): running episodes beside "
              "rows of other settings would mix two tables", file=sys.stderr)
        return 2
    validate_config(args.config, args.overrides)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "episodes.jsonl"
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    settings = _settings(args)  # once: it resolves the configuration and hashes the weights
    matched = None if args.any_settings else settings
    if args.rescore:
        changed, older, missing, bad = rescore(args.out)
        print(f"bench nav: {changed} stored row(s) rescored under scoring version {SCORING_VERSION}"
              + (f", {older} without a readable trace.json brought only to version 2" if older else "")
              + (f", {missing} without their own result.json left as they were" if missing else "")
              + (f", {bad} unreadable line(s) kept as they were" if bad else ""),
              file=sys.stderr)
        args.report_only = True
    stored, unreadable = _load_rows(path, settings=matched)
    done, todo = plan_episodes(stored, methods, scenarios, seeds, matched)
    planned = [(m, s, k) for k in seeds for s in scenarios for m in methods]
    repeats_path = args.out / "repeats.jsonl"
    stored_repeats = _load(repeats_path, with_repeat=True, settings=matched)
    repeat_todo = [] if matched is None else plan_repeats(stored_repeats, planned, args.repeat, settings)
    pending = len(todo) if args.report_only else 0
    if args.report_only:
        todo, repeat_todo = [], []
    commit = git_commit()
    # A repeated run right after its first: with two jobs the pair runs side by side, so the
    # comparison also covers an episode sharing the cores with another.
    runs = [(m, s, k, 1) for m, s, k in todo]
    for m, s, k, r in repeat_todo:
        after = next((i for i, run in enumerate(runs) if run[:3] == (m, s, k) and run[3] < r), None)
        runs.insert(len(runs) if after is None else after + 1 + (r - 2), (m, s, k, r))
    total = len(runs)
    lock = threading.Lock()
    print(f"bench nav: {len(done)} episodes already done, {len(todo)} to run"
          + (f" and {len(repeat_todo)} repeated run(s)" if repeat_todo else "") + f" with {args.jobs} job(s)",
          file=sys.stderr)
    stop = threading.Event()

    def record(row: dict | None) -> None:
        if row is None:  # interrupted: nothing to keep
            return
        with lock:
            _append_row(path if row["repeat"] == 1 else repeats_path, row)
            if row["repeat"] == 1:
                done[_key(row["method"], row["scenario"], row["seed"])] = row
            verdict = "FAULT" if row["fault"] else ("success" if row["success"] else "fail")
            episodes.set_postfix_str(f"{row['method']}/{row['scenario']}/{row['seed']}: {verdict}", refresh=False)
            episodes.update(1)

    with SignalsAsInterrupt(), ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool, \
            progress.bar(total, "bench nav", "episode", disable=total == 0) as episodes:
        futures: list = []
        consumed: set = set()
        try:  # submitting is inside: a Ctrl-C while episodes are queued must stop the started ones too
            for m, s, k, r in runs:
                futures.append(pool.submit(_one, m, s, k, args, settings, commit, r, stop))
            for fut in as_completed(futures):
                consumed.add(fut)
                record(fut.result())
        except KeyboardInterrupt:
            stop.set()
            for fut in futures:
                fut.cancel()  # the queued ones never start
            late = 0
            for fut in futures:  # the running ones return None within about a second; one that ended first counts
                if not fut.cancelled() and fut not in consumed:
                    row = fut.result()
                    record(row)
                    late += row is not None
            print(f"\nezreal bench nav: interrupted; {len(done)} episode(s) stored in {path} ({late} finished while "
                  "stopping), the running ones stopped and left out; the same command resumes", file=sys.stderr)
            return 130
    rows, unscorable = split_scorable([_with_event_details(r, args.out) for r in done.values()
                                       if r["method"] in methods and r["scenario"] in scenarios and r["seed"] in seeds])
    notes = _notes(unreadable, unscorable, rows)
    for note in notes:
        print(f"bench nav: {note.strip('*')}", file=sys.stderr)
    cells = aggregate(rows, methods, scenarios, pooled=True)
    commits = sorted({str(r.get("commit", "unknown")) for r in rows})
    faults = sum(1 for r in rows if r.get("fault"))
    pairs = paired(rows, methods)
    versions = dict(Counter(str(r.get("scoring_version")) for r in rows if not r.get("fault")))
    digests = dict(Counter(str(r.get("settings_digest")) for r in rows))
    figures = {"cells": cells, "episodes": len(rows), "faults": faults, "commits": commits, "pending": pending,
               "paired": pairs, "scoring_versions": versions, "settings_digests": digests,
               "settings_digest_today": settings["settings_digest"], "unreadable_lines": unreadable,
               "unscorable_rows": [_key(r["method"], r["scenario"], r["seed"]) for r in unscorable]}
    if args.repeat > 1:
        verdicts = repeat_verdicts(args.out, planned, args.repeat)
        figures["repeats"] = verdicts
        figures["repeats_identical"] = sum(v["identical"] for v in verdicts)
        (args.out / "repeat.md").write_text(repeat_markdown(verdicts))
    # The numbers first (files, then stdout), the picture last: a plotting error costs only the picture.
    write_outputs(cells, args.out, commits, pending, by_duration(rows, methods), figures, pairs, versions,
                  settings_line(digests, settings["settings_digest"]) if args.any_settings else None, notes)
    if args.json:
        print(json.dumps(figures), flush=True)
    else:
        print((args.out / "nav.md").read_text(), flush=True)
        if args.repeat > 1:
            print((args.out / "repeat.md").read_text(), flush=True)
    drawn = save_figure(lambda p: plot(cells, p), args.out / "nav.png")
    if not args.json:
        print(f"wrote {args.out / 'nav.md'}, nav.csv, nav.json" + (", nav.png" if drawn else ""))
    return 1 if faults == len(rows) and rows else 0
