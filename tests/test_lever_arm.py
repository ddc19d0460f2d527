"""Zero velocity at the rolling foot's contact point (``zupt.lever_arm``): the sensor's velocity
R (ω × r), the swing's ends moved to it, and the arm r fitted to the rest rows' acceleration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from app.evaluation import evaluate_recording
from estimator import Estimator, EstimatorSettings
from estimator import kernel as K  # noqa: N812 (the kernel's index constants read K.S_*)
from estimator.pipeline import _params
from estimator.quaternion import qfrom_rotvec, qmatrix, qmul
from estimator.sim.building import demo_building
from estimator.sim.gait import PROFILES, quat_matrix
from estimator.sim.walk import simulate_walk
from estimator.zupt import add_lever_velocity, correct_swing, lever_velocity
from tests.conftest import shared_recording

G = 9.80665


def test_lever_velocity_is_the_rotated_cross_product() -> None:
    q = qfrom_rotvec(np.array([0.3, -0.2, 1.1]))
    w = np.array([0.4, 2.0, -0.7])
    r = np.array([0.06, 0.01, -0.04])
    got = np.array(lever_velocity(q, w[0], w[1], w[2], r))
    np.testing.assert_allclose(got, qmatrix(q) @ np.cross(w, r), atol=1e-15)


def test_added_velocity_moves_the_swing_ends_and_its_displacement() -> None:
    # A swing corrected to rest at both ends, then moved to start at va and end at vb: the
    # ends take those velocities and the stride gains the trapezoid of the added line, (va+vb)/2 T.
    n, dt, t_k1 = 120, 0.005, 10.0
    t = t_k1 + dt * np.arange(1, n + 1, dtype=np.float64)
    dts = np.full(n, dt)
    rng = np.random.default_rng(3)
    v_hat = np.cumsum(rng.normal(0.0, 0.05, (n, 3)), axis=0)
    v = np.empty((n, 3))
    p = np.empty((n, 3))
    p0 = np.array([1.0, -2.0, 0.5])
    correct_swing(t, dts, v_hat, n, t_k1, p0, np.zeros(3), True, v, p)
    v_rest, p_rest = v.copy(), p.copy()
    va = np.array([0.15, 0.02, 0.08])
    vb = np.array([-0.01, 0.03, 0.02])
    length = add_lever_velocity(t, dts, v, p, n, t_k1, p0, va, vb)
    np.testing.assert_allclose(v[-1], vb, atol=1e-12)
    np.testing.assert_allclose(v[0] - v_rest[0], va + (vb - va) * dt / (n * dt), atol=1e-12)
    np.testing.assert_allclose(p[-1] - p_rest[-1], 0.5 * (va + vb) * n * dt, atol=1e-12)
    steps = np.diff(np.vstack([p0, p]), axis=0)[:, :2]
    assert math.isclose(length, float(np.linalg.norm(steps, axis=1).sum()), rel_tol=1e-12)


def _rolling_foot(r: np.ndarray, dt: float, n: int) -> tuple[np.ndarray, ...]:
    """A rigid foot turning about a point fixed on the ground, the sensor at r from it (sensor
    frame): body rates varying on all three axes, the attitude integrated from them, and the
    specific force the sensor reads, ω̇ × r + ω × (ω × r) + Rᵀ g."""
    t = dt * np.arange(n)
    ph = 3.3 * t + 0.4
    w = np.column_stack([0.8 * np.sin(2.1 * t), 2.0 * np.sin(ph), 0.5 * np.cos(1.7 * t)])
    wd = np.column_stack([1.68 * np.cos(2.1 * t), 6.6 * np.cos(ph), -0.85 * np.sin(1.7 * t)])
    q = np.empty((n, 4))
    q[0] = qfrom_rotvec(np.array([0.4, -0.3, 0.2]))
    for k in range(1, n):
        q[k] = qmul(q[k - 1], qfrom_rotvec(0.5 * (w[k - 1] + w[k]) * dt))
    acc = np.empty((n, 3))
    for k in range(n):
        kin = np.cross(wd[k], r) + np.cross(w[k], np.cross(w[k], r))
        acc[k] = kin + qmatrix(q[k]).T @ np.array([0.0, 0.0, G])
    return w, q, acc


def _fit(w: np.ndarray, q: np.ndarray, acc: np.ndarray, dt: float, par: np.ndarray) -> np.ndarray:
    sc = np.zeros(K.N_SC)
    for k in range(w.shape[0]):
        wp = w[k - 1] if k else w[k]
        K._lever_accumulate(sc, wp, w[k], acc[k], q[k], G, dt, True, par[K.P_LEVER_MIN_RATE])
    K._lever_solve(sc, par)
    return sc[K.S_LV_R : K.S_LV_R + 3].copy()


def test_the_fit_finds_the_arm_of_a_rolling_foot() -> None:
    r = np.array([0.065, 0.02, -0.035])
    dt = 0.002
    w, q, acc = _rolling_foot(r, dt, 3000)
    par = _params(EstimatorSettings(), 8)
    par[K.P_LEVER_RIDGE] = 0.0
    np.testing.assert_allclose(_fit(w, q, acc, dt, par), r, atol=5e-4)
    # The ridge pulls the arm in only a little where the rates show it on every axis.
    par[K.P_LEVER_RIDGE] = 0.01
    np.testing.assert_allclose(_fit(w, q, acc, dt, par), r, atol=3e-3)


def test_no_arm_before_enough_rest_nor_one_longer_than_a_foot() -> None:
    dt = 0.002
    par = _params(EstimatorSettings(), 8)
    w, q, acc = _rolling_foot(np.array([0.065, 0.02, -0.035]), dt, 900)  # 1.8 s of rest
    assert par[K.P_LEVER_MIN_S] == 2.0
    np.testing.assert_array_equal(_fit(w, q, acc, dt, par), 0.0)
    w, q, acc = _rolling_foot(np.array([0.3, 0.1, -0.2]), dt, 3000)
    np.testing.assert_array_equal(_fit(w, q, acc, dt, par), 0.0)


def test_a_still_foot_does_not_pull_the_arm_in() -> None:
    # 12 s of standing (gyro noise 3 mrad/s at 400 Hz: its ω̇ is noise of 1.5 rad/s², what the
    # x-io logs show) before 6 s of rolling: the still rows say nothing of r but, fitted, pull
    # it to a third of its length; left out (|ω| under lever_arm_min_rate_radps), they do not.
    r = np.array([0.065, 0.02, -0.035])
    dt = 0.0025
    w, q, acc = _rolling_foot(r, dt, 2400)
    rng = np.random.default_rng(1)
    n0 = 4800
    up = qmatrix(q[0]).T @ np.array([0.0, 0.0, G])
    w = np.vstack([rng.normal(0.0, 0.003, (n0, 3)), w])
    q = np.vstack([np.repeat(q[:1], n0, axis=0), q])
    acc = np.vstack([up + rng.normal(0.0, 0.02, (n0, 3)), acc])
    par = _params(EstimatorSettings(), 8)
    assert par[K.P_LEVER_MIN_RATE] == 1.0
    np.testing.assert_allclose(_fit(w, q, acc, dt, par), r, atol=3e-3)
    par[K.P_LEVER_MIN_RATE] = 0.0
    assert np.linalg.norm(_fit(w, q, acc, dt, par)) < 0.5 * np.linalg.norm(r)


def test_a_simulated_foot_the_fit_finds_its_arm_or_none() -> None:
    # Tuning seed 7 (the sim suite's trials use 1000+), 3DM-GX5-25 noise: the foot that rolls
    # over its toes gets the simulated arm; the one that does not roll gets none, and the lever
    # arm then changes nothing (before the fit left slow rows out it found a 4-6 cm arm there).
    base = EstimatorSettings()
    on = base.with_(zupt=replace(base.zupt, lever_arm=True))
    for rolling in (True, False):
        prof = replace(PROFILES["typical"], rolling_foot=rolling)
        w = simulate_walk(demo_building(), "R2", prof, 7, "gx5")
        est = Estimator(on)
        poses = est.run(w.samples)
        got = est._arrays["sc"][K.S_LV_R : K.S_LV_R + 3]
        if rolling:
            true = quat_matrix(w.plan.mount_q[None, :])[0].T @ np.asarray(prof.toe_lever_m)
            np.testing.assert_allclose(got, true, atol=0.006)
        else:
            np.testing.assert_array_equal(got, 0.0)
            off = Estimator(base).run(w.samples)
            np.testing.assert_array_equal(poses.position_m, off.position_m)


def test_rows_not_at_rest_do_not_enter_the_fit() -> None:
    dt = 0.002
    w, q, acc = _rolling_foot(np.array([0.065, 0.02, -0.035]), dt, 500)
    sc = np.zeros(K.N_SC)
    for k in range(1, w.shape[0]):
        K._lever_accumulate(sc, w[k - 1], w[k], acc[k], q[k], G, dt, k % 2 == 0, 0.0)
    # Every pair of consecutive rows has one row in swing: nothing is gathered.
    assert sc[K.S_LV_TIME] == 0.0
    np.testing.assert_array_equal(sc[K.S_LV_N : K.S_LV_C + 3], 0.0)


def test_on_a_real_walk_the_strides_lengthen() -> None:
    # SensorConnectData_34's strides are 4 % short of the footprints' with the zero velocity at
    # the sensor; at the contact point the heel-off's ω × r (0.1-0.2 m/s) is no longer cut.
    rec = shared_recording("SensorConnectData_34")
    base = EstimatorSettings()
    off = evaluate_recording(rec, base)
    on = evaluate_recording(rec, base.with_(zupt=replace(base.zupt, lever_arm=True)))
    assert off.path_ratio is not None and on.path_ratio is not None
    assert on.path_ratio > off.path_ratio + 0.02
    assert on.mean_error_m is not None and off.mean_error_m is not None
    assert on.mean_error_m < off.mean_error_m


def test_the_legs_split_cuts_the_turns_out_of_the_straight_legs() -> None:
    # bench/lever_arm.py --legs: stride k goes from footfall k to k + 1. A leg with wiggles under
    # the 8° a stride, a U-turn over three strides, a leg with a swerve out and back (turning
    # strides, 0° in all: still the leg), a 92° turn in one stride, and a last leg.
    from bench.lever_arm import pieces

    heading_deg = [0, 3, -2, 1, 0, 2, 60, 120, 180, 180, 168, 180, 181, 179, 90, 90, 91, 89]
    h = np.radians(np.array(heading_deg, dtype=np.float64))
    ref = np.vstack([[0.0, 0.0], np.cumsum(np.c_[np.cos(h), np.sin(h)] * 1.4, axis=0)])
    got = [(kind, a, b) for kind, a, b, _ in pieces(ref)]
    assert got == [
        ("leg", 0, 5), ("turn", 6, 8), ("leg", 9, 13), ("turn", 14, 14), ("leg", 15, 17)
    ]  # fmt: skip
    turned = [round(t) for *_, t in pieces(ref)]
    assert turned[1] == 178 and turned[3] == -89 and turned[2] == -1
