"""The fusion's fast paths against straightforward references kept here: the position filter's
batched time update (``PositionFilter.predict_track``) against its matrix form (``predict``, row
by row, as the fusion called it), the rigid DTW's cost table against the row-by-row sums, and
FusedEstimator pushed in 1-, 20- and 4096-sample chunks (which must agree bit for bit)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator.position import PositionFilter, PositionFilterSettings


def _row_by_row(f: PositionFilter, t: np.ndarray, xy: np.ndarray, t0: float, xy0: np.ndarray,
                R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:  # fmt: skip
    """The fusion's loop before ``predict_track``: one matrix-form ``predict`` per row."""
    pos, std = np.empty((len(t), 2)), np.empty(len(t))
    for j in range(len(t)):
        dt = float(t[j]) - t0
        if dt > 0.0:
            f.predict(R @ (xy[j] - xy0) / dt, dt)
            t0, xy0 = float(t[j]), xy[j].copy()
        pos[j], std[j] = f.position_m, f.position_std_m
    return pos, std, t0, xy0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 60), coupled=st.booleans(),
       repeat_t=st.booleans())  # fmt: skip
def test_predict_track_equals_predict_row_by_row(seed: int, n: int, coupled: bool,
                                                 repeat_t: bool) -> None:  # fmt: skip
    rng = np.random.default_rng(seed)
    l_e = float(rng.choice([0.0, rng.uniform(0.2, 10.0)]))  # the match error's correlation, m
    s = PositionFilterSettings(position_noise_m2ps=float(rng.uniform(0, 0.1)),
                               bias_noise_m2ps3=float(rng.uniform(0, 1e-3)),
                               position_noise_m2pm=float(rng.uniform(0, 0.05)),
                               bias_noise_m2ps2pm=float(rng.uniform(0, 1e-3)),
                               heading_error_std_rad=float(rng.uniform(0, 0.2)),
                               scale_error_std=float(rng.uniform(0, 0.1)),
                               bias_correlation_m=float(rng.choice([0.0, rng.uniform(0.2, 20)])),
                               bias_std_mps=float(rng.uniform(0, 0.1)),
                               bias_relative_noise_pm=float(rng.uniform(0, 0.5)),
                               match_error_std_m=float(rng.choice([0.0, rng.uniform(0.05, 0.3)])),
                               match_error_correlation_m=l_e)  # fmt: skip
    a, b = PositionFilter(s, rng.normal(size=2)), PositionFilter(s, rng.normal(size=2))
    b.x = a.x.copy()
    a.walked_m = rng.normal(size=2)  # walked since a fix before this track (Q's V(w) term)
    b.walked_m = a.walked_m.copy()
    if coupled:  # an anisotropic match couples the axes (the covariance is kept whole)
        R = np.array([[0.04, 0.03], [0.03, 0.09]])
        z = rng.normal(size=2)
        a.update_general(z, R)
        b.update_general(z, R)
    a.x[:, 1] = b.x[:, 1] = rng.normal(scale=0.05, size=2)
    t = np.cumsum(rng.uniform(0.001, 0.02, size=n)) + 10.0
    if repeat_t and n > 2:
        t[n // 2] = t[n // 2 - 1]  # a repeated time stamp is held, as the loop held it
    xy = np.cumsum(rng.normal(scale=0.01, size=(n, 2)), axis=0)
    if n > 3:  # a stance: rows that do not move (the bias does not act on them)
        xy[n // 3 : n // 3 + 2] = xy[n // 3 - 1]
    ang, k = float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0.9, 1.1))
    rot = k * np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    t0, xy0 = 10.0 - 0.005, np.zeros(2)
    ref_pos, ref_std, ref_t, ref_xy = _row_by_row(a, t, xy, t0, xy0, rot)
    pos, std, last = b.predict_track(t, xy, t0, xy0, rot)
    # Equal up to rounding: the matrix form's products may use fused multiply-adds.
    np.testing.assert_allclose(pos, ref_pos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(std, ref_std, rtol=1e-12, atol=0)
    np.testing.assert_allclose(b.C, a.C, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.walked_m, a.walked_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.e, a.e, rtol=0, atol=1e-12)
    assert last >= 0 and float(t[last]) == ref_t
    np.testing.assert_array_equal(xy[last], ref_xy)


def test_predict_track_holds_rows_without_time_and_refuses_wrong_shapes() -> None:
    f = PositionFilter(PositionFilterSettings(), np.zeros(2))
    C0 = f.C.copy()
    pos, std, last = f.predict_track(np.array([1.0, 1.0]), np.ones((2, 2)), 1.0, np.zeros(2),
                                     np.eye(2))  # fmt: skip
    assert last == -1 and np.array_equal(f.C, C0) and np.array_equal(pos, np.zeros((2, 2)))
    assert np.all(std == math.sqrt(C0[0, 0] + C0[2, 2]))
    with pytest.raises(ValueError, match=r"track_m must be \(N, 2\)"):
        f.predict_track(np.zeros(3), np.zeros((3, 3)), 0.0, np.zeros(2), np.eye(2))


def _banded_row_by_row(x: np.ndarray, y: np.ndarray, band: int) -> np.ndarray:
    """D(N, a) over anchors a and offsets j (M, 2 band + 1): the DTW's loop as it was, one
    padded cost row per query sample (the reference for the cost table)."""
    N, M, J = x.shape[0], y.shape[0], 2 * band + 1
    pad = np.full(M + N + 2 * band, math.inf)

    def row(n: int) -> np.ndarray:
        c = pad.copy()
        d = y - x[n]
        c[band : band + M] = np.einsum("mk,mk->m", d, d)
        out: np.ndarray = np.lib.stride_tricks.sliding_window_view(c[n : n + M + 2 * band], J)
        return out

    c0 = row(0)
    D = np.full((M, J), math.inf)
    D[:, band] = c0[:, band]
    for j in range(band + 1, J):
        D[:, j] = D[:, j - 1] + c0[:, j]
    for n in range(1, N):
        c = row(n)
        best = D.copy()
        if band:
            np.minimum(best[:, :-1], D[:, 1:], out=best[:, :-1])
        D = best + c
        for j in range(1, J):
            np.minimum(D[:, j], D[:, j - 1] + c[:, j], out=D[:, j])
    return D


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), band=st.integers(0, 3))
def test_banded_dtw_equals_the_row_by_row_loop_bit_for_bit(seed: int, band: int) -> None:
    from estimator.dtw import banded_subsequence_dtw

    rng = np.random.default_rng(seed)
    k, n = int(rng.integers(1, 7)), int(rng.integers(1, 60))
    m = int(rng.integers(n, 300))
    q, r = rng.normal(size=(n, k)), rng.normal(size=(m, k))
    got = banded_subsequence_dtw(q, r, None, band, None, 5)
    D = _banded_row_by_row(q, r, band)  # no weights: the features as given
    profile = np.full(m, math.inf)
    for j in range(2 * band + 1):
        b = np.arange(m) + n - 1 + j - band
        ok = (b >= 0) & (b < m)
        np.minimum.at(profile, b[ok], D[ok, j])
    np.testing.assert_array_equal(got.profile, profile)


