"""A single magnetometer's hard-iron offset from its own walk and the orientation it was held in.

A magnetometer fixed in a device reads m = Rᵀ b + o: the field b in the world frame, seen
through the device's orientation R (sensor to world), plus a constant offset o in the sensor
frame (the device's own magnetised parts; the thesis calibrates the MTS's internal offsets from
calibration recordings, Eq. 34–35). Levelled without removing o, the field R m = b + R o carries
a copy of o that turns with the device: a place then reads differently for every heading, and a
route walked the other way does not match its map.

Where no calibration recording exists (a public walk), o is estimated from the walk itself: over
a walk that turns, the world field's mean b̄ is the same whatever the heading while R o turns
with it, so o and b̄ are the least-squares solution of R_t (m_t − o) ≈ b̄ over all samples
(six unknowns, linear). The field's spatial anomalies are the noise of that fit; they average
out when the walk turns through many headings at many places. The component of o along an axis
the device never turned about (an upright iPad's vertical) is not observable and adds only a
constant to the vertical field; it is held at 0 (a truncated solution: directions whose share of
information per sample is below ``min_observability`` are left out) instead of being traded
against b̄.

Only the magnetometer and the orientation are used (no positions): this is a calibration of the
sensor, not a fit to where the walker was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.types import FloatArray


@dataclass(frozen=True)
class HardIronFit:
    """``offset_ut`` (3,) in the sensor frame, µT (subtract it from the readings);
    ``mean_field_ut`` (3,) b̄ in the world frame; ``residual_ut`` the rms of
    R (m − o) − b̄ per world axis (the field's variation the offset does not explain);
    ``observability`` (3,) the eigenvalues of the offset's normal matrix (per sample, 0 to 1:
    near 0 along an axis the device never turned about)."""

    offset_ut: FloatArray
    mean_field_ut: FloatArray
    residual_ut: FloatArray
    observability: FloatArray


def fit_hard_iron(
    mag_ut: FloatArray, sensor_to_world: FloatArray, min_observability: float = 0.05
) -> HardIronFit:
    """Least-squares hard-iron offset of readings ``mag_ut`` (T, 3) µT taken in orientations
    ``sensor_to_world`` (T, 3, 3); see the module docstring. Directions of the offset whose
    observability (eigenvalue of the offset's information per sample, 0 to 1) is below
    ``min_observability`` are set to 0 (the device never turned about them)."""
    m = np.asarray(mag_ut, dtype=np.float64)
    R = np.asarray(sensor_to_world, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 3 or R.shape != (m.shape[0], 3, 3):
        raise ValueError(f"mag_ut (T, 3) and sensor_to_world (T, 3, 3) disagree: "
                         f"{m.shape}, {R.shape}")  # fmt: skip
    if m.shape[0] < 2:
        raise ValueError("need at least two samples")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(R))):
        raise ValueError("mag_ut and sensor_to_world must be finite")
    if not 0.0 <= min_observability < 1.0:
        raise ValueError(f"min_observability must be in [0, 1), got {min_observability}")
    T = m.shape[0]
    # Unknowns x = (o, b̄): R_t o + b̄ = R_t m_t, i.e. A_t x = y_t with A_t = [R_t, I].
    A = np.concatenate([R, np.broadcast_to(np.eye(3), (T, 3, 3))], axis=2).reshape(-1, 6)
    y = np.einsum("nij,nj->ni", R, m).reshape(-1)
    N = A.T @ A / T
    rhs = A.T @ y / T
    # Eliminate b̄ (its block is I): the offset's normal equations S o = r, S the Schur
    # complement I − R̄ᵀR̄ (R̄ the mean orientation): what the turns tell about o.
    S = N[:3, :3] - N[:3, 3:] @ N[3:, :3]
    r = rhs[:3] - N[:3, 3:] @ rhs[3:]
    lam, V = np.linalg.eigh(S)
    keep = lam > min_observability
    o = V[:, keep] @ ((V[:, keep].T @ r) / lam[keep])
    b = rhs[3:] - N[3:, :3] @ o
    res = np.einsum("nij,nj->ni", R, m - o) - b
    return HardIronFit(o, b, np.sqrt(np.mean(res**2, axis=0)), lam)
