"""The position filter's distance-based process noise (estimator/position.py's module docstring):
no growth standing still, a random walk per metre, the heading and scale errors' (σ d)² across
and along the walked displacement since the last fix, and the bias acting only while moving."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator.position import PositionFilter, PositionFilterSettings

DISTANCE_ONLY = PositionFilterSettings(
    position_noise_m2ps=0.0, bias_noise_m2ps3=0.0, initial_position_std_m=0.1,
    initial_bias_std_mps=0.02,
)  # fmt: skip


def test_standing_still_keeps_the_position_and_its_std() -> None:
    s = replace(DISTANCE_ONLY, position_noise_m2pm=0.06, heading_error_std_rad=0.08,
                scale_error_std=0.04, bias_noise_m2ps2pm=1e-4)  # fmt: skip
    f = PositionFilter(s, np.array([1.0, 2.0]))
    f.x[:, 1] = [0.3, -0.2]  # a learnt bias must not move a walker who stands (u = 0 at stance)
    for _ in range(2000):  # 20 s
        f.predict(np.zeros(2), 0.01)
    np.testing.assert_array_equal(f.position_m, [1.0, 2.0])
    assert f.position_std_m == pytest.approx(0.1 * math.sqrt(2.0), rel=1e-12)
    # The time-based filter (the class's own defaults) grows standing still: the floors.
    g = PositionFilter(PositionFilterSettings(), np.zeros(2))
    std0 = g.position_std_m
    for _ in range(2000):
        g.predict(np.zeros(2), 0.01)
    assert g.position_std_m > std0 + 0.1


def test_heading_and_scale_errors_grow_with_the_distance_squared() -> None:
    sig_psi, sig_k = 0.08, 0.03
    s = replace(DISTANCE_ONLY, heading_error_std_rad=sig_psi, scale_error_std=sig_k)
    f = PositionFilter(s, np.zeros(2))
    f.C[1, 1] = f.C[3, 3] = 0.0  # no bias uncertainty: Q's walked term alone
    P0 = f.C[np.ix_([0, 2], [0, 2])].copy()
    v = np.array([1.2, 0.0])  # walking along x at 1.2 m/s for 10 s: 12 m
    for _ in range(1000):
        f.predict(v, 0.01)
    d = 12.0
    P = f.C[np.ix_([0, 2], [0, 2])] - P0
    np.testing.assert_allclose(P, [[(sig_k * d) ** 2, 0.0], [0.0, (sig_psi * d) ** 2]],
                               rtol=1e-9, atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(f.walked_m, [d, 0.0], rtol=1e-12)
    # Walking a right angle: the heading error is across each leg's share of the displacement.
    g = PositionFilter(s, np.zeros(2))
    g.C[1, 1] = g.C[3, 3] = 0.0
    for u in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        for _ in range(300):
            g.predict(u, 0.01)
    w = np.array([3.0, 3.0])
    lat = np.array([-w[1], w[0]])
    want = sig_psi**2 * np.outer(lat, lat) + sig_k**2 * np.outer(w, w)
    np.testing.assert_allclose(g.C[np.ix_([0, 2], [0, 2])] - P0, want, rtol=1e-9, atol=1e-12)
    # A fix restarts the walked term: the same walk again adds the same variance again.
    g.update(np.zeros(2), 0.2)
    assert np.array_equal(g.walked_m, np.zeros(2))
    before = g.C[np.ix_([0, 2], [0, 2])].copy()
    for _ in range(300):
        g.predict(np.array([1.0, 0.0]), 0.01)
    added = g.C[np.ix_([0, 2], [0, 2])] - before
    np.testing.assert_allclose(added, [[(sig_k * 3) ** 2, 0.0], [0.0, (sig_psi * 3) ** 2]],
                               rtol=1e-9, atol=1e-12)  # fmt: skip


def test_random_walk_per_metre_is_the_same_at_any_speed() -> None:
    s = replace(DISTANCE_ONLY, position_noise_m2pm=0.05)
    out = []
    for speed in (0.5, 1.25):
        f = PositionFilter(s, np.zeros(2))
        f.C[1, 1] = f.C[3, 3] = 0.0
        n = round(10.0 / speed / 0.01)  # 10 m at this speed
        for _ in range(n):
            f.predict(np.array([0.0, speed]), 0.01)
        out.append(f.C[0, 0] - 0.01)
    np.testing.assert_allclose(out, [0.5, 0.5], rtol=1e-9)  # 0.05 m²/m × 10 m on each axis


def test_the_bias_acts_only_on_steps_that_move() -> None:
    s = DISTANCE_ONLY
    f = PositionFilter(s, np.zeros(2))
    f.x[:, 1] = [0.1, 0.0]
    f.predict(np.array([1.0, 0.0]), 0.5)  # moving: x⁻ = d − Δt b + Δt u (Table 2)
    np.testing.assert_allclose(f.position_m, [0.5 - 0.05, 0.0])
    f.predict(np.zeros(2), 0.5)  # stance
    np.testing.assert_allclose(f.position_m, [0.5 - 0.05, 0.0])


def test_a_gauss_markov_bias_stays_bounded_and_decays_with_the_distance_walked() -> None:
    """``bias_correlation_m`` L_b, ``bias_std_mps`` σ_b: per step that moves, ḋ_b ← φ ḋ_b and
    P_bb ← φ² P_bb + σ_b² (1 − φ²), φ = exp(−Δs / L_b); standing still changes neither."""
    s = replace(DISTANCE_ONLY, bias_correlation_m=5.0, bias_std_mps=0.03,
                initial_bias_std_mps=0.2)  # fmt: skip
    f = PositionFilter(s, np.zeros(2))
    f.x[:, 1] = [0.4, -0.2]
    for _ in range(200):  # stance: nothing moves, nothing decays
        f.predict(np.zeros(2), 0.01)
    np.testing.assert_array_equal(f.velocity_bias_mps, [0.4, -0.2])
    for _ in range(1000):  # 10 m along x at 1 m/s
        f.predict(np.array([1.0, 0.0]), 0.01)
    phi = math.exp(-10.0 / 5.0)
    np.testing.assert_allclose(f.velocity_bias_mps, phi * np.array([0.4, -0.2]), rtol=1e-9)
    want = phi**2 * 0.2**2 + 0.03**2 * (1.0 - phi**2)
    np.testing.assert_allclose(f.P[:, 1, 1], [want, want], rtol=1e-9)
    for _ in range(20000):  # 200 m more: the prior's variance, whatever was learnt before
        f.predict(np.array([0.0, 1.0]), 0.01)
    np.testing.assert_allclose(f.P[:, 1, 1], [0.03**2, 0.03**2], rtol=1e-6)
    # Off (L_b = 0): Table 2's random walk, the bias kept.
    g = PositionFilter(DISTANCE_ONLY, np.zeros(2))
    g.x[:, 1] = [0.4, -0.2]
    for _ in range(100):
        g.predict(np.array([1.0, 0.0]), 0.01)
    np.testing.assert_array_equal(g.velocity_bias_mps, [0.4, -0.2])


def test_a_large_learnt_bias_is_trusted_less() -> None:
    """``bias_relative_noise_pm`` q_br: per step that moves Δs, the bias's variance gains
    q_br |ḋ_b|² Δs (a heading error's bias turns with the walk); none standing still."""
    s = replace(DISTANCE_ONLY, bias_relative_noise_pm=0.05)
    grown = []
    for b in (0.0, 0.1, 0.4):
        f = PositionFilter(s, np.zeros(2))
        f.x[:, 1] = [b, 0.0]
        f.C[:] = 0.0  # no uncertainty: what is added is Q's
        for _ in range(100):  # stance first: nothing added
            f.predict(np.zeros(2), 0.01)
        assert np.all(f.C == 0.0)
        f.predict(np.array([1.0, 0.0]), 0.5)  # one 0.5 m step
        grown.append(f.P[0, 1, 1])
        assert f.P[0, 1, 1] == f.P[1, 1, 1]
    np.testing.assert_allclose(grown, [0.0, 0.05 * 0.1**2 * 0.5, 0.05 * 0.4**2 * 0.5], rtol=1e-12)


def test_a_coloured_match_error_state_keeps_the_std_honest() -> None:
    """``match_error_std_m`` σ_e, ``match_error_correlation_m`` L_e: matches every 0.5 m whose
    error is mostly a Gauss–Markov process in the distance walked (as consecutive map matches'
    are) over a random walk per metre. Taken as white (R their whole variance) the filter's
    std is well under its error (it averages an error that does not average out); with the
    state, the error over the std is 1 (Monte Carlo, 200 walks of 20 m, both axes)."""
    sig_e, l_e, sig_v, q_s, step_m = 0.15, 4.0, 0.05, 0.01, 0.5
    base = replace(DISTANCE_ONLY, position_noise_m2pm=q_s, initial_bias_std_mps=1e-6)
    with_state = replace(base, match_error_std_m=sig_e, match_error_correlation_m=l_e)
    rng = np.random.default_rng(7)
    psi = math.exp(-step_m / l_e)
    z2: dict[str, list[float]] = {"white": [], "state": []}
    R = (sig_e**2 + sig_v**2) * np.eye(2)
    for _ in range(200):
        truth = np.zeros(2)
        e = rng.normal(scale=sig_e, size=2)
        fw, fs = PositionFilter(base, truth.copy()), PositionFilter(with_state, truth.copy())
        for _ in range(40):
            truth = truth + [step_m, 0.0]
            u = np.array([step_m, 0.0]) + rng.normal(scale=math.sqrt(q_s * step_m), size=2)
            e = psi * e + rng.normal(scale=sig_e * math.sqrt(1.0 - psi**2), size=2)
            z = truth + e + rng.normal(scale=sig_v, size=2)
            for f in (fw, fs):
                f.predict(u, 1.0)  # 0.5 m in 1 s: Δs = |u| Δt
                f.update_general(z, R)
        for key, f in (("white", fw), ("state", fs)):
            err = f.position_m - truth
            z2[key] += list(err**2 / np.diag(f.C)[[0, 2]])
    nees = {k: float(np.mean(v)) for k, v in z2.items()}
    assert 0.8 < nees["state"] < 1.25, nees  # honest (the mean of 400 χ²₁ has sigma 0.07)
    assert nees["white"] > 2.0, nees  # overconfident without the state
    # Standing still keeps the state (the same place matches the same way).
    f = PositionFilter(with_state, np.zeros(2))
    f.update_general(np.array([0.1, 0.0]), R)
    e0, c0 = f.e.copy(), f.C.copy()
    for _ in range(100):
        f.predict(np.zeros(2), 0.01)
    np.testing.assert_array_equal(f.e, e0)
    np.testing.assert_array_equal(f.C, c0)
