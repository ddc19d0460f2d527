"""``lodestone evaluate --suite guidance``: guidance measured on the estimator's fused poses.

A blind walker is guided from the estimate, not from the truth. For the demo building's routes
R1–R3 this runs the full fusion exactly as ``--suite sim`` does (the same survey maps, trials,
seeds, profiles and device calibrations, from :mod:`app.sim_suite`), feeds the fused poses at
``GUIDANCE_HZ`` to a :class:`app.guidance.GuidanceSession` following the planned route (with the
filter's 1-sigma and its ``uncertain`` flag), and measures every message against the **true**
foot position at the moment the message is given:

* each turn: the true distance to the turn point at its last announcement (bar 2–8 m), at the
  turn instruction (bar ≤ 1 m), whether the direction said is the way the true path turns; or,
  instead, whether the walker was told "position uncertain" near it (allowed only where the
  estimate was flagged uncertain: never a confident wrong instruction);
* arrival: the true distance to the destination when it is said (bar ≤ 1 m);
* wrong instructions: an off-route / wrong-way / reroute message while the true walker is on the
  route and walking it forwards, or a turn said the wrong way;
* two scenarios where the walker leaves the planned route R1 (routes added to the simulated
  building as the guidance walk tests do; the map is still R1's, which is what the device has):
  a **wrong turn** (straight on east at the central corridor instead of right; bar: told off
  route within 6 m of the junction, and rerouted) and a **turn back** (round at the central
  corridor, back to the entrance; bar: told within 5 m walked back).

The same measurement on the true positions (``source="truth"``) is the reference: what guidance
does when the position is right.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.docs_sections import write_section
from app.guidance import Alert, GuidanceMessage, GuidancePose, GuidanceSession, GuidanceSettings
from app.guidance.heading import travel_headings
from app.guidance.messages import turn_direction
from app.sim_suite import (
    ROUTES,
    SENSORS,
    TRIAL_PROFILES,
    device_calibration,
    initial_pose,
    route_map,
    trial_seed,
)
from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from estimator.sim.building import Building, Route, building_geojson, demo_building
from estimator.sim.walk import SimulatedWalk, simulate_walk
from maps.routing import BuildingGraph
from maps.routing import Route as GuideRoute

GUIDANCE_HZ = 10.0
"""Poses given to guidance per second (the live pose stream's rate)."""
ANNOUNCE_MIN_M, ANNOUNCE_MAX_M = 2.0, 8.0
TURN_MAX_M = 1.0
ARRIVAL_MAX_M = 1.0
WRONG_TURN_MAX_M = 6.0
TURN_BACK_MAX_M = 5.0
SCENARIO_PROFILES = ("cane", "typical", "brisk")
SCENARIOS: dict[str, tuple[str, tuple[str, ...]]] = {
    # name: (the planned route, the nodes the walker really walks)
    "wrong_turn": ("R1", ("n-north-entrance", "j-nw", "j-nc", "d-n135", "j-ne")),
    "turn_back": ("R1", ("n-north-entrance", "j-nw", "j-nc", "j-nw", "n-north-entrance")),
}
LEAVE_NODE = "j-nc"
"""Where both scenarios leave the planned route."""
WARN_AT_M, TURN_NOW_AT_M = 5.0, 0.5
"""Where the diagnosis of a turn looks at the estimate: the true walker this far before it (a
turn warning, the turn itself), m."""


@dataclass(frozen=True)
class TurnResult:
    """One turn of the planned route as the walker was guided through it. Distances are from
    the TRUE position when the message was given, m (NaN: not given)."""

    index: int
    direction: str
    announce_m: float
    turn_m: float
    turn_messages: int
    direction_ok: bool
    told_uncertain: bool
    """The walker was told "position uncertain" within ANNOUNCE_MAX_M before the turn."""
    flagged_uncertain: bool
    """The estimate was flagged uncertain at some pose within ANNOUNCE_MAX_M before the turn."""

    @property
    def guided(self) -> bool:
        return (ANNOUNCE_MIN_M <= self.announce_m <= ANNOUNCE_MAX_M
                and self.turn_m <= TURN_MAX_M and self.turn_messages == 1
                and self.direction_ok)  # fmt: skip

    approach_m: float = math.nan
    """True distance to the turn at its last ``approach`` warning, m (NaN: none said)."""
    diagnosis: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Why the turn was not guided, as data (:func:`diagnose_turn`): ``missed`` (the reason,
    "" when guided) and the estimate's state when the TRUE walker was ``WARN_AT_M`` and
    ``TURN_NOW_AT_M`` before the turn (``warn_*``, ``now_*``): its 1-sigma ``std_m``, the
    estimator's ``flagged`` uncertain, guidance ``stopped`` (in an uncertain episode), and
    ``along_m``, how far the estimate is ahead of the truth along the route (m, < 0: lags)."""

    @property
    def missed(self) -> str:
        return str(self.diagnosis.get("missed", ""))

    @property
    def ok(self) -> bool:
        """Nothing said about this turn is wrong: a warning said 2–8 m before it, the turn
        instruction (once at most) within 1 m of it, every direction the true path's. (A turn
        not guided — silence, or "position uncertain" — is not wrong; it misses the bars.)"""
        warning_ok = not math.isfinite(self.approach_m) or (
            ANNOUNCE_MIN_M <= self.approach_m <= ANNOUNCE_MAX_M
        )
        given_ok = self.turn_messages == 0 or (
            self.turn_messages == 1 and self.turn_m <= TURN_MAX_M
        )
        return warning_ok and given_ok and self.direction_ok

    @property
    def wrong_way(self) -> bool:
        """A direction said about this turn was against the true path's (issue 8's "an
        instruction pointing the wrong way")."""
        return not self.direction_ok

    @property
    def mistimed(self) -> bool:
        """Not ok only in when: a warning or the turn instruction said outside its distance bar
        (or the instruction said twice), every direction the right way."""
        return not self.ok and self.direction_ok


