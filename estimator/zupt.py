"""Zero-velocity update with linear velocity-drift removal over a swing (2.3.2, Eq. 13–14)."""

from __future__ import annotations

import math

import numpy as np

from estimator.jit import jit
from estimator.quaternion import rotate3
from estimator.types import FloatArray


@jit
def correct_swing(
    t_s: FloatArray,
    dt_s: FloatArray,
    v_hat: FloatArray,
    n: int,
    t_k1: float,
    p_start: FloatArray,
    v_start: FloatArray,
    correct: bool,
    v_out: FloatArray,
    p_out: FloatArray,
) -> float:
    """Correct buffered swing rows 0..n−1, the last (k2) being where the foot came to rest.

    ``v_hat`` holds the integrated velocities (Eq. 13a); ``t_k1`` is the time of the last rest
    sample before the swing, where the velocity was ``v_start``. With ``correct`` the drift
    v̂(k2) is removed linearly in time (Eq. 13b; the matching acceleration correction is Eq. 13c),
    so that v(k2) = 0; without it the velocities pass through. Positions follow from the
    trapezoid p(t) = p(t−1) + ½ (v(t−1) + v(t)) Δt, which is Eq. 14 with v(t−1): the text's
    v(t) Δt + ½ a Δt² would count the last step's velocity change twice. Returns the path length.
    """
    span = t_s[n - 1] - t_k1
    vx, vy, vz = v_start[0], v_start[1], v_start[2]
    px, py, pz = p_start[0], p_start[1], p_start[2]
    length = 0.0
    for i in range(n):
        f = (t_s[i] - t_k1) / span if (correct and span > 0.0) else 0.0
        nvx = v_hat[i, 0] - v_hat[n - 1, 0] * f  # Eq. 13b
        nvy = v_hat[i, 1] - v_hat[n - 1, 1] * f
        nvz = v_hat[i, 2] - v_hat[n - 1, 2] * f
        if correct and i == n - 1:
            nvx = 0.0
            nvy = 0.0
            nvz = 0.0
        dx = 0.5 * (vx + nvx) * dt_s[i]  # Eq. 14 (trapezoid)
        dy = 0.5 * (vy + nvy) * dt_s[i]
        dz = 0.5 * (vz + nvz) * dt_s[i]
        px += dx
        py += dy
        pz += dz
        length += math.sqrt(dx * dx + dy * dy)
        v_out[i, 0] = nvx
        v_out[i, 1] = nvy
        v_out[i, 2] = nvz
        p_out[i, 0] = px
        p_out[i, 1] = py
        p_out[i, 2] = pz
        vx, vy, vz = nvx, nvy, nvz
    return length


CLIMB_RING = 31
"""Capacity of the ring of stride climbs the learnt climb is the median of (in the kernel's
scalar state)."""


@jit
def remove_rise(
    t_s: FloatArray, v_out: FloatArray, p_out: FloatArray, n: int, t_k1: float, dz_m: float
) -> None:
    """Take a height change ``dz_m`` out of a corrected swing from rest to rest (rows 0..n−1,
    the rest before it at ``t_k1``) with the velocity shape 6Δz τ(1−τ)/T (τ = (t − t_k1)/T),
    which keeps the velocity zero at both rests (Eq. 13b's end condition) and leaves the
    horizontal untouched."""
    span = t_s[n - 1] - t_k1
    if not span > 0.0:
        return
    for i in range(n):
        tau = (t_s[i] - t_k1) / span
        p_out[i, 2] -= dz_m * tau * tau * (3.0 - 2.0 * tau)
        v_out[i, 2] -= dz_m * 6.0 * tau * (1.0 - tau) / span


@jit
def level_rise(rise_m: float, climb_m: float, max_rise_m: float) -> bool:
    """A stride that rose by ``rise_m`` is level: within ``max_rise_m`` of no rise or of the
    climb the sensor's errors add (``climb_m``)."""
    return abs(rise_m) < max_rise_m or abs(rise_m - climb_m) < max_rise_m


