"""Streaming equals batch: however a stream is cut into blocks, ``push`` + ``flush`` gives exactly
the poses of one ``run`` (issue 2, "What it must show" 3); ``snapshot``/``restore`` in the middle
of a stream continue it identically; any rate from 50 to 1000 Hz, jitter and gaps are taken.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estimator import Estimator, EstimatorSettings
from estimator.types import PoseBatch, Samples
from tests.conftest import shared_recording
from tests.synthetic_walk import make_walk

FIELDS = (
    "t_s",
    "position_m",
    "velocity_mps",
    "orientation",
    "position_std_m",
    "stance",
    "heading_rad",
    "mag_used",
    "stance_statistic",
)

CHUNKINGS = settings(
    derandomize=True,
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _base() -> EstimatorSettings:
    return EstimatorSettings()


def _heading_threshold() -> EstimatorSettings:
    """The magnetometer yaw filter on, and the thesis's threshold stance test."""
    s = EstimatorSettings()
    return s.with_(
        heading=replace(s.heading, enabled=True),
        stance=replace(s.stance, detector="threshold"),
    )


def _no_zupt() -> EstimatorSettings:
    s = EstimatorSettings()
    return s.with_(zupt=replace(s.zupt, enabled=False))


def _lookback() -> EstimatorSettings:
    s = _base()
    return s.with_(stance=replace(s.stance, swing_lookback_s=0.05))


def _bias_learning() -> EstimatorSettings:
    s = _base()
    return s.with_(calibration=replace(s.calibration, online_gyro_bias=True))


def _bias_learning_sway_gated() -> EstimatorSettings:
    s = _base()
    return s.with_(
        calibration=replace(s.calibration, online_gyro_bias=True, still_max_tilt_rad=0.01)
    )


def _straight_drift() -> EstimatorSettings:
    """The straight-walk heading with its learnt drift per stride (state carried over rests);
    its reference from three strides, so that the short recordings here see corrections."""
    s = _base()
    heading = replace(
        s.heading, straight_walk=True, straight_drift_gain=0.02, straight_reference_strides=3
    )
    return s.with_(heading=heading)


def _lever_arm() -> EstimatorSettings:
    """Zero velocity at the rolling foot's contact point; the arm used after 0.2 s of rest, so
    that the short recordings here see it (its fit is state carried over rests and swings)."""
    s = _base()
    return s.with_(zupt=replace(s.zupt, lever_arm=True, lever_arm_min_s=0.2))


VARIANTS: dict[str, Callable[[], EstimatorSettings]] = {
    "defaults": _base,
    "lever-arm": _lever_arm,
    "straight-walk-drift": _straight_drift,
    "gyro-bias-learning": _bias_learning,
    "gyro-bias-sway-gated": _bias_learning_sway_gated,
    "swing-lookback": _lookback,
    "heading+threshold": _heading_threshold,
    "no-zupt": _no_zupt,
}


def assert_same_poses(got: PoseBatch, want: PoseBatch, tol: float = 1e-9) -> None:
    """Every array of the batches equal: floats to ``tol``, flags exactly."""
    assert len(got) == len(want), (len(got), len(want))
    for name in FIELDS:
        a, b = getattr(got, name), getattr(want, name)
        assert a.shape == b.shape, (name, a.shape, b.shape)
        if a.dtype == np.bool_ or b.dtype == np.bool_:
            assert a.dtype == b.dtype == np.bool_, name
            bad = np.flatnonzero(a != b)
            assert bad.size == 0, f"{name} differs first at pose {bad[:1]} of {len(a)}"
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=name)


def _push_in(est: Estimator, samples: Samples, cuts: list[int]) -> list[PoseBatch]:
    bounds = [0, *cuts, len(samples)]
    return [est.push(samples.slice(a, b)) for a, b in zip(bounds, bounds[1:], strict=False)]


# --------------------------------------------------------------------------- recordings

_CACHE: dict[str, Samples] = {}


