"""Quaternion and yaw helpers of the fusion (yaw of Eq. 24c, rotations about z, slerp between
stance attitudes)."""

from __future__ import annotations

import math

import numpy as np

from estimator.types import FloatArray


def _yaw(q: FloatArray) -> FloatArray:
    """Yaw (Eq. 24c) of quaternions (N, 4), rad."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out: FloatArray = np.arctan2(2 * (x * y + w * z), 2 * (w * w + x * x) - 1)
    return out


def _about_z(yaw: FloatArray) -> FloatArray:
    h = 0.5 * np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(h)
    out: FloatArray = np.stack([np.cos(h), z, z, np.sin(h)], axis=-1)
    return out


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products of (…, 4) arrays."""
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out: FloatArray = np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)  # fmt: skip
    return out


def slerp(q0: FloatArray, q1: FloatArray, f: float) -> FloatArray:
    """Spherical linear interpolation between unit quaternions (shorter arc), f in [0, 1]."""
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + f * (q1 - q0)
    else:
        th = math.acos(min(d, 1.0))
        q = (math.sin((1.0 - f) * th) * q0 + math.sin(f * th) * q1) / math.sin(th)
    out: FloatArray = q / np.linalg.norm(q)
    return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def mts_yaw_spread(q: FloatArray) -> float:
    """Circular standard deviation of the yaws of quaternions (N, 4), rad (a diagnostic)."""
    y = _yaw(q)
    r = float(np.hypot(np.mean(np.cos(y)), np.mean(np.sin(y))))
    return math.sqrt(max(-2.0 * math.log(max(r, 1e-12)), 0.0))
