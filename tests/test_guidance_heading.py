"""The walking direction in guidance (app/guidance/heading.py, GuidancePose.travel_heading_rad):
a walker who turns back is told "turn around" even while the guided position follows the map
onwards; a corner of the route, a drifting IMU heading and a walker turning on the spot are not
walking the wrong way."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.guidance import GuidanceMessage, GuidancePose, GuidanceSession
from app.guidance.heading import TravelHeading, travel_headings
from app.guidance_suite import demo_graph, planned_route
from estimator.sim.building import demo_building
from estimator.sim.walk import simulate_walk


@settings(max_examples=50, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    speed=st.floats(0.4, 2.0),
    x0=st.floats(-50, 50),
    y0=st.floats(-50, 50),
)
def test_a_straight_walk_has_its_own_direction(
    angle: float, speed: float, x0: float, y0: float
) -> None:
    t = np.arange(0.0, 6.0, 0.1)
    xy = np.column_stack([x0 + speed * t * math.cos(angle), y0 + speed * t * math.sin(angle)])
    h = travel_headings(t, xy)
    walked = speed * t
    assert np.all(np.isnan(h[walked < 1.0 - 1e-9]))  # less than a stride walked: none yet
    done = h[walked >= 1.0 + 1e-9]
    assert done.size and np.allclose(np.cos(done - angle), 1.0, atol=1e-9)


def test_standing_has_no_direction_and_it_is_forgotten() -> None:
    th = TravelHeading()
    rng = np.random.default_rng(3)
    for k in range(100):  # a walker standing, the foot shuffling by centimetres
        th.push(0.1 * k, tuple(rng.normal(scale=0.05, size=2)))
        assert th.heading_rad() is None
    th.push(10.0, (2.0, 0.0))  # a metre and more away, but the old positions are over 4 s old
    th.push(16.0, (2.2, 0.0))
    assert th.heading_rad() is None
    th.push(16.5, (3.4, 0.0))
    assert th.heading_rad() == pytest.approx(0.0)


def _guide(poses: list[GuidancePose], route: str = "R1") -> list[GuidanceMessage]:
    b = demo_building()
    g = demo_graph(b)
    s = GuidanceSession(g, planned_route(g, b, route))
    return [m for p in poses for m in s.update(p) if isinstance(m, GuidanceMessage)]


def _turn_back_walk() -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A cane walker on R1 who turns round halfway along the north corridor (x = 20 m) and
    walks back west, at 10 Hz (times, true positions), the position a map follower gives (on
    east along R1, as far as the walker walks back: up to the central corridor junction, 10 m
    on) and the row of the U-turn."""
    w = simulate_walk(demo_building(), "R1", "cane", 11, noiseless=True, with_mts=False)
    t, xy = w.truth.t_s[::20], w.truth.position_m[::20, :2]
    north = np.abs(xy[:, 1] - 40.0) < 0.5
    k = int(np.flatnonzero(north & (xy[:, 0] >= 20.0))[0])
    end = int(np.flatnonzero(north & (xy[:, 0] >= 29.5))[0])
    true_xy = xy[:end].copy()
    true_xy[k:, 0] = 2 * xy[k, 0] - xy[k:end, 0]  # mirrored: west instead of east
    return t[:end], true_xy, xy[:end], k


def test_a_turn_back_is_told_from_the_walking_direction_while_the_position_walks_on() -> None:
    t, true_xy, follower, k = _turn_back_walk()
    heading = travel_headings(t, true_xy)

    def poses(with_heading: bool) -> list[GuidancePose]:
        return [GuidancePose(float(t[i]), (float(follower[i, 0]), float(follower[i, 1])),
                             position_std_m=0.3,
                             travel_heading_rad=(float(heading[i]) if with_heading
                                                 and math.isfinite(heading[i]) else None))
                for i in range(len(t))]  # fmt: skip

    # Without the walking direction the map follower's walk looks right: nothing is told.
    blind = _guide(poses(False))
    assert not [m for m in blind if m.kind in ("wrong_way", "off_route", "rerouted")]
    told = [m for m in _guide(poses(True)) if m.kind == "wrong_way"]
    assert told and told[0].direction == "back" and told[0].t_s > t[k]
    i = int(np.searchsorted(t, told[0].t_s))
    walked_back = float(np.sum(np.linalg.norm(np.diff(true_xy[k : i + 1], axis=0), axis=1)))
    assert walked_back <= 5.0, walked_back


