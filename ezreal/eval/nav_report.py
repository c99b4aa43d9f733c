"""Tables of `ezreal bench nav`: cells with intervals, the paper beside us, who ranks first, why
episodes fail. Pure: result rows (one dict per episode, as nav.py appends them) in, text out.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from pathlib import Path

from ezreal.eval.figures import error_bars
from ezreal.eval.stats import bootstrap_mean_ci, sign_test_p, wilson

# The paper's figures (method §10b): RSR %, RPL m, SR %. Per scenario for the two methods the paper
# reports that way (Fixed-Heading, EZREAL = our "full"); the ablation only pooled over scenarios.
PAPER_PER_SCENARIO: dict[tuple[str, str], tuple[float, float, float]] = {
    ("full", "short"): (90.5, 10.1, 42.0), ("full", "long"): (73.3, 21.2, 38.5), ("full", "mixed"): (84.0, 18.8, 40.5),
    ("fixed-heading", "short"): (40.3, 4.5, 5.5), ("fixed-heading", "long"): (13.3, 15.3, 2.0),
    ("fixed-heading", "mixed"): (26.6, 21.6, 3.5),
}
PAPER_ABLATION: dict[str, tuple[float, float, float]] = {
    "full": (82.6, 22.7, 40.3), "no-visibility": (52.4, 41.2, 12.7), "no-fusion": (67.3, 31.5, 21.8),
    "no-active-search": (59.1, 18.4, 23.6),
}
ALL = "all"  # the pooled pseudo-scenario
# Ground-truth occlusion lengths the RSR is split by (s): the paper admits failures beyond 10 s.
DURATION_BINS: tuple[tuple[float, float], ...] = ((0.0, 4.0), (4.0, 10.0), (10.0, math.inf))
OUTCOMES = ("success", "arrived short", "time budget", "fault", "other")
# The planner's recovery behaviours (services/planner/fsm.py): how often an episode entered each
# says whether an ablation that removes one had anything to change.
RECOVERY_STATES = ("MAINTAIN", "ACTIVE_SEARCH", "FALLBACK")


def outcome(row: dict) -> str:
    """Why an episode ended as it did: a false ARRIVED (stopped in front of something else) is a
    different failure than running out of time, and the table should say which one dominates."""
    if row.get("fault"):
        return "fault"
    if row.get("success"):
        return "success"
    reason = row.get("end_reason") or ""
    if "ARRIVED" in reason:
        return "arrived short"
    if "TIMEOUT" in reason or "time limit" in reason or "time budget" in reason:
        return "time budget"
    return "other"


def event_details(result: dict) -> dict:
    """Per invisibility event of an episode result (ezreal.eval.episode): its ground-truth length,
    whether it was recovered, whether it was still running when the episode ended (its length is
    then the rest of the episode, not an occluder's: a robot that stopped in front of the wrong
    thing leaves the target hidden for good), and how many the planner saw through: it was in
    PURSUE as the target went (SEEN_THROUGH_SLACK_S before the ground truth hid it: perception
    notices a little early) and never went PURSUE -> MAINTAIN while it stayed hidden, i.e.
    perception kept reporting a target that was not there. An event that began while the planner
    was already in MAINTAIN or searching was noticed before it began: it used to count as seen
    through, 17 of the full method's 60 events on the review-fix rerun, none of them real (found
    in review)."""
    end_of_episode = result.get("sim_time_s") or 0.0
    transitions = result.get("state_transitions", [])
    durations, recovered, still_open, seen_through = [], [], [], 0
    for e in result.get("invisibility_events", []):
        end = e["end_t"] if e.get("end_t") is not None else end_of_episode
        durations.append(float(e.get("duration_s") or max(end - e["start_t"], 0.0)))
        recovered.append(bool(e.get("recovered")))
        still_open.append(e.get("end_t") is None)
        since = e["start_t"] - SEEN_THROUGH_SLACK_S
        pursuing = _state_at_time(transitions, since) == "PURSUE"
        noticed = any(t.get("from") == "PURSUE" and t.get("to") == "MAINTAIN" and since <= t["t"] <= end
                      for t in transitions)
        seen_through += pursuing and not noticed
    return {"event_durations_s": durations, "event_recovered": recovered, "event_open": still_open,
            "seen_through": seen_through}


SEEN_THROUGH_SLACK_S = 0.5


def recovery_entries(result: dict) -> dict[str, int]:
    """How many times the planner entered each recovery state in an episode (its state transitions).
    Two ablations that end in the same episodes are told apart by this: w/o active search cannot
    differ from the full method where the full method never searched."""
    entries = {s: 0 for s in RECOVERY_STATES}
    for t in result.get("state_transitions", []):
        if t.get("to") in entries:
            entries[t["to"]] += 1
    return entries


def unscorable(row: dict) -> str | None:
    """Why the tables cannot use a stored row (None: they can). Found in review: a line of
    episodes.jsonl that parses but lacks a field the tables read (a hand-edited or foreign row, one
    written by a tool that stopped half-way) crashed the whole report with a KeyError in one cell,
    or in by_duration's strict zip; such a row is now left out and counted (`split_scorable`). A
    faulted row needs nothing more: the metrics leave it out anyway."""
    if not isinstance(row.get("method"), str) or not isinstance(row.get("scenario"), str):
        return "no method or scenario"
    if row.get("fault"):
        return None
    if not isinstance(row.get("success"), bool):
        return "no success verdict"
    events, recovered, paths = row.get("events"), row.get("recovered"), row.get("recovery_paths_m")
    if not (_count(events) and _count(recovered) and recovered <= events):
        return "no event counts"
    if not (isinstance(paths, list) and len(paths) == recovered and all(_number(x) for x in paths)):
        return "recovery paths do not match the recovered events"
    for name in ("sim_time_s", "collisions"):
        if row.get(name) is not None and not _number(row[name]):
            return f"{name} is not a number"
    durations = row.get("event_durations_s")
    if durations is not None:  # event details (rows from before them have none: they are fine)
        lists = [durations, row.get("event_recovered", []), row.get("event_open") or [False] * len(durations)]
        if not all(isinstance(x, list) and len(x) == len(durations) for x in lists) \
                or not all(_number(d) for d in durations):
            return "event details do not line up"
    return None


def _count(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def _number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def split_scorable(rows: list[dict]) -> tuple[list[dict], list[dict]]:
    """(rows the tables use, rows left out as unscorable), in order."""
    good = [r for r in rows if unscorable(r) is None]
    return good, [r for r in rows if unscorable(r) is not None]


def settings_key(row: dict) -> str:
    """What an episode ran under, besides method, scenario and seed: the settings digest where the
    row has one (else the configuration and overrides as given), the encoder and the budget. Two
    rows with different keys ran different worlds or stacks, so they are neither one setting of a
    table nor a pair (found in review: --any-settings pooled and paired them silently)."""
    config = row.get("settings_digest") or f"config {row.get('config')} overrides {row.get('overrides') or []}"
    budget = row.get("max_sim_time_s")
    return f"{config}, encoder {row.get('encoder')}, budget {budget if budget is None else f'{budget:g}'} s"


def mixed_settings_line(rows: list[dict]) -> str | None:
    """A loud line when the rows of a table ran under more than one setting (`settings_key`), None
    otherwise. The digest census of --any-settings listed only digests, so rows from before the
    digest (all "None") that differ in budget, encoder or overrides, and two digests neither of which
    is today's, were pooled into one cell without a word."""
    keys = Counter(settings_key(r) for r in rows)
    if len(keys) < 2:
        return None
    listed = "; ".join(f"{k} ({n} rows)" for k, n in sorted(keys.items()))
    return (f"**Mixed settings: the cells pool episodes run under {len(keys)} settings ({listed}); "
            "the paired comparison pairs only episodes of the same setting.**")


