"""The matcher's walked-distance-to-map-arc model at the map's corners (``corner_radius_m``):
a walker rounds a corner on a circle, his place on the map (the nearest point of its line) runs
ahead of the distance he walks there."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.magmap import MagneticMap, build_map
from estimator.matcher import MapMatcher, MatcherSettings, corner_radius_on_track
from estimator.quaternion import qabout_z
from estimator.types import FloatArray


def _line_map(xy: np.ndarray) -> MagneticMap:
    """A map along a polyline (K, 2), a smooth made-up field (only the geometry matters)."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.linspace(0.0, s[-1], int(s[-1] / 0.05) + 1)
    pos = np.column_stack([np.interp(grid, s, xy[:, 0]), np.interp(grid, s, xy[:, 1]),
                           np.ones_like(grid)])  # fmt: skip
    B = np.column_stack([20 + np.sin(grid), 5 + np.cos(0.7 * grid), -40 + 0 * grid])
    q = np.tile(qabout_z(0.0), (grid.shape[0], 1))
    return build_map(pos, B, q, None, spacing_m=0.1)


def _matcher(mmap: MagneticMap, radius_m: float = 1.0) -> MapMatcher:
    return MapMatcher(MatcherSettings(features="rotation_free", corner_radius_m=radius_m), mmap)


def test_a_right_angle_corner_is_walked_shorter_than_its_map() -> None:
    mmap = _line_map(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    mt = _matcher(mmap)
    assert mt._warp is not None
    s_k, w_k = mt._warp
    assert np.all(np.diff(s_k) > 0) and np.all(np.diff(w_k) > 0)
    # Through a 90° corner of radius 1 m the walker covers π/2 m of the map's 2 m.
    assert s_k[-1] - w_k[-1] == pytest.approx(2.0 - math.pi / 2, abs=0.02)
    # 10 m walked back from the end: 9 m of the second leg, then 1 m into the arc (0.571 rad
    # of its 90° from the first leg, before the bisector): the place is on the first leg at
    # 9 + sin(0.571) m from the start, 10.46 m of map behind the end.
    back = mt._map_arc_back(np.array([-10.0, -5.0, 0.0]), len(mmap) - 1.0, 1)
    assert back[0] == pytest.approx(-(mmap.s_m[-1] - 9.0 - math.sin(math.pi / 2 - 1.0)), abs=0.03)
    assert back[1] == pytest.approx(-5.0, abs=1e-6)  # still on the straight second leg
    assert back[2] == pytest.approx(0.0, abs=1e-9)
    # Walking the map the other way, from its start: the same corner, mirrored.
    fwd = mt._map_arc_back(np.array([-10.0]), 0.0, -1)
    assert fwd[0] == pytest.approx(-(10.0 + 1.0 - math.sin(math.pi / 2 - 1.0)), abs=0.03)


def test_straight_and_curved_lines_and_turn_arounds_are_not_rounded() -> None:
    straight = _matcher(_line_map(np.array([[0.0, 0.0], [20.0, 0.0]])))
    assert straight._warp is not None
    s_k, w_k = straight._warp
    np.testing.assert_allclose(s_k - s_k[0], w_k, atol=1e-9)
    # A line that curves (a quarter circle of 6 m radius): the walker follows it.
    ang = np.linspace(0.0, math.pi / 2, 200)
    curve = _matcher(_line_map(np.column_stack([6 * np.sin(ang), 6 - 6 * np.cos(ang)])))
    assert curve._warp is not None
    assert curve._warp[0][-1] - curve._warp[1][-1] == pytest.approx(0.0, abs=1e-6)
    # A turn back (170°) is walked to its node, not rounded.
    back = _matcher(_line_map(np.array([[0.0, 0.0], [10.0, 0.0], [0.2, 1.7]])))
    assert back._warp is not None
    assert back._warp[0][-1] - back._warp[1][-1] == pytest.approx(0.0, abs=1e-6)
    # Off: no model, a walked metre is a metre of map.
    assert _matcher(_line_map(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])), 0.0)._warp is None


def _rounded_track(
    radius_m: float, turn_rad: float, leg_m: float = 6.0
) -> tuple[tuple[FloatArray, FloatArray], float]:
    """A walk along a leg, round a corner of ``turn_rad`` (+ left) on ``radius_m``, along the
    next leg: (walked distance every 0.05 m, position (N, 2)), the bisector's walked distance."""
    th = abs(turn_rad)
    side = 1.0 if turn_rad > 0 else -1.0
    w: FloatArray = np.arange(0.0, 2 * leg_m + radius_m * th, 0.05, dtype=np.float64)
    tan_len = radius_m * math.tan(0.5 * th)
    a = leg_m - tan_len  # the arc starts here
    pts: list[tuple[float, float]] = []
    for u in w.tolist():
        if u <= a:
            pts.append((u, 0.0))
        elif u <= a + radius_m * th:
            phi = (u - a) / radius_m
            pts.append((a + radius_m * math.sin(phi), side * radius_m * (1 - math.cos(phi))))
        else:
            v = u - a - radius_m * th
            x0, y0 = a + radius_m * math.sin(th), side * radius_m * (1 - math.cos(th))
            pts.append((x0 + v * math.cos(th), y0 + side * v * math.sin(th)))
    return (w, np.array(pts) @ np.array([[0.6, 0.8], [-0.8, 0.6]])), a + 0.5 * radius_m * th


