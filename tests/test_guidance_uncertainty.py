"""Guidance judges a flagged pose by the uncertainty that matters for what is due: a turn by the
1-sigma along the route (the covariance projected on the leg), an uncertain spell ends at once
where a turn falls due and the std is within its tolerance, a walker standing within 1 m of the
destination has arrived, and an arc fallen back while the IMU walks onwards is not the wrong
way. (The fused suite, tests/test_guidance_fused.py, measures these on the estimator's poses.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.guidance import GuidanceMessage, GuidancePose, GuidanceSession, GuidanceSettings
from estimator.sim.building import building_geojson, demo_building
from estimator.sim.walk import simulate_walk
from maps.routing import BuildingGraph
from maps.routing import Route as GRoute


@pytest.fixture(scope="module")
def graph() -> BuildingGraph:
    return BuildingGraph.from_geojson(building_geojson(demo_building()))


@pytest.fixture(scope="module")
def r1_truth() -> tuple[np.ndarray, np.ndarray]:
    w = simulate_walk(demo_building(), "R1", seed=2, noiseless=True, with_mts=False)
    return w.truth.t_s[::20], w.truth.position_m[::20, :2]


def _r1(graph: BuildingGraph) -> GRoute:
    return graph.route_through(demo_building().route("R1").nodes)


def _first_turn_m(route: GRoute) -> float:
    return next(f.s_m for f in route.legs[0].features if f.kind == "turn" and f.s_m > 5.0)


def _kinds(s: GuidanceSession, poses: list[GuidancePose]) -> list[str]:
    return [m.kind for p in poses for m in s.update(p) if isinstance(m, GuidanceMessage)]


@pytest.mark.parametrize("along_var_m2, said", [(0.05, True), (0.59, False)])
def test_a_turn_is_judged_by_the_sigma_along_the_route(
    graph: BuildingGraph, r1_truth: tuple[np.ndarray, np.ndarray], along_var_m2: float,
    said: bool,
) -> None:  # fmt: skip
    """R1 begins southwards (along -y): a flagged pose of 0.8 m horizontal sigma whose variance
    is across the corridor (x) gets its first turn; the same sigma along the route (y) does not."""
    t, xy = r1_truth
    route = _r1(graph)
    tan = route.legs[0].tangent_at(1.0)
    assert abs(tan[1]) > 0.99  # the first stretch runs along y
    across = 0.64 - along_var_m2
    poses = [GuidancePose(float(tt), (float(p[0]), float(p[1])), position_std_m=0.8,
                          uncertain=True, position_cov_m2=(across, 0.0, along_var_m2))
             for tt, p in zip(t, xy, strict=True) if tt < 16.0]  # fmt: skip
    kinds = _kinds(GuidanceSession(graph, route), poses)
    assert ("turn" in kinds) == said, kinds
    assert ("uncertain" in kinds) != said, kinds


def test_an_uncertain_spell_ends_where_a_turn_falls_due(
    graph: BuildingGraph, r1_truth: tuple[np.ndarray, np.ndarray]
) -> None:
    """Flagged at 0.8 m sigma from 6 m before the first turn (an uncertain spell as the turn
    nears), then at 0.47 m from 1 m before it: within turn_std_m but above 0.9 of it. The spell
    ends at once and the turn is said within 1 m of it (point_clear_ratio); without that rule
    it waits for 0.45 m held 2 s and the turn is never said."""
    t, xy = r1_truth
    route = _r1(graph)
    leg = route.legs[0]
    s_turn = _first_turn_m(route)
    poses, s = [], 0.0
    for tt, p in zip(t, xy, strict=True):
        s = leg.project((float(p[0]), float(p[1])), s - 8.0, s + 15.0)[0]
        std = 0.3 if s < s_turn - 6.0 else (0.8 if s < s_turn - 1.0 else 0.47)
        poses.append(GuidancePose(float(tt), (float(p[0]), float(p[1])), position_std_m=std,
                                  uncertain=std > 0.4))  # fmt: skip
        if s > s_turn + 3.0:
            break
    quick = GuidanceSettings(uncertain_confirm_s=0.5, start_drift_fraction=0.0)
    session = GuidanceSession(graph, route, settings=quick)
    said = [(m, p) for p in poses for m in session.update(p) if isinstance(m, GuidanceMessage)]
    assert any(m.kind == "uncertain" for m, _ in said), said
    turns = [p for m, p in said if m.kind == "turn"]
    assert len(turns) == 1, said
    assert abs(leg.project(turns[0].xy_m, s_turn - 5.0, s_turn + 5.0)[0] - s_turn) <= 1.0
    old = GuidanceSettings(uncertain_confirm_s=0.5, start_drift_fraction=0.0,
                           point_clear_ratio=0.0)  # fmt: skip
    assert "turn" not in _kinds(GuidanceSession(graph, route, settings=old), poses)


def test_a_walker_standing_by_the_destination_has_arrived(
    graph: BuildingGraph, r1_truth: tuple[np.ndarray, np.ndarray]
) -> None:
    """An estimate that lags and stops 0.8 m short of the destination (beyond arrival_m 0.5 m)
    with the walker standing there: the arrival is said once they have stood 1.5 s."""
    t, xy = r1_truth
    route = _r1(graph)
    leg = route.legs[-1]
    assert len(route.legs) == 1
    short = leg.length_m - 0.8
    s_prev = 0.0
    poses = []
    for tt, p in zip(t, xy, strict=True):
        s_prev = leg.project((float(p[0]), float(p[1])), s_prev - 8.0, s_prev + 15.0)[0]
        q = leg.point_at(min(s_prev, short))
        poses.append(GuidancePose(float(tt), (float(q[0]), float(q[1])), position_std_m=0.3))
    end = poses[-1]
    poses += [GuidancePose(end.t_s + 0.1 * k, end.xy_m, position_std_m=0.3) for k in range(1, 40)]
    assert "arrival" in _kinds(GuidanceSession(graph, route), poses)
    off = GuidanceSession(graph, route, settings=GuidanceSettings(arrival_stopped_m=0.0))
    assert "arrival" not in _kinds(off, poses)


@pytest.mark.parametrize("imu_onwards", [True, False])
def test_an_estimate_slipping_back_is_not_the_walker_turning_back(
    graph: BuildingGraph, imu_onwards: bool
) -> None:
    """8 m along R1's first stretch, then the position slides 3 m back while the IMU's direction
    of travel still goes onwards: no wrong-way warning. The same slide with the IMU walking
    back (or no direction given) is the wrong way."""
    route = _r1(graph)
    leg = route.legs[0]
    onwards = math.atan2(leg.tangent_at(1.0)[1], leg.tangent_at(1.0)[0])
    poses = []
    for k in range(140):
        s = 0.1 * k if k <= 80 else 8.0 - 0.05 * (k - 80)  # back 3 m in 6 s
        q = leg.point_at(s)
        back = k > 80
        h = onwards if (not back or imu_onwards) else onwards + math.pi
        poses.append(GuidancePose(0.1 * k, (float(q[0]), float(q[1])), position_std_m=0.3,
                                  travel_heading_rad=h))  # fmt: skip
    kinds = _kinds(GuidanceSession(graph, route), poses)
    assert ("wrong_way" in kinds) != imu_onwards, kinds
    assert "rerouted" not in kinds, kinds
