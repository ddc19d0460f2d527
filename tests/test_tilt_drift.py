"""The swing's attitude drift removal (``kernel._remove_tilt_drift``): the tilt seen at the new
rest, and the mid-swing tilt the velocity drift shows (``zupt.tilt_from_drift``)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.kernel import _remove_tilt_drift
from estimator.quaternion import qfrom_rotvec, qmatrix

G = 9.80665
PROPS = settings(derandomize=True, max_examples=30, deadline=None)


def _swing(
    bx: float, by: float, n: int = 200, rest: int = 20, dt: float = 0.004
) -> tuple[Any, ...]:
    """A level sensor swinging forward (velocity 0 → 3 m/s → 0) whose estimated attitude carries
    the tilt error ψ(t) = (bx, by) · 4 f (1 − f) (f = t/T: a steady rate), zero at both rests."""
    m = n + rest
    t = dt * np.arange(1, m + 1)
    period = n * dt
    acc_true = np.zeros((m, 3))
    acc_true[:n, 0] = 3.0 * math.pi / period * np.sin(2 * math.pi * t[:n] / period)
    f = np.minimum(t / period, 1.0)
    h = 4 * f * (1 - f)
    q = np.array([qfrom_rotvec(np.array([bx * hk, by * hk, 0.0])) for hk in h])
    sw_acc = acc_true + np.array([0.0, 0.0, G])  # the true attitude is the identity
    sw_rate = np.where(np.arange(m) < n, 5.0, 0.0)
    sw_v = np.zeros((m, 3))
    return t, np.full(m, dt), q, sw_acc, sw_rate, sw_v, n - 1, m, acc_true


def _run(bx: float, by: float, profile: bool) -> tuple[Any, Any, int]:
    t, dt, q, acc, rate, v, j, m, acc_true = _swing(bx, by)
    q_now = q[-1].copy()
    _remove_tilt_drift(
        t, dt, q, acc, rate, v, j, m, j, m, 0.0, np.zeros(3), np.zeros(3), q_now, G, 0.2,
        profile,
    )  # fmt: skip
    return v, q, j


@PROPS
@given(bx=st.floats(-0.05, 0.05), by=st.floats(-0.05, 0.05))
def test_a_mid_swing_tilt_is_found_from_the_drift(bx: float, by: float) -> None:
    v_off, _, j = _run(bx, by, profile=False)
    v_on, q_on, _ = _run(bx, by, profile=True)
    drift_off = math.hypot(v_off[j, 0], v_off[j, 1])
    drift_on = math.hypot(v_on[j, 0], v_on[j, 1])
    # Uncorrected, gravity leaks g ∫ψ dt ≈ 9.8 · (2/3) · 0.8 s · |b| into the velocity.
    assert drift_off > 4.0 * math.hypot(bx, by) - 1e-9
    # Found and taken out: the drift left is second order in the tilt.
    assert drift_on < 0.05 * drift_off + 1e-6, (drift_on, drift_off)
    # The attitudes come back level (the true one), to second order.
    tilts = [np.degrees(math.acos(min(1.0, qmatrix(qr)[2, 2]))) for qr in q_on[: j + 1]]
    assert max(tilts) < 0.1 * np.degrees(math.hypot(bx, by)) + 1e-6


def test_without_the_profile_the_tilt_stays() -> None:
    _, q_off, j = _run(0.03, 0.0, profile=False)
    mid = q_off[j // 2]
    assert np.degrees(math.acos(qmatrix(mid)[2, 2])) > 1.5  # 0.03 rad ≈ 1.7° at mid-swing
