"""Settings of every stage: frozen dataclasses with defaults, apart from the state they steer.

One set of defaults serves every recording (real or simulated); nothing here is tuned to a file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

StanceDetector = Literal["threshold", "shoe"]


@dataclass(frozen=True)
class CalibrationSettings:
    """IMU calibration from a stationary warm-up (thesis 3.2)."""

    warmup_s: float = 1.5
    """Length of the warm-up window at the start of a recording, s."""
    still_window_s: float = 0.5
    """The bias and attitude come from the stillest window of this length in the warm-up, s."""
    max_warmup_gyro_std_radps: float = 0.02
    """Gyro standard deviation (all axes) above which that window is judged not at rest (then
    no bias is taken); the GY-85's ITG-3205 has 0.38 °/s rms noise, i.e. 0.0066 rad/s."""
    max_warmup_accel_std_mps2: float = 0.3
    """Standard deviation of |accel| above which the warm-up is judged not stationary, m/s²."""
    correct_accel_scale: bool = True
    """Rescale the accelerometer so that it reads 1 g at rest (cheap sensors read 0.97 g)."""
    gyro_bias: bool = True
    """Subtract the warm-up mean of the gyroscope."""
    online_gyro_bias: bool = False
    """Go on learning the gyro bias wherever the foot is truly still (see
    ``kernel._learn_gyro_bias``): a warm-up of 1.5 s is short, and people fidget in it.
    Off by default: on the shared logs it helps short_walk (0.142 → 0.115 m) and
    SensorConnectData_32/34/35 a little but hurts long_walk (0.244 → 0.49 m), SensorConnectData_31
    (0.54 → 1.03 %) and _33 (0.05 → 1.45 %): a standing foot sways slowly and steadily, which no
    test on the rate alone tells from a bias (see the ablation row)."""
    still_max_rate_radps: float = 0.05
    """Truly still: the mean angular rate over the stance test's window, less the bias learnt so
    far, below this, rad/s (3 °/s, the threshold of x-io Fusion's gyroscope offset correction;
    a walking stance rolls the foot at 0.2–0.7 rad/s)."""
    still_max_spread_radps: float = 0.02
    """... and steady: rms of the rate about its window mean below this, rad/s (about three
    times the gyro noise of the shared logs, 2–7 mrad/s an axis)."""
    still_max_tilt_rad: float = math.inf
    """... and gravity's direction in the sensor frame (the stance test's window mean) within
    this angle of where it was when the still time began, rad (inf: no such test). A swaying
    foot turns gravity in the sensor frame, a bias does not; 0.01 is three times the noise of
    that direction on the noisiest shared log (0.09 m/s² an axis over the window's 8 rows).
    With the learning on, 0.01 brings SensorConnectData_31/32/33 back from 0.61/0.43/1.36 % to
    0.40/0.32/0.09 %, but long_walk stays at 0.37 m (0.157 without learning): it learns
    0.013 rad/s there with or without the test, so what passes for bias there does not tilt
    the foot (see the ablation row)."""
    still_min_s: float = 0.5
    """... held for at least this long before its samples count, s (a walking stance's flat-foot
    phase is shorter, so steps do not feed the bias with the foot's roll)."""
    bias_memory_s: float = 60.0
    """The learnt bias is the mean over the still time gathered, up to this horizon, s (gyro
    bias wanders with temperature over minutes)."""


@dataclass(frozen=True)
class LowpassSettings:
    """Causal Butterworth low-pass filters (thesis 2.2.1), run with carried state."""

    accel_cutoff_hz: float = 5.0
    """Cut-off of the accelerometer filter feeding the gravity correction and stance test."""
    mag_cutoff_hz: float = 1.0
    """Cut-off of the magnetometer filter feeding the heading measurement (Eq. 23)."""
    order: int = 2


@dataclass(frozen=True)
class OrientationSettings:
    """Quaternion integration with proportional gravity feedback (Eq. 9–12)."""

    kp_stance: float = 0.5
    """K_P^a while the foot is at rest, rad/s per unit cross product (Eq. 12b)."""
    kp_swing: float = 0.0
    """K_P^a in swing, where the low-passed specific force is not gravity (thesis Table 4)."""
    gravity_correction: bool = True
    """Apply Eq. 12 at all; off gives pure gyro integration (for the ablation)."""
    use_lowpass: bool = False
    """Feed the low-passed accelerometer to Eq. 12a (else the raw one: thesis Table 4)."""