def _state_at_time(transitions: list[dict], t: float) -> str | None:
    """The planner's state at time t: the last transition at or before it (None before the first)."""
    at = [tr for tr in transitions if tr["t"] <= t]
    return max(enumerate(at), key=lambda it: (it[1]["t"], it[0]))[1].get("to") if at else None  # ties: the later


def by_duration(rows: list[dict], methods: list[str]) -> list[dict]:
    """RSR per method and ground-truth occlusion length, events pooled over scenarios and seeds;
    `rsr_closed` counts only the events the target came out of before the episode ended, which
    separates "memory lost a target that reappeared" from "the episode ended behind an occluder"."""
    out = []
    for method in methods:
        events = [(d, ok, still_open) for r in rows if r["method"] == method and not r.get("fault")
                  for d, ok, still_open in zip(r.get("event_durations_s", []), r.get("event_recovered", []),
                                               r.get("event_open") or [False] * len(r.get("event_durations_s", [])),
                                               strict=True)]
        for lo, hi in DURATION_BINS:
            inside = [(ok, still_open) for d, ok, still_open in events if lo <= _binned(d) < hi]
            closed = [ok for ok, still_open in inside if not still_open]
            out.append({"method": method, "bin": (lo, hi), "events": len(inside),
                        "open": len(inside) - len(closed), "rsr": wilson(sum(ok for ok, _ in inside), len(inside)),
                        "rsr_closed": wilson(sum(closed), len(closed)), "closed": len(closed)})
    return out


