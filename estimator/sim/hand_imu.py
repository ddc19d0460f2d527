"""An IMU on the MTS (optional): what a gyroscope and accelerometer rigid on the hand-held sensor
read, from the hand's true pose (:func:`estimator.sim.gait.hand_pose`).

The hand's pose is given in closed form but along a body path sampled every 5 cm and
interpolated linearly, so its derivatives are taken on a 1 kHz grid after a Gaussian smoothing
of ``smooth_s`` (a hand's motion has little above a few Hz; the sensor's own 20 Hz low-pass
would pass it): the angular rate in the MTS frame from consecutive quaternions, the
acceleration of the MTS centre from second differences, the specific force f = Rᵀ (a + g e_z).
A symmetric smoothing keeps the integral of the rate, so the integrated gyroscope agrees with
the true attitude (what the tests check) up to the sensor's errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from estimator.sim.gait import GaitPlan, hand_pose, quat_matrix, quat_mul
from estimator.sim.sensors import (
    HandImuProfile,
    TriadErrors,
    draw_triad_errors,
    measure_triad,
)
from estimator.types import STANDARD_GRAVITY_MPS2, FloatArray


@dataclass(frozen=True)
class HandMotion:
    """The MTS's true rate (N, 3) rad/s and specific force (N, 3) m/s², both in the MTS frame."""

    rate_radps: FloatArray
    specific_force_mps2: FloatArray


def hand_motion(
    plan: GaitPlan,
    t_s: FloatArray,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
    grid_hz: float = 1000.0,
    smooth_s: float = 0.03,
) -> HandMotion:
    """True angular rate and specific force of the MTS at times ``t_s`` (s)."""
    t = np.asarray(t_s, dtype=np.float64)
    if t.size == 0:
        return HandMotion(np.zeros((0, 3)), np.zeros((0, 3)))
    pad = 5.0 * smooth_s + 2.0 / grid_hz
    grid = np.arange(float(t[0]) - pad, float(t[-1]) + pad, 1.0 / grid_hz, dtype=np.float64)
    centre, q = hand_pose(plan, grid)
    sig = smooth_s * grid_hz
    dt = 1.0 / grid_hz
    # Rate: the body-frame increment q_k* ⊗ q_{k+1} (q MTS-to-floor), at the midpoints.
    qc = q[:-1] * np.array([1.0, -1.0, -1.0, -1.0])
    dq = quat_mul(qc, q[1:])
    dq *= np.sign(dq[:, :1] + 1e-300)
    rate = 2.0 * dq[:, 1:] / dt
    rate = gaussian_filter1d(rate, sig, axis=0, mode="nearest")
    mid = 0.5 * (grid[:-1] + grid[1:])
    w = np.stack([np.interp(t, mid, rate[:, j]) for j in range(3)], axis=1)
    # Acceleration of the centre (floor frame): second differences of the smoothed position.
    pos = gaussian_filter1d(centre, sig, axis=0, mode="nearest")
    acc = np.zeros_like(pos)
    acc[1:-1] = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / (dt * dt)
    acc[0], acc[-1] = acc[1], acc[-2]
    a = np.stack([np.interp(t, grid, acc[:, j]) for j in range(3)], axis=1)
    _, q_t = hand_pose(plan, t)
    R = quat_matrix(q_t)
    f = np.einsum("nji,nj->ni", R, a + np.array([0.0, 0.0, gravity_mps2]))  # Rᵀ (a + g e_z)
    return HandMotion(np.asarray(w, dtype=np.float64), np.asarray(f, dtype=np.float64))


def draw_mount(p: HandImuProfile, rng: np.random.Generator) -> FloatArray:
    """The chip-to-MTS rotation (3, 3) of one device (small angles, second order)."""
    r = p.mount_rotation_rad * rng.normal(size=3)
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    th = float(np.linalg.norm(r))
    if th == 0.0:
        return np.eye(3)
    return np.asarray(
        np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th**2 * K @ K,
        dtype=np.float64,
    )


@dataclass(frozen=True)
class HandImuErrors:
    """One device's drawn errors: the chip-to-MTS rotation (3, 3) and each triad's errors."""

    mount: FloatArray
    accel: TriadErrors
    gyro: TriadErrors


def draw_hand_imu_errors(p: HandImuProfile, rng: np.random.Generator) -> HandImuErrors:
    return HandImuErrors(draw_mount(p, rng), draw_triad_errors(p.accel, rng),
                         draw_triad_errors(p.gyro, rng))  # fmt: skip


def measure_hand_imu(
    p: HandImuProfile,
    motion: HandMotion,
    t_s: FloatArray,
    rng: np.random.Generator,
    errors: HandImuErrors | None = None,
) -> FloatArray:
    """Readings (N, 6): specific force (m/s²) then rate (rad/s), in the chip's frame (the MTS
    frame turned by the drawn mount rotation), with the profile's errors."""
    e = errors if errors is not None else draw_hand_imu_errors(p, rng)
    M = e.mount  # chip → MTS: a chip reading is Mᵀ of the MTS-frame value
    acc = measure_triad(p.accel, motion.specific_force_mps2 @ M, t_s, rng, e.accel)
    gyr = measure_triad(p.gyro, motion.rate_radps @ M, t_s, rng, e.gyro)
    return np.concatenate([acc, gyr], axis=1)


TABLE_TILT_RAD = 0.1 * math.pi / 180.0
"""1-sigma tilt of the table the calibration poses rest on (spirit-levelled; assumed)."""


def hand_imu_calibration_recordings(
    p: HandImuProfile,
    errors: HandImuErrors,
    seed: int = 0,
    samples: int = 500,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
) -> tuple[FloatArray, FloatArray]:
    """The hand IMU's readings (N, 6) in two of the MTS's still calibration poses (3.2): P1
    flat on a table, P3 = P1 turned 180° about its y axis (upside down), for
    :func:`estimator.mts_attitude.calibrate_hand_imu`. Deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    tilt = TABLE_TILT_RAD * rng.normal(size=2)
    up = np.array([tilt[1], -tilt[0], 1.0])
    up /= np.linalg.norm(up)  # the floor's up in P1's MTS frame
    t = np.arange(samples) / p.accel.rate_hz
    out = []
    for flip in (np.array([1.0, 1.0, 1.0]), np.array([-1.0, 1.0, -1.0])):  # Ry(π): x, z flip
        f = np.tile(gravity_mps2 * up * flip, (samples, 1))
        out.append(measure_hand_imu(p, HandMotion(np.zeros((samples, 3)), f), t, rng, errors))
    return out[0], out[1]
