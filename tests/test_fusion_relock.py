"""FusedEstimator's decision logic on crafted matches: the honest match sigma (map placement and
misfit added to the matcher's figure), the re-lock rule after an uncertain spell (a match is
fused only once the next ones agree with it), the foot's lateral offset from the body, and the
re-lock state through snapshot/restore."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from estimator.matcher import Match
from tests.fusion_support import short_map


def _match(mmap: MagneticMap, d_m: float, s_m: float, direction: int = 1, cost: float = 0.01,
           std_m: float = 0.05) -> Match:  # fmt: skip
    index = float(np.interp(s_m, mmap.s_m, np.arange(len(mmap))))
    return Match(d_m, index, s_m, mmap.xy_at(index), direction, cost, 0.9, "prior", True, "",
                 std_m=std_m)  # fmt: skip


def _estimator(**kw: Any) -> FusedEstimator:
    mmap = short_map()
    xy = mmap.xy_at(200.0)
    return FusedEstimator(replace(FusionSettings(), **kw), mmap, None, (xy[0], xy[1], 0.0))


def _make_uncertain(fe: FusedEstimator, std_m: float = 1.5) -> None:
    assert fe.filter is not None
    fe.filter.C[0, 0] = fe.filter.C[2, 2] = std_m**2
    assert fe.filter.position_std_m > fe.settings.uncertain_std_m


def test_match_std_adds_the_map_and_the_misfit_to_the_matchers_own() -> None:
    fe = _estimator(map_std_m=0.18, cost_std_m=2.0)
    assert fe.map is not None
    m = _match(fe.map, 10.0, 20.0, cost=0.1, std_m=0.05)
    assert math.isclose(fe._match_std(m), math.hypot(0.05, 0.18 + 2.0 * 0.1))
    # Off: the matcher's figure, floored at min_match_std_m.
    off = _estimator(map_std_m=0.0, cost_std_m=0.0)
    assert off._match_std(m) == 0.05
    assert off._match_std(replace(m, std_m=0.01)) == off.settings.min_match_std_m


def test_an_uncertain_filter_waits_for_a_second_agreeing_match() -> None:
    fe = _estimator(relock_matches=2)
    mmap = fe.map
    assert mmap is not None
    _make_uncertain(fe)
    fe._fuse_match(_match(mmap, 10.0, 20.0), 10.0)
    assert fe._counts["fused"] == 0 and fe._counts["held"] == 1
    # 1 m walked, 2.5 m further along the map: not the same walk.
    fe._fuse_match(_match(mmap, 11.0, 22.5), 11.0)
    assert fe._counts["fused"] == 0 and fe._counts["held"] == 2
    # 1 m walked, 1.1 m further along the map than that one: agrees, fused.
    fe._fuse_match(_match(mmap, 12.0, 23.6), 12.0)
    assert fe._counts["fused"] == 1
    assert fe.filter is not None and fe.filter.position_std_m < 1.5 * math.sqrt(2)


def test_a_confident_filter_fuses_at_once_and_one_match_relock_is_the_old_rule() -> None:
    fe = _estimator(relock_matches=2)
    assert fe.map is not None
    # Confident from the known start; the MTS mts_ahead_m ahead of the start.
    s0 = float(fe.map.s_m[200]) + fe.settings.mts_ahead_m
    fe._fuse_match(_match(fe.map, 10.0, s0), 10.0)
    assert fe._counts["fused"] == 1
    one = _estimator(relock_matches=1)
    assert one.map is not None
    _make_uncertain(one)
    one._fuse_match(_match(one.map, 10.0, 20.0), 10.0)
    assert one._counts["fused"] == 1


def test_matches_walking_opposite_ways_do_not_agree() -> None:
    fe = _estimator(relock_matches=2)
    assert fe.map is not None
    _make_uncertain(fe)
    fe._fuse_match(_match(fe.map, 10.0, 20.0, direction=1), 10.0)
    fe._fuse_match(_match(fe.map, 11.0, 19.0, direction=-1), 11.0)
    assert fe._counts["fused"] == 0


@settings(max_examples=30, deadline=None)
@given(walked=st.floats(0.3, 3.0), slip=st.floats(-1.0, 1.0))
def test_two_matches_agree_exactly_when_their_places_follow_the_walk(
    walked: float, slip: float
) -> None:
    fe = _estimator(relock_matches=2)
    assert fe.map is not None
    _make_uncertain(fe)
    tol = fe.settings.relock_tolerance_m + 0.05 * walked
    fe._fuse_match(_match(fe.map, 10.0, 20.0), 10.0)
    fe._fuse_match(_match(fe.map, 10.0 + walked, 20.0 + walked + slip), 10.0 + walked)
    if abs(slip) > tol + 1e-6:
        assert fe._counts["fused"] == 0
    elif abs(slip) < tol - 1e-6:
        assert fe._counts["fused"] + fe._counts["gated"] == 1


def test_the_foot_is_placed_right_of_the_walking_direction() -> None:
    lat = _estimator(foot_lateral_m=0.09)
    none = _estimator(foot_lateral_m=0.0)
    assert lat.map is not None
    for direction in (1, -1):
        m = _match(lat.map, 10.0, 20.0, direction=direction)
        off = lat._foot_from_match(m, 10.0) - none._foot_from_match(m, 10.0)
        t = lat._map_tangent(m.index) * direction
        assert math.isclose(float(np.hypot(*off)), 0.09, rel_tol=1e-9)
        assert float(t[0] * off[1] - t[1] * off[0]) < 0.0  # to the right of the walk


def test_the_relock_state_survives_snapshot_and_restore() -> None:
    fe = _estimator(relock_matches=3)
    assert fe.map is not None
    _make_uncertain(fe)
    fe._fuse_match(_match(fe.map, 10.0, 20.0), 10.0)
    fe._fuse_match(_match(fe.map, 11.0, 21.0), 11.0)
    back = FusedEstimator.restore(fe.snapshot())
    assert list(back._relock) == list(fe._relock) and len(back._relock) == 2
    back._fuse_match(_match(fe.map, 12.0, 22.0), 12.0)
    assert back._counts["fused"] == 1


def _fuse_where_the_filter_is(fe: FusedEstimator, d_m: float, s_m: float) -> None:
    """Fuse a match at walked distance ``d_m`` with the filter moved to the foot it implies
    (no innovation: it cannot be gated)."""
    assert fe.map is not None and fe.filter is not None
    m = _match(fe.map, d_m, s_m)
    fe.filter.x[:, 0] = fe._foot_from_match(m, d_m)
    fe._fuse_match(m, d_m)


def test_a_relock_stays_unconfirmed_until_a_match_a_window_later() -> None:
    fe = _estimator(relock_matches=1, relock_confirm_m=8.0, relock_confirm_first=True)
    assert fe.map is not None
    _make_uncertain(fe)
    _fuse_where_the_filter_is(fe, 10.0, 20.0)
    assert fe._counts["fused"] == 1 and fe._relock_at_m == 10.0
    assert fe.filter is not None and fe.filter.position_std_m <= fe.settings.uncertain_std_m
    # Confident again, but 4 m on the window still shares half of the re-locking one's.
    _fuse_where_the_filter_is(fe, 14.0, 24.0)
    assert fe._counts["fused"] == 2 and fe._relock_at_m == 10.0
    back = FusedEstimator.restore(fe.snapshot())
    assert back._relock_at_m == 10.0
    for e in (fe, back):
        _fuse_where_the_filter_is(e, 18.0, 28.0)  # a window on: confirmed
        assert math.isnan(e._relock_at_m)
    # Off: nothing is held back.
    off = _estimator(relock_matches=1, relock_confirm_m=0.0)
    _make_uncertain(off)
    _fuse_where_the_filter_is(off, 10.0, 20.0)
    assert math.isnan(off._relock_at_m)


def test_the_first_lock_of_a_known_start_is_not_held_but_a_later_relock_is() -> None:
    """``relock_confirm_first`` False (the default): the first match fused after a known start
    is taken as confirmed (the start placed the filter); a re-lock after it is held as before,
    also after a snapshot."""
    fe = _estimator(relock_matches=1, relock_confirm_m=8.0)
    assert not fe.settings.relock_confirm_first
    _make_uncertain(fe)
    _fuse_where_the_filter_is(fe, 10.0, 20.0)
    assert fe._counts["fused"] == 1 and math.isnan(fe._relock_at_m)
    fe = FusedEstimator.restore(fe.snapshot())  # the last fused match's distance is kept
    assert fe._fused_at_m == 10.0
    _make_uncertain(fe)
    _fuse_where_the_filter_is(fe, 30.0, 40.0)
    assert fe._relock_at_m == 30.0
    # An unknown start's first lock is never a known start's.
    mmap = short_map()
    un = FusedEstimator(replace(FusionSettings(), relock_matches=1), mmap, None, None)
    un._place(mmap.xy_at(200.0), 0.0)
    _make_uncertain(un)
    _fuse_where_the_filter_is(un, 10.0, 20.0)
    assert un._relock_at_m == 10.0
