"""Attitude of the hand-held MTS from an IMU on it (the thesis's first item of future work, ch. 5).

The thesis gives the MTS the foot's orientation at stance, interpolated (2.5.2); the fusion's
default keeps the MTS level with the walking direction's yaw. With a gyroscope and an
accelerometer on the MTS (``Samples.hand_imu``) this streaming AHRS measures instead:

* **tilt** as the foot's orientation filter does (thesis 2.2, Eq. 9–12): the rate integrated
  (q̇ = ½ q ⊗ ω, Eq. 9b–10) and corrected by the deviation between the predicted and the
  measured gravity direction (e = a_pred × a_meas, Eq. 11–12a; ω += K_P e, Eq. 12b), plus a
  Mahony integral term that learns the gyroscope's bias from the same deviation (a cheap MEMS
  gyroscope's bias is degrees per second: MPU-6050, ±20 °/s at turn-on). The correction is
  skipped while |f| is far from g (the hand accelerating);
* **yaw** as the gyroscope's *relative* yaw anchored to a reference yaw the caller gives
  (the fusion's walking-direction yaw, in the estimator frame): the same proportional-integral
  correction about the vertical, with a small gain, so the hand's turning relative to the body
  (its lag behind the walking direction, its wobble) is measured over seconds, while over tens
  of seconds the MTS is held pointing along the walk (what the walking mode assumes always), and
  the z bias is learnt. Nothing here knows the hand's constant hold offset: the map does
  (the fusion's ``map_heading``).

A :class:`HandImuCalibration` (:func:`calibrate_hand_imu`, from two of the MTS's still
calibration poses of 3.2) removes the accelerometer's offset and the chip's tilt on the MTS
board: a cheap accelerometer's zero-g offset (MPU-6050: ±50 mg) is a degree or two of tilt
that no filter can see while walking.

The first ``init_s`` of samples (the walk's warm-up, at rest) give the initial tilt (the mean
specific force) and gyroscope bias (the mean rate); until then :attr:`HandAhrs.ready` is False.
State and settings are apart; the state is one flat array for the fusion's snapshot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.orientation import orientation_step_inplace
from estimator.quaternion import qabout_z, qfrom_gravity, qmatrix, qmul, qyaw, wrap_angle
from estimator.types import STANDARD_GRAVITY_MPS2, FloatArray


@dataclass(frozen=True)
class HandAhrsSettings:
    """Gains of the hand AHRS; rates in rad/s, times in s."""

    init_s: float = 1.5
    """Samples of the first this many seconds (at rest: the warm-up the foot estimator's
    calibration needs too) set the initial tilt and gyro bias."""
    kp: float = 0.7
    """K_P^a of Eq. 12b, rad/s per unit of the gravity deviation: the tilt follows the
    accelerometer over ~1.5 s, so the hand's step-rate bob (~1.5 m/s² at ~2 Hz) is filtered."""
    ki: float = 0.06
    """Integral gain on the gravity deviation (the gyro's tilt-axis bias), 1/s² (~kp²/8:
    overdamped)."""
    gate_mps2: float = 1.5
    """No gravity correction while | |f| − g | exceeds this, m/s² (the hand accelerating)."""
    yaw_kp: float = 0.3
    """Pull of the yaw towards the reference, 1/s (the hand's yaw relative to the walk is
    measured over a few seconds, assumed 0 beyond)."""
    yaw_ki: float = 0.0225
    """Integral gain on the yaw deviation (the gyro's bias about the vertical), 1/s²
    (yaw_kp²/4: critically damped; a slower integral left the turn-on bias's residue, a few
    °/s after the warm-up average, as tens of degrees of yaw for a minute)."""
    max_dt_s: float = 0.2
    """A longer gap between samples is not integrated (the rate over it is unknown)."""


STATE_SIZE = 17


@dataclass(frozen=True)
class HandImuCalibration:
    """The hand IMU's accelerometer offset (3,) m/s² (chip frame) and the chip-to-MTS rotation
    (3, 3) (its tilt only: the still poses cannot see a turn about the MTS's z)."""

    accel_offset_mps2: FloatArray
    chip_to_mts: FloatArray

    @staticmethod
    def identity() -> HandImuCalibration:
        return HandImuCalibration(np.zeros(3), np.eye(3))

    def apply(self, imu: FloatArray) -> FloatArray:
        """Chip readings (…, 6) → MTS frame, offset removed."""
        f = (np.asarray(imu[..., :3]) - self.accel_offset_mps2) @ self.chip_to_mts.T
        w = np.asarray(imu[..., 3:6]) @ self.chip_to_mts.T
        out: FloatArray = np.concatenate([f, w], axis=-1)
        return out

    def as_array(self) -> FloatArray:
        return np.concatenate([self.accel_offset_mps2, self.chip_to_mts.reshape(-1)])

    @staticmethod
    def from_array(a: FloatArray) -> HandImuCalibration:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (12,):
            raise ValueError(f"a hand IMU calibration has 12 values, got shape {a.shape}")
        return HandImuCalibration(a[:3].copy(), a[3:].reshape(3, 3).copy())