def _synthetic() -> Samples:
    if "synthetic" not in _CACHE:
        # A stationary warm-up, then steps of smooth motion; 200 Hz, with magnetometer.
        _CACHE["synthetic"] = make_walk(rate_hz=200.0, steps=5, rest_s=1.6, seed=11).samples
    return _CACHE["synthetic"]


@pytest.fixture(scope="module", params=["synthetic", "SensorConnectData_34"])
def recording(request: pytest.FixtureRequest) -> Samples:
    if request.param == "synthetic":
        return _synthetic()
    return shared_recording(request.param).samples.slice(0, 3000)


_REFERENCE: dict[tuple[int, str], PoseBatch] = {}


def _reference(samples: Samples, variant: str) -> PoseBatch:
    key = (id(samples), variant)
    if key not in _REFERENCE:
        poses = Estimator(VARIANTS[variant]()).run(samples)
        # The reference itself is sane: one pose per sample, in order, unit quaternions.
        assert len(poses) == len(samples)
        np.testing.assert_array_equal(poses.t_s, samples.t_s)
        np.testing.assert_allclose(np.linalg.norm(poses.orientation, axis=1), 1.0, atol=1e-9)
        _REFERENCE[key] = poses
    return _REFERENCE[key]


@st.composite
def cut_points(draw: st.DrawFn, n: int) -> list[int]:
    """Where to cut a stream of n samples: anything from one block to blocks of one sample."""
    kind = draw(st.sampled_from(["random", "fixed", "tiny-run"]))
    if kind == "random":
        cuts = draw(st.lists(st.integers(1, n - 1), max_size=40, unique=True))
        return sorted(cuts)
    if kind == "fixed":
        size = draw(st.sampled_from([1, 2, 3, 7, 64, 199, 333, 1000, 4096]))
        return list(range(size, n, size))
    # Blocks of one sample over a stretch (the warm-up's end, a swing), large ones elsewhere.
    start = draw(st.integers(1, n - 2))
    length = draw(st.integers(1, min(400, n - 1 - start)))
    return sorted({*range(start, start + length), *range(997, n, 997)} - {0, n})


# --------------------------------------------------------------------------- properties


@CHUNKINGS
@given(data=st.data())
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_push_in_any_chunks_equals_one_run(
    recording: Samples, variant: str, data: st.DataObject
) -> None:
    want = _reference(recording, variant)
    cuts = data.draw(cut_points(len(recording)), label="cuts")
    est = Estimator(VARIANTS[variant]())
    parts = _push_in(est, recording, cuts)
    parts.append(est.flush())
    got = PoseBatch.concatenate(parts)
    assert_same_poses(got, want)
    assert est.flush().t_s.size == 0  # a second flush has nothing more


@CHUNKINGS
@given(data=st.data())
@pytest.mark.parametrize(
    "variant",
    [
        "defaults",
        "lever-arm",
        "heading+threshold",
        "swing-lookback",
        "gyro-bias-learning",
        "straight-walk-drift",
    ],
)
def test_snapshot_restore_mid_stream_continues_identically(
    recording: Samples, variant: str, data: st.DataObject
) -> None:
    """Snapshot at a random point (in the warm-up, at rest, inside a swing), restore into a
    fresh estimator, push the rest: the poses are those of one run."""
    want = _reference(recording, variant)
    n = len(recording)
    at = data.draw(st.integers(1, n - 1), label="snapshot at")
    cuts_before = data.draw(st.lists(st.integers(1, at), max_size=5, unique=True), label="cuts")
    est = Estimator(VARIANTS[variant]())
    before = _push_in(est, recording.slice(0, at), sorted(c for c in cuts_before if c < at))
    blob = est.snapshot()
    assert isinstance(blob, bytes)
    assert len(blob) < 200_000, len(blob)  # compact
    est2 = Estimator.restore(blob)
    after = [est2.push(recording.slice(at, n)), est2.flush()]
    assert_same_poses(PoseBatch.concatenate(before + after), want)
    # The original, continued without the round trip, agrees too (restore did not share state).
    rest = [est.push(recording.slice(at, n)), est.flush()]
    assert_same_poses(PoseBatch.concatenate(before + rest), want)


