"""The guidance suite's measurement itself (app/guidance_suite.py), on walks of the simulator's
truth that do something the suite's walks may or may not: here a walker who steps off the route
and back, so that guidance reroutes in the middle of a route walk."""

from __future__ import annotations

import math

import numpy as np

from app.guidance_suite import (
    TURN_OUTCOMES,
    GuidanceRun,
    GuidedPoses,
    TurnResult,
    demo_graph,
    format_guidance,
    measure,
    planned_route,
    true_poses,
    turn_outcome,
)
from estimator.sim.building import demo_building
from estimator.sim.walk import simulate_walk


def _sidestep(p: GuidedPoses, x0_m: float, x1_m: float, out_m: float) -> GuidedPoses:
    """The walk with a step ``out_m`` north off R1's north corridor (y = 40 m) between x0 and
    x1 (ramps of 2 m either side), in the true positions and the guided ones alike."""
    xy = p.true_xy_m.copy()
    x = xy[:, 0]
    corridor = np.abs(xy[:, 1] - 40.0) < 0.5
    ramp = np.clip(np.minimum(x - x0_m, x1_m - x) / 2.0, 0.0, 1.0)
    xy[:, 1] += np.where(corridor, out_m * ramp, 0.0)
    return GuidedPoses(p.t_s, xy, p.std_m, p.uncertain, xy, p.travel_heading_rad)


def test_turns_after_a_reroute_are_measured_against_the_planned_turns() -> None:
    """A walker on R1 who steps 3.5 m off the north corridor (x 14–24 m) and back is told off
    route and rerouted; the new route leads on through the same turns. Each of R1's turns after
    the reroute is the new route's turn at the same place: measured there, they are guided as
    on the walk without the step (the new route's turn_index counts its own features, so taken
    as the planned route's index it names another turn, metres away)."""
    b = demo_building()
    g = demo_graph(b)
    w = simulate_walk(b, "R1", "typical", 5, noiseless=True, with_mts=False)
    planned = planned_route(g, b, "R1")
    straight = measure("R1", "route", "R1", "typical", 5, "truth", g, planned, true_poses(w))
    assert all(t.guided for t in straight.turns) and straight.bars_met
    stepped = measure("R1-step", "route", "R1", "typical", 5, "truth", g, planned,
                      _sidestep(true_poses(w), 14.0, 24.0, 3.5))  # fmt: skip
    warned = [m for m in stepped.messages if m["kind"] == "off_route"]
    assert warned and warned[0]["details"]["rerouted"]
    after = [t for t in stepped.turns if t.index in (2, 5, 6)]  # j-nc, j-cs, door C127
    assert len(after) == 3
    assert all(t.guided and t.turn_m <= 1.0 and t.direction_ok for t in after), [
        (t.index, t.announce_m, t.turn_m, t.turn_messages, t.missed) for t in after
    ]
    assert not stepped.wrong and stepped.arrival_ok


def test_a_turn_is_judged_on_the_pass_nearest_in_time() -> None:
    """A walker turns left at a corner, walks on 10 m, comes back and turns right at the same
    corner (a turn back), passing it closer the second time: a "turn left" said at the first
    pass is judged on the first pass's turn, not the second's; one said once the walker has
    left the corner for good is not judged (nothing the walker does there says which way is
    right)."""
    from app.guidance_suite import _path_turn_sign

    south = np.column_stack([np.full(100, 10.2), np.linspace(50.0, 40.2, 100)])
    east = np.column_stack([np.linspace(10.2, 20.0, 100), np.full(100, 40.2)])
    west = np.column_stack([np.linspace(20.0, 10.0, 100), np.full(100, 40.0)])
    north = np.column_stack([np.full(100, 10.0), np.linspace(40.0, 50.0, 100)])
    path = np.concatenate([south, east, west, north])  # 10 Hz rows: 40 s
    corner = np.array([10.0, 40.0])
    assert _path_turn_sign(path, 95, corner) > 0  # left, at the first pass
    assert _path_turn_sign(path, 300, corner) < 0  # right, at the second
    # Said once the walker has gone on north (the walk ends there): no pass left to judge by.
    assert np.isnan(_path_turn_sign(path, 399, corner))


def _turn(i: int, turn_m: float, direction_ok: bool = True, told_unc: bool = False) -> TurnResult:
    said = math.isfinite(turn_m)
    return TurnResult(i, "left" if said else "", 5.0 if said else math.nan, turn_m,
                      1 if said else 0, direction_ok, told_unc, told_unc)  # fmt: skip


def _summary(text: str, label: str) -> str:
    return next(line for line in text.splitlines() if line.startswith(f"  {label} "))


def test_the_summary_counts_each_turn_once_under_the_word_for_it() -> None:
    """Issue 8's bar is "no instruction pointing the wrong way": the summary's 'wrong way' counts
    only turns said against the true path; a turn instruction said 1.1 m from the turn, the
    right way (turn_back-t0-cane's), is 'late or early', and its scenario walk, told in time
    and rerouted, stays safe. Every turn is counted under exactly one word."""
    guided, late, wrong = _turn(0, 0.5), _turn(1, 1.1), _turn(2, 0.5, direction_ok=False)
    unc, silent = _turn(3, math.nan, told_unc=True), _turn(4, math.nan)
    assert [turn_outcome(t) for t in (guided, unc, silent, late, wrong)] == list(TURN_OUTCOMES)
    assert late.mistimed and not late.wrong_way and not late.ok and not late.guided
    assert wrong.wrong_way and not wrong.mistimed
    assert not any(t.mistimed or t.wrong_way for t in (guided, unc, silent))

    def run(
        name: str, scenario: str, turns: tuple[TurnResult, ...], wrong: tuple[str, ...] = ()
    ) -> GuidanceRun:
        return GuidanceRun(name, scenario, "R1", "cane", 1, "fused", 0.2, 0.0, turns, 0.5, 1,
                           wrong, 0, 0, 3.0, True)  # fmt: skip

    back = run("turn_back-t0-cane", "turn_back", (guided, late))
    route = run(
        "R1-t0-typical", "route", (guided, late, wrong, unc, silent), ("turn 2: said left",)
    )
    assert back.passed and not route.passed
    text = format_guidance([back, route])
    assert _summary(text, "turn_back").endswith(
        "turns 2: guided 1, told uncertain instead 0, silent 0, late or early 1, wrong way 0; "
        "false warnings or directions 0"
    )
    line = _summary(text, "R1")
    assert ("turns 5: guided 1, told uncertain instead 1, silent 1, late or early 1, wrong way 1"
            in line), line  # fmt: skip
    assert next(row for row in text.splitlines() if row.startswith("turn_back-t0-cane")).endswith(
        " yes"
    )