@pytest.mark.parametrize("route", ["R1", "R2", "R3"])
def test_corners_and_a_drifting_imu_heading_are_not_the_wrong_way(route: str) -> None:
    """Every route walked right, guided from positions 1.5 s late (an estimate lagging the
    walker round each corner), with the IMU's direction of travel drifting by up to 60° over
    the walk (most at the turns: a gyro scale error of 8 %) and noisy by 5°: no warning."""
    w = simulate_walk(demo_building(), route, "cane", 4, noiseless=True, with_mts=False)
    t, true_xy = w.truth.t_s[::20], w.truth.position_m[::20, :2]
    h = travel_headings(t, true_xy)
    xy = np.concatenate([np.repeat(true_xy[:1], 15, axis=0), true_xy[:-15]])
    turned = np.concatenate([[0.0], np.abs(np.diff(np.unwrap(np.nan_to_num(h))))])
    drift = 0.08 * np.cumsum(turned) + np.radians(10.0) * t / t[-1]
    drift = np.minimum(drift, np.radians(60.0))
    noisy = h + drift + np.random.default_rng(7).normal(scale=np.radians(5.0), size=h.size)
    poses = [GuidancePose(float(t[i]), (float(xy[i, 0]), float(xy[i, 1])), position_std_m=0.3,
                          travel_heading_rad=None if not math.isfinite(noisy[i])
                          else float(noisy[i]))
             for i in range(len(t))]  # fmt: skip
    said = _guide(poses, route)
    assert not [m.text for m in said if m.kind in ("wrong_way", "off_route", "rerouted")]
    assert said[-1].kind == "arrival"


def test_turning_on_the_spot_is_not_walking_back() -> None:
    """A walker who stops on the route and turns round to orient (the foot turns, the position
    does not move) and then walks on: the direction of travel is none while standing."""
    w = simulate_walk(demo_building(), "R1", "typical", 4, noiseless=True, with_mts=False)
    t, xy = w.truth.t_s[::20], w.truth.position_m[::20, :2]
    k = int(np.searchsorted(t, 30.0))
    hold = np.arange(1, 101) / 10.0  # 10 s standing, centimetres of sway
    rng = np.random.default_rng(1)
    tt = np.concatenate([t[: k + 1], t[k] + hold, t[k + 1 :] + 10.0])
    pp = np.concatenate([xy[: k + 1], xy[k] + rng.normal(scale=0.03, size=(hold.size, 2)),
                         xy[k + 1 :]])  # fmt: skip
    h = travel_headings(tt, pp)
    assert np.all(np.isnan(h[k + 45 : k + 101]))
    poses = [GuidancePose(float(tt[i]), (float(pp[i, 0]), float(pp[i, 1])), position_std_m=0.3,
                          travel_heading_rad=None if not math.isfinite(h[i]) else float(h[i]))
             for i in range(len(tt))]  # fmt: skip
    said = _guide(poses)
    assert not [m.text for m in said if m.kind in ("wrong_way", "off_route", "rerouted")]


def test_the_imu_heading_drift_is_learnt_from_the_route() -> None:
    """An IMU heading error growing steadily to 150° over R2 (beyond the 120° that reads as
    reversed): learnt from the straight stretches walked, it is no warning."""
    w = simulate_walk(demo_building(), "R2", "typical", 4, noiseless=True, with_mts=False)
    t, xy = w.truth.t_s[::20], w.truth.position_m[::20, :2]
    h = travel_headings(t, xy) + np.radians(150.0) * t / t[-1]
    poses = [GuidancePose(float(t[i]), (float(xy[i, 0]), float(xy[i, 1])), position_std_m=0.3,
                          travel_heading_rad=None if not math.isfinite(h[i]) else float(h[i]))
             for i in range(len(t))]  # fmt: skip
    said = _guide(poses, "R2")
    assert not [m.text for m in said if m.kind in ("wrong_way", "off_route", "rerouted")]