@dataclass(frozen=True)
class StanceSettings:
    """Stance (zero-velocity) detection (2.3.1)."""

    detector: StanceDetector = "shoe"
    """``threshold``: the thesis's test on the low-passed |a|; ``shoe``: the GLRT of
    Skog et al. (2010) on acceleration and angular rate, which survives fast and varying pace."""
    threshold_mps2: float = 0.6
    """``threshold``: stance while | |a_lp| − g | is below this, m/s²."""
    shoe_window_s: float = 0.04
    """``shoe``: trailing window of the test, s."""
    shoe_sigma_accel_mps2: float = 0.4
    """``shoe``: accelerometer noise scale of the test, m/s²."""
    shoe_sigma_gyro_radps: float = 0.25
    """``shoe``: gyroscope noise scale of the test, rad/s."""
    shoe_gamma: float = 30.0
    """``shoe``: stance while the test statistic is below this (dimensionless); with
    ``shoe_adaptive``, the lowest threshold."""
    shoe_adaptive: bool = True
    """``shoe``: let the threshold follow the pace (see ``kernel._adaptive_gamma``)."""
    shoe_gamma_max: float = 1000.0
    """``shoe_adaptive``: the highest threshold."""
    shoe_adapt_decay_per_s: float = 1.0
    """``shoe_adaptive``: how fast the envelopes of log T relax, per second."""
    shoe_adapt_mix: float = 0.35
    """``shoe_adaptive``: where between the rest and swing levels (in log T) the threshold sits."""
    min_stance_s: float = 0.04
    """A stance is confirmed only after the test has held this long, s."""
    min_swing_s: float = 0.2
    """No stance is confirmed sooner than this after the foot left the ground, s."""
    max_stance_speed_mps: float = math.inf
    """A brief stance is refused where the swing's integrated velocity still exceeds this, m/s
    (off by default: with a poor attitude it refuses good stances too)."""
    max_implied_tilt_rad: float = 0.5
    """A brief stance is refused where explaining the swing's horizontal velocity there as drift
    would take a mid-swing tilt error above this, rad (see ``kernel._implied_tilt``; inf turns
    it off). No gyro loses 29° of tilt in one swing: the foot is still moving (the noiseless
    simulated R2 walk's door turn, 0.62 % → 0.02 %). The real logs' brief stances need less:
    from 0.4 to 1.0 six of them give the same figures and SensorConnectData_35 moves by 0.07 %
    at most; at 0.3 they move (SC34 2.65 → 1.77 %, SC35 2.96 → 3.30 %)."""
    max_stance_peak_fraction: float = 0.8
    """A brief stance is refused where the swing's integrated speed there is still at least this
    fraction of its peak over the swing (see ``kernel._still_at_swing_speed``; inf turns it off):
    a foot that comes to rest has slowed down, and the integrated velocity left at a footfall
    is only the drift. A slow walker's foot can pass mid-swing with little rotation, so the
    stance test holds there for a few samples (the simulated cane walker, R3 trial 1, at 0.6
    m/s: seven such stances confirmed, at 0.96-1.0 of the peak, which cut the swing and let
    Eq. 13b take its velocity out as drift; six are brief and refused). The brief stances of
    the shared real logs are at 0.53 of it at most (their figures do not move), the simulated
    walks' true ones at 0.65. Like the other gates it spares a stance held 3 ``min_stance_s``:
    SensorConnectData_35's first strides, with a poor attitude, reach their stances at 4-5.6
    m/s, their peak."""
    swing_lookback_s: float = 0.0
    """Rest samples are held this long before they are final: when the foot lifts, the test
    sees it some samples late, and those samples join the swing (0 turns this off), s.
    Off by default: one SHOE window (0.04 s; the real stances' last rows already turn the foot,
    see docs/estimator.md) lengthens the SensorConnect strides (path 0.937/0.954/0.952/0.960 →
    0.952/0.967/0.965/0.975 of the footprints' on _31–_34) and brings short_walk from 0.116 to
    0.081 m and SensorConnectData_34 from 2.65 to 2.27 %, but long_walk goes 0.157 → 0.168 m,
    _31 0.48 → 0.87 % and _35 2.96 → 3.17 % (see the ablation row)."""
    max_swing_s: float = 2.5
    """A swing longer than this is closed without drift removal (and flagged), s."""
    max_airborne_s: float = 1.25
    """A swing this long without a confirmed stance holds a missed one: it is closed at its
    stillest row (see ``recover_*``) and the rows after it open the next swing; 0 turns this
    off, s. A runner's stance lasts 2–4 samples at 200 Hz, too briefly to confirm; the
    swings the test sees on the walking logs last up to 1.0 s (heel-off and settling included),
    so 1.0 split one of long_walk's; 1.1–1.5 s give the same figures on all seven logs."""
    recover_gamma: float = 300.0
    """A missed stance's SHOE statistic must be below this (dimensionless; the ``threshold``
    detector's statistic is not gated, only the angular rate)."""
    recover_max_rate_radps: float = 3.0
    """... and the angular rate there below this, rad/s (mid-swing the statistic dips where the
    foot moves fastest, but it turns there at 2–4 rad/s)."""