def _binned(duration: float) -> float:
    """A duration as the bins read it: a difference of two sim stamps, so an occlusion of 40 steps of
    0.1 s comes out as 3.9999999999999964 s for some start times and landed in "0-4 s" instead of
    "4-10 s" (found in review: 48 of 1800 start times on a 0.1 s grid do that at 4 s, 80 at 10 s).
    Rounded to the microsecond, far below a step."""
    return round(duration, 6)


def _cell(rows: list[dict], method: str, scenario: str) -> dict:
    mine = [r for r in rows if r["method"] == method and (scenario == ALL or r["scenario"] == scenario)]
    rs = [r for r in mine if not r.get("fault")]
    ev = sum(r["events"] for r in rs)
    rec = sum(r["recovered"] for r in rs)
    counts = {o: 0 for o in OUTCOMES}
    for r in mine:
        counts[outcome(r)] += 1
    recorded = [r["recovery_entries"] for r in rs if r.get("recovery_entries") is not None]
    return {"method": method, "scenario": scenario, "episodes": len(rs), "events": ev,
            "faults": counts["fault"], "rsr": wilson(rec, ev),
            "recovery_entries": {s: sum(e.get(s, 0) for e in recorded) for s in RECOVERY_STATES},
            "searched": sum(1 for e in recorded if e.get("ACTIVE_SEARCH", 0) + e.get("FALLBACK", 0) > 0),
            "recovery_recorded": len(recorded),
            "rpl_m": bootstrap_mean_ci([p for r in rs for p in r["recovery_paths_m"]]),
            "sr": wilson(sum(1 for r in rs if r["success"]), len(rs)),
            "time_s": bootstrap_mean_ci([r["sim_time_s"] for r in rs]),
            "collisions": bootstrap_mean_ci([r["collisions"] for r in rs]),
            "outcomes": counts, "seen_through": sum(r.get("seen_through", 0) for r in rs)}


def aggregate(rows: list[dict], methods: list[str], scenarios: list[str], pooled: bool = False) -> list[dict]:
    """One cell per (method, scenario); with `pooled`, also one per method over all scenarios (the
    paper's ablation table is pooled). Faulted episodes (the system, not the navigation, failed) are
    counted but kept out of the metrics."""
    cells = [_cell(rows, m, s) for m in methods for s in scenarios]
    if pooled and len(scenarios) > 1:
        cells += [_cell(rows, m, ALL) for m in methods]
    return cells


def leaders(cells: list[dict]) -> list[dict]:
    """Per scenario: the method first on SR, on RSR, and with the shortest RPL; ties are listed
    together, and `clear` says whether the leader's interval excludes the runner-up's value."""
    out = []
    for scenario in dict.fromkeys(c["scenario"] for c in cells):
        group = [c for c in cells if c["scenario"] == scenario]
        # Found in review: an interim table ranks methods over different episodes (the full method's
        # 60 against an ablation's first 46), which the leaders line did not say; `episodes` lets it.
        row = {"scenario": scenario, "episodes": {c["method"]: c["episodes"] for c in group}}
        for metric, higher in (("sr", True), ("rsr", True), ("rpl_m", False)):
            scored = [(c[metric][0], c) for c in group if c[metric][0] is not None]
            if not scored:
                row[metric] = {"methods": [], "value": None, "clear": False}
                continue
            best = max(v for v, _ in scored) if higher else min(v for v, _ in scored)
            first = [c for v, c in scored if v == best]
            rest = [v for v, c in scored if v != best]
            runner_up = (max(rest) if higher else min(rest)) if rest else None
            lo, hi = first[0][metric][1], first[0][metric][2]
            clear = (len(first) == 1 and runner_up is not None and lo is not None
                     and not (lo <= runner_up <= hi))
            row[metric] = {"methods": [c["method"] for c in first], "value": best, "clear": clear}
        out.append(row)
    return out


