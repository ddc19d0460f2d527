"""The fitted track yaw carried on at its drift rate (``FusionSettings.track_yaw_rate_m``,
``FusedEstimator._yaw_ahead``): a foot IMU's yaw drifts steadily, and the window's fit is its
mean over the window, so the yaw at the walker is the fit plus the rate times how far he has
walked past the fit's matches' mean arc."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from app.sim_suite import device_calibration, initial_pose
from estimator.fusion import FusedEstimator, FusionSettings
from tests.fusion_support import SHORT, short_map, walk


def _estimator(rate_m: float, max_rate: float = 0.03) -> FusedEstimator:
    mmap = short_map()
    xy = mmap.xy_at(200.0)
    st = FusionSettings(track_yaw_rate_m=rate_m, max_track_yaw_rate_rad_pm=max_rate)
    return FusedEstimator(st, mmap, None, (xy[0], xy[1], 0.0))


def test_a_steady_drift_is_carried_on_to_the_walker() -> None:
    fe = _estimator(20.0)
    rate = math.radians(0.5)  # rad/m
    got = []
    for k in range(41):  # a fit every 0.5 m, each at its window's mean arc, 10 m behind
        d_c = 0.5 * k
        got.append(fe._yaw_ahead(0.01 + rate * d_c, d_c, d_c + 10.0))
    # Until the fits span half the rate's window, the fit's own yaw (the window's mean).
    assert got[:20] == [pytest.approx(0.01 + rate * 0.5 * k, abs=1e-15) for k in range(20)]
    for k in range(20, 41):  # then the yaw at the walker, 10 m on
        assert got[k] == pytest.approx(0.01 + rate * (0.5 * k + 10.0), abs=1e-12)


def test_the_rate_is_bounded_and_the_fits_unwrapped() -> None:
    fe = _estimator(4.0, 0.01)
    for k in range(9):  # 0.2 rad/m, twenty times the bound
        out = fe._yaw_ahead(0.2 * 0.5 * k, 0.5 * k, 0.5 * k + 2.0)
    assert out == pytest.approx(0.2 * 4.0 + 0.01 * 2.0, abs=1e-12)
    # A fit across ±π is the same small drift, not a 2π jump.
    fe = _estimator(4.0)
    for k in range(9):
        yaw = math.remainder(math.pi - 0.1 + 0.005 * k, 2 * math.pi)
        out = fe._yaw_ahead(yaw, 0.5 * k, 0.5 * k + 2.0)
    assert out == pytest.approx(math.pi - 0.1 + 0.005 * 8 + 0.01 * 2.0, abs=1e-9)


def test_the_fits_travel_in_the_snapshot_and_off_leaves_the_fit_as_it_is() -> None:
    w = walk(SHORT.name, "typical", 43)
    mm = short_map()
    on = replace(FusionSettings(), track_yaw_rate_m=4.0, track_heading_m=8.0)
    fe = FusedEstimator(on, mm, device_calibration(w), initial_pose(w))
    half = len(w.samples) // 2
    fe.push(w.samples.slice(0, half))
    assert len(fe._yaw_fits) >= 3
    back = FusedEstimator.restore(fe.snapshot())
    assert list(back._yaw_fits) == list(fe._yaw_fits)
    a = fe.push(w.samples.slice(half, len(w.samples)))
    b = back.push(w.samples.slice(half, len(w.samples)))
    assert back._track_yaw == fe._track_yaw
    assert (a.position_m == b.position_m).all()
    off = FusedEstimator(replace(on, track_yaw_rate_m=0.0), mm, device_calibration(w),
                         initial_pose(w))  # fmt: skip
    off.run(w.samples)
    assert not off._yaw_fits and off._counts["track_heading_updates"] > 0