@dataclass(frozen=True)
class ZuptSettings:
    """Zero-velocity update with linear velocity-drift removal over each swing (Eq. 13–14)."""

    enabled: bool = True
    """Off gives plain double integration (the first row of thesis Table 3)."""
    tilt_correction: bool = True
    """Spread the tilt error seen at each new stance back over the swing (ours; see kernel)."""
    rest_at_stillest: bool = True
    """Apply a confirmed stance's zero velocity (Eq. 13b's k2) at its stillest row so far (least
    angular rate, see ``kernel.stillest_row_from``), not at the first row the test held; the
    rows between join the swing. On the shared logs it lowers every figure (short_walk 0.162
    → 0.142 m, long_walk 0.265 → 0.244 m, SensorConnectData_31–35 0.61/0.46/0.37/2.77/3.25 →
    0.54/0.35/0.05/2.49/3.04 %)."""
    tilt_from_drift: bool = True
    """With ``tilt_correction``: put the horizontal velocity drift left at the rest down to a
    mid-swing tilt error (zero at both rests, where the accelerometer sees none) and take it out
    before Eq. 13b (see ``kernel._remove_tilt_drift``): gravity is the largest signal a tilt error
    leaks. On the shared logs it lowers the drift Eq. 13b removes from 0.27–0.78 to 0.07–0.53
    m/s and five figures of seven (short_walk 0.142 → 0.116 m, long_walk 0.244 → 0.157 m,
    SensorConnectData_31/32/35 0.54/0.35/3.04 → 0.49/0.34/2.94 %); _33 and _34 rise (0.05 →
    0.09 %, 2.49 → 2.65 %)."""
    tilt_correction_max_rad: float = 0.2
    """A larger apparent tilt error is not a drift but a bad stance: leave the swing as it is."""
    level_max_rise_m: float = 0.05
    """Level-floor constraint (see ``zupt.level_swing``): a stride from rest to rest that rises
    or falls by less than this is taken as level and its height change removed; 0 turns it off,
    m. A tilt error the accelerometer's bias hides climbs 1–5 cm a stride on the shared logs; a
    stair stride rises two risers (≥ 20 cm), a 1:20 ramp 7 cm over a 1.4 m stride."""
    level_climb_strides: int = 21
    """The level floor judged against the learnt climb (see ``kernel._learnt_climb``): the
    accelerometer's own errors (a GY-85's ADXL345 may read ±10 % off on each axis and ±150 mg
    at 0 g; one scale on |a| at rest and the attitude from gravity take out neither) add about
    the same climb to every metre a foot strides, since every stride moves the foot the same
    way; on simulated level walks of that sensor it reaches 4–12 cm a stride, more than
    ``level_max_rise_m``, and the track sank metres. The climb per metre is the median over the
    last this many strides (at most ``CLIMB_RING``) that climb less than
    ``level_climb_max_slope``; a stride is taken as level when its rise, or its rise less that
    climb, is within ``level_max_rise_m``, and a stride that is not has that climb taken out.
    0 turns it off."""
    level_climb_min_strides: int = 3
    """A stride that is not level loses the learnt climb only once this many strides have
    taught it (the gate uses it from the first): the median of one or two is one stride's
    noise (on short_walk the first stride's −3 cm over 1 m, taken out of the second stride's
    5.7 cm, raised it to 10 cm)."""
    level_climb_max_slope: float = 0.15
    """Strides that climb more than this per metre of stride (a stair: 0.3 m over 0.6 m) teach
    the learnt climb nothing (a 1:12 ramp climbs 0.083), dimensionless."""
    level_climb_min_stride_m: float = 0.3
    """Strides shorter than this (a turn on the spot, a shuffle) teach it nothing either, m."""
    lever_arm: bool = False
    """Zero velocity at the foot's contact point, not at the sensor (ours; see
    ``kernel._lever_accumulate``): a foot rolls over its heel and toes at 1–3 rad/s while it is
    taken as at rest, and a sensor r from the point it rolls about moves at ω × r (0.09–0.17 m/s
    at the lift-off on the shared logs). r (sensor frame) is fitted to the acceleration of the
    confirmed stances' rows, ω̇ × r + ω × (ω × r), and each swing's Eq. 13b starts and ends at
    the sensor's velocity R (ω × r) instead of zero. Off by default: it lengthens the
    SensorConnect strides (path 0.937/0.954/0.952/0.960/0.916 → 0.968/0.982/0.980/0.991/0.924 of
    the footprints' on _31–_35) and lowers their mean error over the footfalls
    (0.410/0.606/0.661/0.415/1.595 → 0.315/0.341/0.321/0.272/1.184 m) and the final error of
    _34/_35 (2.65/2.96 → 2.10/2.65 %) and long_walk's loop (0.158 → 0.136 m), but the final
    errors of _31/_32/_33 rise (0.48/0.34/0.09 → 1.28/0.44/0.29 %: _31's last U-turn no longer
    cancels the short strides' error). On the simulated walker whose foot does not roll it finds
    no arm (``lever_arm_min_rate_radps``) and changes nothing. See docs/estimator.md and
    bench/lever_arm.py."""
    lever_arm_min_rate_radps: float = 1.0
    """With ``lever_arm``, rest rows turning slower than this (|ω| at their midpoint) are left
    out of the fit, rad/s. A still foot says nothing of r (ω × r = 0) while its ω̇, a difference
    of two noisy rates, is noise (0.2–1.7 rad/s² on the shared logs), which pulls r towards
    zero: long_walk's 12 s of standing before its first step held the arm at 1–4 cm over its
    first ten strides (5 cm after). And the lift's first rows of a foot that does not roll
    (0.2–0.6 rad/s on the simulated walker) made a spurious 4–6 cm arm. Chosen on the simulated
    tuning walks (seeds 7, 7001 gx5, 7002; R1–R3, bench/rolling_foot.py), where the rolling
    foot's heel-off turns at 1.3–1.6 rad/s: 1.0 finds the true arm within 0.5 cm and none on the
    foot that does not roll (0.3: 1 cm off in z and a 6 cm spurious arm; 2.0: no arm at all)."""
    lever_arm_min_s: float = 2.0
    """The fitted arm is used once this much rest time has gone into it, s (before: r = 0)."""
    lever_arm_ridge: float = 0.01
    """Ridge of the fit, a fraction of its normal matrix's mean diagonal: a foot turns mostly
    about one axis, along which r is not seen (and ω × r does not depend on it)."""
    lever_arm_max_m: float = 0.3
    """A fitted arm longer than this (a foot is about 0.27 m long) is not a foot's: r = 0, m."""
    drift_fraction: float = 0.01
    """Position uncertainty grows by this fraction of the distance walked (1-sigma)."""
    initial_std_m: float = 0.05


