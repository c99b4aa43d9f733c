"""Episode bookkeeping: record what crossed the bus during a simulated episode and score it.

Scoring follows the paper's protocol (method §10b):
- SR: the episode succeeds when the robot ENDS within `success_radius_m` of the target (ground
  truth), measured to the target's footprint: a library 40 m wide is reached at its wall.
- Invisibility event: the ground-truth target is hidden (fewer than `min_visible_px` pixels) for at
  least `min_event_s`, after the robot had already observed it. It lasts until the target is
  visible again in ground truth.
- RSR: share of events after which the robot re-observes the target (perception detects it, in
  the paper's binary sense: "visible" or "partial", with a bearing within `bearing_tol_deg` of the
  truth) while the planner is back in PURSUE, within `recovery_window_s` of the target becoming
  visible again.
- RPL: path length from the disappearance to that re-observation.
These thresholds are parameters of `ScoringConfig`, reported in result.json beside the figures.

Two rules keep an event the navigation's own (SCORING_VERSION 2, found in review; `rescored` applies
them to a stored result without rerunning it):
- An event begins before the planner stopped (its first ARRIVED or TIMEOUT): the episode keeps a
  few seconds of steps past the stop for the final distance, and a target hidden then cannot be
  recovered by a robot that has stopped, so it was counted as a failed recovery of a success.
- A re-observation belongs to the event it ends only if it comes before the next event begins: one
  sighting after a second occlusion was credited to both, although the brief window between them,
  where the robot missed the target, is what the paper calls a failure.
SCORING_VERSION 3 (found tracing a missed window, short-8): a re-observation is the paper's binary
"visible" (method §4: some pyramid level passes), i.e. our "visible" or "partial". Version 2 asked
for the coarse level ("visible"), stricter than the paper: a radio mast 37 m away, detected in its
fine tiles at the true bearing (0.5 deg) while the planner had turned back to PURSUE on it, counted
as not re-observed. The bearing test still keeps a false detection from counting. The same rule
decides when the target was first seen (events count only after it): an occlusion after "partial"
sightings alone is now an event, so the change can lower RSR as well as raise it.

Every rule reads only the steps and the per-frame trace (perception's state and bearing, the
planner's state), which an episode folder keeps in trace.json: `rescored` re-derives a stored
result under today's rules from them. A folder from before the trace can only get version 2.
"""

from __future__ import annotations

import itertools
import math
import threading
from dataclasses import asdict, dataclass, field

from pydantic import BaseModel, ConfigDict, Field

from services.perception.visibility import PAPER_VISIBLE
from services.planner.fsm import TERMINAL
from shared import messages as m
from shared.geometry import angle_diff

SCORING_VERSION = 3  # the rules above; rows and results scored before them carry no version
_RESULT_ONLY_VERSION = 2  # what a result.json alone can be brought to: its events, no trace


class ScoringConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    success_radius_m: float = Field(5.0, gt=0)
    min_visible_px: int = Field(20, ge=1)
    min_event_s: float = Field(0.5, ge=0)
    bearing_tol_deg: float = Field(20.0, gt=0)
    recovery_window_s: float = Field(30.0, gt=0)


@dataclass
class Step:
    seq: int
    t: float
    x: float
    y: float
    yaw: float
    target: tuple[float, float, float]
    distance: float          # to the target's footprint centre
    visible_px: int
    collisions: int
    surface_distance: float | None = None   # to the nearest point of the target's footprint


@dataclass
class EpisodeLog:
    """Everything the scorer and the plot need, keyed by camera frame seq."""

    steps: list[Step] = field(default_factory=list)
    perception: dict[int, tuple[str, float]] = field(default_factory=dict)   # seq -> (visibility, bearing)
    heading: dict[int, tuple[str, int]] = field(default_factory=dict)         # seq -> (source, keyframes)
    keyframes: list[tuple[float, float]] = field(default_factory=list)       # newest-keyframe positions
    states: dict[int, str] = field(default_factory=dict)                      # seq -> behaviour state
    transitions: list[dict] = field(default_factory=list)
    end_reason: str = ""
    scenario: str = ""
    seed: int = 0


