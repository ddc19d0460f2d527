"""Where a closed walk's loop-closure error comes from: vertical, heading, stride by stride.

    .venv/bin/python bench/loop_breakdown.py [--set stage.field=VALUE ...] [--json] [names ...]

Not a speed benchmark and no setting is fitted: for x-io's ``short_walk`` and ``long_walk``
(closed loops, no footprints) the default estimator's end-to-start offset is split into its
vertical and horizontal parts, the rests' positions give the strides (length, direction, rise),
and three one-parameter heading errors are each fitted to close the loop (how much of the
horizontal offset each explains):

* a constant yaw rate from the first stride on (a vertical gyro-bias error, rad/s);
* a yaw error per metre walked (rad/m);
* a turn scale (every stride's direction change from the first scaled by 1 + s).

The warm-up's gyro bias is then set beside the standing foot's (1 s windows of the rest before
the first step, the gyro's mean): the part along the floor's vertical is the yaw drift it
leaves. ``vertical bias from the standing mean`` reruns the walk with the vertical part of the
bias moved to the mean of the still windows (no axis spreading by more than 5 mrad/s) after the
warm-up (on the rows after the warm-up only, so the calibration still sees the raw warm-up).

The whole bias (three axes) is then checked against gravity: over the standing rows after the
warm-up the accelerometer's mean direction in the sensor frame hardly turns, and the gyro less
a bias that is right says the same; a bias wrong by b about a horizontal axis says it turns by
b·T. The walk is rerun with the whole bias of the standing before the first step, of the
standing after the last one, and linear between them. docs/estimator.md, known shortfalls.
With ``--set`` (as in ``bench/bias_sensitivity.py``) every run is of the defaults so changed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

# As in bench/imu_timing.py: take this folder off sys.path (bench/estimator.py would shadow the
# ``estimator`` package), put the project's root on it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from bench.bias_sensitivity import with_overrides  # noqa: E402
from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator.evaluate import loop_closure_m  # noqa: E402
from estimator.quaternion import qmatrix  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402
from maps.formats.recording import Recording  # noqa: E402

MIN_STRIDE_M = 0.1  # a rest-to-rest displacement shorter than this is a shuffle, not a stride
STILL_STD_RADPS = 0.005  # a standing window counts if no axis spreads more (the noise: 2 mrad/s)


def _rotated_end(d: np.ndarray, angle: np.ndarray) -> float:
    """Horizontal length of the sum of displacements ``d`` (K, 2) each turned by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    return float(np.hypot(np.sum(c * d[:, 0] - s * d[:, 1]), np.sum(s * d[:, 0] + c * d[:, 1])))


def _best(grid: np.ndarray, f: Any) -> tuple[float, float]:
    e = [f(x) for x in grid]
    k = int(np.argmin(e))
    return float(grid[k]), float(e[k])