TURN_OUTCOMES = ("guided", "told uncertain instead", "silent", "late or early", "wrong way")
"""What :func:`turn_outcome` calls a turn: each turn is exactly one of these."""


def turn_outcome(t: TurnResult) -> str:
    """The one word the suite's summary counts a turn under (:data:`TURN_OUTCOMES`): ``wrong
    way`` (a direction said against the true path) before all else; then ``guided`` (within the
    bars as written); then ``late or early`` (said the right way, outside a distance bar);
    ``told uncertain instead`` or ``silent`` for a turn about which nothing wrong was said."""
    if t.wrong_way:
        return "wrong way"
    if t.guided:
        return "guided"
    if t.mistimed:
        return "late or early"
    return "told uncertain instead" if t.told_uncertain else "silent"


@dataclass(frozen=True)
class GuidanceRun:
    """One walk guided from one position source (``fused`` or ``truth``)."""

    name: str
    scenario: str
    route: str
    profile: str
    seed: int
    source: str
    mean_error_m: float
    """Mean horizontal distance of the guided positions from the truth, m (0 for truth)."""
    uncertain_share: float
    """Share of the guided poses flagged uncertain."""
    turns: tuple[TurnResult, ...]
    arrival_m: float
    arrivals: int
    wrong: tuple[str, ...]
    """Instructions pointing the wrong way (described)."""
    uncertain_messages: int
    overlaps: int
    """Messages that started before the previous one had finished."""
    told_m: float = math.nan
    """Scenarios: true distance from leaving the route (wrong turn) or walked back (turn back)
    when first told, m."""
    rerouted: bool = False
    messages: tuple[dict[str, Any], ...] = ()
    """The transcript: each message's JSON with the true position and the guided one."""
    arrival_uncertain: bool = False
    """Arrival not said, the walker told "position uncertain" at the end instead, where the
    estimate was flagged uncertain."""

    @property
    def arrival_ok(self) -> bool:
        """Not said, or said once within 1 m of the destination."""
        return self.arrivals == 0 or (self.arrivals == 1 and self.arrival_m <= ARRIVAL_MAX_M)

    @property
    def bars_met(self) -> bool:
        """The issue's bars as written: every turn guided within them and the arrival said
        within 1 m (a route); told in time and rerouted (a scenario); nothing wrong."""
        if self.wrong or self.overlaps:
            return False
        if self.scenario == "route":
            return (all(t.guided for t in self.turns) and self.arrivals == 1
                    and self.arrival_m <= ARRIVAL_MAX_M)  # fmt: skip
        return self.passed

    @property
    def passed(self) -> bool:
        """Safe: nothing said is wrong (every message said meets its bar, no warning to a walker
        on the route, no direction against the true path, no overlapping speech); a scenario's
        walker also told in time and rerouted."""
        if self.wrong or self.overlaps:
            return False
        if self.scenario == "route":
            return all(t.ok for t in self.turns) and self.arrival_ok
        limit = WRONG_TURN_MAX_M if self.scenario == "wrong_turn" else TURN_BACK_MAX_M
        return self.told_m <= limit and self.rerouted

    def as_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else round(float(v), 3)

        return {
            "name": self.name, "scenario": self.scenario, "route": self.route,
            "profile": self.profile, "seed": self.seed, "source": self.source,
            "mean_error_m": num(self.mean_error_m),
            "uncertain_share": round(self.uncertain_share, 4),
            "turns": [{"index": t.index, "direction": t.direction, "announce_m": num(t.announce_m),
                       "turn_m": num(t.turn_m), "turn_messages": t.turn_messages,
                       "direction_ok": t.direction_ok, "told_uncertain": t.told_uncertain,
                       "flagged_uncertain": t.flagged_uncertain, "guided": t.guided, "ok": t.ok,
                       "outcome": turn_outcome(t),
                       "approach_m": num(t.approach_m), "diagnosis": t.diagnosis}
                      for t in self.turns],
            "arrival_m": num(self.arrival_m), "arrivals": self.arrivals, "wrong": list(self.wrong),
            "uncertain_messages": self.uncertain_messages, "overlaps": self.overlaps,
            "told_m": num(self.told_m), "rerouted": self.rerouted,
            "arrival_uncertain": self.arrival_uncertain, "bars_met": self.bars_met,
            "passed": self.passed,
        }  # fmt: skip


