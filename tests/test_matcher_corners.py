"""The matcher's walked-distance-to-map-arc model at the map's corners (``corner_radius_m``):
a walker rounds a corner on a circle, his place on the map (the nearest point of its line) runs
ahead of the distance he walks there."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.magmap import MagneticMap, build_map
from estimator.matcher import MapMatcher, MatcherSettings
from estimator.quaternion import qabout_z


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