class EpisodeRecorder:
    """Bus callbacks that fill an EpisodeLog; thread-safe, cheap (runs in subscriber threads)."""

    def __init__(self) -> None:
        self.log = EpisodeLog()
        self._lock = threading.Lock()
        self.last_state: m.PlannerState | None = None

    def on_event(self, ev: m.EpisodeEvent) -> None:
        T = ev.robot_pose.to_se3()
        with self._lock:
            if self.log.steps and ev.seq <= self.log.steps[-1].seq:
                return
            self.log.scenario, self.log.seed = ev.scenario, ev.seed
            self.log.steps.append(Step(ev.seq, ev.stamp, float(T.t[0]), float(T.t[1]), T.yaw,
                                       tuple(ev.target_position), ev.target_distance, ev.target_visible_px,
                                       ev.collisions))

    def terminal(self) -> dict | None:
        """The first transition into ARRIVED or TIMEOUT (its seq, t, reason), if there was one."""
        with self._lock:
            return next((dict(t) for t in self.log.transitions if t["to"] in ("ARRIVED", "TIMEOUT")), None)

    def newest_t(self) -> float:
        with self._lock:
            return self.log.steps[-1].t if self.log.steps else -math.inf

    def cut_after(self, t: float) -> None:
        """Drop the steps after sim time t: the episode ends at a frame its own course decides."""
        with self._lock:
            self.log.steps = [s for s in self.log.steps if s.t <= t + 1e-6]

    def on_target(self, obs: m.TargetObservation) -> None:
        with self._lock:
            self.log.perception[obs.seq] = (obs.visibility, obs.bearing_world)

    def on_heading(self, h: m.Heading) -> None:
        with self._lock:
            self.log.heading[h.seq] = (h.source, h.keyframe_count)
            if h.newest_keyframe_pose is not None and h.keyframe_count > 0:
                xy = (round(h.newest_keyframe_pose.position[0], 3), round(h.newest_keyframe_pose.position[1], 3))
                if not self.log.keyframes or self.log.keyframes[-1] != xy:
                    self.log.keyframes.append(xy)

    def on_state(self, st: m.PlannerState) -> None:
        with self._lock:
            prev = self.last_state
            if prev is None or prev.state != st.state:
                self.log.transitions.append({"seq": st.seq, "t": st.stamp, "from": prev.state if prev else None,
                                             "to": st.state, "reason": st.reason})
            self.log.states[st.seq] = st.state
            self.last_state = st


def _path_length(steps: list[Step], i: int, j: int) -> float:
    return sum(math.hypot(steps[k + 1].x - steps[k].x, steps[k + 1].y - steps[k].y) for k in range(i, j))


def _state_at(states: dict[int, str], seq: int) -> str | None:
    best = None
    for s, st in states.items():
        if s <= seq and (best is None or s > best[0]):
            best = (s, st)
    return best[1] if best else None


def stop_time(transitions: list[dict]) -> float | None:
    """When the planner entered its first terminal state (ARRIVED, TIMEOUT), None if it never did."""
    return next((t["t"] for t in transitions if t.get("to") in TERMINAL), None)


def _hidden_runs(log: EpisodeLog, cfg: ScoringConfig) -> list[tuple[int, int, float]]:
    """(first hidden step, first visible step again or n, duration) of every event: hidden for
    at least min_event_s after perception had seen the target once, begun before the stop."""
    steps, n = log.steps, len(log.steps)
    t_stop = stop_time(log.transitions)
    runs: list[tuple[int, int, float]] = []
    seen_once = False
    i = 0
    while i < n:
        if log.perception.get(steps[i].seq, ("", 0.0))[0] in PAPER_VISIBLE:
            seen_once = True
        hidden = steps[i].visible_px < cfg.min_visible_px
        if not (hidden and seen_once and i > 0 and steps[i - 1].visible_px >= cfg.min_visible_px):
            i += 1
            continue
        start = i
        while i < n and steps[i].visible_px < cfg.min_visible_px:
            i += 1
        duration = (steps[i - 1].t if i == n else steps[i].t) - steps[start].t
        if duration >= cfg.min_event_s and (t_stop is None or steps[start].t < t_stop):
            runs.append((start, i, duration))
    return runs


def invisibility_events(log: EpisodeLog, cfg: ScoringConfig) -> list[dict]:
    steps, n = log.steps, len(log.steps)
    runs = _hidden_runs(log, cfg)
    events: list[dict] = []
    for k, (start, end, duration) in enumerate(runs):
        event = {"start_t": steps[start].t, "end_t": steps[end].t if end < n else None,
                 "duration_s": duration, "recovered": False, "recovery_t": None, "recovery_path_m": None}
        next_start = runs[k + 1][0] if k + 1 < len(runs) else n  # a sighting after it is the next event's
        for r in range(end, next_start):
            if steps[r].t - steps[end].t > cfg.recovery_window_s:
                break
            vis, bearing = log.perception.get(steps[r].seq, ("", 0.0))
            truth = math.atan2(steps[r].target[1] - steps[r].y, steps[r].target[0] - steps[r].x)
            if (vis in PAPER_VISIBLE and abs(math.degrees(angle_diff(bearing, truth))) <= cfg.bearing_tol_deg
                    and _state_at(log.states, steps[r].seq) == "PURSUE"):
                event.update(recovered=True, recovery_t=steps[r].t, recovery_path_m=_path_length(steps, start, r))
                break
        events.append(event)
    return events