def paired(rows: list[dict], methods: list[str], reference: str = "full", listed: int = 8) -> list[dict]:
    """Every other method against `reference` on the episodes both ran (same scenario and seed, so
    the same world and occluders; faulted episodes left out): how many both won, only one won, or
    neither, the exact sign test on the episodes that differ, and which those are. The ablations
    end most episodes exactly as the full method does, so their SR gap is a handful of episodes,
    and those episodes are what a reader has to look at."""
    def outcomes(method: str) -> dict[tuple[str, int], tuple[bool, str]]:
        out: dict[tuple[str, int], tuple[bool, str]] = {}
        for r in rows:
            if r["method"] == method and not r.get("fault"):
                out.setdefault((r["scenario"], r["seed"]), (bool(r["success"]), settings_key(r)))
        return out

    if reference not in methods:
        return []
    ref_runs = outcomes(reference)
    ref = {key: ok for key, (ok, _) in ref_runs.items()}
    result = []
    for method in methods:
        if method == reference:
            continue
        other_runs = outcomes(method)
        other = {key: ok for key, (ok, _) in other_runs.items()}
        # Found in review: with --any-settings, the same scenario and seed under another digest or
        # budget is another world or stack, yet it was paired; such an episode is left out and counted.
        shared = set(ref) & set(other)
        common = sorted(key for key in shared if ref_runs[key][1] == other_runs[key][1])
        ref_only = [f"{s}-{k}" for s, k in common if ref[(s, k)] and not other[(s, k)]]
        other_only = [f"{s}-{k}" for s, k in common if other[(s, k)] and not ref[(s, k)]]
        both = sum(1 for key in common if ref[key] and other[key])
        result.append({"reference": reference, "method": method, "episodes": len(common),
                       "other_settings": len(shared) - len(common), "both": both,
                       "reference_only": len(ref_only), "method_only": len(other_only),
                       "neither": len(common) - both - len(ref_only) - len(other_only),
                       "p": sign_test_p(len(ref_only), len(other_only)),
                       "reference_only_episodes": ref_only[:listed], "method_only_episodes": other_only[:listed]})
    return result


def _episode_list(names: list[str], total: int) -> str:
    if not names:
        return "–"
    more = total - len(names)
    return ", ".join(names) + (f" (+{more} more)" if more > 0 else "")


def _fmt(ci: tuple, pct: bool = False, digits: int = 1) -> str:
    v, lo, hi = ci
    if v is None:
        return "–"
    k = 100.0 if pct else 1.0
    if lo is None:
        return f"{v * k:.{digits}f} [–]"
    return f"{v * k:.{digits}f} [{lo * k:.{digits}f}, {hi * k:.{digits}f}]"


def _paper(c: dict) -> str:
    fig = (PAPER_ABLATION.get(c["method"]) if c["scenario"] == ALL
           else PAPER_PER_SCENARIO.get((c["method"], c["scenario"])))
    return " / ".join(f"{v:.1f}" for v in fig) if fig else "–"


def _bin_label(lo: float, hi: float) -> str:
    return f"> {lo:g} s" if math.isinf(hi) else f"{lo:g}-{hi:g} s"


def _version_name(version: str) -> str:
    """Rows scored before versions were recorded carry none: version 1's rules, not "version None"."""
    return "version 1 (unrecorded)" if version == "None" else f"version {version}"


def versions_line(versions: dict[str, int]) -> str:
    """The scoring versions the rows were scored under; mixed ones are said loudly: RSR then pools
    events counted by different rules (rows from before trace.json can reach version 2 only)."""
    in_order = sorted(versions.items(), key=lambda vn: (vn[0] != "None", vn[0]))  # unrecorded (v1) first
    listed = ", ".join(f"{_version_name(v)} ({n} rows)" for v, n in in_order)
    if len(versions) > 1:
        return f"**Mixed scoring: {listed}; RSR pools events counted under different rules.**"
    return f"Scored under {listed}."