@pytest.mark.slow
def test_a_fused_live_session_sends_the_walking_direction() -> None:
    """The live fusion's pose messages carry ``travel_heading_rad``: the direction of travel of
    the IMU-only track, as the suite gives guidance (app.guidance_suite.fused_poses), None
    while standing at the start. (It drifts with the IMU's heading, 50° by the end of this
    walk: guidance learns that offset from the route, GuidanceSettings.travel_offset_walk_m.)"""
    from types import SimpleNamespace

    from app.ingest.fused_session import LiveFusion
    from app.sim_suite import SENSORS, device_calibration, initial_pose, route_map
    from estimator.fusion import FusedEstimator, FusionSettings
    from maps.floor_map import FloorMap, FusionContext

    b = demo_building()
    w = simulate_walk(b, "R1", "typical", 21, SENSORS)
    mmap = route_map(b, "R1", 121, FusionSettings())
    ctx = FusionContext(FloorMap(mmap, []), device_calibration(w), initial_pose(w))
    live = LiveFusion(ctx, None)
    info = SimpleNamespace(id=1, walker_id=None, device_id=None, building_id=None, floor_id=None)
    n, step, got = len(w.samples.t_s), 50, []
    for i in range(0, n, step):
        msg = live.pose_message(info, live.push(w.samples.slice(i, min(n, i + step))), i)
        if msg is not None and msg["final"]:
            got.append((msg["t_s"], msg["travel_heading_rad"]))
    assert got[0][1] is None  # standing at the start
    # The same walk run offline, its IMU-only track at 10 Hz: the same directions.
    st = live.est.settings
    out = FusedEstimator(st, mmap, ctx.mts_calibration, ctx.initial_pose).run(w.samples)
    k = np.arange(0, len(out.t_s), 10)
    ref = travel_headings(out.t_s[k], out.imu_position_m[k, :2])
    j = np.searchsorted(out.t_s[k], [t for t, _ in got], side="right") - 1
    pairs = [(h, ref[i]) for (_, h), i in zip(got, j, strict=True) if h is not None]
    assert len(pairs) > 0.8 * len(got)
    assert all(math.isfinite(r) for _, r in pairs)
    err = np.degrees(np.abs([math.remainder(h - r, math.tau) for h, r in pairs]))
    assert float(np.max(err)) < 10.0, float(np.max(err))


def _reroute_ways(scenario: str, profile: str, seed: int) -> list[tuple[str, str, float]]:
    """A scenario walk that leaves R1 (app.guidance_suite.SCENARIOS), guided from its true
    positions and walking direction: each reroute message's kind and direction said, and the
    angle (deg) between the walker's true direction of travel over the last metre when it is
    said and the new route's first 2 m."""
    from app.guidance_suite import SCENARIOS, with_route

    b = demo_building()
    route, nodes = SCENARIOS[scenario]
    w = simulate_walk(with_route(b, "left", nodes), "left", profile, seed, noiseless=True,
                      with_mts=False)  # fmt: skip
    t, xy = w.truth.t_s[::20], w.truth.position_m[::20, :2]
    h = travel_headings(t, xy)
    g = demo_graph(b)
    s = GuidanceSession(g, planned_route(g, b, route))
    out: list[tuple[str, str, float]] = []
    for i in range(len(t)):
        travel = float(h[i]) if math.isfinite(h[i]) else None
        p = GuidancePose(float(t[i]), (float(xy[i, 0]), float(xy[i, 1])), position_std_m=0.3,
                         travel_heading_rad=travel)  # fmt: skip
        for m in s.update(p):
            if not (isinstance(m, GuidanceMessage) and m.details.get("rerouted")):
                continue
            assert s.route is not None
            leg = s.route.legs[0]
            way = np.subtract(leg.point_at(min(2.0, leg.length_m)), leg.point_at(0.0))
            j = i
            while j > 0 and math.dist(xy[j], xy[i]) < 1.0:
                j -= 1
            walk = xy[i] - xy[j]
            rel = math.atan2(walk[0] * way[1] - walk[1] * way[0], float(walk @ way))
            out.append((m.kind, str(m.direction), math.degrees(rel)))
            # The message's first words are its way: "turn around" only with direction back;
            # "walk forward" (capitalised) only with direction forward.
            text = m.text.split(". ")[-1] if m.kind == "rerouted" else m.text
            assert ("Turn around" in text) == (m.direction == "back"), m.text
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["turn_back", "wrong_turn"])
def test_a_reroute_begins_with_the_way_from_where_the_walker_goes(scenario: str) -> None:
    """Every reroute ("New route", off route, the wrong way) tells the walker first which way
    the new route goes from the way they are walking, as NavCog does: "turn around" when it is
    behind them, "walk forward" only when it is ahead (within 90°) — never "New route. Walk
    forward" to a walker walking back. A walker standing when rerouted is taken to face the
    way they last walked."""
    said = [w for prof in ("cane", "typical", "brisk") for seed in (11, 12)
            for w in _reroute_ways(scenario, prof, seed)]  # fmt: skip
    assert len(said) >= 12 and any(d == "back" for _, d, _ in said)
    bad = [(k, d, round(rel)) for k, d, rel in said
           if (d == "forward" and abs(rel) > 90.0)
           or (d == "back" and abs(rel) < 90.0)]  # fmt: skip
    assert not bad, bad