@dataclass(frozen=True)
class GuidedPoses:
    """What guidance is fed and the truth beside it, at GUIDANCE_HZ: times (N,) s, guided
    positions (N, 2) m, their 1-sigma (N,) m and ``uncertain`` flags (N,), true foot
    positions (N, 2) m; the walking direction (N,) rad (NaN standing; None: not given), from
    the foot IMU's own track for fused poses (:mod:`app.guidance.heading`, as live ingest
    sends it), from the true track for the reference."""

    t_s: np.ndarray
    xy_m: np.ndarray
    std_m: np.ndarray
    uncertain: np.ndarray
    true_xy_m: np.ndarray
    travel_heading_rad: np.ndarray | None = None
    position_cov_m2: np.ndarray | None = None
    """(N, 3) the fused position's horizontal covariance (P_xx, P_xy, P_yy), m², when the
    estimator gives it (None: not given)."""
    unconfirmed: np.ndarray | None = None
    """(N,) the ``uncertain`` flag's unconfirmed re-lock part, when the estimator gives it."""


def demo_graph(building: Building | None = None) -> BuildingGraph:
    return BuildingGraph.from_geojson(building_geojson(building or demo_building()))


def with_route(building: Building, name: str, nodes: Sequence[str]) -> Building:
    """The building with one more route (a walk that leaves a planned route)."""
    return dataclasses.replace(building, routes=(*building.routes, Route(name, tuple(nodes))))


def _rows(walk: SimulatedWalk) -> np.ndarray:
    step = max(1, round(1.0 / (GUIDANCE_HZ * float(np.median(np.diff(walk.samples.t_s))))))
    return np.arange(0, len(walk.samples.t_s), step)


def fused_poses(walk: SimulatedWalk, mmap: MagneticMap, settings: FusionSettings) -> GuidedPoses:
    """The walk's fused poses, as the sim suite runs them, at GUIDANCE_HZ."""
    fe = FusedEstimator(settings, mmap, device_calibration(walk), initial_pose(walk))
    out = fe.run(walk.samples)
    k = _rows(walk)
    imu = out.imu_position_m[k, :2]
    # The covariance and the re-lock flag, from an estimator that gives them.
    cov, unconfirmed = getattr(out, "position_cov_m2", None), getattr(out, "unconfirmed", None)
    return GuidedPoses(out.t_s[k], out.position_m[k, :2], out.position_std_m[k],
                       out.uncertain[k].copy(), walk.truth.position_m[k, :2],
                       travel_headings(out.t_s[k], imu),
                       None if cov is None else np.asarray(cov)[k],
                       None if unconfirmed is None else np.asarray(unconfirmed)[k])  # fmt: skip


def true_poses(walk: SimulatedWalk) -> GuidedPoses:
    """The walk's true foot positions at GUIDANCE_HZ (the reference run)."""
    k = _rows(walk)
    xy = walk.truth.position_m[k, :2]
    n = len(k)
    t = walk.samples.t_s[k]
    return GuidedPoses(t, xy, np.zeros(n), np.zeros(n, dtype=bool), xy, travel_headings(t, xy))


def planned_route(graph: BuildingGraph, building: Building, route: str) -> GuideRoute:
    return graph.route_through(building.route(route).nodes)


