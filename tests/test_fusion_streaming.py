"""FusedEstimator: streaming equals batch whatever the chunking; snapshot/restore (a versioned
npz + JSON, no pickle) continues bit for bit; the uncertainty grows without matches and the
uncertain flag follows it."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from app.sim_suite import device_calibration, initial_pose
from estimator.fusion import (
    SNAPSHOT_FORMAT,
    FusedEstimator,
    FusedPoseBatch,
    FusionSettings,
    slerp,
)
from estimator.snapshot_io import unpack
from tests.fusion_support import SHORT, fuse, short_map, walk

_FIELDS = ("t_s", "position_m", "position_std_m", "uncertain", "imu_position_m", "velocity_mps",
           "orientation", "stance", "matched")  # fmt: skip


@pytest.mark.parametrize("with_map", [True, False])
def test_restore_and_continue_equals_the_uninterrupted_run_bit_for_bit(with_map: bool) -> None:
    w = walk(SHORT.name, "typical", 43)
    mm = short_map()
    cal = device_calibration(w)
    whole = FusedEstimator(None, mm, cal, initial_pose(w))
    ref = [whole.push(w.samples.slice(i, i + 700)) for i in range(0, len(w.samples), 700)]
    ref.append(whole.flush())
    a = FusedPoseBatch.concatenate(ref)
    fe = FusedEstimator(None, mm, cal, initial_pose(w))
    parts = []
    cuts = 0
    for k, i in enumerate(range(0, len(w.samples), 700)):
        parts.append(fe.push(w.samples.slice(i, i + 700)))
        if k % 5 == 2:  # snapshot in mid-walk (open stances, pending MTS samples, matches)
            data = fe.snapshot(with_map=with_map)
            z = unpack(data)  # numeric arrays only: nothing executable inside
            assert json.loads(bytes(z["meta"]).decode())["format"] == SNAPSHOT_FORMAT
            fe = FusedEstimator.restore(data, None if with_map else mm)
            cuts += 1
    parts.append(fe.flush())
    b = FusedPoseBatch.concatenate(parts)
    assert cuts >= 3 and whole.diagnostics()["matches"] > 0
    for name in _FIELDS:
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
    assert fe.diagnostics() == whole.diagnostics()
    assert [(m.distance_m, m.index, m.accepted, m.reason) for m in fe.matches] == [
        (m.distance_m, m.index, m.accepted, m.reason) for m in whole.matches
    ]


def test_restore_refuses_a_missing_or_different_map_and_other_formats() -> None:
    w = walk(SHORT.name, "typical", 44)
    _, fe = fuse(w, short_map())
    data = fe.snapshot(with_map=False)
    with pytest.raises(ValueError, match="without its map"):
        FusedEstimator.restore(data)
    other = short_map(101)
    with pytest.raises(ValueError, match="not the map"):
        FusedEstimator.restore(data, other)
    buf = io.BytesIO()
    np.savez(buf, meta=np.frombuffer(json.dumps({"format": "x/0"}).encode(), np.uint8))
    with pytest.raises(ValueError, match="not a lodestone-fused-snapshot"):
        FusedEstimator.restore(buf.getvalue())


def test_streaming_equals_batch_and_snapshot_restores() -> None:
    w = walk(SHORT.name, "brisk", 41)
    mm = short_map()
    cal = device_calibration(w)
    batch = FusedEstimator(None, mm, cal, initial_pose(w)).run(w.samples, chunk=100_000)
    fe = FusedEstimator(None, mm, cal, initial_pose(w))
    parts = []
    i = 0
    rng = np.random.default_rng(3)
    while i < len(w.samples):
        n = int(rng.integers(1, 900))
        parts.append(fe.push(w.samples.slice(i, i + n)))
        i += n
        if len(parts) == 5:
            fe = FusedEstimator.restore(fe.snapshot())
    parts.append(fe.flush())
    streamed = FusedPoseBatch.concatenate(parts)
    assert len(streamed) == len(batch) == len(w.samples)
    np.testing.assert_array_equal(streamed.t_s, batch.t_s)
    np.testing.assert_allclose(streamed.position_m, batch.position_m, atol=1e-9)
    np.testing.assert_array_equal(streamed.uncertain, batch.uncertain)
    np.testing.assert_allclose(streamed.position_cov_m2, batch.position_cov_m2, atol=1e-12)
    np.testing.assert_array_equal(streamed.unconfirmed, batch.unconfirmed)
    # The covariance guidance projects on a leg is the one the std sums: P_xx + P_yy = std²,
    # positive semi-definite, NaN exactly where the walker is not placed.
    placed = np.isfinite(batch.position_std_m)
    xx, xy, yy = batch.position_cov_m2[placed].T
    np.testing.assert_allclose(xx + yy, batch.position_std_m[placed] ** 2, rtol=1e-12)
    assert np.all(xx > 0) and np.all(yy > 0) and np.all(xy * xy <= xx * yy * (1 + 1e-9))
    assert np.all(np.isnan(batch.position_cov_m2[~placed]))
    assert not np.any(batch.unconfirmed & ~batch.uncertain)
    # The flag is the filter's std against the threshold, and also raised after a re-lock until
    # a match a window later confirms it (``relock_confirm_m``); the std grows between matches.
    th = FusedEstimator(None, mm).settings.uncertain_std_m
    assert np.all(batch.uncertain[~(batch.position_std_m <= th)])
    off = FusedEstimator(replace(FusionSettings(), relock_confirm_m=0.0), mm, cal,
                         initial_pose(w)).run(w.samples, chunk=100_000)  # fmt: skip
    np.testing.assert_allclose(off.position_m, batch.position_m, atol=0)  # the flag alone
    np.testing.assert_array_equal(off.uncertain, ~(off.position_std_m <= th))
    assert np.all(batch.uncertain[off.uncertain])
    # This walk's one re-lock is its first lock, which a known start takes as confirmed
    # (``relock_confirm_first`` False); held, it is flagged for a window more.
    held = FusedEstimator(replace(FusionSettings(), relock_confirm_first=True), mm, cal,
                          initial_pose(w)).run(w.samples, chunk=100_000)  # fmt: skip
    np.testing.assert_allclose(held.position_m, batch.position_m, atol=0)
    assert np.sum(held.uncertain) > np.sum(batch.uncertain)
    gaps = ~batch.matched[1:]
    assert np.all(np.diff(batch.position_std_m)[gaps] >= -1e-12)


def test_slerp_is_unit_and_hits_its_ends() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.normal(size=4), rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        for f in (0.0, 0.3, 1.0):
            q = slerp(a, b, f)
            assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        assert (
            min(np.linalg.norm(slerp(a, b, 0.0) - a), np.linalg.norm(slerp(a, b, 0.0) + a)) < 1e-9
        )
        assert (
            min(np.linalg.norm(slerp(a, b, 1.0) - b), np.linalg.norm(slerp(a, b, 1.0) + b)) < 1e-9
        )


def test_a_snapshot_written_as_npz_before_the_container_restores_bit_for_bit() -> None:
    """The same arrays as an ``.npz`` archive (what ``snapshot`` wrote before
    estimator.snapshot_io, its inner IMU snapshot one too) restore and continue exactly."""
    w = walk(SHORT.name, "typical", 45)
    mm = short_map()
    cal = device_calibration(w)
    whole = FusedEstimator(None, mm, cal, initial_pose(w)).run(w.samples, chunk=700)
    fe = FusedEstimator(None, mm, cal, initial_pose(w))
    parts = [fe.push(w.samples.slice(i, i + 700)) for i in range(0, 7000, 700)]
    arrays: dict[str, Any] = dict(unpack(fe.snapshot(with_map=False)))
    imu = io.BytesIO()
    inner: dict[str, Any] = dict(unpack(arrays["imu"].tobytes()))
    np.savez_compressed(imu, **inner)
    arrays["imu"] = np.frombuffer(imu.getvalue(), np.uint8)
    old = io.BytesIO()
    np.savez_compressed(old, **arrays)
    assert old.getvalue()[:2] == b"PK"
    fe = FusedEstimator.restore(old.getvalue(), mm)
    parts += [fe.push(w.samples.slice(7000, len(w.samples))), fe.flush()]
    got = FusedPoseBatch.concatenate(parts)
    for name in _FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(whole, name), err_msg=name)