@jit
def level_swing(
    t_s: FloatArray,
    v_out: FloatArray,
    p_out: FloatArray,
    n: int,
    t_k1: float,
    z_start_m: float,
    max_rise_m: float,
    climb_m: float = 0.0,
    unlevelled_m: float = 0.0,
) -> float:
    """Level-floor constraint on a corrected swing from rest to rest (ours); returns the height
    removed, m.

    A tilt error ε about the walking direction's normal, which the accelerometer cannot tell from
    its own bias at rest (10 mg ≈ 0.01 rad), leaks ε·a_forward into the vertical and climbs or
    sinks every stride by ε·L, 1–5 cm on the shared logs; per-axis scale errors of the
    accelerometer do the same as the foot pitches. ``climb_m`` is the climb those errors are
    expected to add to this stride (the learnt climb, see ``kernel._learnt_climb``). Indoors a
    stride that rises by less than ``max_rise_m``, or by less than that beyond ``climb_m``, is
    level: its whole rise Δz is removed. A stair stride climbs two risers (≥ 20 cm) and a ramp
    of 1:20–1:12 7–12 cm: it loses only ``unlevelled_m`` (the climb, once enough strides have
    taught it). Heights go out with :func:`remove_rise`'s shape.
    """
    span = t_s[n - 1] - t_k1
    if not span > 0.0:
        return 0.0
    dz = float(p_out[n - 1, 2] - z_start_m)
    if not level_rise(dz, climb_m, max_rise_m):
        dz = unlevelled_m
    remove_rise(t_s, v_out, p_out, n, t_k1, dz)
    return dz


def zupt_batch(
    t_s: FloatArray, accel_floor_mps2: FloatArray, t_k1: float
) -> tuple[FloatArray, FloatArray]:
    """One swing from rest at ``t_k1`` to rest at ``t_s[-1]``: corrected (velocity, position).

    ``accel_floor_mps2`` is the gravity-free acceleration in the floor frame. For tests.
    """
    n = t_s.shape[0]
    dt = np.diff(np.concatenate([[t_k1], t_s]))
    v_hat = np.cumsum(accel_floor_mps2 * dt[:, None], axis=0)  # Eq. 13a
    v = np.empty((n, 3))
    p = np.empty((n, 3))
    correct_swing(t_s, dt, v_hat, n, t_k1, np.zeros(3), np.zeros(3), True, v, p)
    return v, p


@jit
def lever_velocity(
    q: FloatArray, wx: float, wy: float, wz: float, r: FloatArray
) -> tuple[float, float, float]:
    """Floor-frame velocity of the IMU on a foot that turns at ω (sensor frame, rad/s) about a
    point fixed on the ground at −r from it (sensor frame, m): v = R (ω × r), m/s.

    A stance's zero velocity holds at the foot's contact point, not at the sensor: while the foot
    rolls (heel-off, at 1–3 rad/s on the shared logs, and the sensor 4–9 cm from the point it
    rolls about) the sensor moves at 0.1–0.2 m/s.
    """
    cx = wy * r[2] - wz * r[1]
    cy = wz * r[0] - wx * r[2]
    cz = wx * r[1] - wy * r[0]
    return rotate3(q, cx, cy, cz)


@jit
def add_lever_velocity(
    t_s: FloatArray,
    dt_s: FloatArray,
    v_out: FloatArray,
    p_out: FloatArray,
    n: int,
    t_k1: float,
    p_start: FloatArray,
    va: FloatArray,
    vb: FloatArray,
) -> float:
    """A swing corrected to rest at both ends (``correct_swing``, rows 0..n−1) moved to start at
    velocity ``va`` (at ``t_k1``) and end at ``vb`` (row n−1), the sensor's velocities on the
    rolling foot (:func:`lever_velocity`): Eq. 13b with v(k1) = va and v(k2) = vb adds
    va (1 − f) + vb f to every row, f = (t − t_k1)/T, and the positions follow by the trapezoid
    (Eq. 14) from ``p_start``. Returns the new horizontal path length, m."""
    span = t_s[n - 1] - t_k1
    if not span > 0.0:
        return 0.0
    ex, ey, ez = va[0], va[1], va[2]  # the added velocity at the start
    sx = 0.0
    sy = 0.0
    sz = 0.0
    length = 0.0
    px, py = p_start[0], p_start[1]
    for i in range(n):
        f = (t_s[i] - t_k1) / span
        nx = va[0] * (1.0 - f) + vb[0] * f
        ny = va[1] * (1.0 - f) + vb[1] * f
        nz = va[2] * (1.0 - f) + vb[2] * f
        sx += 0.5 * (ex + nx) * dt_s[i]
        sy += 0.5 * (ey + ny) * dt_s[i]
        sz += 0.5 * (ez + nz) * dt_s[i]
        ex, ey, ez = nx, ny, nz
        v_out[i, 0] += nx
        v_out[i, 1] += ny
        v_out[i, 2] += nz
        p_out[i, 0] += sx
        p_out[i, 1] += sy
        p_out[i, 2] += sz
        length += math.hypot(p_out[i, 0] - px, p_out[i, 1] - py)
        px, py = p_out[i, 0], p_out[i, 1]
    return length