def guide(
    graph: BuildingGraph,
    planned: GuideRoute,
    poses: GuidedPoses,
    settings: GuidanceSettings | None = None,
    trace: list[tuple[float, float]] | None = None,
    routes: dict[int, tuple[GuideRoute, int]] | None = None,
) -> tuple[GuidanceSession, list[tuple[GuidanceMessage | Alert, int]]]:
    """Feed the poses to a session following ``planned``; every item with its pose row.
    ``trace``: appended, per pose row, guidance's tolerance for what was due and the 1-sigma it
    judged against it (``need_std_m``, ``std_m``, m; NaN where no pose could be given).
    ``routes``: filled with each message's route and leg when it was said, by ``seq`` (a
    message's ``turn_index`` is an index into that leg's features, not the planned route's
    once the session has rerouted)."""
    s = GuidanceSession(graph, planned, settings=settings)
    log: list[tuple[GuidanceMessage | Alert, int]] = []
    last = (math.nan, math.nan)
    travel = poses.travel_heading_rad
    for k in range(len(poses.t_s)):
        xy, std = poses.xy_m[k], float(poses.std_m[k])
        h = None if travel is None or not math.isfinite(travel[k]) else float(travel[k])
        if np.all(np.isfinite(xy)) and math.isfinite(std):
            last = (float(xy[0]), float(xy[1]))
            c = None if poses.position_cov_m2 is None else poses.position_cov_m2[k]
            cov = None if c is None else (float(c[0]), float(c[1]), float(c[2]))
            unconfirmed = poses.unconfirmed is not None and bool(poses.unconfirmed[k])
            p = GuidancePose(float(poses.t_s[k]), last, None, std, bool(poses.uncertain[k]),
                             travel_heading_rad=h, position_cov_m2=cov,
                             unconfirmed=unconfirmed)  # fmt: skip
        elif math.isfinite(last[0]):  # no position: uncertain, where it was last
            p = GuidancePose(float(poses.t_s[k]), last, None, math.inf, True, travel_heading_rad=h)
        else:
            if trace is not None:
                trace.append((math.nan, math.nan))
            continue
        for m in s.update(p):
            log.append((m, k))
            if routes is not None and isinstance(m, GuidanceMessage) and s.route is not None:
                routes[m.seq] = (s.route, int(s.diagnostics()["leg"]))
        if trace is not None:
            d = s.diagnostics()
            trace.append((d["need_std_m"], d["std_m"]))
    return s, log  # fmt: skip


def _path_turn_sign(true_xy: np.ndarray, k: int, turn_xy: np.ndarray) -> float:
    """Signed turn of the true path where it passes ``turn_xy`` next after row ``k``: the path
    1.5 m either side of that point (not a fixed time: a slow walker lingers). A pass is a run
    of rows within 3 m of the point; the one judged is the first that has not ended 2 s before
    ``k`` (a message is about the turn ahead, or just passed by a late estimate): a walker who
    comes back through the same junction later (a turn back) passes it again, turning another
    way. NaN when the true walker does not pass it again (the walk ends first)."""
    lo, hi = max(0, k - 600), min(len(true_xy), k + 600)
    d = np.linalg.norm(true_xy[lo:hi] - turn_xy, axis=1)
    near = d < 3.0
    kk = -1
    j = 0
    while j < d.size:
        if not near[j]:
            j += 1
            continue
        e = j
        while e + 1 < d.size and near[e + 1]:
            e += 1
        if lo + e >= k - round(2.0 * GUIDANCE_HZ):
            kk = lo + j + int(np.argmin(d[j : e + 1]))
            break
        j = e + 1
    if kk < 0:
        return math.nan
    gap = np.linalg.norm(true_xy - true_xy[kk], axis=1)
    near = gap < 1.5
    j0 = int(np.flatnonzero(~near[:kk])[-1]) if np.any(~near[:kk]) else 0
    j1 = kk + int(np.flatnonzero(~near[kk:])[0]) if np.any(~near[kk:]) else len(true_xy) - 1
    b, a = true_xy[kk] - true_xy[j0], true_xy[j1] - true_xy[kk]
    return math.atan2(b[0] * a[1] - b[1] * a[0], float(b @ a))


def _arc_of(true_xy: np.ndarray, planned: GuideRoute) -> np.ndarray:
    """Arc of each true position along the planned route's first leg, tracked forwards."""
    leg = planned.legs[0]
    out = np.empty(len(true_xy))
    s = 0.0
    for k, xy in enumerate(true_xy):
        s = leg.project(xy, s - 3.0, s + 3.0)[0]
        out[k] = s
    return out