@pytest.mark.parametrize("radius_m", [0.0, 0.4, 1.0, 1.8])
@pytest.mark.parametrize("turn_deg", [60.0, 90.0, -90.0, 120.0])
def test_the_radius_is_read_off_the_walkers_track(radius_m: float, turn_deg: float) -> None:
    st = MatcherSettings()
    track, t_v = _rounded_track(radius_m, math.radians(turn_deg))
    r = corner_radius_on_track(track, t_v, math.radians(turn_deg), 4.0, 4.0, track[0][-1], st)
    assert r == pytest.approx(radius_m, abs=0.03)
    # The bisector placed 0.2 m off (the prior's error) moves it little.
    r2 = corner_radius_on_track(track, t_v + 0.2, math.radians(turn_deg), 4.0, 4.0,
                                track[0][-1], st)  # fmt: skip
    assert r2 == pytest.approx(radius_m, abs=0.1)


def test_no_clear_turn_on_the_track_keeps_the_default() -> None:
    st = MatcherSettings()
    track, t_v = _rounded_track(1.0, math.radians(90.0))
    end = track[0][-1]
    # The track turns the other way, or not at all: no radius from it.
    assert corner_radius_on_track(track, t_v, math.radians(-90.0), 4.0, 4.0, end, st) is None
    straight, _ = _rounded_track(1.0, 0.0)
    assert corner_radius_on_track(straight, t_v, math.radians(90.0), 4.0, 4.0, end, st) is None
    # The corner is being walked (its way out not yet on the track): no radius yet.
    assert corner_radius_on_track(track, t_v, math.radians(90.0), 4.0, 4.0, t_v + 0.3, st) is None


def test_a_matcher_rounds_each_corner_at_the_tracks_radius() -> None:
    mmap = _line_map(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    mt = _matcher(mmap)
    (w, xy), t_v = _rounded_track(1.8, math.radians(90.0), 8.0)
    # The window's end 3 m past the bisector, walking along the map.
    d = t_v + 3.0
    sel = w <= d
    end = float(np.interp(10.0 + 1.8 + 3.0 - 1.8 * math.pi / 4, mmap.s_m,
                          np.arange(len(mmap))))  # fmt: skip
    warp = mt._warp_for(d, end, 1, (w[sel], xy[sel]))
    assert warp is not None and warp is not mt._warp
    s_k, w_k = warp
    # Through the corner the walker covers 1.8 π/2 m of the map's 3.6 m.
    assert s_k[-1] - w_k[-1] == pytest.approx(1.8 * (2.0 - math.pi / 2), abs=0.03)
    # Without a track: the default radius.
    assert mt._warp_for(d, end, 1, None) is mt._warp


@pytest.mark.parametrize("corner", [(10.0, 10.0), (10.0, -10.0)])  # a left and a right turn
def test_the_rounded_place_is_on_the_walkers_circle(corner: tuple[float, float]) -> None:
    """``rounded_place``: where a walker rounding the corner on 1 m is when his place (the
    nearest point of the map's line) is at a map arc; on the circle, inside the corner."""
    mmap = _line_map(np.array([[0.0, 0.0], [10.0, 0.0], list(corner)]))
    mt = _matcher(mmap)
    assert mt.rounded_place(5.0) is None and mt.rounded_place(15.0) is None  # the straights
    centre = np.array([9.0, math.copysign(1.0, corner[1])])  # tangent to both legs, r 1 m
    for s in (9.05, 9.3, 9.6, 9.9, 10.0, 10.1, 10.4, 10.7, 10.95):
        got = mt.rounded_place(s)
        assert got is not None
        p, t = got
        assert float(np.linalg.norm(p - centre)) == pytest.approx(1.0, abs=0.01)
        assert float(np.linalg.norm(t)) == pytest.approx(1.0, abs=1e-9)
        assert abs(float(t @ (p - centre))) < 0.02  # tangent to the circle
        near_first = s <= 10.0
        if abs(s - 10.0) >= 1.0 - math.sin(math.pi / 4) + 0.01:  # a point of the circle is nearest
            arc = p[0] if near_first else 10.0 + abs(p[1])
            assert arc == pytest.approx(s, abs=0.02)
    # Next to the vertex no point of the circle is nearest: the bisector, 0.41 m inside.
    p, _ = mt.rounded_place(10.0)  # type: ignore[misc]
    vertex = np.array([10.0, 0.0])
    assert float(np.linalg.norm(p - vertex)) == pytest.approx(math.sqrt(2.0) - 1.0, abs=0.01)
    # No corner model, no rounded place.
    assert _matcher(mmap, radius_m=0.0).rounded_place(10.0) is None