@CHUNKINGS
@given(data=st.data())
def test_recovered_stances_stream_identically(data: st.DataObject) -> None:
    """The fast-pace log, where stances too brief to confirm are recovered from long swings
    (rows of a swing move to the next one): chunked, snapshotted and restored as one run."""
    samples = shared_recording("SensorConnectData_35").samples.slice(0, 2400)
    est = Estimator(EstimatorSettings())
    want = est.run(samples)
    assert est.diagnostics()["swings_recovered"] >= 3
    n = len(samples)
    cuts = data.draw(cut_points(n), label="cuts")
    at = data.draw(st.integers(1, n - 1), label="snapshot at")
    est = Estimator(EstimatorSettings())
    before = _push_in(est, samples.slice(0, at), [c for c in cuts if c < at])
    est = Estimator.restore(est.snapshot())
    after = _push_in(est, samples.slice(at, n), [c - at for c in cuts if c > at])
    assert_same_poses(PoseBatch.concatenate([*before, *after, est.flush()]), want)


def test_snapshot_restore_twice_and_from_a_fresh_estimator() -> None:
    samples = _synthetic()
    want = _reference(samples, "defaults")
    est = Estimator.restore(Estimator(EstimatorSettings()).snapshot())  # before any sample
    parts = [est.push(samples.slice(0, 150))]  # still in the warm-up
    est = Estimator.restore(Estimator.restore(est.snapshot()).snapshot())
    parts.append(est.push(samples.slice(150, 700)))
    est = Estimator.restore(est.snapshot())
    parts += [est.push(samples.slice(700, len(samples))), est.flush()]
    assert_same_poses(PoseBatch.concatenate(parts), want)


def test_restore_keeps_the_settings() -> None:
    s = _heading_threshold()
    est = Estimator(s)
    est.push(_synthetic().slice(0, 500))
    assert Estimator.restore(est.snapshot()).settings == s


def test_provisional_pose_inside_a_swing() -> None:
    """During a swing the latest pose is available, marked not final; at rest there is none."""
    cfg = EstimatorSettings()
    walk = make_walk(rate_hz=200.0, steps=2, rest_s=cfg.calibration.warmup_s + 0.5, seed=12)
    samples = walk.samples
    mid_swing = int(np.flatnonzero(~walk.stance)[0]) + 60
    est = Estimator(cfg)
    final = est.push(samples.slice(0, mid_swing + 1))
    prov = est.provisional()
    assert prov is not None
    assert not prov.final and not prov.stance
    assert prov.t_s == pytest.approx(samples.t_s[mid_swing])
    assert prov.t_s > (final.t_s[-1] if len(final) else -math.inf)
    assert np.all(np.isfinite(prov.position_m)) and np.linalg.norm(prov.position_m) < 5.0


# --------------------------------------------------------------------------- rates, jitter, gaps


def _check_sane(samples: Samples, poses: PoseBatch) -> None:
    assert len(poses) == len(samples)
    np.testing.assert_array_equal(poses.t_s, samples.t_s)
    for name in FIELDS:
        arr = getattr(poses, name)
        if arr.dtype != np.bool_:
            assert np.all(np.isfinite(arr)), name
    np.testing.assert_allclose(np.linalg.norm(poses.orientation, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 400.0, 1000.0])
@pytest.mark.parametrize("jitter", [0.0, 0.4])
def test_any_rate_with_jitter(rate_hz: float, jitter: float) -> None:
    walk = make_walk(rate_hz=rate_hz, steps=3, jitter=jitter, seed=int(rate_hz))
    samples = walk.samples
    est = Estimator(EstimatorSettings())
    poses = est.run(samples)
    _check_sane(samples, poses)
    assert est.calibration is not None
    assert est.calibration.rate_hz == pytest.approx(rate_hz, rel=0.05)
    # Chunked streaming holds at every rate too (a cheap fixed chunking here).
    est2 = Estimator(EstimatorSettings())
    parts = _push_in(est2, samples, list(range(37, len(samples), 37)))
    assert_same_poses(PoseBatch.concatenate([*parts, est2.flush()]), poses)


