"""Where a confirmed stance's zero velocity is applied (k2 of Eq. 13b): its stillest row so far."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator import Estimator, EstimatorSettings
from estimator.kernel import stillest_row_from
from tests.synthetic_walk import make_walk

PROPS = settings(derandomize=True, max_examples=60, deadline=None)


@PROPS
@given(
    rates=st.lists(st.floats(0.0, 10.0), min_size=1, max_size=60),
    data=st.data(),
)
def test_the_stillest_row_is_the_first_least_rate_in_range(
    rates: list[float], data: st.DataObject
) -> None:
    r = np.array(rates + [0.0] * 4)  # rows past n_sw must not be looked at
    n = len(rates)
    j = data.draw(st.integers(0, n - 1))
    k = stillest_row_from(r, j, n)
    assert j <= k < n
    assert r[k] == r[j:n].min()
    assert np.all(r[j:k] > r[k])  # the first on a tie


def test_the_zero_velocity_row_moves_to_the_stillest_and_the_walk_stays_sane() -> None:
    walk = make_walk(rate_hz=200.0, steps=4, rest_s=1.6, seed=8)
    base = EstimatorSettings()
    first = base.with_(zupt=replace(base.zupt, rest_at_stillest=False))
    a = Estimator(base).run(walk.samples)
    b = Estimator(first).run(walk.samples)
    # Stances begin no sooner than with the first row, and as many are found.
    on_a = np.flatnonzero(np.diff(a.stance.astype(int)) == 1)
    on_b = np.flatnonzero(np.diff(b.stance.astype(int)) == 1)
    assert on_a.size == on_b.size >= 4
    assert np.all(on_a >= on_b)
    # The synthetic foot is still through its whole stance, so where in it the zero velocity
    # goes hardly matters: the strides (rotation-free: the estimate's frame is the sensor's)
    # agree within 2 mm, and with the truth's 1.199 m within 2.5 % (both come out
    # 1.176 m: the synthetic swing starts and ends inside the test's window).
    idx = walk.footfall_index
    true = np.linalg.norm(np.diff(walk.position_m[idx, :2], axis=0), axis=1)
    got = [np.linalg.norm(np.diff(p.position_m[idx, :2], axis=0), axis=1) for p in (a, b)]
    assert np.abs(got[0] - got[1]).max() < 0.002, got
    assert np.abs(got[0] / true - 1.0).max() < 0.025, got[0] / true
