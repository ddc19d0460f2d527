"""Stance detection (thesis 2.3.1): the statistics, and the compiled loop computing them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimator import Estimator, EstimatorSettings
from estimator.lowpass import StreamingLowpass
from estimator.settings import StanceDetector
from estimator.stance import shoe_batch, shoe_statistic, threshold_statistic
from estimator.types import FloatArray, PoseBatch, Samples
from tests.conftest import shared_recording
from tests.synthetic_walk import make_walk

G = 9.80665


def _ring(settings: EstimatorSettings, rate_hz: float) -> int:
    """The SHOE window in samples, as the pipeline sizes it."""
    return max(1, round(settings.stance.shoe_window_s * rate_hz))


def _shoe_of(samples: Samples, est: Estimator, settings: EstimatorSettings) -> FloatArray:
    """shoe_batch on the calibrated samples, i.e. what the kernel should compute."""
    cal = est.calibration
    assert cal is not None
    s = settings.stance
    return shoe_batch(
        samples.accel_mps2 * cal.accel_scale,
        samples.gyro_radps - cal.gyro_bias_radps,
        _ring(settings, cal.rate_hz),
        settings.gravity_mps2,
        s.shoe_sigma_accel_mps2,
        s.shoe_sigma_gyro_radps,
    )


def _run(samples: Samples, settings: EstimatorSettings) -> tuple[Estimator, PoseBatch]:
    est = Estimator(settings)
    poses = est.run(samples)
    assert len(poses) == len(samples)
    np.testing.assert_array_equal(poses.t_s, samples.t_s)
    return est, poses


# --------------------------------------------------------------------------- statistics


def test_shoe_statistic_reference_value() -> None:
    """Skog et al. (2010) Eq. 10 by hand: two samples, gravity along the mean of a."""
    acc = np.array([[0.0, 0.0, 9.0], [0.0, 0.0, 11.0]])
    gyr = np.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]])
    sa, sw = 0.5, 0.25
    # ā/|ā| = e_z, so g ā/|ā| = (0, 0, G); residuals 9 − G and 11 − G.
    want = 0.5 * (((9 - G) ** 2 + (11 - G) ** 2) / sa**2 + (0.1**2 + 0.2**2) / sw**2)
    assert shoe_statistic(acc, gyr, 2, G, sa, sw) == pytest.approx(want, rel=1e-12)
    # Rows past ``count`` are not read.
    big_a = np.vstack([acc, np.full((3, 3), 1e3)])
    big_g = np.vstack([gyr, np.full((3, 3), 1e3)])
    assert shoe_statistic(big_a, big_g, 2, G, sa, sw) == pytest.approx(want, rel=1e-12)
    assert shoe_statistic(acc, gyr, 0, G, sa, sw) == np.inf


def test_shoe_statistic_is_invariant_to_the_sensor_attitude() -> None:
    """The test must not care how the IMU is strapped on: rotating a and ω together leaves it."""
    rng = np.random.default_rng(7)
    acc = np.array([0.0, 0.0, G]) + rng.normal(0, 0.3, (10, 3))
    gyr = rng.normal(0, 0.2, (10, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    a = shoe_statistic(acc, gyr, 10, G, 0.4, 0.25)
    b = shoe_statistic(acc @ R.T, gyr @ R.T, 10, G, 0.4, 0.25)
    assert a == pytest.approx(b, rel=1e-10)


def test_threshold_statistic_reference_value() -> None:
    assert threshold_statistic(np.array([3.0, 4.0, 12.0]), 13.5) == pytest.approx(0.5)
    assert threshold_statistic(np.array([0.0, 0.0, -G]), G) == pytest.approx(0.0, abs=1e-15)


def test_statistics_are_small_at_rest_and_large_in_motion() -> None:
    """On the synthetic walk with the default noise scales: at rest (away from the ends of a
    swing) the SHOE statistic is what its noise model predicts, and far below γ; in mid-swing it
    is far above γ; the same for the thesis's threshold test."""
    settings = EstimatorSettings()
    walk = make_walk(rate_hz=200.0)
    s = walk.samples
    st = settings.stance
    sa, sw = st.shoe_sigma_accel_mps2, st.shoe_sigma_gyro_radps
    stat = shoe_batch(s.accel_mps2, s.gyro_radps, _ring(settings, 200.0), G, sa, sw)
    rest, mid = _rest_and_mid_swing(walk.stance, margin=12)
    # At rest: accelerometer noise 0.02 m/s² per axis, gyro noise 0.004 rad/s plus the bias.
    expected = 3 * (0.02 / sa) ** 2 + (3 * 0.004**2 + 0.004**2 + 0.003**2 + 0.002**2) / sw**2
    assert np.median(stat[rest]) == pytest.approx(expected, rel=0.3)
    assert np.all(stat[rest] < 0.1 * st.shoe_gamma), stat[rest].max()
    assert np.all(stat[mid] > st.shoe_gamma), stat[mid].min()
    assert stat[mid].min() > 1e4 * np.median(stat[rest])

    lp = StreamingLowpass(settings.lowpass.accel_cutoff_hz, 200.0, settings.lowpass.order, 3)
    acc_lp = lp(s.accel_mps2)
    thr = np.array([threshold_statistic(a, G) for a in acc_lp])
    rest, mid = _rest_and_mid_swing(walk.stance, margin=40)  # the low-pass settles in ~0.2 s
    assert np.all(thr[rest] < 0.5 * settings.stance.threshold_mps2), thr[rest].max()
    assert np.median(thr[mid]) > 2 * settings.stance.threshold_mps2


