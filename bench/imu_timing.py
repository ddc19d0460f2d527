"""Accelerometer–gyroscope time skew on the shared foot-IMU logs, from their own samples.

    .venv/bin/python bench/imu_timing.py [--json] [--no-drift]

No ground truth enters any test. The figure of each is τ, the shift that best pairs the two
sensors: the gyroscope read at t + τ goes with the accelerometer at t (τ > 0: the gyroscope
lags). The path-length deficit of the SensorConnect logs (docs/estimator.md) would be explained
by τ ≈ +20 ms (the accelerometer delayed by four samples). The x-io logs (another sensor, one
chip) are the control: whatever τ they show is the method's, not a skew's.

* **tilt** — at quasi-static rows (|a| within 3 % of g, |a| changing by < 5 m/s³, angular rate
  0.2–1.5 rad/s: a stance's roll), gravity's direction u = a/|a| in the sensor frame turns as
  du/dt = −ω × u; τ minimises the residual of that over those rows (both signals low-passed at
  8 Hz, zero phase, so the filter adds no lag of its own). ``fit`` is the residual over the
  signal's power at that τ: how much of du/dt the rotation explains.
* **impacts** — the lag of the peak of the cross-correlation of |da/dt| and |dω/dt|, which both
  spike at heel strike and foot slap.
* **drift** — the default estimator run with the gyroscope resampled at t + τ: the mean norm
  of the velocity drift Eq. 13b removes per swing (``mean_swing_drift_mps``), least where the
  sensors are paired best. ``--no-drift`` skips it (the slow one).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt

# Run as a script, this file's folder comes first on sys.path, where bench/estimator.py would
# shadow the ``estimator`` package: take it off before importing anything of the project's.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator.types import STANDARD_GRAVITY_MPS2, Samples  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402

G_MPS2 = STANDARD_GRAVITY_MPS2
TILT_TAUS_S = np.arange(-0.04, 0.04001, 0.0025)
DRIFT_TAUS_S = (-0.02, -0.01, -0.005, 0.0, 0.005, 0.01, 0.02)


def _shifted(t_s: np.ndarray, x: np.ndarray, tau_s: float) -> np.ndarray:
    """x read at t + τ (linear interpolation, held at the ends)."""
    return np.stack([np.interp(t_s + tau_s, t_s, x[:, k]) for k in range(3)], axis=1)


def _vertex(taus: np.ndarray, y: np.ndarray, i: int) -> float:
    """The parabola's minimum (or maximum) through the three values around index i."""
    if not 0 < i < len(taus) - 1:
        return float(taus[i])
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    den = y0 - 2.0 * y1 + y2
    step = float(taus[1] - taus[0])
    return float(taus[i]) + (0.5 * (y0 - y2) / den * step if den != 0.0 else 0.0)


def tilt_skew_s(s: Samples) -> tuple[float, float, int]:
    """τ of the tilt test, its residual fraction there, and the rows it used."""
    t = s.t_s
    fs_hz = 1.0 / float(np.median(np.diff(t)))
    b, a = butter(2, 8.0 / (0.5 * fs_hz))
    acc = filtfilt(b, a, s.accel_mps2, axis=0)
    gyr = filtfilt(b, a, s.gyro_radps, axis=0)
    norm = np.linalg.norm(acc, axis=1)
    u = acc / norm[:, None]
    du = np.gradient(u, t, axis=0)
    rate = np.linalg.norm(gyr, axis=1)
    sel = (
        (np.abs(norm - G_MPS2) < 0.03 * G_MPS2)
        & (np.abs(np.gradient(norm, t)) < 5.0)
        & (rate > 0.2)
        & (rate < 1.5)
    )
    power = float(np.mean(np.sum(du[sel] ** 2, axis=1)))
    res = np.array(
        [
            np.mean(np.sum((du[sel] + np.cross(_shifted(t, gyr, float(tau)), u)[sel]) ** 2, axis=1))
            for tau in TILT_TAUS_S
        ]
    )
    i = int(np.argmin(res))
    return _vertex(TILT_TAUS_S, res, i), float(res[i]) / power, int(sel.sum())


def impact_skew_s(s: Samples, max_lag_s: float = 0.06) -> tuple[float, float]:
    """τ of the impact test (the gyro's jerk peak's lag behind the accelerometer's) and the
    correlation there."""
    t = s.t_s
    dt = float(np.median(np.diff(t)))
    ja = np.linalg.norm(np.gradient(s.accel_mps2, t, axis=0), axis=1)
    jw = np.linalg.norm(np.gradient(s.gyro_radps, t, axis=0), axis=1)
    ja = (ja - ja.mean()) / ja.std()
    jw = (jw - jw.mean()) / jw.std()
    m = round(max_lag_s / dt)
    lags = np.arange(-m, m + 1)
    n = len(ja)
    xc = np.array(
        [
            np.mean(ja[max(0, -k) : n - max(0, k)] * jw[max(0, k) : n - max(0, -k)])
            for k in range(-m, m + 1)
        ]
    )
    i = int(np.argmax(xc))
    return _vertex(lags * dt, xc, i), float(xc[i])


def drift_by_shift(s: Samples) -> dict[float, float]:
    """Mean drift Eq. 13b removes per swing, m/s, with the gyroscope read at t + τ, per τ."""
    out = {}
    for tau in DRIFT_TAUS_S:
        est = Estimator(EstimatorSettings())
        est.run(replace(s, gyro_radps=_shifted(s.t_s, s.gyro_radps, tau)))
        out[tau] = est.diagnostics()["mean_swing_drift_mps"]
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-drift", action="store_true", help="skip the drift test (slow)")
    args = p.parse_args()
    rows: list[dict[str, Any]] = []
    for r in FOOT_IMU_RECORDINGS:
        if not r.available():
            print(f"SKIPPED {r.name}: not found at {r.path()}", file=sys.stderr)
            continue
        s = r.load().samples
        tilt, fit, n_rows = tilt_skew_s(s)
        impact, corr = impact_skew_s(s)
        row: dict[str, Any] = {
            "name": r.name, "tilt_tau_ms": round(1e3 * tilt, 1), "tilt_fit": round(fit, 3),
            "tilt_rows": n_rows, "impact_tau_ms": round(1e3 * impact, 1),
            "impact_corr": round(corr, 3),
        }  # fmt: skip
        if not args.no_drift:
            drift = drift_by_shift(s)
            row["drift_mps_by_tau_ms"] = {f"{1e3 * k:+.0f}": round(v, 3) for k, v in drift.items()}
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    head = (
        f"{'recording':22s} {'tilt τ ms':>9s} {'fit':>5s} {'rows':>5s} "
        f"{'impact τ ms':>11s} {'corr':>5s}"
    )
    if not args.no_drift:
        head += "   drift m/s at τ = " + " ".join(f"{1e3 * k:+.0f}" for k in DRIFT_TAUS_S) + " ms"
    print(head)
    for row in rows:
        line = (
            f"{row['name']:22s} {row['tilt_tau_ms']:+9.1f} {row['tilt_fit']:5.2f} "
            f"{row['tilt_rows']:5d} {row['impact_tau_ms']:+11.1f} {row['impact_corr']:5.2f}"
        )
        if "drift_mps_by_tau_ms" in row:
            line += "   " + " ".join(f"{v:.3f}" for v in row["drift_mps_by_tau_ms"].values())
        print(line)
    print(
        "\nτ: the gyroscope read at t + τ pairs best with the accelerometer at t (τ > 0: the "
        "gyroscope lags); fit: the tilt test's residual over the signal at its τ."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
