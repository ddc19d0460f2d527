"""Guidance on the estimator's fused poses (``lodestone evaluate --suite guidance``): the walks of
``--suite sim`` (R1–R3 × four trials) and a wrong turn / a turn back (× three profiles), every
message measured against the TRUE position when it is given. See app/guidance_suite.py.

Three kinds of check, per route:
* the issue's bars as written: every turn announced 2–8 m before it and given within 1 m, the
  arrival said within 1 m;
* safety: nothing said breaks a bar or points the wrong way (silence, or "position
  uncertain", misses the bars but is not wrong);
* an uncertain estimate is said: a flag held past the confirm time makes "position uncertain,
  please stop", and nothing else is said until it clears.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from app.guidance import GuidanceSettings
from app.guidance_suite import (
    ANNOUNCE_MAX_M,
    SCENARIO_PROFILES,
    TURN_BACK_MAX_M,
    WRONG_TURN_MAX_M,
    GuidanceRun,
    GuidedPoses,
    SuiteWalk,
    demo_graph,
    fused_poses,
    guide,
    measure,
    measure_walk,
    planned_route,
    suite_walks,
    true_poses,
)
from estimator.fusion import FusionSettings
from estimator.sim.building import demo_building
from estimator.sim.walk import simulate_walk

pytestmark = pytest.mark.slow

_CACHE: dict[str, list[tuple[SuiteWalk, GuidedPoses, GuidanceRun]]] = {}


def _walks(key: str) -> list[tuple[SuiteWalk, GuidedPoses, GuidanceRun]]:
    """One route's four trials or one scenario's three profiles: fused poses and their run."""
    if key not in _CACHE:
        fusion = FusionSettings()
        sel = (
            suite_walks(fusion, routes=(key,), scenarios=())
            if key.startswith("R")
            else suite_walks(fusion, routes=(), scenarios=(key,))
        )
        out = []
        for sw in sel:
            poses = fused_poses(sw.walk, sw.map, fusion)
            out.append((sw, poses, measure_walk(sw, poses, "fused")))
        _CACHE[key] = out
    return _CACHE[key]


def _runs(key: str) -> list[GuidanceRun]:
    return [r for _, _, r in _walks(key)]


def _lost_walk() -> tuple[SuiteWalk, GuidedPoses, GuidanceRun]:
    """R3-t1 cane fused without the stance detector's swing-speed gate
    (``StanceSettings.max_stance_peak_fraction``), as before it: false stances in mid-swing cut
    its strides at the last turn, past the last matches, and the estimate runs off (0.2 -> 1.6 m
    in its last 14 s, flagged uncertain). A lost estimate, for the checks of what guidance says
    then (the suite's own walks are no longer lost for long enough)."""
    if "R3-lost" not in _CACHE:
        sw = _walks("R3")[1][0]
        base = FusionSettings()
        stance = dataclasses.replace(base.estimator.stance, max_stance_peak_fraction=math.inf)
        fusion = dataclasses.replace(base, estimator=base.estimator.with_(stance=stance))
        poses = fused_poses(sw.walk, sw.map, fusion)
        _CACHE["R3-lost"] = [(sw, poses, measure_walk(sw, poses, "fused"))]
    return _CACHE["R3-lost"][0]


def _turn_summary(r: GuidanceRun) -> str:
    return "; ".join(
        f"{r.name} turn {t.index}: announce {t.announce_m:.2f} m, turn {t.turn_m:.2f} m, "
        f"told uncertain {t.told_uncertain}, flagged {t.flagged_uncertain}"
        for t in r.turns if not t.guided
    )  # fmt: skip


BARS_XFAIL: dict[str, str] = {
    # Figures of `lodestone evaluate --suite guidance --json` with the position filter's Q per
    # metre walked and the match error's state (FusionSettings.position). R1 meets every bar
    # since the fused output carries its covariance (154957c), R2 since its std grows mostly
    # with the distance walked, not the time (R2-t1 cane: its last turn dropped at 2bec8a8,
    # 0.65 m std with 0.19 m off; at 7fed7f9 its last turn again, 53 % of its poses
    # flagged, 23 % now; R3 was 10 of 12 turns and 2 of 4 walks there). R3 since the stance
    # detector's swing-speed gate (StanceSettings.max_stance_peak_fraction): R3-t1 cane's last
    # turn and arrival were not said, the IMU alone carrying them past the last matches and two
    # false stances in mid-swing cutting its strides at the turn (0.0 and 0.03 m for 0.31 and
    # 0.56 m); 12 of 12 turns and 4 of 4 walks now.
    # No miss is said wrong; each is the estimate's state where a turn or the arrival falls due.
}


@pytest.mark.parametrize(
    "route",
    [pytest.param(r, marks=[pytest.mark.xfail(strict=True, reason=BARS_XFAIL[r])]
                  if r in BARS_XFAIL else []) for r in ("R1", "R2", "R3")],
)  # fmt: skip
def test_every_turn_and_arrival_guided_within_the_bars(route: str) -> None:
    runs = _runs(route)
    bad = [_turn_summary(r) for r in runs if not all(t.guided for t in r.turns)]
    assert not bad, bad
    for r in runs:
        assert r.arrivals == 1 and r.arrival_m <= 1.0, (r.name, r.arrival_m)
        assert r.bars_met, r.name


@pytest.mark.parametrize("route", ["R1", "R2", "R3"])
def test_no_confident_wrong_instruction(route: str) -> None:
    """Nothing said is wrong, measured from the true position: a turn warning 2–8 m before the
    turn, the turn instruction within 1 m of it, the arrival within 1 m; no warning to a walker
    on the route; no direction against the true path; no overlapping speech. (What is not said
    misses the bars above; it is not wrong.)"""
    for r in _runs(route):
        assert not r.wrong, (r.name, r.wrong)
        assert r.overlaps == 0, r.name
        assert all(t.ok for t in r.turns), _turn_summary(r)
        assert r.arrival_ok, (r.name, r.arrival_m, r.arrivals)
        assert r.passed


@pytest.mark.parametrize("route", ["R1", "R2", "R3"])
def test_an_uncertain_estimate_is_told_and_nothing_else_said(route: str) -> None:
    """A pose flagged uncertain whose std (or guidance's own bound near a known start) exceeds
    guidance's tolerance for what is due next (``need_std_m``: a turn or the arrival close, a
    turn warning, else only a lost estimate),
    held 2 s (the confirm time) plus the longest message (speech in progress ends first),
    always brings "position uncertain"; while told so, no turn, approach, landmark or arrival is
    said. Holds on a lost walk (R3's, :func:`_lost_walk`) as on the suite's, with the default
    tolerances and with
    strict ones (0.3 m for everything, no start bound: R2's walks have no run over the default
    ones long enough to check)."""
    b = demo_building()
    graph = demo_graph(b)
    strict = GuidanceSettings(turn_std_m=0.3, arrival_std_m=0.3, approach_std_m=0.3,
                              start_drift_fraction=0.0)  # fmt: skip
    episodes = 0
    walks = _walks(route) + ([_lost_walk()] if route == "R3" else [])
    for (sw, poses, _), st in itertools.product(walks, (GuidanceSettings(), strict)):
        trace: list[tuple[float, float]] = []
        session, _ = guide(graph, planned_route(graph, b, route), poses, st, trace=trace)
        need, std = np.array(trace).T  # std: the pose's, or guidance's bound near the start
        over = poses.uncertain & ~(std <= need)  # NaN: no position at all
        msgs, spans = session.messages, session.uncertain_spans
        longest = max(m.duration_s for m in msgs)
        t = poses.t_s
        # Every run over the tolerance of at least confirm + the longest message + a pose is
        # inside an uncertain episode in which "position uncertain" was said.
        i = 0
        while i < len(over):
            if not over[i]:
                i += 1
                continue
            j = i
            while j < len(over) and over[j]:
                j += 1
            if t[j - 1] - t[i] >= st.uncertain_confirm_s + longest + 0.2:
                episodes += 1
                told = [
                    m
                    for a, e in spans
                    if a <= t[i] + st.uncertain_confirm_s + 0.15 and e >= t[j - 1]
                    for m in msgs
                    if m.kind == "uncertain" and a <= m.t_s <= t[j - 1]
                ]
                assert told, f"{sw.name}: over {t[i]:.1f}-{t[j - 1]:.1f} s, not told"
            i = j
        # Inside an episode nothing that guides starts (a confident warning may).
        for m in msgs:
            inside = any(a < m.t_s < e for a, e in spans)
            if inside:
                assert m.kind in ("uncertain", "off_route", "wrong_way", "rerouted"), (
                    sw.name,
                    m.kind,
                    m.text,
                )
    assert episodes >= 1  # the check has something to check on every route


@pytest.mark.parametrize("profile", SCENARIO_PROFILES)
def test_wrong_turn_told_within_6_m_and_rerouted_on_fused_poses(profile: str) -> None:
    (r,) = [r for r in _runs("wrong_turn") if r.profile == profile]
    assert r.told_m <= WRONG_TURN_MAX_M, (r.name, r.told_m)
    assert r.rerouted and not r.wrong, (r.name, r.wrong)


@pytest.mark.parametrize("profile", SCENARIO_PROFILES)
def test_turn_back_told_within_5_m_on_fused_poses(profile: str) -> None:
    """Told "turn around" within 5 m walked back. The cane walker's fused position drifts
    beside the corridor after the U-turn (7.3 m mean error on that walk): it is the IMU's
    walking direction, reversed against the route, that tells it (GuidancePose.
    travel_heading_rad)."""
    (r,) = [r for r in _runs("turn_back") if r.profile == profile]
    assert r.told_m <= TURN_BACK_MAX_M, (r.name, r.told_m)
    assert r.rerouted and not r.wrong, (r.name, r.wrong)


def test_measurement_fails_a_late_turn() -> None:
    """The measurement itself: guided from positions shifted 1.5 m back along the walk (a late
    estimate), a turn instruction is more than 1 m from the turn and the run does not pass."""
    b = demo_building()
    graph = demo_graph(b)
    w = simulate_walk(b, "R1", "typical", 5, noiseless=True, with_mts=False)
    p = true_poses(w)
    good = measure("R1-ref", "route", "R1", "typical", 5, "truth", graph,
                   planned_route(graph, b, "R1"), p)  # fmt: skip
    assert good.passed and all(t.guided for t in good.turns)
    lag = 15  # 1.5 s at 10 Hz: about 1.7 m at the typical pace
    late_xy = np.concatenate([np.repeat(p.xy_m[:1], lag, axis=0), p.xy_m[:-lag]])
    late = type(p)(p.t_s, late_xy, p.std_m, p.uncertain, p.true_xy_m)
    bad = measure("R1-late", "route", "R1", "typical", 5, "late", graph,
                  planned_route(graph, b, "R1"), late)  # fmt: skip
    assert not bad.passed
    # Each late turn is either said more than 1 m past the turn point or dropped as too late.
    assert any(not t.guided for t in bad.turns)
    assert all(not math.isfinite(t.turn_m) or t.turn_m > 1.0 for t in bad.turns if not t.guided)
    assert ANNOUNCE_MAX_M == 8.0
