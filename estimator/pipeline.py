"""The streaming per-session estimator: calibration, low-pass, then the compiled per-sample loop.

``push`` takes any number of samples and returns the poses that became final; ``run`` is a loop
over ``push``; ``snapshot``/``restore`` move a session between processes. However a stream is cut
into blocks, the poses are the same (tests/test_streaming.py).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from typing import Any

import numpy as np

from estimator import kernel as K  # noqa: N812 (the kernel's index constants read K.P_*)
from estimator import snapshot_io
from estimator.calibration import ImuCalibration, calibrate_imu
from estimator.lowpass import StreamingLowpass
from estimator.settings import (
    CalibrationSettings,
    EstimatorSettings,
    HeadingSettings,
    LowpassSettings,
    OrientationSettings,
    StanceSettings,
    ZuptSettings,
)
from estimator.stance import DETECTOR_CODES
from estimator.types import FloatArray, Pose, PoseBatch, Samples
from estimator.zupt import CLIMB_RING, add_lever_velocity, correct_swing, lever_velocity

MAG_FRESH_S = 0.1  # a magnetometer sample older than this is not used for heading, s

_STATE_ARRAYS = (
    "sc", "q", "q0", "v_hat", "p", "v_seg", "gyro_prev", "gb", "a_prev", "a_k1", "kf_x", "kf_P",
    "ring_a", "ring_g", "ring_sums",
    "sw_t", "sw_dt", "sw_v", "sw_q", "sw_head", "sw_mag", "sw_stat", "sw_acc", "sw_rate",
    "sw_w", "pd_t", "pd_dt", "pd_q", "pd_acc", "pd_head", "pd_mag", "pd_stat",
)  # fmt: skip


def _fresh_scalars() -> FloatArray:
    """The kernel's scalar state before the first sample (times and references are set by the
    caller from the calibration)."""
    sc = np.zeros(K.N_SC)
    sc[K.S_T_PREV] = np.nan
    sc[K.S_STILL_T0] = np.nan
    sc[K.S_HDE_PREV] = np.nan  # no stride yet
    return sc


def _params(s: EstimatorSettings, ring: int) -> FloatArray:
    par = np.zeros(K.N_PAR)
    par[K.P_GRAVITY] = s.gravity_mps2
    par[K.P_KP_STANCE] = s.orientation.kp_stance
    par[K.P_KP_SWING] = s.orientation.kp_swing
    par[K.P_GRAVITY_CORRECTION] = float(s.orientation.gravity_correction)
    par[K.P_USE_LOWPASS] = float(s.orientation.use_lowpass)
    par[K.P_DETECTOR] = DETECTOR_CODES[s.stance.detector]
    par[K.P_THRESHOLD] = s.stance.threshold_mps2
    par[K.P_SIGMA_A] = s.stance.shoe_sigma_accel_mps2
    par[K.P_SIGMA_W] = s.stance.shoe_sigma_gyro_radps
    par[K.P_GAMMA] = s.stance.shoe_gamma
    par[K.P_MIN_STANCE] = s.stance.min_stance_s
    par[K.P_ZUPT] = float(s.zupt.enabled)
    par[K.P_DRIFT_FRACTION] = s.zupt.drift_fraction
    par[K.P_INITIAL_STD] = s.zupt.initial_std_m
    par[K.P_HEADING] = float(s.heading.enabled)
    par[K.P_HEADING_STANCE_ONLY] = float(s.heading.stance_only)
    par[K.P_Q_YAW] = s.heading.yaw_noise_rad2_per_s
    par[K.P_Q_BIAS] = s.heading.bias_noise_rad2_per_s3
    par[K.P_R_STD] = s.heading.measurement_std_rad
    par[K.P_GATE_MAG] = s.heading.gate_magnitude_fraction
    par[K.P_GATE_DIP] = s.heading.gate_dip_rad
    par[K.P_RING] = ring
    par[K.P_ADAPT] = float(s.stance.shoe_adaptive)
    par[K.P_GAMMA_MAX] = s.stance.shoe_gamma_max
    par[K.P_ADAPT_DECAY] = s.stance.shoe_adapt_decay_per_s
    par[K.P_MIN_SWING] = s.stance.min_swing_s
    par[K.P_MAX_SPEED] = s.stance.max_stance_speed_mps
    par[K.P_ADAPT_MIX] = s.stance.shoe_adapt_mix
    par[K.P_TILT] = float(s.zupt.tilt_correction)
    par[K.P_TILT_MAX] = s.zupt.tilt_correction_max_rad
    par[K.P_MAX_AIR] = s.stance.max_airborne_s
    shoe = s.stance.detector == "shoe"
    par[K.P_RECOVER_GAMMA] = s.stance.recover_gamma if shoe else math.inf
    par[K.P_RECOVER_RATE] = s.stance.recover_max_rate_radps
    par[K.P_BIAS_ONLINE] = float(s.calibration.online_gyro_bias and s.calibration.gyro_bias)
    par[K.P_STILL_RATE] = s.calibration.still_max_rate_radps
    par[K.P_STILL_SPREAD] = s.calibration.still_max_spread_radps
    par[K.P_STILL_MIN] = s.calibration.still_min_s
    par[K.P_BIAS_MEMORY] = s.calibration.bias_memory_s
    par[K.P_LEVEL_MAX] = s.zupt.level_max_rise_m if s.zupt.enabled else 0.0
    par[K.P_REST_STILLEST] = float(s.zupt.rest_at_stillest)
    par[K.P_TILT_PROFILE] = float(s.zupt.tilt_from_drift)
    par[K.P_MAX_TILT_IMPLIED] = s.stance.max_implied_tilt_rad
    par[K.P_MAX_PEAK_FRAC] = s.stance.max_stance_peak_fraction
    par[K.P_HDE] = float(s.heading.straight_walk and s.zupt.enabled)
    par[K.P_HDE_GRID] = s.heading.straight_grid_rad
    par[K.P_HDE_MAX_DEV] = s.heading.straight_max_deviation_rad
    par[K.P_HDE_MAX_TURN] = s.heading.straight_max_turn_rad
    par[K.P_HDE_GAIN] = s.heading.straight_gain
    par[K.P_HDE_MIN_STRIDE] = s.heading.straight_min_stride_m
    par[K.P_HDE_REF_N] = float(s.heading.straight_reference_strides)
    par[K.P_HDE_DRIFT_GAIN] = s.heading.straight_drift_gain
    par[K.P_STILL_TILT] = s.calibration.still_max_tilt_rad
    if not 0 <= s.zupt.level_climb_strides <= CLIMB_RING:
        raise ValueError(f"zupt.level_climb_strides must be in 0..{CLIMB_RING}")
    par[K.P_CLIMB_N] = s.zupt.level_climb_strides
    par[K.P_CLIMB_MAX_SLOPE] = s.zupt.level_climb_max_slope
    par[K.P_CLIMB_MIN_STRIDE] = s.zupt.level_climb_min_stride_m
    par[K.P_CLIMB_MIN_N] = s.zupt.level_climb_min_strides
    par[K.P_LEVER] = float(s.zupt.lever_arm and s.zupt.enabled)
    par[K.P_LEVER_MIN_S] = s.zupt.lever_arm_min_s
    par[K.P_LEVER_RIDGE] = s.zupt.lever_arm_ridge
    par[K.P_LEVER_MAX] = s.zupt.lever_arm_max_m
    par[K.P_LEVER_MIN_RATE] = s.zupt.lever_arm_min_rate_radps
    return par


def settings_to_dict(s: EstimatorSettings) -> dict[str, Any]:
    return asdict(s)


def settings_from_dict(d: dict[str, Any]) -> EstimatorSettings:
    return EstimatorSettings(
        calibration=CalibrationSettings(**d["calibration"]),
        lowpass=LowpassSettings(**d["lowpass"]),
        orientation=OrientationSettings(**d["orientation"]),
        stance=StanceSettings(**d["stance"]),
        zupt=ZuptSettings(**d["zupt"]),
        heading=HeadingSettings(**d["heading"]),
        gravity_mps2=d["gravity_mps2"],
    )


class Estimator:
    """Streaming foot-IMU estimator (thesis 2.1–2.3, 2.5.1).

    ``magnetic_map`` is reserved for map matching (stages 6–8) and must be None for now.
    """

    def __init__(self, settings: EstimatorSettings | None = None, magnetic_map: None = None):
        if magnetic_map is not None:
            raise NotImplementedError("map matching is not part of this estimator yet")
        self.settings = settings or EstimatorSettings()
        self.calibration: ImuCalibration | None = None
        self._warmup: list[Samples] = []
        self._arrays: dict[str, FloatArray] = {}
        self._par = np.zeros(K.N_PAR)
        self._lp_acc: StreamingLowpass | None = None
        self._lp_mag: StreamingLowpass | None = None
        self._mag_last = np.full(3, np.nan)
        self._mag_last_t = -math.inf
        self._t_last = -math.inf
        self.samples_seen = 0

    # ----------------------------------------------------------------- public API
    def push(self, samples: Samples) -> PoseBatch:
        """Feed any number of samples; returns the poses that became final (oldest first)."""
        if len(samples) == 0:
            return PoseBatch.empty()
        self._check(samples)
        self.samples_seen += len(samples)
        if self.calibration is None:
            self._warmup.append(samples)
            t0 = self._warmup[0].t_s[0]
            if samples.t_s[-1] - t0 < self.settings.calibration.warmup_s:
                return PoseBatch.empty()
            return self._start(Samples.concatenate(self._warmup))
        return self._process(samples)

    def flush(self) -> PoseBatch:
        """End of stream: calibrate on what there is, close an open swing, return the rest.

        A swing still open is closed at rest if the foot was last seen at rest, else it is
        passed through uncorrected.
        """
        out: list[PoseBatch] = []
        if self.calibration is None:
            if not self._warmup:
                return PoseBatch.empty()
            block = Samples.concatenate(self._warmup)
            if len(block) < 2:
                self._warmup = []
                return PoseBatch.empty()
            out.append(self._start(block))
        a = self._arrays
        sc = a["sc"]
        n_sw = int(sc[K.S_N_SWING])
        if sc[K.S_IN_SWING] > 0.5 and n_sw > 0:
            confirmed = sc[K.S_RAW_RUN] > 0
            j = int(sc[K.S_RAW_RUN_INDEX]) if confirmed else n_sw - 1
            if confirmed and self.settings.zupt.rest_at_stillest:
                j = K.stillest_row_from(a["sw_rate"], j, n_sw)
            v = np.empty((j + 1, 3))
            p = np.empty((j + 1, 3))
            correct_swing(a["sw_t"], a["sw_dt"], a["sw_v"], j + 1, sc[K.S_T_K1], a["p"],
                          a["v_seg"], bool(confirmed), v, p)  # fmt: skip
            if confirmed and self._par[K.P_LEVER] > 0.5:
                # As the kernel closes a swing: the sensor's velocity on the rolling foot.
                K._lever_solve(sc, self._par)
                r = sc[K.S_LV_R : K.S_LV_R + 3]
                va = sc[K.S_LV_VK1 : K.S_LV_VK1 + 3].copy()
                if np.any(a["v_seg"] != 0.0):
                    va[:] = 0.0
                w = a["sw_w"][j]
                vb = np.array(lever_velocity(a["sw_q"][j], w[0], w[1], w[2], r))
                add_lever_velocity(a["sw_t"], a["sw_dt"], v, p, j + 1, sc[K.S_T_K1], a["p"],
                                   va, vb)  # fmt: skip
            rows = np.arange(n_sw)
            pos = np.concatenate([p, np.repeat(p[-1:], n_sw - j - 1, axis=0)])
            vel = np.concatenate([v, np.zeros((n_sw - j - 1, 3))])
            stance = rows >= j if confirmed else np.zeros(n_sw, dtype=np.bool_)
            std = self._std_after(sc[K.S_DIST], n_sw)
            out.append(
                PoseBatch(
                    a["sw_t"][:n_sw].copy(), pos, vel, a["sw_q"][:n_sw].copy(), std, stance,
                    a["sw_head"][:n_sw].copy(), a["sw_mag"][:n_sw] > 0.5,
                    a["sw_stat"][:n_sw].copy(),
                )
            )  # fmt: skip
            a["p"][:] = p[-1]
            sc[K.S_N_SWING] = 0
            sc[K.S_IN_SWING] = 0.0
        n_pd = int(sc[K.S_PD_N])
        if n_pd > 0:
            # Rest rows still held back for a swing that never came.
            rows = (int(sc[K.S_PD_HEAD]) + np.arange(n_pd)) % a["pd_t"].shape[0]
            out.append(
                PoseBatch(
                    a["pd_t"][rows].copy(), np.repeat(a["p"][None, :], n_pd, axis=0),
                    np.zeros((n_pd, 3)), a["pd_q"][rows].copy(),
                    self._std_after(sc[K.S_DIST], n_pd), np.ones(n_pd, dtype=np.bool_),
                    a["pd_head"][rows].copy(), a["pd_mag"][rows] > 0.5, a["pd_stat"][rows].copy(),
                )
            )  # fmt: skip
            sc[K.S_PD_N] = 0
            sc[K.S_PD_HEAD] = 0
        return PoseBatch.concatenate(out)

    def run(self, samples: Samples, chunk: int = 4096) -> PoseBatch:
        """All final poses of a whole recording: ``push`` in blocks, then ``flush``."""
        parts = [self.push(samples.slice(i, i + chunk)) for i in range(0, len(samples), chunk)]
        parts.append(self.flush())
        return PoseBatch.concatenate(parts)

    def provisional(self) -> Pose | None:
        """The latest pose, uncorrected inside a swing (``final`` False), or None before any."""
        if self.calibration is None:
            return None
        a = self._arrays
        sc = a["sc"]
        n_sw = int(sc[K.S_N_SWING])
        if sc[K.S_IN_SWING] < 0.5 or n_sw == 0:
            return None
        v = np.empty((n_sw, 3))
        p = np.empty((n_sw, 3))
        correct_swing(a["sw_t"], a["sw_dt"], a["sw_v"], n_sw, sc[K.S_T_K1], a["p"], a["v_seg"],
                      False, v, p)  # fmt: skip
        return Pose(
            t_s=float(a["sw_t"][n_sw - 1]),
            position_m=p[-1],
            velocity_mps=v[-1],
            orientation=a["sw_q"][n_sw - 1].copy(),
            position_std_m=float(self._std_after(sc[K.S_DIST], 1)[0]) + 0.05,
            stance=False,
            final=False,
            diagnostics={"swing_samples": float(n_sw)},
        )

    def diagnostics(self) -> dict[str, float]:
        """Counters and calibration figures, as data."""
        d: dict[str, float] = {"samples_seen": float(self.samples_seen)}
        if self.calibration is not None:
            sc = self._arrays["sc"]
            c = self.calibration
            d.update(
                rate_hz=c.rate_hz,
                warmup_stationary=float(c.stationary),
                accel_scale=c.accel_scale,
                gyro_bias_norm_radps=float(np.linalg.norm(c.gyro_bias_radps)),
                swings=float(sc[K.S_SWINGS]),
                swings_forced=float(sc[K.S_SWINGS_FORCED]),
                swings_recovered=float(sc[K.S_SWINGS_RECOVERED]),
                mag_updates=float(sc[K.S_MAG_UPDATES]),
                gyro_bias_learnt_radps=float(np.linalg.norm(self._arrays["gb"])),
                **{
                    f"gyro_bias_{axis}_radps": float(c.gyro_bias_radps[k] + self._arrays["gb"][k])
                    for k, axis in enumerate("xyz")
                },
                gyro_bias_updates=float(sc[K.S_BIAS_UPDATES]),
                swings_levelled=float(sc[K.S_LEVELLED]),
                learnt_climb_per_m=float(sc[K.S_CLIMB]),
                straight_corrections=float(sc[K.S_HDE_UPDATES]),
                straight_turned_rad=float(sc[K.S_HDE_SUM]),
                mean_swing_drift_mps=float(sc[K.S_DRIFT_SUM] / max(sc[K.S_SWINGS], 1.0)),
                distance_m=float(sc[K.S_DIST]),
            )
        return d

    def snapshot(self) -> bytes:
        """Compact, serialisable state (numeric arrays in :mod:`estimator.snapshot_io`'s
        container, uncompressed: cheap to write); ``Estimator.restore`` takes it back."""
        meta = {
            "settings": settings_to_dict(self.settings),
            "samples_seen": self.samples_seen,
            "mag_last_t": self._mag_last_t,
            "t_last": self._t_last,
            "calibrated": self.calibration is not None,
        }
        arrays: dict[str, Any] = {"meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)}
        arrays["mag_last"] = self._mag_last
        if self.calibration is not None:
            c = self.calibration
            arrays["cal"] = np.array(
                [c.accel_scale, c.rate_hz, float(c.stationary), c.mag_norm_ut, c.mag_dip_rad]
            )
            arrays["cal_bias"] = c.gyro_bias_radps
            arrays["cal_q0"] = c.q0
            # The swing buffer's rows past the open swing's are never read before they are
            # written (tests/test_streaming.py poisons them): only those in use are kept, a
            # few dozen of its ~750 (most of the snapshot otherwise).
            n_sw = int(self._arrays["sc"][K.S_N_SWING])
            arrays["sw_cap"] = np.array([self._arrays["sw_t"].shape[0]], dtype=np.int64)
            for name in _STATE_ARRAYS:
                a = self._arrays[name]
                arrays["s_" + name] = a[:n_sw] if name.startswith("sw_") else a
            assert self._lp_acc is not None and self._lp_mag is not None
            arrays["zi_acc"] = self._lp_acc.zi if self._lp_acc.zi is not None else np.zeros(0)
            arrays["zi_mag"] = self._lp_mag.zi if self._lp_mag.zi is not None else np.zeros(0)
        else:
            block = Samples.concatenate(self._warmup)
            arrays["w_t"] = block.t_s
            arrays["w_a"] = block.accel_mps2
            arrays["w_g"] = block.gyro_radps
            arrays["w_m"] = block.mag_ut if block.mag_ut is not None else np.zeros((0, 3))
        return snapshot_io.pack(arrays)

    @classmethod
    def restore(cls, data: bytes) -> Estimator:
        """An estimator in exactly the state a ``snapshot`` captured (also one written as an
        ``.npz`` archive, before the container of :mod:`estimator.snapshot_io`)."""
        z = snapshot_io.unpack(data)
        meta = json.loads(bytes(z["meta"]).decode())
        est = cls(settings_from_dict(meta["settings"]))
        est.samples_seen = int(meta["samples_seen"])
        est._mag_last_t = float(meta["mag_last_t"])
        est._t_last = float(meta["t_last"])
        est._mag_last = z["mag_last"].copy()
        if meta["calibrated"]:
            cal = z["cal"]
            est.calibration = ImuCalibration(
                z["cal_bias"].copy(), float(cal[0]), z["cal_q0"].copy(), float(cal[1]),
                bool(cal[2] > 0.5), float(cal[3]), float(cal[4]),
            )  # fmt: skip
            est._arrays = {
                name: z["s_" + name].copy() for name in _STATE_ARRAYS if "s_" + name in z.files
            }
            if "sw_w" not in est._arrays:  # a snapshot from before the swing kept its rates
                est._arrays["sw_w"] = np.zeros((est._arrays["sw_rate"].shape[0], 3))
            if "sw_cap" in z.files:  # the swing buffer's rows in use: back to its capacity
                cap = int(z["sw_cap"][0])
                for name in _STATE_ARRAYS:
                    if name.startswith("sw_"):
                        a = est._arrays[name]
                        full = np.zeros((cap, *a.shape[1:]))
                        full[: a.shape[0]] = a
                        est._arrays[name] = full
            sc = est._arrays["sc"]
            if sc.shape[0] < K.N_SC:
                # A snapshot from before the scalar state grew: the new entries start fresh.
                est._arrays["sc"] = np.concatenate([sc, _fresh_scalars()[sc.shape[0] :]])
            est._make_filters(est.calibration.rate_hz)
            assert est._lp_acc is not None and est._lp_mag is not None
            est._lp_acc.zi = z["zi_acc"].copy() if z["zi_acc"].size else None
            est._lp_mag.zi = z["zi_mag"].copy() if z["zi_mag"].size else None
            est._par = _params(est.settings, est._arrays["ring_a"].shape[0])
        elif z["w_t"].size:
            w_m = z["w_m"]
            est._warmup = [
                Samples(z["w_t"].copy(), z["w_a"].copy(), z["w_g"].copy(),
                        w_m.copy() if w_m.shape[0] else None)
            ]  # fmt: skip
        return est

    # ----------------------------------------------------------------- internals
    def _check(self, s: Samples) -> None:
        t = s.t_s
        if not np.all(np.isfinite(t)):
            raise ValueError("t_s contains NaN or infinite values")
        if t[0] < self._t_last or np.any(np.diff(t) < 0):
            raise ValueError("t_s must not decrease (within a block and across blocks)")
        if not (np.all(np.isfinite(s.accel_mps2)) and np.all(np.isfinite(s.gyro_radps))):
            raise ValueError("accel_mps2 and gyro_radps must be finite")
        self._t_last = float(t[-1])

    def _make_filters(self, rate_hz: float) -> None:
        lp = self.settings.lowpass
        self._lp_acc = StreamingLowpass(lp.accel_cutoff_hz, rate_hz, lp.order, 3)
        self._lp_mag = StreamingLowpass(lp.mag_cutoff_hz, rate_hz, lp.order, 3)

    def _start(self, block: Samples) -> PoseBatch:
        s = self.settings
        warm = block.t_s <= block.t_s[0] + s.calibration.warmup_s
        cal = calibrate_imu(block.slice(0, max(int(warm.sum()), 2)), s.calibration, s.gravity_mps2)
        self.calibration = cal
        self._warmup = []
        self._make_filters(cal.rate_hz)
        ring = max(1, round(s.stance.shoe_window_s * cal.rate_hz))
        lookback = max(0, round(s.stance.swing_lookback_s * cal.rate_hz))
        cap = max(16, math.ceil(s.stance.max_swing_s * cal.rate_hz * 1.5)) + lookback
        sc = _fresh_scalars()
        sc[K.S_T_K1] = block.t_s[0]
        sc[K.S_MAG_NORM_REF] = cal.mag_norm_ut
        sc[K.S_MAG_DIP_REF] = cal.mag_dip_rad
        # The warm-up's bias counts as this much still time in the running mean.
        sc[K.S_BIAS_W] = s.calibration.still_window_s if cal.stationary else 0.0
        self._arrays = {
            "sc": sc,
            "q": cal.q0.copy(),
            "q0": cal.q0.copy(),
            "v_hat": np.zeros(3),
            "p": np.zeros(3),
            "v_seg": np.zeros(3),
            "gyro_prev": np.zeros(3),
            "gb": np.zeros(3),
            "a_prev": np.zeros(3),
            "a_k1": np.zeros(3),
            "kf_x": np.zeros(2),
            "kf_P": np.diag([1e-4, 1e-6]),
            "ring_a": np.zeros((ring, 3)),
            "ring_g": np.zeros((ring, 3)),
            "ring_sums": np.zeros(8),
            "sw_t": np.zeros(cap),
            "sw_dt": np.zeros(cap),
            "sw_v": np.zeros((cap, 3)),
            "sw_q": np.zeros((cap, 4)),
            "sw_head": np.zeros(cap),
            "sw_mag": np.zeros(cap),
            "sw_stat": np.zeros(cap),
            "sw_acc": np.zeros((cap, 3)),
            "sw_rate": np.zeros(cap),
            "sw_w": np.zeros((cap, 3)),
            "pd_t": np.zeros(lookback),
            "pd_dt": np.zeros(lookback),
            "pd_q": np.zeros((lookback, 4)),
            "pd_acc": np.zeros((lookback, 3)),
            "pd_head": np.zeros(lookback),
            "pd_mag": np.zeros(lookback),
            "pd_stat": np.zeros(lookback),
        }
        self._par = _params(s, ring)
        if not (s.heading.enabled and math.isfinite(cal.mag_norm_ut)):
            self._par[K.P_HEADING] = 0.0
        return self._process(block)

    def _std_after(self, dist_m: float, n: int) -> FloatArray:
        z = self.settings.zupt
        return np.full(n, math.sqrt(z.initial_std_m**2 + (z.drift_fraction * dist_m) ** 2))

    def _process(self, s: Samples) -> PoseBatch:
        cal = self.calibration
        assert cal is not None and self._lp_acc is not None and self._lp_mag is not None
        acc = np.ascontiguousarray(s.accel_mps2 * cal.accel_scale)
        gyr = np.ascontiguousarray(s.gyro_radps - cal.gyro_bias_radps)
        st = self.settings
        # Filters run only where a stage reads them (their state is then carried as usual).
        if st.orientation.use_lowpass or st.stance.detector == "threshold":
            acc_lp = np.ascontiguousarray(self._lp_acc(acc))
        else:
            acc_lp = acc
        n = len(s)
        mag_fresh = np.zeros(n)
        if s.mag_ut is not None and self._par[K.P_HEADING] > 0.5:
            mag = s.mag_ut.copy()
            have = ~np.isnan(mag).any(axis=1)
            # Hold the last magnetometer sample over empty rows (sensors run at other rates).
            last_t = np.where(have, s.t_s, -np.inf)
            last_t = np.maximum.accumulate(np.concatenate([[self._mag_last_t], last_t]))[1:]
            idx = np.where(have, np.arange(n), -1)
            idx = np.maximum.accumulate(idx)
            filled = np.where(idx[:, None] >= 0, mag[np.maximum(idx, 0)], self._mag_last[None, :])
            if np.isnan(filled).any():
                first = filled[~np.isnan(filled).any(axis=1)]
                fill = first[0] if first.shape[0] else np.zeros(3)
                filled = np.where(np.isnan(filled), fill[None, :], filled)
            mag_fresh = ((s.t_s - last_t) <= MAG_FRESH_S).astype(np.float64)
            if have.any():
                self._mag_last = mag[np.flatnonzero(have)[-1]].copy()
                self._mag_last_t = float(last_t[-1])
            mag_lp = np.ascontiguousarray(self._lp_mag(filled))
        else:
            mag_lp = np.zeros((n, 3))
        a = self._arrays
        cap = a["sw_t"].shape[0]
        m = n + cap
        out = [np.empty(m), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 4)), np.empty(m),
               np.empty(m), np.empty(m), np.empty(m), np.empty(m)]  # fmt: skip
        tmp_v = np.empty((cap, 3))
        tmp_p = np.empty((cap, 3))
        k = K.process(
            np.ascontiguousarray(s.t_s), acc, gyr, acc_lp, mag_lp, mag_fresh, self._par,
            a["sc"], a["q"], a["q0"], a["v_hat"], a["p"], a["v_seg"], a["gyro_prev"], a["gb"],
            a["a_prev"], a["a_k1"], a["kf_x"], a["kf_P"],
            a["ring_a"], a["ring_g"], a["ring_sums"], a["sw_t"], a["sw_dt"], a["sw_v"], a["sw_q"],
            a["sw_head"],
            a["sw_mag"], a["sw_stat"], a["sw_acc"], a["sw_rate"],
            a["sw_w"],
            a["pd_t"], a["pd_dt"], a["pd_q"], a["pd_acc"], a["pd_head"], a["pd_mag"], a["pd_stat"],
            tmp_v, tmp_p, *out,
        )  # fmt: skip
        return PoseBatch(
            out[0][:k], out[1][:k], out[2][:k], out[3][:k], out[4][:k], out[5][:k] > 0.5,
            out[6][:k], out[7][:k] > 0.5, out[8][:k],
        )  # fmt: skip