def test_fused_poses_do_not_depend_on_the_push_size() -> None:
    """1-, 20- and 4096-sample pushes: the same poses, matches and diagnostics, bit for bit
    (the MTS samples are processed in batches of whatever each push makes ready). The first
    45 s of route R1 with the sim suite's map (matches accepted and fused, the yaw corrections
    moving mid-batch; an unknown start placed by them)."""
    from app.sim_suite import device_calibration, initial_pose, route_map
    from estimator.fusion import FusedEstimator, FusedPoseBatch
    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    b = demo_building()
    w = simulate_walk(b, "R1", seed=5)
    w = replace(w, samples=w.samples.slice(0, 9000))
    mmap = route_map(b, "R1", seed=99)
    runs = []
    for chunk in (1, 20, 4096):
        for known in (True, False):
            fe = FusedEstimator(None, mmap, device_calibration(w),
                                initial_pose(w) if known else None)  # fmt: skip
            parts = [fe.push(w.samples.slice(i, i + chunk))
                     for i in range(0, len(w.samples), chunk)]  # fmt: skip
            parts.append(fe.flush())
            runs.append((chunk, known, FusedPoseBatch.concatenate(parts), fe))
    for chunk, known, out, fe in runs[2:]:
        _, _, ref, rfe = runs[int(not known)]
        assert rfe.diagnostics()["fused"] > 0  # not a vacuous check
        assert len(out) == len(w.samples)
        for name in ("t_s", "position_m", "position_std_m", "uncertain", "imu_position_m",
                     "velocity_mps", "orientation", "stance", "matched"):  # fmt: skip
            np.testing.assert_array_equal(getattr(out, name), getattr(ref, name),
                                          err_msg=f"{name}, chunk {chunk}")  # fmt: skip
        assert fe.diagnostics() == rfe.diagnostics()
        assert [(m.distance_m, m.index, m.mean_cost, m.accepted) for m in fe.matches] == [
            (m.distance_m, m.index, m.mean_cost, m.accepted) for m in rfe.matches
        ]