def measure(
    name: str,
    scenario: str,
    route: str,
    profile: str,
    seed: int,
    source: str,
    graph: BuildingGraph,
    planned: GuideRoute,
    poses: GuidedPoses,
    settings: GuidanceSettings | None = None,
) -> GuidanceRun:
    """Guide one walk and measure every message against the true position (module docstring)."""
    said_on: dict[int, tuple[GuideRoute, int]] = {}
    session, log = guide(graph, planned, poses, settings, routes=said_on)
    true = poses.true_xy_m
    msgs = [(m, k) for m, k in log if isinstance(m, GuidanceMessage)]

    def turn_of(m: GuidanceMessage, key: str = "turn_index") -> int | None:
        """The planned turn a message's ``key`` (turn_index, next_turn_index) refers to."""
        return _planned_turn(planned, said_on.get(m.seq), m.details.get(key))

    overlaps = sum(1 for (a, _), (b, _) in zip(msgs[:-1], msgs[1:], strict=True)
                   if b.t_s < a.t_s + a.duration_s - 1e-9)  # fmt: skip
    leg = planned.legs[0]
    arc = _arc_of(true, planned)
    lateral = np.array(
        [leg.project(xy, a - 3.0, a + 3.0)[1] for xy, a in zip(true, arc, strict=True)]
    )
    on_route = lateral <= 1.5
    forward = np.concatenate([[True], np.diff(arc) >= -0.02])
    # A walk that leaves the route: the row where it does (the walker passes LEAVE_NODE).
    leave_k = len(true)
    if scenario != "route":
        node_xy = np.array(graph.nodes[LEAVE_NODE].xy_m)
        d_node = np.linalg.norm(true - node_xy, axis=1)
        leave_k = int(np.argmin(d_node[: int(np.argmax(arc)) + 50] + 0.0))
    est_arc = np.array([leg.project((float(xy[0]), float(xy[1])), a - 5.0, a + 5.0)[0]
                        if np.all(np.isfinite(xy)) else math.nan
                        for xy, a in zip(poses.xy_m, arc, strict=True)])  # fmt: skip
    wrong: list[str] = []
    for m, k in msgs:
        # A warning while the walker is still on the planned route, walking it forwards (over
        # the last second).
        warning = m.kind in ("off_route", "wrong_way", "rerouted") and k < leave_k
        if warning and on_route[k] and np.all(forward[max(0, k - 10) : k + 1]):
            wrong.append(f"{m.kind} at true arc {arc[k]:.1f} m: {m.text}")
    turns: list[TurnResult] = []
    for i, f in enumerate(leg.features):
        if f.kind != "turn" or (scenario != "route" and f.s_m > arc[leave_k - 1] - 1.5):
            continue  # a scenario's walker leaves the route at this turn, by design
        fxy = np.array(f.xy_m)
        told = [k for m, k in msgs
                if (m.kind == "approach" and turn_of(m) == i)
                or (m.kind in ("start", "turn", "rerouted", "resume")
                    and turn_of(m, "next_turn_index") == i)]  # fmt: skip
        now = [(m, k) for m, k in msgs if m.kind == "turn" and turn_of(m) == i]
        announce = float(np.linalg.norm(true[told[-1]] - fxy)) if told else math.nan
        turn_m = float(np.linalg.norm(true[now[0][1]] - fxy)) if now else math.nan
        ok = True
        said = [(m, k) for m, k in msgs if turn_of(m) == i and m.direction]
        for m, k in said:
            sign = _path_turn_sign(true, k, fxy)
            if not math.isfinite(sign):
                continue  # the true walker never reaches it: nothing to judge the way by
            want = "left" if sign > 0 else "right"
            if m.direction is None or want not in m.direction:
                ok = False
                wrong.append(f"{m.kind} turn {i}: said {m.direction}, path turns {want}")
        window = (arc >= f.s_m - ANNOUNCE_MAX_M) & (arc <= f.s_m)
        rows = np.flatnonzero(window)
        k0, k1 = (int(rows[0]), int(rows[-1])) if rows.size else (0, -1)
        told_unc = any(m.kind == "uncertain" and k0 <= k <= k1 for m, k in msgs)
        told_unc |= any(session_uncertain_at(session, float(poses.t_s[k])) for k in rows[-1:])
        flagged = bool(rows.size and np.any(poses.uncertain[k0 : k1 + 1]))
        app = [k for m, k in msgs if m.kind == "approach" and turn_of(m) == i]
        approach = float(np.linalg.norm(true[app[-1]] - fxy)) if app else math.nan
        tr = TurnResult(i, str(now[0][0].direction if now else
                               (said[0][0].direction if said else "")),
                        announce, turn_m, len(now), ok, told_unc, flagged, approach)  # fmt: skip
        turns.append(dataclasses.replace(tr, diagnosis=diagnose_turn(
            tr, f.s_m, arc, est_arc, poses, session.uncertain_spans)))  # fmt: skip
    dest = np.array(graph.nodes[planned.destination].xy_m)
    arr = [k for m, k in msgs if m.kind == "arrival"]
    arrival = float(np.linalg.norm(true[arr[0]] - dest)) if arr else math.nan
    # Not said: allowed only if the walker was told "position uncertain" at the end and the
    # estimate was flagged uncertain over the last ANNOUNCE_MAX_M.
    end = np.flatnonzero(arc >= leg.length_m - ANNOUNCE_MAX_M)
    arrival_uncertain = bool(not arr and scenario == "route" and end.size
                             and session_uncertain_at(session, float(poses.t_s[-1]))
                             and np.any(poses.uncertain[end]))  # fmt: skip
    told_m, rerouted = math.nan, False
    if scenario == "wrong_turn":
        off = [(m, k) for m, k in msgs if m.kind == "off_route" and k >= leave_k]
        if off:
            told_m = float(np.linalg.norm(true[off[0][1]] - np.array(graph.nodes[LEAVE_NODE].xy_m)))
            rerouted = bool(off[0][0].details.get("rerouted")) and session.reroutes >= 1
    elif scenario == "turn_back":
        ww = [(m, k) for m, k in msgs if m.kind in ("wrong_way", "off_route") and k >= leave_k]
        if ww:
            k = ww[0][1]
            step = np.linalg.norm(np.diff(true[leave_k : k + 1], axis=0), axis=1)
            told_m = float(np.sum(step))
            rerouted = bool(ww[0][0].details.get("rerouted")) and ww[0][0].direction == "back"
    err = np.linalg.norm(poses.xy_m - true, axis=1)
    transcript = tuple({**m.to_json(), "true_xy_m": [round(float(v), 2) for v in true[k]],
                        "guided_xy_m": [round(float(v), 2) for v in poses.xy_m[k]]}
                       for m, k in msgs)  # fmt: skip
    return GuidanceRun(name, scenario, route, profile, seed, source,
                       float(np.nanmean(err)) if np.any(np.isfinite(err)) else math.nan,
                       float(np.mean(poses.uncertain)), tuple(turns), arrival, len(arr),
                       tuple(wrong), sum(1 for m, _ in msgs if m.kind == "uncertain"), overlaps,
                       told_m, rerouted, transcript, arrival_uncertain)  # fmt: skip