@dataclass(frozen=True)
class HeadingSettings:
    """Yaw Kalman filter of Table 1 (Eq. 23–26) with a gated magnetometer heading."""

    enabled: bool = False
    """Use the magnetometer heading at all (when the recording has a magnetometer)."""
    stance_only: bool = True
    """Take heading measurements only with the foot at rest."""
    yaw_noise_rad2_per_s: float = 1e-6
    """Process noise of the yaw state, rad²/s."""
    bias_noise_rad2_per_s3: float = 1e-9
    """Process noise of the yaw-rate bias state, rad²/s³."""
    measurement_std_rad: float = 0.2
    """Standard deviation of one magnetometer heading, rad."""
    gate_magnitude_fraction: float = 0.05
    """Accept a heading only while |B| stays within this fraction of its calibrated value."""
    gate_dip_rad: float = 0.05
    """... and the dip within this angle of its calibrated value, rad."""
    straight_walk: bool = False
    """Heuristic drift elimination (HDE, Borenstein et al. 2009; see ``kernel._straight_walk``):
    while the walker goes straight along one of the building's dominant directions, turn the
    yaw a little towards it at each rest. Needs no magnetometer; assumes corridors.
    Off by default: it takes gyro drift out but adds an error where there is none, since a
    walker does not walk exactly along a corridor (the simulated walker weaves ±3° over a dozen
    strides): on the noiseless simulated walks R1/R2/R3 0.08/0.02/0.04 → 0.08/0.28/0.36 %.
    On the shared logs it lowers long_walk 0.157 → 0.092 m and SensorConnectData_32/34/35
    0.34/2.65/2.96 → 0.12/1.91/2.47 %, raises _33 0.09 → 0.20 % and leaves short_walk (a curve)
    and _31 as they were; on the simulated routes R1–R3 (four trials each) the IMU-only mean
    error falls 8.20/3.90/5.98 → 3.41/1.84/3.07 m and the fused one 0.27/0.35/2.32 →
    0.25/0.31/1.10 m (see the ablation rows)."""
    straight_grid_rad: float = 0.5 * math.pi
    """Dominant directions repeat every this angle (a building's corridors meet at right
    angles), rad."""
    straight_max_deviation_rad: float = 0.26
    """A stride farther than this from every dominant direction is not corrected (a diagonal,
    a turn), rad (15°)."""
    straight_max_turn_rad: float = 0.1
    """Walking straight: the stride's direction within this of the previous stride's, rad."""
    straight_gain: float = 0.2
    """Fraction of a straight stride's deviation from its dominant direction removed from the
    yaw at that rest (the rest is left to later strides: one stride's direction is noisy)."""
    straight_drift_gain: float = 0.0
    """Fraction of a straight stride's deviation added to the learnt yaw drift per stride, which
    is turned out of every stride (the controller's integral term; 0 turns it off). At 0.02
    (with ``straight_gain`` 0.2 the loop's poles then lie at |z| ≈ 0.89 a stride), on top of
    ``straight_walk``, it lowers SensorConnectData_31/34/35 (0.48/1.91/2.47 → 0.45/1.81/2.37 %)
    but raises long_walk (0.092 → 0.102 m) and _32/_33 (0.12/0.20 → 0.26/0.32 %): the feet's
    drift is not steady enough across turns to learn (see the ablation rows)."""
    straight_min_stride_m: float = 0.3
    """Strides shorter than this (a shuffle, a turn on the spot) neither correct nor count, m."""
    straight_reference_strides: int = 10
    """The dominant directions are the length-weighted circular mean (period
    ``straight_grid_rad``) of the first this many straight strides' directions, and no stride
    is corrected before it is complete (about 15 m of corridor: enough to average one stride's
    1–2° of noise, early enough that the gyro has not drifted far; a reference that goes on
    learning follows the drift it should correct)."""


@dataclass(frozen=True)
class EstimatorSettings:
    """All stages' settings. ``gravity_mps2`` is the local gravity magnitude."""

    calibration: CalibrationSettings = field(default_factory=CalibrationSettings)
    lowpass: LowpassSettings = field(default_factory=LowpassSettings)
    orientation: OrientationSettings = field(default_factory=OrientationSettings)
    stance: StanceSettings = field(default_factory=StanceSettings)
    zupt: ZuptSettings = field(default_factory=ZuptSettings)
    heading: HeadingSettings = field(default_factory=HeadingSettings)
    gravity_mps2: float = 9.80665

    def with_(self, **stages: object) -> EstimatorSettings:
        """A copy with whole stages replaced, e.g. ``s.with_(zupt=ZuptSettings(enabled=False))``."""
        return replace(self, **stages)  # type: ignore[arg-type]