def test_a_gap_in_the_stream_is_taken() -> None:
    """The odd gap (a lost radio packet): 0.25 s of samples missing in mid-walk."""
    s = make_walk(rate_hz=200.0, steps=4, seed=13).samples
    keep = np.ones(len(s), dtype=bool)
    keep[500:550] = False
    gappy = Samples(s.t_s[keep], s.accel_mps2[keep], s.gyro_radps[keep],
                    None if s.mag_ut is None else s.mag_ut[keep])  # fmt: skip
    poses = Estimator(EstimatorSettings()).run(gappy)
    _check_sane(gappy, poses)


def test_repeated_timestamps_are_taken() -> None:
    """Samples says non-decreasing: a repeated time stamp (dt = 0) must not break the filters."""
    s = make_walk(rate_hz=200.0, steps=2, seed=14).samples
    t = s.t_s.copy()
    t[[300, 301, 450]] = t[[299, 300, 449]]
    dup = Samples(t, s.accel_mps2, s.gyro_radps, s.mag_ut)
    _check_sane(dup, Estimator(EstimatorSettings()).run(dup))


def test_magnetometer_at_a_lower_rate_streams_identically() -> None:
    """A magnetometer at a quarter of the IMU rate (NaN rows between): the held last value
    must carry across blocks exactly as within one block."""
    s = make_walk(rate_hz=200.0, steps=3, seed=15).samples
    assert s.mag_ut is not None
    mag = s.mag_ut.copy()
    mag[np.arange(len(s)) % 4 != 0] = np.nan
    sparse = Samples(s.t_s, s.accel_mps2, s.gyro_radps, mag)
    variant = _heading_threshold()
    want = Estimator(variant).run(sparse)
    _check_sane(sparse, want)
    est = Estimator(variant)
    parts = _push_in(est, sparse, list(range(3, len(s), 6)))
    assert_same_poses(PoseBatch.concatenate([*parts, est.flush()]), want)


def test_a_decreasing_timestamp_is_refused_and_changes_nothing() -> None:
    s = _synthetic()
    est = Estimator(EstimatorSettings())
    first = est.push(s.slice(0, 400))
    before = est.snapshot()
    with pytest.raises(ValueError, match="t_s"):
        est.push(s.slice(100, 200))  # goes back in time across blocks
    assert est.snapshot() == before
    rest = [est.push(s.slice(400, len(s))), est.flush()]
    assert_same_poses(PoseBatch.concatenate([first, *rest]), _reference(s, "defaults"))


@pytest.mark.parametrize("which", ["synthetic", "recovered-swings"])
def test_swing_rows_past_the_open_swing_are_never_read(which: str) -> None:
    """The snapshot keeps only the swing buffer's rows in use (``S_N_SWING``): restored with
    every row past them NaN, at any cut (in a swing, at rest, in a recovered swing), the
    stream goes on as one run."""
    from estimator import kernel as K  # noqa: N812

    if which == "synthetic":
        samples, settings_ = _synthetic(), EstimatorSettings()
    else:
        samples = shared_recording("SensorConnectData_35").samples.slice(0, 2400)
        settings_ = EstimatorSettings()
    want = Estimator(settings_).run(samples)
    in_swing = 0
    for at in range(37, len(samples) - 1, 37):
        est = Estimator(settings_)
        before = _push_in(est, samples.slice(0, at), [])
        est = Estimator.restore(est.snapshot())
        if est.calibration is not None:
            n_sw = int(est._arrays["sc"][K.S_N_SWING])
            in_swing += n_sw > 0
            for name, a in est._arrays.items():
                if name.startswith("sw_"):
                    a[n_sw:] = np.nan
        rest = [est.push(samples.slice(at, len(samples))), est.flush()]
        assert_same_poses(PoseBatch.concatenate(before + rest), want)
    assert in_swing >= 10