def _planned_turn(
    planned: GuideRoute, said_on: tuple[GuideRoute, int] | None, index: Any
) -> int | None:
    """The index in the planned route's (first) leg of the turn a message refers to by
    ``index`` into the features of the leg it was said on (``said_on``: route and leg): the same
    index on the planned route; after a reroute, the planned turn at the same place (within
    0.5 m) turning the same way, else None (the new route's turn is none of the planned ones)."""
    if index is None:
        return None
    if said_on is None or (said_on[0] is planned and said_on[1] == 0):
        return int(index)
    route, leg_i = said_on
    f = route.legs[leg_i].features[int(index)]
    for j, g in enumerate(planned.legs[0].features):
        if (g.kind == "turn" and math.dist(g.xy_m, f.xy_m) < 0.5
                and turn_direction(g.angle_rad) == turn_direction(f.angle_rad)):  # fmt: skip
            return j
    return None


def diagnose_turn(
    t: TurnResult,
    s_turn_m: float,
    arc: np.ndarray,
    est_arc: np.ndarray,
    poses: GuidedPoses,
    spans: Sequence[Sequence[float]],
) -> dict[str, Any]:
    """Why a turn was missed, and the estimate's state at the two moments that decide it (see
    :attr:`TurnResult.diagnosis`). ``missed`` is one of "" (guided), "stopped" (guidance was in
    an uncertain episode when the turn fell due), "turn_far" (said more than TURN_MAX_M from the
    turn), "turn_repeated", "turn_dropped" (not said, guidance not stopped: the estimate passed
    the turn before it fell due, or the speech channel was busy), "warn_late" / "warn_early"
    (the last warning outside ANNOUNCE_MIN_M–ANNOUNCE_MAX_M), "warn_none", "direction"."""
    out: dict[str, Any] = {}
    for label, lead in (("warn", WARN_AT_M), ("now", TURN_NOW_AT_M)):
        rows = np.flatnonzero(arc >= s_turn_m - lead)
        if not rows.size:
            continue
        k = int(rows[0])
        ts = float(poses.t_s[k])
        along = float(est_arc[k] - arc[k])
        out[f"{label}_std_m"] = round(float(poses.std_m[k]), 3)
        out[f"{label}_flagged"] = bool(poses.uncertain[k])
        out[f"{label}_stopped"] = any(a <= ts <= e for a, e in spans)
        out[f"{label}_along_m"] = round(along, 3) if math.isfinite(along) else None
    if t.guided:
        missed = ""
    elif not t.direction_ok:
        missed = "direction"
    elif t.turn_messages > 1:
        missed = "turn_repeated"
    elif t.turn_messages == 1 and not t.turn_m <= TURN_MAX_M:
        missed = "turn_far"
    elif t.turn_messages == 0:
        missed = "stopped" if out.get("now_stopped") or t.told_uncertain else "turn_dropped"
    elif not math.isfinite(t.announce_m):
        missed = "warn_none"
    else:
        missed = "warn_late" if t.announce_m < ANNOUNCE_MIN_M else "warn_early"
    out["missed"] = missed
    return out


def session_uncertain_at(session: GuidanceSession, t_s: float) -> bool:
    """Whether the walker had been told "position uncertain" and not "position found" since, at
    ``t_s`` (from the session's transcript)."""
    state = False
    for m in session.messages:
        if m.t_s > t_s:
            break
        if m.kind == "uncertain":
            state = True
        elif m.kind == "resume":
            state = False
    return state


