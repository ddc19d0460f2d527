"""Sensor profiles and their errors: the thesis prototype (GY-85 on the foot, an MTS of four
BMC050-class magnetometers in the hand) and the MicroStrain 3DM-GX5-25 of the shared
SensorConnect logs.

Each triad's reading is  y = Q(sat(S M x + b₀ + b_rw(t) + b_gm(t) + n)),  with S the scale
errors, M the misalignment (small cross-axis rotations), b₀ the turn-on bias, b_rw a bias random
walk, b_gm a first-order Gauss–Markov bias of the datasheet's bias instability (the noise that is
not white), n white noise of the datasheet's density over the sensor's bandwidth, sat the range,
Q the resolution.
The MTS adds, per magnetometer j, the relative scale A_j and rotation T_j that the thesis's
calibration estimates (Eq. 31–33) and the internal (solder) offsets B^A it removes (Eq. 34–35).

Datasheet figures are cited beside each default. Where a datasheet gives no figure (bias random
walk of consumer parts, hard-iron offsets of the mounting) the value is an assumption and says
so. All randomness comes from a caller's seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from estimator.types import STANDARD_GRAVITY_MPS2, FloatArray

G = STANDARD_GRAVITY_MPS2
DEG = math.pi / 180.0
GAUSS_UT = 100.0


@dataclass(frozen=True)
class TriadProfile:
    """Error model of one 3-axis sensor, in its own unit (m/s², rad/s or µT)."""

    name: str
    rate_hz: float
    noise_density: tuple[float, float, float]
    """White-noise density per axis, unit/√Hz."""
    bandwidth_hz: float
    """Noise bandwidth (the output filter's), Hz: σ = density · √bandwidth."""
    turn_on_bias: tuple[float, float, float]
    """1-sigma of the bias drawn at power-on, per axis, unit."""
    bias_random_walk: float
    """Bias random walk, unit/√s."""
    scale_error: float
    """1-sigma of each axis's scale-factor error (fraction)."""
    misalignment_rad: float
    """1-sigma of each cross-axis coupling angle, rad."""
    range_: float
    """Full scale ±, unit (readings saturate there)."""
    resolution: float
    """One LSB, unit (readings are rounded to it)."""
    range_z: float | None = None
    """A different full scale for z (the BMC050's magnetometer), unit."""
    bias_instability: float = 0.0
    """1-sigma of a first-order Gauss–Markov bias (the datasheet's bias instability: the
    flicker floor of the Allan deviation), unit; 0 leaves it out."""
    bias_correlation_s: float = 100.0
    """Correlation time of that bias, s (of the order of the Allan minimum's averaging time)."""

    def ideal(self) -> TriadProfile:
        """The same sensor without any error (noiseless, bias-free, exact)."""
        return replace(
            self, noise_density=(0.0, 0.0, 0.0), turn_on_bias=(0.0, 0.0, 0.0),
            bias_random_walk=0.0, scale_error=0.0, misalignment_rad=0.0, range_=math.inf,
            resolution=0.0, range_z=None, bias_instability=0.0,
        )  # fmt: skip


@dataclass(frozen=True)
class MtsProfile:
    """The magnetic tensor sensor: four magnetometers at ±w/2 on x and y (thesis 3.1)."""

    magnetometer: TriadProfile
    baseline_m: float = 0.01
    """w, the spacing of each pair (thesis 3.1: w = 10 mm)."""
    solder_offset_ut: float = 3.0
    """1-sigma of each sensor's internal offset B^A from magnetic solder (Eq. 34), µT.
    Assumed: the thesis measures but does not report it."""
    relative_scale: float = 0.02
    """1-sigma of the diagonal of A_j (Eq. 31b), relative to sensor 1."""
    relative_rotation_rad: float = 1.0 * DEG
    """1-sigma of each angle of T_j (Eq. 31b): hand-soldered breakouts sit within a degree or
    two of each other. Assumed."""

    def ideal(self) -> MtsProfile:
        return replace(
            self, magnetometer=self.magnetometer.ideal(), solder_offset_ut=0.0,
            relative_scale=0.0, relative_rotation_rad=0.0,
        )  # fmt: skip


@dataclass(frozen=True)
class SensorSuite:
    """A foot IMU (accelerometer, gyroscope, magnetometer) and optionally an MTS in the hand."""

    name: str
    accel: TriadProfile
    gyro: TriadProfile
    mag: TriadProfile | None
    mts: MtsProfile | None
    timestamp_jitter_s: float
    """1-sigma of the host's timestamp error per row, s."""
    drop_probability: float
    """Chance that an IMU row is lost (bus or SD-card stalls)."""
    clock_ppm: float
    """1-sigma of the device clock's rate error, parts per million."""

    @property
    def rate_hz(self) -> float:
        return self.accel.rate_hz

    def ideal(self) -> SensorSuite:
        """Noiseless, bias-free, exact sensors at the same rates, no jitter, no drops."""
        return replace(
            self,
            accel=self.accel.ideal(),
            gyro=self.gyro.ideal(),
            mag=None if self.mag is None else self.mag.ideal(),
            mts=None if self.mts is None else self.mts.ideal(),
            timestamp_jitter_s=0.0,
            drop_probability=0.0,
            clock_ppm=0.0,
        )


# ---------------------------------------------------------------- the thesis prototype (GY-85)

ADXL345 = TriadProfile(
    name="ADXL345",
    rate_hz=200.0,  # ODR 200 Hz (datasheet Table 7), bandwidth ODR/2
    # Noise 0.75 LSB rms x/y, 1.1 LSB rms z at 100 Hz ODR, 3.9 mg/LSB (datasheet Table 1):
    # 2.9 / 4.3 mg over 50 Hz → 0.41 / 0.61 mg/√Hz.
    noise_density=(0.41e-3 * G, 0.41e-3 * G, 0.61e-3 * G),
    bandwidth_hz=100.0,
    # 0 g offset ±150 mg x/y, ±250 mg z (min/max, datasheet Table 1), taken as 3 sigma.
    turn_on_bias=(0.05 * G, 0.05 * G, 0.083 * G),
    bias_random_walk=1e-4 * G,  # assumed; offset drift ±0.8 mg/°C (Table 1) over a walk's warming
    scale_error=0.03,  # sensitivity 230–282 LSB/g around 256 (Table 1): ±10 % max, 3 % 1-sigma
    misalignment_rad=0.01 / 3,  # cross-axis sensitivity ±1 % (Table 1), as 3 sigma
    range_=16.0 * G,  # ±16 g full resolution
    resolution=3.9e-3 * G,  # 3.9 mg/LSB full resolution (Table 1)
)
ITG3205 = TriadProfile(
    name="ITG-3205",
    rate_hz=200.0,
    # Rate noise spectral density 0.03 °/s/√Hz; total RMS noise 0.38 °/s at 100 Hz (datasheet
    # Table, "Gyro Noise Performance").
    noise_density=(0.038 * DEG, 0.038 * DEG, 0.038 * DEG),
    bandwidth_hz=98.0,  # DLPF_CFG = 2 (98 Hz)
    turn_on_bias=(13.0 * DEG, 13.0 * DEG, 13.0 * DEG),  # initial ZRO tolerance ±40 °/s, 3 sigma
    bias_random_walk=0.02 * DEG,  # assumed; ZRO variation ±40 °/s over −40…85 °C
    scale_error=0.02,  # sensitivity scale factor tolerance ±6 %, 3 sigma
    misalignment_rad=0.02 / 3,  # cross-axis sensitivity ±2 %
    range_=2000.0 * DEG,  # ±2000 °/s
    resolution=DEG / 14.375,  # 14.375 LSB per °/s
)
HMC5883L = TriadProfile(
    name="HMC5883L",
    rate_hz=75.0,  # highest continuous-mode output rate, 75 Hz (datasheet Table, DOR)
    # Noise floor 2 milli-gauss (1-sigma of 100 samples, GN = 0, datasheet spec table), as a
    # density over the 37.5 Hz band.
    noise_density=(0.2 / math.sqrt(37.5),) * 3,
    bandwidth_hz=37.5,
    turn_on_bias=(5.0, 5.0, 5.0),  # assumed hard iron of the board and shoe, µT
    bias_random_walk=0.01,  # assumed, µT/√s
    scale_error=0.017,  # gain tolerance ±5 % (GN settings), 3 sigma
    misalignment_rad=0.002,  # cross-axis sensitivity ±0.2 % FS/gauss
    range_=1.3 * GAUSS_UT,  # default gain ±1.3 Ga
    resolution=0.092,  # 1090 LSB/Ga at GN = 1: 0.92 mG
)
BMC050_MAG = TriadProfile(
    name="BMC050 magnetometer",
    rate_hz=50.0,  # forced mode, regular preset: up to 100 Hz (datasheet, ODR table)
    # RMS noise 0.6 µT in the regular preset (BMM050/BMC050 family, datasheet noise table)
    # over the ODR/2 band.
    noise_density=(0.6 / math.sqrt(25.0),) * 3,
    bandwidth_hz=25.0,
    turn_on_bias=(10.0 / 3,) * 3,  # zero-B offset ±10 µT (datasheet, TA = 25 °C), 3 sigma
    bias_random_walk=0.005,  # assumed; TCO small after temperature compensation
    scale_error=0.0,  # sensitivity errors are the MTS's relative scales (MtsProfile)
    misalignment_rad=0.0,  # likewise its relative rotations
    range_=1000.0,  # ±1000 µT x/y (datasheet key features)
    resolution=0.3,  # device resolution 0.3 µT (datasheet, magnetometer output signal)
    range_z=2500.0,  # ±2500 µT z
)
PROTOTYPE = SensorSuite(
    name="prototype",
    accel=ADXL345,
    gyro=ITG3205,
    mag=HMC5883L,
    mts=MtsProfile(BMC050_MAG),
    timestamp_jitter_s=3e-4,  # Arduino Uno polling over I²C and logging to SD: assumed
    drop_probability=2e-3,  # SD-card write stalls: assumed
    clock_ppm=100.0,  # ceramic resonator of the Uno, ±0.5 % worst; typical 100 ppm
)

# ---------------------------------------------------------------- MicroStrain 3DM-GX5-25

GX5_ACCEL = TriadProfile(
    name="3DM-GX5-25 accelerometer",
    rate_hz=200.0,  # the SensorConnect logs are at 200 Hz
    noise_density=(100e-6 * G,) * 3,  # noise density 100 µg/√Hz (datasheet, accelerometer)
    bandwidth_hz=100.0,
    turn_on_bias=(0.002 * G / 3,) * 3,  # initial bias error ±0.002 g, 3 sigma
    bias_random_walk=0.0,  # no rate random walk given; the drift is the bias instability below
    scale_error=0.0005 / 3,  # scale factor stability ±0.05 %
    misalignment_rad=0.08 * DEG / 3,  # alignment ±0.08° (calibrated)
    range_=20.0 * G,  # ±20 g option: the logs reach 14 g on one axis at heel strike (SC35)
    resolution=1e-5,  # IEEE-754 float output: quantisation negligible
    bias_instability=0.04e-3 * G,  # bias instability 0.04 mg (datasheet)
)
GX5_GYRO = TriadProfile(
    name="3DM-GX5-25 gyroscope",
    rate_hz=200.0,
    noise_density=(0.005 * DEG,) * 3,  # noise density 0.005 °/s/√Hz (datasheet, gyroscope)
    bandwidth_hz=100.0,
    turn_on_bias=(0.04 * DEG / 3,) * 3,  # initial bias error ±0.04 °/s, 3 sigma
    bias_random_walk=0.0,  # no rate random walk given; the drift is the bias instability below
    scale_error=0.0005 / 3,  # scale factor stability ±0.05 %
    misalignment_rad=0.08 * DEG / 3,
    # The SensorConnect logs clip: their pitch axis plateaus at 493–507 °/s in fast swings
    # (SC31, 33, 34, 35; 43 samples in SC35), the factory calibration applied after the clip
    # smearing the plateau by ±1 %. So the recording unit ran at about ±500 °/s (the logs'
    # |ω| reaches 730 °/s only summed over axes).
    range_=500.0 * DEG,
    resolution=1e-6,
    bias_instability=8.0 / 3600.0 * DEG,  # bias instability 8 °/h (datasheet)
)
GX5_MAG = TriadProfile(
    name="3DM-GX5-25 magnetometer",
    rate_hz=100.0,
    noise_density=(400e-6 * GAUSS_UT,) * 3,  # noise density 400 µG/√Hz (datasheet, magnetometer)
    bandwidth_hz=50.0,
    turn_on_bias=(1.0, 1.0, 1.0),  # hard iron after the factory calibration, assumed µT
    bias_random_walk=0.005,
    scale_error=0.001,
    misalignment_rad=0.1 * DEG,
    range_=8.0 * GAUSS_UT,  # ±8 gauss
    resolution=1e-4,
)
GX5_25 = SensorSuite(
    name="gx5",
    accel=GX5_ACCEL,
    gyro=GX5_GYRO,
    mag=GX5_MAG,
    mts=MtsProfile(BMC050_MAG),  # the logs had no MTS; the hand unit is the prototype's
    timestamp_jitter_s=2e-5,  # device-stamped (GPS-grade internal clock): small
    drop_probability=1e-4,  # USB: rare
    clock_ppm=20.0,
)

SUITES: dict[str, SensorSuite] = {"prototype": PROTOTYPE, "gx5": GX5_25}
"""Sensor suites by the name the CLI takes (``--sensors``)."""

# ---------------------------------------------------------------- an IMU on the MTS (optional)


@dataclass(frozen=True)
class HandImuProfile:
    """A 6-axis IMU soldered onto the MTS board (the thesis's first item of future work, ch. 5),
    read with the MTS at its rate, at the MTS's centre (no lever arm)."""

    accel: TriadProfile
    gyro: TriadProfile
    mount_rotation_rad: float = 1.0 * DEG
    """1-sigma of each angle of the chip's fixed rotation against the MTS frame (a breakout
    soldered by hand, as the MTS's relative rotations; assumed). Nothing removes it: it is
    a constant tilt error of whatever attitude the IMU gives."""

    def ideal(self) -> HandImuProfile:
        return replace(self, accel=self.accel.ideal(), gyro=self.gyro.ideal(),
                       mount_rotation_rad=0.0)  # fmt: skip


# InvenSense MPU-6050 (the GY-521 breakout: the GY-85's hobby class), Product Specification
# PS-MPU-6000A-00 rev. 3.4, read at the MTS's 50 Hz with DLPF_CFG = 4 (accel 21 Hz, gyro 20 Hz).
MPU6050_ACCEL = TriadProfile(
    name="MPU-6050 accelerometer",
    rate_hz=BMC050_MAG.rate_hz,
    noise_density=(400e-6 * G,) * 3,  # noise power spectral density 400 µg/√Hz
    bandwidth_hz=21.0,
    # Zero-G initial calibration tolerance ±50 mg x/y, ±80 mg z, taken as 3 sigma (~1° of tilt).
    turn_on_bias=(0.05 * G / 3, 0.05 * G / 3, 0.08 * G / 3),
    # Assumed: zero-G change ±35 mg over 0–70 °C (0.5 mg/°C) and a hand warming the board by
    # about a degree over minutes.
    bias_random_walk=3e-5 * G,
    scale_error=0.01,  # sensitivity initial calibration tolerance ±3 %, 3 sigma
    misalignment_rad=0.02 / 3,  # cross-axis sensitivity ±2 %
    range_=2.0 * G,  # AFS_SEL = 0: ±2 g (a hand stays well inside)
    resolution=G / 16384.0,  # 16384 LSB/g
    bias_instability=0.1e-3 * G,  # assumed: the datasheet gives none; consumer MEMS ~0.1 mg
)
MPU6050_GYRO = TriadProfile(
    name="MPU-6050 gyroscope",
    rate_hz=BMC050_MAG.rate_hz,
    noise_density=(0.005 * DEG,) * 3,  # rate noise spectral density 0.005 °/s/√Hz
    bandwidth_hz=20.0,
    turn_on_bias=(20.0 * DEG / 3,) * 3,  # initial ZRO tolerance ±20 °/s, 3 sigma
    bias_random_walk=0.02 * DEG,  # assumed, as the ITG-3205's; ZRO ±20 °/s over −40…85 °C
    scale_error=0.01,  # sensitivity scale factor tolerance ±3 %, 3 sigma
    misalignment_rad=0.02 / 3,  # cross-axis sensitivity ±2 %
    range_=250.0 * DEG,  # FS_SEL = 0: ±250 °/s
    resolution=DEG / 131.0,  # 131 LSB per °/s
    bias_instability=0.01 * DEG,  # assumed: none in the datasheet; tens of °/h in this class
    bias_correlation_s=100.0,
)
MPU6050 = HandImuProfile(MPU6050_ACCEL, MPU6050_GYRO)
"""The default hand IMU (``simulate_walk(..., hand_imu=MPU6050)``); off unless asked for."""


# ---------------------------------------------------------------- applying the errors


@dataclass(frozen=True)
class TriadErrors:
    """One power-on's drawn errors: the combined scale-and-misalignment matrix and the bias."""

    matrix: FloatArray  # (3, 3)
    bias: FloatArray  # (3,)


def draw_triad_errors(p: TriadProfile, rng: np.random.Generator) -> TriadErrors:
    """Scale (diagonal) and misalignment (off-diagonal) errors and the turn-on bias."""
    m = np.eye(3) + np.diag(p.scale_error * rng.normal(size=3))
    off = p.misalignment_rad * rng.normal(size=(3, 3))
    np.fill_diagonal(off, 0.0)
    return TriadErrors(m + off, np.asarray(p.turn_on_bias) * rng.normal(size=3))


def measure_triad(
    p: TriadProfile,
    true: FloatArray,
    t_s: FloatArray,
    rng: np.random.Generator,
    errors: TriadErrors | None = None,
) -> FloatArray:
    """Readings (N, 3) of true values (N, 3) sampled at times t_s, with the profile's errors."""
    e = errors if errors is not None else draw_triad_errors(p, rng)
    y = true @ e.matrix.T + e.bias
    n = true.shape[0]
    if p.bias_random_walk > 0.0 and n > 1:
        dt = np.diff(t_s, prepend=t_s[0])
        y += p.bias_random_walk * np.cumsum(rng.normal(size=(n, 3)) * np.sqrt(dt)[:, None], axis=0)
    if p.bias_instability > 0.0 and n > 1:
        # First-order Gauss–Markov, started stationary: b_k = φ b_{k−1} + √(1−φ²) σ n_k.
        dt_med = float(np.median(np.diff(t_s)))
        phi = math.exp(-dt_med / p.bias_correlation_s)
        drive = rng.normal(size=(n, 3)) * (p.bias_instability * math.sqrt(1.0 - phi * phi))
        b0 = p.bias_instability * rng.normal(size=3)
        y += lfilter([1.0], [1.0, -phi], drive, axis=0, zi=(phi * b0)[None, :])[0]
    sigma = np.asarray(p.noise_density) * math.sqrt(p.bandwidth_hz)
    if np.any(sigma > 0.0):
        y += rng.normal(size=(n, 3)) * sigma
    lim = np.array([p.range_, p.range_, p.range_z if p.range_z is not None else p.range_])
    y = np.clip(y, -lim, lim)
    if p.resolution > 0.0:
        y = np.round(y / p.resolution) * p.resolution
    return np.asarray(y, dtype=np.float64)


@dataclass(frozen=True)
class MtsErrors:
    """Per-magnetometer (4) errors: matrices (4, 3, 3) taking the field in the MTS frame at the
    sensor to its reading (A_j T_j, Eq. 31b), and offsets (4, 3) (turn-on + solder, Eq. 34)."""

    matrix: FloatArray
    offset_ut: FloatArray


def draw_mts_errors(p: MtsProfile, rng: np.random.Generator) -> MtsErrors:
    mats = np.empty((4, 3, 3))
    for j in range(4):
        a = np.diag(1.0 + p.relative_scale * rng.normal(size=3))  # A_j, Eq. 31b
        r = p.relative_rotation_rad * rng.normal(size=3)
        K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        t = np.eye(3) + K + 0.5 * K @ K  # T_j, a small rotation (second order)
        mats[j] = a @ t
    turn_on = np.asarray(p.magnetometer.turn_on_bias) * rng.normal(size=(4, 3))
    solder = p.solder_offset_ut * rng.normal(size=(4, 3))  # B^A, Eq. 34
    return MtsErrors(mats, turn_on + solder)


def measure_mts(
    p: MtsProfile,
    field_mts_ut: FloatArray,
    t_s: FloatArray,
    rng: np.random.Generator,
    errors: MtsErrors | None = None,
) -> FloatArray:
    """Readings (N, 4, 3) of the true field at the four sensors, in the MTS frame (N, 4, 3)."""
    e = errors if errors is not None else draw_mts_errors(p, rng)
    out = np.empty_like(field_mts_ut)
    for j in range(4):
        te = TriadErrors(e.matrix[j], e.offset_ut[j])
        out[:, j, :] = measure_triad(p.magnetometer, field_mts_ut[:, j, :], t_s, rng, te)
    return out