def event_summary(events: list[dict], version: int = SCORING_VERSION) -> dict:
    """RSR and RPL of one episode's events (None where there is nothing to average)."""
    recovered = [e for e in events if e["recovered"]]
    return {"invisibility_events": events,
            "rsr": (len(recovered) / len(events)) if events else None,
            "rpl_m": (sum(e["recovery_path_m"] for e in recovered) / len(recovered)) if recovered else None,
            "scoring_version": version}


def rescored(result: dict, log: EpisodeLog | None = None) -> dict:
    """A stored result.json under today's event rules (module docstring), without rerunning it.

    With the episode's log (steps.json + trace.json, `log_from_files`) the events are computed
    again, exactly as at the end of a run. Without it, only what the result itself holds can be
    used: its events and state transitions give version 2 (dropping the events that began after
    the stop and undoing a recovery that came at or after the next event's start, which is what
    invisibility_events' bounded first-match search does), never today's version."""
    if "invisibility_events" not in result or result.get("scoring_version") == SCORING_VERSION:
        return result
    if log is not None:
        cfg = ScoringConfig(**result.get("scoring", {}))
        return {**result, **event_summary(invisibility_events(log, cfg))}
    if (result.get("scoring_version") or 0) >= _RESULT_ONLY_VERSION:
        return result
    t_stop = stop_time(result.get("state_transitions", []))
    events = [dict(e) for e in result["invisibility_events"] if t_stop is None or e["start_t"] < t_stop]
    for e, nxt in itertools.pairwise(events):
        if e["recovered"] and e["recovery_t"] >= nxt["start_t"]:
            e.update(recovered=False, recovery_t=None, recovery_path_m=None)
    return {**result, **event_summary(events, _RESULT_ONLY_VERSION)}


def score(log: EpisodeLog, cfg: ScoringConfig) -> dict:
    """result.json content for one episode."""
    steps = log.steps
    if not steps:
        return {"success": False, "error": "no simulator steps recorded", "scoring": cfg.model_dump()}
    final = steps[-1]

    def reach(s: Step) -> float:
        return s.surface_distance if s.surface_distance is not None else s.distance

    return {
        "success": reach(final) <= cfg.success_radius_m,
        "final_distance_m": reach(final),
        "final_centre_distance_m": final.distance,
        "start_distance_m": reach(steps[0]),
        "path_length_m": _path_length(steps, 0, len(steps) - 1),
        "sim_time_s": final.t - steps[0].t,
        "steps": len(steps),
        "collisions": final.collisions,
        "end_reason": log.end_reason,
        "final_state": _state_at(log.states, final.seq),
        "scenario": log.scenario,
        "seed": log.seed,
        **event_summary(invisibility_events(log, cfg)),
        "state_transitions": log.transitions,
        "keyframe_positions": [list(k) for k in log.keyframes],
        "scoring": cfg.model_dump(),
    }


def steps_as_dicts(log: EpisodeLog) -> list[dict]:
    return [asdict(s) for s in log.steps]


def steps_from_dicts(steps: list[dict]) -> list[Step]:
    """steps.json back into Steps (its inverse): JSON keeps the target position as a list."""
    return [Step(**{**s, "target": tuple(s["target"])}) for s in steps]


def trace_as_dict(log: EpisodeLog) -> dict:
    """trace.json: per camera frame, what perception said and what the planner did. With the
    steps and the result's transitions it is the whole EpisodeLog, so any later scoring rule can
    be applied to a stored episode (`rescored`), and a missed window can be read frame by frame."""
    return {"perception": [[seq, vis, bearing] for seq, (vis, bearing) in sorted(log.perception.items())],
            "states": [[seq, st] for seq, st in sorted(log.states.items())],
            "heading": [[seq, src, n] for seq, (src, n) in sorted(log.heading.items())]}


def log_from_files(steps: list[dict], trace: dict, result: dict) -> EpisodeLog:
    """The EpisodeLog an episode folder holds (steps.json, trace.json, result.json)."""
    return EpisodeLog(
        steps=steps_from_dicts(steps),
        perception={int(seq): (vis, float(b)) for seq, vis, b in trace["perception"]},
        heading={int(seq): (src, int(n)) for seq, src, n in trace.get("heading", [])},
        keyframes=[tuple(k) for k in result.get("keyframe_positions", [])],
        states={int(seq): st for seq, st in trace["states"]},
        transitions=list(result.get("state_transitions", [])),
        end_reason=result.get("end_reason", ""), scenario=result.get("scenario", ""), seed=result.get("seed", 0))