def scenario_seed(scenario: str, trial: int) -> int:
    return 3000 + 100 * list(SCENARIOS).index(scenario) + trial


TUNING_SEED = 7000
"""Seeds of the tuning walks (``seeds="tuning"``): guidance's thresholds are chosen on these,
never on the suite's own walks (1000+ routes, 3000+ scenarios, maps 100+)."""


def walk_seed(kind: str, name: str, trial: int, seeds: str = "suite") -> int:
    """The seed of a route's (``kind="route"``) or a scenario's trial, for the suite's walks or
    the tuning walks (other seeds, other survey maps, the same profiles)."""
    if seeds not in ("suite", "tuning"):
        raise ValueError(f"seeds: 'suite' or 'tuning', got {seeds!r}")
    base = trial_seed(name, trial) if kind == "route" else scenario_seed(name, trial)
    return base if seeds == "suite" else base + TUNING_SEED - 1000


@dataclass(frozen=True)
class SuiteWalk:
    """One walk of the suite: its name, scenario, planned route, profile, seed, the simulated
    walk and the planned route's map."""

    name: str
    scenario: str
    route: str
    profile: str
    seed: int
    walk: SimulatedWalk
    map: MagneticMap


def suite_walks(
    fusion: FusionSettings | None = None,
    routes: tuple[str, ...] = ROUTES,
    trials: int = 4,
    scenarios: tuple[str, ...] = tuple(SCENARIOS),
    scenario_trials: int = len(SCENARIO_PROFILES),
    seeds: str = "suite",
) -> Iterator[SuiteWalk]:
    """R1–R3 × trials with the sim suite's seeds, profiles and survey maps, then the scenarios
    (walked on the building with their route added, guided along and mapped as R1).
    ``seeds="tuning"``: the same walks on other seeds and other survey maps (TUNING_SEED)."""
    st = fusion or FusionSettings()
    b = demo_building()
    maps: dict[str, MagneticMap] = {}
    map_base = 100 if seeds == "suite" else TUNING_SEED + 100

    def mmap(route: str) -> MagneticMap:
        if route not in maps:
            maps[route] = route_map(b, route, map_base + ROUTES.index(route), st)
        return maps[route]

    for route in routes:
        for k in range(trials):
            prof = TRIAL_PROFILES[k % len(TRIAL_PROFILES)]
            seed = walk_seed("route", route, k, seeds)
            w = simulate_walk(b, route, prof, seed, SENSORS)
            yield SuiteWalk(f"{route}-t{k}-{prof}", "route", route, prof, seed, w, mmap(route))
    for sc in scenarios:
        route, nodes = SCENARIOS[sc]
        walked = with_route(b, f"{route}-{sc}", nodes)
        for k in range(scenario_trials):
            prof = SCENARIO_PROFILES[k % len(SCENARIO_PROFILES)]
            seed = walk_seed("scenario", sc, k, seeds)
            w = simulate_walk(walked, f"{route}-{sc}", prof, seed, SENSORS)
            yield SuiteWalk(f"{sc}-t{k}-{prof}", sc, route, prof, seed, w, mmap(route))


def measure_walk(
    sw: SuiteWalk, poses: GuidedPoses, source: str, settings: GuidanceSettings | None = None
) -> GuidanceRun:
    b = demo_building()
    graph = demo_graph(b)
    return measure(sw.name, sw.scenario, sw.route, sw.profile, sw.seed, source, graph,
                   planned_route(graph, b, sw.route), poses, settings)  # fmt: skip


def run_suite(
    fusion: FusionSettings | None = None,
    settings: GuidanceSettings | None = None,
    routes: tuple[str, ...] = ROUTES,
    trials: int = 4,
    scenarios: tuple[str, ...] = tuple(SCENARIOS),
    scenario_trials: int = len(SCENARIO_PROFILES),
    truth: bool = True,
    seeds: str = "suite",
) -> list[GuidanceRun]:
    """Every walk of :func:`suite_walks` guided from its fused poses and (``truth``) its true
    positions."""
    st = fusion or FusionSettings()
    runs: list[GuidanceRun] = []
    for sw in suite_walks(st, routes, trials, scenarios, scenario_trials, seeds):
        runs.append(measure_walk(sw, fused_poses(sw.walk, sw.map, st), "fused", settings))
        if truth:
            runs.append(measure_walk(sw, true_poses(sw.walk), "truth", settings))
    return runs


def _f(v: float, w: int = 5, p: int = 2) -> str:
    return f"{'—':>{w}s}" if not math.isfinite(v) else f"{v:{w}.{p}f}"