def _rest_and_mid_swing(stance: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices at rest at least ``margin`` samples from a swing, and of the middle half of each
    swing."""
    n = stance.size
    edges = np.flatnonzero(np.diff(stance.astype(int))) + 1
    near = np.zeros(n, dtype=bool)
    for e in edges:
        near[max(0, e - margin) : e + margin] = True
    rest = np.flatnonzero(stance & ~near)
    mid: list[int] = []
    starts = [e for e in edges if not stance[e]]
    for a in starts:
        b = a + int(np.argmax(stance[a:]))
        q = (b - a) // 4
        mid.extend(range(a + q, b - q))
    return rest, np.asarray(mid)


# --------------------------------------------------------------------------- the kernel


@pytest.mark.parametrize("rate_hz", [100.0, 200.0, 400.0])
def test_kernel_shoe_statistic_equals_shoe_batch(rate_hz: float) -> None:
    """The compiled loop's ring-buffer statistic (PoseBatch.stance_statistic) is shoe_batch of
    the calibrated samples, sample for sample (the ring's order does not matter)."""
    settings = EstimatorSettings()
    settings = settings.with_(stance=replace(settings.stance, detector="shoe"))
    walk = make_walk(rate_hz=rate_hz, jitter=0.2, seed=3)
    est, poses = _run(walk.samples, settings)
    want = _shoe_of(walk.samples, est, settings)
    np.testing.assert_allclose(poses.stance_statistic, want, rtol=1e-9, atol=1e-12)


def test_kernel_threshold_statistic_equals_the_lowpassed_magnitude_test() -> None:
    settings = EstimatorSettings()
    settings = settings.with_(stance=replace(settings.stance, detector="threshold"))
    walk = make_walk(rate_hz=200.0, seed=4)
    est, poses = _run(walk.samples, settings)
    cal = est.calibration
    assert cal is not None
    lp = settings.lowpass
    acc_lp = StreamingLowpass(lp.accel_cutoff_hz, cal.rate_hz, lp.order, 3)(
        walk.samples.accel_mps2 * cal.accel_scale
    )
    want = np.array([threshold_statistic(a, settings.gravity_mps2) for a in acc_lp])
    np.testing.assert_allclose(poses.stance_statistic, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("detector", ["shoe", "threshold"])
def test_each_detector_finds_every_step_of_a_clean_walk(detector: StanceDetector) -> None:
    """Each swing of the synthetic walk is closed as one ZUPT swing (none forced), and the stance
    flags agree with the truth on nearly every sample (a detector lags at the edges)."""
    settings = EstimatorSettings()
    settings = settings.with_(stance=replace(settings.stance, detector=detector))
    walk = make_walk(rate_hz=200.0, steps=5, seed=5)
    est, poses = _run(walk.samples, settings)
    d = est.diagnostics()
    assert d["swings"] == 5 and d["swings_forced"] == 0, d
    assert (poses.stance == walk.stance).mean() > 0.9
    assert np.all(poses.stance[walk.footfall_index])


def test_stances_too_brief_to_confirm_are_recovered_from_the_swing() -> None:
    """A runner's foot rests for a few samples, less than ``min_stance_s``: the test never
    confirms those stances. A swing longer than ``max_airborne_s`` is split at its stillest row
    instead, which must lie in a true stance; without the recovery no swing is ever closed."""
    base = EstimatorSettings()
    walk = make_walk(rate_hz=200.0, steps=6, seed=7, stance_s=0.02, swing_s=0.6)
    est, poses = _run(walk.samples, base)
    d = est.diagnostics()
    assert d["swings_recovered"] >= 3 and d["swings_forced"] == 0, d
    # A recovered stance is one row between swing rows; each lies within two samples of a
    # true stance sample.
    st_ = poses.stance
    single = np.flatnonzero(st_[1:-1] & ~st_[:-2] & ~st_[2:]) + 1
    assert single.size == d["swings_recovered"]
    true_rest = np.flatnonzero(walk.stance)
    for r in single:
        assert np.min(np.abs(true_rest - r)) <= 2, r
    off = base.with_(stance=replace(base.stance, max_airborne_s=0.0))
    est_off, _ = _run(walk.samples, off)
    assert est_off.diagnostics()["swings"] == 0


@pytest.mark.recordings
def test_kernel_statistic_on_a_real_recording() -> None:
    rec = shared_recording("SensorConnectData_34")
    samples = rec.samples.slice(0, 3000)
    settings = EstimatorSettings()
    settings = settings.with_(stance=replace(settings.stance, detector="shoe"))
    est, poses = _run(samples, settings)
    np.testing.assert_allclose(
        poses.stance_statistic, _shoe_of(samples, est, settings), rtol=1e-9, atol=1e-12
    )


@pytest.mark.recordings
@pytest.mark.parametrize("name", [f"SensorConnectData_{n}" for n in range(31, 36)])
def test_shoe_statistic_is_low_at_the_true_footfalls(name: str) -> None:
    """At the dataset's footfall indices (foot on the ground) the SHOE statistic is below the
    recording's median: the statistic separates stance from swing on real gait, whatever γ."""
    rec = shared_recording(name)
    assert rec.truth is not None and rec.truth.index is not None
    s = rec.samples
    st = EstimatorSettings().stance
    stat = shoe_batch(s.accel_mps2, s.gyro_radps, _ring(EstimatorSettings(), 200.0), G,
                      st.shoe_sigma_accel_mps2, st.shoe_sigma_gyro_radps)  # fmt: skip
    at_footfalls = stat[rec.truth.index]
    assert np.mean(at_footfalls < np.median(stat)) >= 0.95
    assert np.median(at_footfalls) < 0.1 * np.median(stat)


def test_implied_tilt_of_a_swing() -> None:
    """|v_h| = g b H with H = ∫ 4f(1−f) dt: a steady rate over 0.8 s gives H = (2/3) 0.8 s."""
    from estimator.kernel import _implied_tilt

    n = 800
    dt = np.full(n, 0.001)
    rate = np.full(n, 5.0)
    v = np.zeros((n, 3))
    v[-1] = [0.3, 0.4, 2.0]  # the vertical does not count
    h = float(np.sum(4 * (np.arange(1, n + 1) / n) * (1 - np.arange(1, n + 1) / n) * 0.001))
    assert abs(_implied_tilt(rate, dt, v, n - 1, G) - 0.5 / (G * h)) < 1e-12
    assert _implied_tilt(np.zeros(n), dt, v, n - 1, G) == float("inf")


def test_a_slow_swing_is_not_taken_for_a_stance() -> None:
    """The noiseless simulated R2 walk turns 90° through a door in its second stride; mid-swing
    the foot stops rotating at about 1 g for 0.045 s, and the test holds. The implied-tilt gate
    refuses that brief stance, and so does the swing-speed gate (the foot is still at its
    swing's speed there), each alone; without both the walk ends 0.6 % of its length off."""
    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    w = simulate_walk(demo_building(), "R2", "typical", 7, "gx5", noiseless=True)
    idx = w.truth.footfall_index.astype(int)
    ref = w.to_estimator_frame(w.truth.footfall_xyz_m)[:, :2]

    def final_pct(settings: EstimatorSettings) -> float:
        xy = Estimator(settings).run(w.samples).position_m[idx, :2]
        return 100.0 * float(np.linalg.norm(xy[-1] - ref[-1])) / w.truth.distance_m

    base = EstimatorSettings()
    inf = float("inf")
    tilt_only = base.with_(stance=replace(base.stance, max_stance_peak_fraction=inf))
    speed_only = base.with_(stance=replace(base.stance, max_implied_tilt_rad=inf))
    ungated = base.with_(
        stance=replace(base.stance, max_implied_tilt_rad=inf, max_stance_peak_fraction=inf)
    )
    assert final_pct(base) < 0.1
    assert final_pct(tilt_only) < 0.1
    assert final_pct(speed_only) < 0.1
    assert final_pct(ungated) > 0.3


def _cruising_walk(
    rate_hz: float = 200.0,
    strides: int = 4,
    speed_mps: float = 0.7,
    ramp_s: float = 0.35,
    cruise_s: float = 0.09,
    stance_s: float = 0.6,
    pitch_rad: float = 0.4,
    lift_m: float = 0.08,
    seed: int = 3,
) -> tuple[Samples, FloatArray, np.ndarray]:
    """A slow walker's strides along x: the foot speeds up to ``speed_mps`` while it pitches
    down and lifts (``ramp_s``), cruises level, not turning, at that speed (``cruise_s``), then
    slows to rest while it pitches up and lands (``ramp_s``), and stands (``stance_s``). In
    the cruise the sensor reads g and no rotation, as at rest. Returns the samples, the true
    forward position (N,) m and the cruise rows."""
    from scipy.spatial.transform import Rotation

    from tests.synthetic_walk import DEFAULT_MOUNT

    segments = [("rest", 1.5)] + [
        seg
        for _ in range(strides)
        for seg in (("up", ramp_s), ("cruise", cruise_s), ("down", ramp_s), ("rest", stance_s))
    ]
    t = np.arange(int(sum(d for _, d in segments) * rate_hz)) / rate_hz
    x, ax, z, az, pitch_rate = (np.zeros_like(t) for _ in range(5))
    pitch = np.zeros_like(t)
    cruise = np.zeros(t.shape, dtype=bool)
    t0 = x0 = 0.0
    for kind, d in segments:
        m = (t >= t0) & (t < t0 + d)
        u = (t[m] - t0) / d
        if kind == "rest":
            x[m] = x0
        elif kind == "cruise":
            x[m], z[m], cruise[m] = x0 + speed_mps * d * u, lift_m, True
            x0 += speed_mps * d
        else:
            sign = 1.0 if kind == "up" else -1.0  # speeding up, or slowing down
            x[m] = x0 + speed_mps * d * (u - sign * np.sin(np.pi * u) / np.pi) / 2
            ax[m] = sign * speed_mps * np.pi / (2 * d) * np.sin(np.pi * u)
            z[m] = lift_m * (1 - sign * np.cos(np.pi * u)) / 2
            az[m] = sign * lift_m * (np.pi / d) ** 2 * np.cos(np.pi * u) / 2
            pitch[m] = -sign * pitch_rad * np.sin(np.pi * u) ** 2
            pitch_rate[m] = -sign * pitch_rad * np.pi / d * np.sin(2 * np.pi * u)
            x0 += speed_mps * d / 2
        t0 += d
    att = Rotation.from_euler("Y", pitch) * DEFAULT_MOUNT  # sensor-to-floor
    rt = np.transpose(att.as_matrix(), (0, 2, 1))
    zero = np.zeros_like(t)
    rng = np.random.default_rng(seed)
    acc = np.einsum("nij,nj->ni", rt, np.column_stack([ax, zero, az + G]))
    gyr = np.einsum("nij,nj->ni", rt, np.column_stack([zero, pitch_rate, zero]))
    samples = Samples(
        t, acc + rng.normal(0.0, 0.02, acc.shape), gyr + rng.normal(0.0, 0.004, gyr.shape)
    )
    return samples, x, cruise


def test_swing_speed_gate_reference() -> None:
    """_still_at_swing_speed: the integrated speed at a row against its peak over the swing."""
    from estimator.kernel import _still_at_swing_speed

    speed = np.array([0.0, 0.5, 1.0, 0.6, 0.2])
    v = np.column_stack([speed * 0.6, speed * 0.8, np.zeros(5)])
    assert _still_at_swing_speed(v, 2, 1.0, 0.8)  # at the peak: still in the air
    assert _still_at_swing_speed(v, 3, 0.8, 0.8)  # exactly at the fraction
    assert not _still_at_swing_speed(v, 4, 0.2, 0.8)  # slowed to 0.2 of it: landed
    assert not _still_at_swing_speed(v, 0, 0.0, 0.8)  # no motion yet: nothing to judge


def test_a_cruising_foot_is_not_taken_for_a_stance() -> None:
    """A slow walker's foot that cruises mid-swing for 0.09 s at 0.7 m/s without turning reads
    as a foot at rest (no rotation, specific force g): the stance test holds there, past
    ``min_swing_s`` and ``min_stance_s``, and the implied tilt (0.4 rad) is within its gate.
    The integrated speed there is its peak over the swing: the swing-speed gate refuses it.
    Without the gate each stride is cut in the cruise and Eq. 13b takes the foot's speed out
    as drift, and the walk records almost no distance (the simulated cane walker's last turn
    of R3, trial 1)."""
    samples, x_true, cruise = _cruising_walk()
    base = EstimatorSettings()
    ungated = base.with_(stance=replace(base.stance, max_stance_peak_fraction=float("inf")))
    _, gated_poses = _run(samples, base)
    _, ungated_poses = _run(samples, ungated)
    assert not np.any(gated_poses.stance[cruise])
    assert np.sum(ungated_poses.stance[cruise]) >= 4 * 8  # every cruise, 0.04 s of it at least
    walked = float(x_true[-1])  # 4 strides of 0.31 m
    assert abs(float(np.hypot(*gated_poses.position_m[-1, :2])) - walked) < 0.02
    assert float(np.hypot(*ungated_poses.position_m[-1, :2])) < 0.5 * walked