def markdown(cells: list[dict], commits: list[str] | None = None, pending: int = 0,
             durations: list[dict] | None = None, pairs: list[dict] | None = None,
             versions: dict[str, int] | None = None, settings: str | None = None,
             notes: list[str] | None = None) -> str:
    """nav.md. `notes`: lines said under the table's provenance, e.g. how many stored lines could not
    be read or scored, or that the rows mix settings (ezreal.bench.nav)."""
    lines = ["| method | scenario | n | events | RSR % | RPL m | SR % | paper RSR / RPL / SR | time s | collisions |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in cells:
        lines.append(f"| {c['method']} | {c['scenario']} | {c['episodes']} | {c['events']} | "
                     f"{_fmt(c['rsr'], True)} | {_fmt(c['rpl_m'])} | {_fmt(c['sr'], True)} | {_paper(c)} | "
                     f"{_fmt(c['time_s'])} | {_fmt(c['collisions'], digits=2)} |")
    lines += ["", "95 % intervals: Wilson for shares (RSR pools events over episodes), percentile bootstrap for "
              "means ([–]: a single value). "
              "Paper: EZREAL = full; its ablation is pooled over scenarios (rows 'all')."]
    if commits:
        lines.append(f"Episodes run at commit(s): {', '.join(commits)}.")
    if versions:
        lines.append(versions_line(versions))
    if settings:
        lines.append(settings)
    lines += notes or []
    if pending:
        lines.append(f"**Interim figures: {pending} planned episodes are not run yet.**")
    lines += ["", "First per scenario (a * marks a leader whose interval excludes the runner-up):", "",
              "| scenario | SR | RSR | shortest RPL |", "|---|---|---|---|"]
    for row in leaders(cells):
        parts = []
        for metric, pct in (("sr", True), ("rsr", True), ("rpl_m", False)):
            lead = row[metric]
            if not lead["methods"]:
                parts.append("–")
                continue
            v = lead["value"] * (100 if pct else 1)
            parts.append(f"{', '.join(lead['methods'])} ({v:.1f}){' *' if lead['clear'] else ''}")
        lines.append(f"| {row['scenario']} | {' | '.join(parts)} |")
    unequal = [f"{row['scenario']} ({', '.join(f'{m} {n}' for m, n in row['episodes'].items())})"
               for row in leaders(cells) if len(set(row["episodes"].values())) > 1]
    if unequal:
        lines += ["", "**Ranked over unequal episode sets: " + "; ".join(unequal)
                  + "; the paired comparison compares the same episodes.**"]
    lines += ["", "How episodes ended (seen through: invisibility events during which the planner stayed in "
              "PURSUE, i.e. perception kept reporting a target that was hidden):", "",
              "| method | scenario | " + " | ".join(OUTCOMES) + " | seen through |",
              "|---|---|" + "---|" * (len(OUTCOMES) + 1)]
    for c in cells:
        lines.append(f"| {c['method']} | {c['scenario']} | " + " | ".join(str(c["outcomes"][o]) for o in OUTCOMES)
                     + f" | {c['seen_through']} / {c['events']} |")
    lines += _recovery_table(cells)
    if durations:
        lines += ["", "RSR by ground-truth occlusion length (events pooled over scenarios and seeds; \"ended\": "
                  "only the events the target came out of before the episode ended, i.e. without those "
                  "still running at its end: a false arrival in front of the occluder, or the budget spent "
                  "searching):", "",
                  "| method | " + " | ".join(_bin_label(*b) for b in DURATION_BINS) + " |",
                  "|---|" + "---|" * len(DURATION_BINS)]
        for method in dict.fromkeys(d["method"] for d in durations):
            parts = [f"{_fmt(d['rsr'], True)} (n={d['events']})<br>ended: {_fmt(d['rsr_closed'], True)} "
                     f"(n={d['closed']})" for d in durations if d["method"] == method]
            lines.append(f"| {method} | " + " | ".join(parts) + " |")
    if pairs:
        ref = pairs[0]["reference"]
        lines += ["", f"Paired against {ref} (the episodes both ran: same scenario and seed, faults left out; "
                  "p: exact two-sided sign test on the episodes that end differently):", "",
                  f"| method | n | both succeed | only {ref} | only the method | neither | p | only {ref} in "
                  "| only the method in |", "|---|---|---|---|---|---|---|---|---|"]
        for p in pairs:
            pval = "–" if p["p"] is None else f"{p['p']:.3g}"
            lines.append(f"| {p['method']} | {p['episodes']} | {p['both']} | {p['reference_only']} | "
                         f"{p['method_only']} | {p['neither']} | {pval} | "
                         f"{_episode_list(p['reference_only_episodes'], p['reference_only'])} | "
                         f"{_episode_list(p['method_only_episodes'], p['method_only'])} |")
        unpaired = [f"{p['method']} {p['other_settings']}" for p in pairs if p.get("other_settings")]
        if unpaired:
            lines += ["", "**Not paired: episodes the two methods ran under different settings ("
                      + ", ".join(unpaired) + ").**"]
    return "\n".join(lines) + "\n"


def _recovery_table(cells: list[dict]) -> list[str]:
    """Entries into each recovery state, per method pooled (or per cell where nothing is pooled), over
    the episodes that recorded them (rows from before 2026-12-25 did not: counted, not guessed)."""
    pooled = [c for c in cells if c["scenario"] == ALL] or cells
    if not any(c["recovery_recorded"] for c in pooled):
        return []
    lines = ["", "How often the recovery behaviours ran (entries into each state, summed over the episodes; "
             "searched: episodes with any ACTIVE_SEARCH or FALLBACK; an ablation cannot change an episode "
             "in which the behaviour it removes never ran):", "",
             "| method | scenario | episodes recorded | " + " | ".join(RECOVERY_STATES) + " | searched |",
             "|---|---|---|" + "---|" * (len(RECOVERY_STATES) + 1)]
    for c in pooled:
        n = c["recovery_recorded"]
        counts = " | ".join(str(c["recovery_entries"][s]) if n else "–" for s in RECOVERY_STATES)
        lines.append(f"| {c['method']} | {c['scenario']} | {n} / {c['episodes']} | {counts} | "
                     f"{c['searched'] if n else '–'} |")
    return lines


def write_outputs(cells: list[dict], out: Path, commits: list[str] | None = None, pending: int = 0,
                  durations: list[dict] | None = None, figures: dict | None = None,
                  pairs: list[dict] | None = None, versions: dict[str, int] | None = None,
                  settings: str | None = None, notes: list[str] | None = None) -> None:
    """OUT/nav.md, nav.csv and (with figures) nav.json: the numbers, before any picture (plot)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "nav.md").write_text(markdown(cells, commits, pending, durations, pairs, versions, settings, notes))
    with open(out / "nav.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "scenario", "episodes", "events", "rsr", "rsr_lo", "rsr_hi", "rpl_m", "rpl_lo",
                    "rpl_hi", "sr", "sr_lo", "sr_hi", "time_s", "collisions", *[o.replace(" ", "_") for o in OUTCOMES]])
        for c in cells:
            w.writerow([c["method"], c["scenario"], c["episodes"], c["events"], *c["rsr"], *c["rpl_m"], *c["sr"],
                        c["time_s"][0], c["collisions"][0], *[c["outcomes"][o] for o in OUTCOMES]])
    if figures is not None:
        (out / "nav.json").write_text(json.dumps(figures, indent=1))


def plot(cells: list[dict], path: Path) -> None:
    """RSR and SR bars per scenario, one colour per method, 95 % intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = list(dict.fromkeys(c["method"] for c in cells))
    scenarios = list(dict.fromkeys(c["scenario"] for c in cells))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    width = 0.8 / max(len(methods), 1)
    for ax, metric, label in ((axes[0], "rsr", "RSR (%)"), (axes[1], "sr", "SR (%)")):
        for i, method in enumerate(methods):
            vals, errs = [], [[], []]
            for s in scenarios:
                c = next(c for c in cells if c["method"] == method and c["scenario"] == s)
                v, lo, hi = c[metric]
                below, above = error_bars(v, lo, hi, scale=100.0)
                vals.append((v or 0) * 100)
                errs[0].append(below)
                errs[1].append(above)
            ax.bar(np.arange(len(scenarios)) + i * width, vals, width, yerr=errs, capsize=2, label=method)
        ax.set_xticks(np.arange(len(scenarios)) + width * (len(methods) - 1) / 2, scenarios)
        ax.set_ylabel(label)
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
