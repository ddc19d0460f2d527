"""The position filter's learnt velocity bias turns with the walk (``turn_velocity_bias``): what the
matches teach it is mostly the IMU track's heading error ψ J v, which turns with v, so after a
corner it must point the same way relative to the walk as before it, not the same way on the
floor (where it would push the estimate across the new leg)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator.fusion import FusedEstimator, FusionSettings
from estimator.fusion.batches import _Anchor
from estimator.position import PositionFilter
from tests.fusion_support import short_map


def test_rotating_the_bias_turns_its_mean_and_covariance_and_leaves_the_position() -> None:
    f = PositionFilter(position_m=np.array([1.0, 2.0]))
    f.x[:, 1] = [0.1, -0.05]
    f.C[1, 1], f.C[3, 3], f.C[1, 3] = 0.04, 0.01, 0.0  # bias variance larger along x
    f.C[3, 1] = f.C[1, 3]
    f.C[0, 1] = f.C[1, 0] = 0.002  # x position with x bias
    before = f.C.copy()
    f.rotate_velocity_bias(math.pi / 2)
    np.testing.assert_allclose(f.velocity_bias_mps, [0.05, 0.1], atol=1e-15)
    np.testing.assert_array_equal(f.position_m, [1.0, 2.0])
    assert f.C[1, 1] == pytest.approx(0.01) and f.C[3, 3] == pytest.approx(0.04)
    assert f.C[0, 3] == pytest.approx(0.002) and f.C[0, 1] == pytest.approx(0.0, abs=1e-15)
    for i, j in ((0, 0), (2, 2), (0, 2)):  # the positions' block is untouched
        assert f.C[i, j] == before[i, j]
    f.rotate_velocity_bias(-math.pi / 2)
    np.testing.assert_allclose(f.C, before, atol=1e-15)


def _walked(fe: FusedEstimator, pts: list[tuple[float, float]]) -> None:
    """Give the estimator stance anchors along the points (estimator frame) and put its last
    MTS sample's arc at their end."""
    arc = 0.0
    prev = None
    for k, p in enumerate(pts):
        xy = np.array(p, dtype=np.float64)
        if prev is not None:
            arc += float(np.hypot(*(xy - prev)))
        fe._anchors.append(_Anchor(float(k), np.array([1.0, 0.0, 0.0, 0.0]), arc, xy, 0.0))
        fe._anchor_t.append(float(k))
        prev = xy
    fe._dm_d = arc


@pytest.mark.parametrize("turn", [1, -1])
def test_the_bias_keeps_its_direction_relative_to_the_walk_round_a_corner(turn: int) -> None:
    mmap = short_map()
    xy = mmap.xy_at(200.0)
    for on in (True, False):
        fe = FusedEstimator(replace(FusionSettings(), turn_velocity_bias=on), mmap, None,
                            (xy[0], xy[1], 0.0))  # fmt: skip
        assert fe.filter is not None
        leg = [(0.7 * k, 0.0) for k in range(6)]  # walking +x
        _walked(fe, leg)
        fe._turn_velocity_bias()
        fe.filter.x[:, 1] = [-0.04, 0.02]  # learnt on that leg: back and to the left
        # Round the corner: the next leg walks +y (turn 1, a left turn) or -y (a right one).
        _walked(fe, [(3.5, 0.7 * turn * k) for k in range(1, 6)])
        fe._anchors[:] = fe._anchors[-5:]
        fe._anchor_t[:] = fe._anchor_t[-5:]
        fe._anchor_arcs.clear()
        fe._dm_d = fe._anchors[-1].arc_m
        fe._turn_velocity_bias()
        b = fe.filter.velocity_bias_mps
        if on:  # back along the new leg and to its left, as before
            np.testing.assert_allclose(b, [-0.02 * turn, -0.04 * turn], atol=1e-12)
        else:
            np.testing.assert_allclose(b, [-0.04, 0.02], atol=0)