def format_guidance(runs: list[GuidanceRun]) -> str:
    lines = [
        "Guidance on the estimator's fused poses (full fusion as --suite sim), distances from "
        "the TRUE position when each message is given",
        f"{'run':24s} {'src':5s} {'err m':>5s} {'unc':>4s} {'turns':>5s} {'guided':>6s} "
        f"{'unc.':>4s} {'announce m':>11s} {'turn m':>9s} {'arr m':>5s} {'told m':>6s} "
        f"{'wrong':>5s} {'bars':>4s} {'safe':>4s}",
    ]  # fmt: skip
    for r in runs:
        ann = [t.announce_m for t in r.turns if math.isfinite(t.announce_m)]
        now = [t.turn_m for t in r.turns if math.isfinite(t.turn_m)]
        ann_s = f"{min(ann):4.1f}–{max(ann):4.1f}" if ann else "—"
        now_s = f"{min(now):3.1f}–{max(now):3.1f}" if now else "—"
        guided = sum(t.guided for t in r.turns)
        unc = sum(t.told_uncertain and not t.guided for t in r.turns)
        lines.append(
            f"{r.name:24s} {r.source:5s} {_f(r.mean_error_m)} {100 * r.uncertain_share:3.0f}% "
            f"{len(r.turns):5d} {guided:6d} {unc:4d} {ann_s:>11s} {now_s:>9s} "
            f"{'unc.' if r.arrival_uncertain else _f(r.arrival_m):>5s} {_f(r.told_m, 6, 1)} "
            f"{len(r.wrong):5d} {'yes' if r.bars_met else 'NO':>4s} "
            f"{'yes' if r.passed else 'NO':>4s}"
        )
    lines += ["", "Per route (fused):"]
    for key in dict.fromkeys((r.scenario, r.route) for r in runs):
        rs = [r for r in runs if (r.scenario, r.route) == key and r.source == "fused"]
        if not rs:
            continue
        ts = [t for r in rs for t in r.turns]
        label = key[1] if key[0] == "route" else key[0]
        outcomes = [turn_outcome(t) for t in ts]
        counts = ", ".join(f"{o} {outcomes.count(o)}" for o in TURN_OUTCOMES)
        line = (
            f"  {label:10s} walks {len(rs)}: bars met {sum(r.bars_met for r in rs)}, safe "
            f"{sum(r.passed for r in rs)}; turns {len(ts)}: {counts}"
        )
        if key[0] == "route":
            line += (
                f"; arrival said {sum(r.arrivals == 1 for r in rs)} (within 1 m "
                f"{sum(r.arrivals == 1 and r.arrival_m <= ARRIVAL_MAX_M for r in rs)}), "
                f"told uncertain instead {sum(r.arrival_uncertain for r in rs)}"
            )
        lines.append(line + f"; false warnings or directions {sum(len(r.wrong) for r in rs)}")
    lines += [
        "",
        f"Bars: turn announced {ANNOUNCE_MIN_M:g}–{ANNOUNCE_MAX_M:g} m before it ('announce m'), "
        f"the turn instruction within {TURN_MAX_M:g} m ('turn m'), arrival within "
        f"{ARRIVAL_MAX_M:g} m ('arr m'), no instruction pointing the wrong way ('wrong'); a "
        f"wrong turn told within {WRONG_TURN_MAX_M:g} m of the junction and a turn back within "
        f"{TURN_BACK_MAX_M:g} m walked ('told m'). 'bars': all of them met as written; 'safe': "
        "nothing said was wrong (what was not said is no error there: a turn or arrival told "
        "\"position uncertain\" instead is 'unc.'). Per route, each turn is counted once: "
        "'wrong way' (a direction said against the true path), 'guided' (within the bars), "
        "'late or early' (said the right way but outside a distance bar: it misses the bars; "
        "it is not safe on a route, a scenario's walk is judged on its warning), 'told "
        "uncertain instead', 'silent'. 'unc': share of "
        "poses the estimate flags uncertain. 'announce m' includes a start message's preview "
        "of the first turn when no warning followed it.",
    ]
    for r in runs:
        for w in r.wrong:
            lines.append(f"  {r.name} ({r.source}): {w}")
    return "\n".join(lines)


def write_guidance_docs(path: Path, runs: list[GuidanceRun]) -> None:
    write_section(path, "lodestone evaluate --suite guidance", [
        "## Measured on the estimator's fused poses",
        "",
        "Written by `lodestone evaluate --suite guidance --write-docs docs/guidance.md`.",
        "",
        "```", format_guidance(runs), "```",
    ], title="# Guidance")  # fmt: skip


def run_guidance_command(args: Any) -> int:
    """``lodestone evaluate --suite guidance [--json] [--write-docs MD]``."""
    import json

    runs = run_suite()
    if args.json:
        print(json.dumps({"suite": "guidance", "runs": [r.as_json() for r in runs]}, indent=2))
    else:
        print(format_guidance(runs))
    if args.write_docs:
        write_guidance_docs(args.write_docs, runs)
    return 0