def calibrate_hand_imu(p1: FloatArray, p3: FloatArray) -> HandImuCalibration:
    """From the hand IMU's readings (N, 6) in the MTS's still poses P1 (flat) and P3 (P1 turned
    180° about the MTS's y axis), as the MTS's internal offsets are found (Eq. 34–35): the
    specific force flips with the pose and the offset does not, so the offset is the mean of
    the two means and the MTS's z axis in the chip frame is half their difference."""
    m1 = np.nanmean(np.asarray(p1, dtype=np.float64)[:, :3], axis=0)
    m3 = np.nanmean(np.asarray(p3, dtype=np.float64)[:, :3], axis=0)
    if not (np.all(np.isfinite(m1)) and np.all(np.isfinite(m3))):
        raise ValueError("the calibration poses have no hand IMU samples")
    d = 0.5 * (m1 - m3)
    if abs(float(np.linalg.norm(d)) - STANDARD_GRAVITY_MPS2) > 0.2 * STANDARD_GRAVITY_MPS2:
        raise ValueError(f"P1 and P3 differ by {2 * np.linalg.norm(d):.2f} m/s², not 2 g: "
                         "was P3 turned upside down?")  # fmt: skip
    off = np.array([0.5 * (m1[0] + m3[0]), 0.5 * (m1[1] + m3[1]), 0.5 * (m1[2] + m3[2])])
    # P3 flips x and z only: its y offset is the mean too (a table tilt about x leaks into it).
    up = d / np.linalg.norm(d)  # the MTS's z in the chip frame
    q = qfrom_gravity(up)  # chip-to-MTS, taking ``up`` onto e_z
    R = np.asarray(qmatrix(q), dtype=np.float64)
    return HandImuCalibration(off, R)


class HandAhrs:
    """The streaming filter; :meth:`update` per hand-IMU sample, :attr:`q` the attitude."""

    def __init__(
        self, settings: HandAhrsSettings | None = None,
        calibration: HandImuCalibration | None = None,
    ) -> None:  # fmt: skip
        self.settings = settings or HandAhrsSettings()
        self.calibration = calibration or HandImuCalibration.identity()
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        """MTS-to-frame quaternion; the frame's yaw is the reference yaw's (estimator frame)."""
        self.bias_radps = np.zeros(3)
        self._t = math.nan  # time of the last sample, s
        self._t0 = math.nan  # time of the first sample, s
        self._n = 0  # samples averaged for the initialisation
        self._sum_f = np.zeros(3)
        self._sum_w = np.zeros(3)
        self.ready = False

    def update(self, t_s: float, imu: FloatArray, yaw_ref_rad: float) -> None:
        """One sample: ``imu`` (6,) specific force (m/s²) then rate (rad/s), MTS frame;
        ``yaw_ref_rad`` the reference yaw at ``t_s`` (NaN: none)."""
        st = self.settings
        x = self.calibration.apply(np.asarray(imu, dtype=np.float64))
        f, w = x[:3], x[3:6]
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(w))):
            return
        if not self.ready:
            if not math.isfinite(self._t0):
                self._t0 = t_s
            self._n += 1
            self._sum_f += f
            self._sum_w += w
            self._t = t_s
            if t_s - self._t0 >= st.init_s and float(np.linalg.norm(self._sum_f)) > 0.0:
                self.q = qfrom_gravity(self._sum_f / self._n)
                if math.isfinite(yaw_ref_rad):
                    self.q = qmul(qabout_z(yaw_ref_rad - qyaw(self.q)), self.q)
                self.bias_radps = self._sum_w / self._n
                self.ready = True
            return
        dt = t_s - self._t
        self._t = t_s
        if not 0.0 < dt <= st.max_dt_s:
            return
        q = self.q
        wx, wy, wz = w - self.bias_radps
        # Predicted "up" in the MTS frame, Rᵀ e_z (Eq. 11b).
        vx = 2.0 * (q[1] * q[3] - q[0] * q[2])
        vy = 2.0 * (q[2] * q[3] + q[0] * q[1])
        vz = 2.0 * (q[0] * q[0] + q[3] * q[3]) - 1.0
        e = np.zeros(3)
        fn = float(np.linalg.norm(f))
        if abs(fn - STANDARD_GRAVITY_MPS2) <= st.gate_mps2:
            ux, uy, uz = f / fn
            # Deviation between measured and predicted gravity (Eq. 12a), measured × predicted.
            ea = np.array([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx])
            e += st.kp * ea
            self.bias_radps -= st.ki * ea * dt
        if math.isfinite(yaw_ref_rad):
            # The yaw deviation as a rotation about the vertical, seen in the MTS frame.
            ey = wrap_angle(yaw_ref_rad - qyaw(q)) * np.array([vx, vy, vz])
            e += st.yaw_kp * ey
            self.bias_radps -= st.yaw_ki * ey * dt
        # Corrected rate (Eq. 12b) integrated (Eq. 9b–10), no further gravity feedback there.
        orientation_step_inplace(self.q, wx + e[0], wy + e[1], wz + e[2], 0.0, 0.0, 0.0, dt, 0.0)

    # ---------------------------------------------------------------- snapshot
    def state(self) -> FloatArray:
        """The whole state as a flat array (:data:`STATE_SIZE`)."""
        return np.concatenate([self.q, self.bias_radps, [self._t, self._t0, float(self._n)],
                               self._sum_f, self._sum_w, [float(self.ready)]])  # fmt: skip

    def set_state(self, a: FloatArray) -> None:
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (STATE_SIZE,):
            raise ValueError(f"hand AHRS state must have {STATE_SIZE} values, got {a.shape}")
        self.q = a[0:4].copy()
        self.bias_radps = a[4:7].copy()
        self._t, self._t0, self._n = float(a[7]), float(a[8]), int(a[9])
        self._sum_f = a[10:13].copy()
        self._sum_w = a[13:16].copy()
        self.ready = bool(a[16] > 0.5)
