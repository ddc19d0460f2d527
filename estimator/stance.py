"""Stance (zero-velocity) detection (thesis 2.3.1).

Two tests, chosen in :class:`~estimator.settings.StanceSettings`:

* ``threshold`` — the thesis's: the foot is at rest while the low-passed specific-force magnitude
  stays within a threshold of g.
* ``shoe`` — the stance-hypothesis optimal detector (GLRT) of Skog, Händel, Nilsson and Rantakokko,
  "Zero-velocity detection — an algorithm evaluation", IEEE TBME 57(11), 2010, Eq. (10): over a
  window of W samples, T = 1/W Σ ( |a_k − g ā/|ā||² / σ_a² + |ω_k|² / σ_ω² ). It uses the angular
  rate, which stays large through the short stances of a fast walker.

Both are causal (a trailing window): a stance is confirmed once the test has held for
``min_stance_s``; the pipeline then dates its start back to when the test first held.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.jit import jit
from estimator.types import FloatArray

DETECTOR_CODES = {"threshold": 0, "shoe": 1}


@jit
def threshold_statistic(accel_lp: FloatArray, gravity_mps2: float) -> float:
    """| |a_lp| − g |, m/s² (the thesis's stationary test, Fig. 9, 11)."""
    n = math.sqrt(accel_lp[0] ** 2 + accel_lp[1] ** 2 + accel_lp[2] ** 2)
    return abs(n - gravity_mps2)


@jit
def shoe_statistic(
    acc_ring: FloatArray,
    gyr_ring: FloatArray,
    count: int,
    gravity_mps2: float,
    sigma_a: float,
    sigma_w: float,
) -> float:
    """SHOE GLRT statistic (Skog et al. 2010, Eq. 10) over the first ``count`` rows of the rings."""
    if count == 0:
        return math.inf
    mx = 0.0
    my = 0.0
    mz = 0.0
    for i in range(count):
        mx += acc_ring[i, 0]
        my += acc_ring[i, 1]
        mz += acc_ring[i, 2]
    mn = math.sqrt(mx * mx + my * my + mz * mz)
    if mn < 1e-12:
        return math.inf
    gx, gy, gz = gravity_mps2 * mx / mn, gravity_mps2 * my / mn, gravity_mps2 * mz / mn
    s = 0.0
    ia = 1.0 / (sigma_a * sigma_a)
    iw = 1.0 / (sigma_w * sigma_w)
    for i in range(count):
        dx = acc_ring[i, 0] - gx
        dy = acc_ring[i, 1] - gy
        dz = acc_ring[i, 2] - gz
        s += ia * (dx * dx + dy * dy + dz * dz)
        s += iw * (gyr_ring[i, 0] ** 2 + gyr_ring[i, 1] ** 2 + gyr_ring[i, 2] ** 2)
    return s / count


@jit
def ring_push(sums: FloatArray, a: FloatArray, w: FloatArray, sign: float) -> None:
    """Add (sign +1) or remove (−1) one sample from the window sums
    [Σa (3), Σ|a|², Σ|ω|², Σω (3)] (``sums`` has 8 entries; the last three give the window's
    mean rate, for the still test of the gyro-bias learning)."""
    sums[0] += sign * a[0]
    sums[1] += sign * a[1]
    sums[2] += sign * a[2]
    sums[3] += sign * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    sums[4] += sign * (w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    sums[5] += sign * w[0]
    sums[6] += sign * w[1]
    sums[7] += sign * w[2]


@jit
def ring_resum(sums: FloatArray, acc_ring: FloatArray, gyr_ring: FloatArray, count: int) -> None:
    """The window sums recomputed from the ring (run once a lap, so rounding cannot pile up)."""
    sums[:] = 0.0
    for i in range(count):
        ring_push(sums, acc_ring[i], gyr_ring[i], 1.0)


@jit
def shoe_from_sums(
    sums: FloatArray, count: int, gravity_mps2: float, sigma_a: float, sigma_w: float
) -> float:
    """The SHOE statistic from running window sums, O(1) a sample.

    With u = ā/|ā|, Σ|a_k − g u|² = Σ|a_k|² − 2 g |Σa_k| + W g² (the same Eq. 10 of Skog et al.).
    """
    if count == 0:
        return math.inf
    sn = math.sqrt(sums[0] ** 2 + sums[1] ** 2 + sums[2] ** 2)
    if sn < 1e-12:
        return math.inf
    acc_term = max(float(sums[3]) - 2.0 * gravity_mps2 * sn + count * gravity_mps2**2, 0.0)
    return (acc_term / (sigma_a * sigma_a) + float(sums[4]) / (sigma_w * sigma_w)) / count


def shoe_batch(
    accel_mps2: FloatArray,
    gyro_radps: FloatArray,
    window: int,
    gravity_mps2: float,
    sigma_a: float,
    sigma_w: float,
) -> FloatArray:
    """The SHOE statistic of every sample over its trailing window (for tests and plots)."""
    n = accel_mps2.shape[0]
    out = np.empty(n)
    for k in range(n):
        lo = max(0, k - window + 1)
        out[k] = shoe_statistic(
            np.ascontiguousarray(accel_mps2[lo : k + 1]),
            np.ascontiguousarray(gyro_radps[lo : k + 1]),
            k + 1 - lo,
            gravity_mps2,
            sigma_a,
            sigma_w,
        )
    return out