def breakdown(rec: Recording, settings: EstimatorSettings | None = None) -> dict[str, Any]:
    settings = settings or EstimatorSettings()
    s = rec.samples
    est = Estimator(settings)
    poses = est.run(s)
    assert est.calibration is not None
    p = poses.position_m
    st = poses.stance.astype(np.int64)
    edges = np.r_[0, np.flatnonzero(np.diff(st)) + 1, len(st)]
    rest = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if st[a]]
    at = np.array([a for a, _ in rest] + [len(st) - 1])
    d3 = np.diff(p[at], axis=0)
    t = poses.t_s[[b - 1 for _, b in rest]]  # each stride's lift-off: the end of its rest
    moving = np.hypot(d3[:, 0], d3[:, 1]) >= MIN_STRIDE_M
    d3, t = d3[moving], t[moving]
    d = d3[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    dist = np.r_[0.0, np.cumsum(length)[:-1]]
    rate, rate_left = _best(
        np.linspace(-0.01, 0.01, 4001), lambda e: _rotated_end(d, e * (t - t[0]))
    )
    per_m, per_m_left = _best(np.linspace(-0.01, 0.01, 4001), lambda e: _rotated_end(d, e * dist))

    def scaled(x: float) -> float:
        a = heading[0] + (heading - heading[0]) * (1.0 + x)
        return float(np.hypot(np.sum(length * np.cos(a)), np.sum(length * np.sin(a))))

    scale, scale_left = _best(np.linspace(-0.05, 0.05, 4001), scaled)
    # The gyro's bias: the warm-up's against the standing foot's before the first step.
    cal = est.calibration
    up = qmatrix(cal.q0)[2]  # the floor's vertical in the sensor frame
    ts = s.t_s - s.t_s[0]
    first_step = float(ts[np.flatnonzero(st == 0)[0]])
    warm = EstimatorSettings().calibration.warmup_s
    windows = []
    stand = np.zeros(len(ts), dtype=bool)
    for a in np.arange(0.0, first_step - 1.0, 1.0):
        m = (ts >= a) & (ts < a + 1.0)
        b = s.gyro_radps[m].mean(axis=0)
        spread = float(s.gyro_radps[m].std(axis=0).max())
        windows.append({"t_s": float(a), "vertical_radps": float(b @ up), "std_radps": spread})
        if a >= warm and spread < STILL_STD_RADPS:
            stand |= m
    rerun = None
    if stand.sum() > 100:
        dv = float((s.gyro_radps[stand].mean(axis=0) - cal.gyro_bias_radps) @ up)
        gyro = s.gyro_radps.copy()
        gyro[ts > warm] -= dv * up
        again = Estimator(settings).run(replace(s, gyro_radps=gyro))
        rerun = {"vertical_change_radps": dv, "loop_closure_m": loop_closure_m(again.position_m)}
    end = p[-1] - p[0]
    last_step = float(ts[np.flatnonzero(st == 0)[-1]])
    bias_check = _bias_check(rec, cal.gyro_bias_radps, stand, ts, last_step, settings)
    return {
        "loop_closure_m": loop_closure_m(p),
        "end_minus_start_m": end.round(4).tolist(),
        "horizontal_m": float(np.hypot(end[0], end[1])),
        "vertical_m": float(end[2]),
        "strides": [
            {"t_s": float(t[k]), "length_m": float(length[k]),
             "direction_deg": math.degrees(float(heading[k])), "rise_m": float(d3[k, 2])}
            for k in range(len(t))
        ],  # fmt: skip
        "turned_deg": math.degrees(float(heading[-1] - heading[0])),
        "yaw_rate_fit": {"radps": rate, "deg_over_walk": math.degrees(rate * (t[-1] - t[0])),
                         "left_m": rate_left},
        "yaw_per_metre_fit": {"radpm": per_m, "deg_over_walk": math.degrees(per_m * dist[-1]),
                              "left_m": per_m_left},
        "turn_scale_fit": {"scale": scale, "left_m": scale_left},
        "warmup_vertical_bias_radps": float(cal.gyro_bias_radps @ up),
        "standing_windows": windows,
        "vertical_bias_from_standing_mean": rerun,
        "bias_check": bias_check,
    }  # fmt: skip


def _mrad(v: list[float] | None) -> str:
    return "—" if v is None else "[" + ", ".join(f"{1e3 * c:+.2f}" for c in v) + "]"


def _gravity_turn_deg(s: Any, span: slice, bias: np.ndarray) -> tuple[float, float]:
    """Over a standing span: how far gravity's direction turns in the sensor frame (the mean
    accelerometer over its first and last 0.5 s), and how far from where it ends the gyro less
    ``bias`` puts it (du/dt = −ω × u, small angles: Δu = −θ × u), deg. A wrong bias's
    horizontal part turns gravity in the gyro's account and not in the accelerometer's."""
    acc, ts = s.accel_mps2[span], s.t_s[span]
    k = max(2, int(0.5 / float(np.median(np.diff(ts)))))
    u0 = acc[:k].mean(axis=0)
    u1 = acc[-k:].mean(axis=0)
    u0, u1 = u0 / np.linalg.norm(u0), u1 / np.linalg.norm(u1)
    dt = np.diff(ts, prepend=ts[0])
    theta = ((s.gyro_radps[span] - bias) * dt[:, None]).sum(axis=0)
    seen = math.degrees(float(np.linalg.norm(np.cross(u0, u1))))
    said = u0 - np.cross(theta, u0)
    miss = math.degrees(float(np.linalg.norm(np.cross(u1, said / np.linalg.norm(said)))))
    return seen, miss


def _bias_check(
    rec: Recording,
    warm_bias: np.ndarray,
    stand: np.ndarray,
    ts: np.ndarray,
    last_step: float,
    settings: EstimatorSettings,
) -> dict[str, Any] | None:
    """The warm-up's whole gyro bias (all three axes) against the standing foot's: gravity's
    turn over the standing rows after the warm-up with each, and the walk rerun with the bias
    of the standing before the first step, after the last one, and linear between them (on
    the rows after the warm-up only, as the vertical rerun)."""
    s = rec.samples
    if stand.sum() <= 100:
        return None
    idx = np.flatnonzero(stand)
    span = slice(int(idx[0]), int(idx[-1]) + 1)
    before = s.gyro_radps[stand].mean(axis=0)
    after_rows = np.zeros(len(ts), dtype=bool)
    for a in np.arange(last_step + 0.5, ts[-1] - 1.0, 1.0):
        m = (ts >= a) & (ts < a + 1.0)
        if float(s.gyro_radps[m].std(axis=0).max()) < STILL_STD_RADPS:
            after_rows |= m
    after = s.gyro_radps[after_rows].mean(axis=0) if after_rows.sum() > 100 else None
    warm = EstimatorSettings().calibration.warmup_s
    first_step = float(ts[idx[-1]])

    def rerun(bias_at: np.ndarray) -> dict[str, Any]:
        gyro = s.gyro_radps.copy()
        late = ts > warm
        gyro[late] -= bias_at[late] - warm_bias
        poses = Estimator(settings).run(replace(s, gyro_radps=gyro))
        end = poses.position_m[-1] - poses.position_m[0]
        return {"loop_closure_m": loop_closure_m(poses.position_m),
                "end_minus_start_m": end.round(4).tolist()}  # fmt: skip

    n = len(ts)
    out: dict[str, Any] = {
        "standing_s": [float(ts[span.start]), float(ts[span.stop - 1])],
        "warmup_bias_radps": warm_bias.round(5).tolist(),
        "standing_bias_radps": before.round(5).tolist(),
        "end_standing_bias_radps": None if after is None else after.round(5).tolist(),
        "gravity_turn_deg": _gravity_turn_deg(s, span, before)[0],
        "gyro_miss_warmup_bias_deg": _gravity_turn_deg(s, span, warm_bias)[1],
        "gyro_miss_standing_bias_deg": _gravity_turn_deg(s, span, before)[1],
        "rerun_standing_bias": rerun(np.tile(before, (n, 1))),
    }
    if after is not None:
        out["rerun_end_standing_bias"] = rerun(np.tile(after, (n, 1)))
        f = np.clip((ts - first_step) / max(last_step - first_step, 1e-9), 0.0, 1.0)
        out["rerun_linear_bias"] = rerun(before + f[:, None] * (after - before))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="stage.field=VALUE")
    p.add_argument("names", nargs="*", default=["short_walk", "long_walk"])
    args = p.parse_args()
    settings = with_overrides(EstimatorSettings(), args.set)
    recs = {r.name: r for r in FOOT_IMU_RECORDINGS}
    report = {}
    for name in args.names:
        if not recs[name].available():
            print(f"SKIPPED {name}: not found at {recs[name].path()}", file=sys.stderr)
            continue
        report[name] = breakdown(recs[name].load(), settings)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for name, x in report.items():
        print(f"{name}: loop closure {x['loop_closure_m']:.3f} m, end − start"
              f" {x['end_minus_start_m']} (horizontal {x['horizontal_m']:.3f}, vertical"
              f" {x['vertical_m']:+.3f}); {len(x['strides'])} strides, turned"
              f" {x['turned_deg']:.1f}°")  # fmt: skip
        for k in x["strides"]:
            print(f"  lift-off t={k['t_s']:6.2f} s  length {k['length_m']:.3f} m  direction"
                  f" {k['direction_deg']:7.1f}°  rise {k['rise_m']:+.4f} m")  # fmt: skip
        f = x["yaw_rate_fit"]
        print(f"  constant yaw rate {f['radps']:+.5f} rad/s ({f['deg_over_walk']:+.2f}° over the"
              f" strides) leaves {f['left_m']:.3f} m")  # fmt: skip
        f = x["yaw_per_metre_fit"]
        print(f"  yaw per metre {f['radpm']:+.5f} rad/m ({f['deg_over_walk']:+.2f}°) leaves"
              f" {f['left_m']:.3f} m")  # fmt: skip
        f = x["turn_scale_fit"]
        print(f"  turn scale {f['scale']:+.4f} leaves {f['left_m']:.3f} m")
        win = ", ".join(
            f"{w['t_s']:.0f} s {w['vertical_radps']:+.5f}" for w in x["standing_windows"]
        )
        print(f"  warm-up bias along the vertical {x['warmup_vertical_bias_radps']:+.5f} rad/s;"
              f" standing 1 s windows: {win}")  # fmt: skip
        r = x["vertical_bias_from_standing_mean"]
        if r is not None:
            print(f"  vertical bias from the standing mean ({r['vertical_change_radps']:+.5f}"
                  f" rad/s): loop closure {r['loop_closure_m']:.3f} m")  # fmt: skip
        b = x["bias_check"]
        if b is not None:
            print(f"  whole bias, mrad/s: warm-up {_mrad(b['warmup_bias_radps'])}, standing"
                  f" {b['standing_s'][0]:.1f}-{b['standing_s'][1]:.1f} s"
                  f" {_mrad(b['standing_bias_radps'])}, after the last step"
                  f" {_mrad(b['end_standing_bias_radps'])}")  # fmt: skip
            print(f"  over that standing gravity turns {b['gravity_turn_deg']:.2f}° in the sensor"
                  f" frame; the gyro's account of it ends {b['gyro_miss_warmup_bias_deg']:.2f}° off"
                  f" with the warm-up's bias, {b['gyro_miss_standing_bias_deg']:.2f}° with the"
                  f" standing one")  # fmt: skip
            for key, label in (("rerun_standing_bias", "the standing bias"),
                               ("rerun_end_standing_bias", "the bias after the last step"),
                               ("rerun_linear_bias", "the bias linear between them")):  # fmt: skip
                if key in b:
                    print(f"  whole bias from {label}: loop closure"
                          f" {b[key]['loop_closure_m']:.3f} m, end − start"
                          f" {b[key]['end_minus_start_m']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
