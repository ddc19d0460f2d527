"""Where SensorConnectData_34's heading error comes from: the turns, the legs, the clipped gyro.

    .venv/bin/python bench/heading_turns.py [--json]

Not a speed benchmark and no setting is fitted: the default estimator's strides are compared
with the footprints (aligned on the first 5, as ``lodestone evaluate`` does) to say *where* the
heading goes wrong, and the samples alone are used to test the candidate causes.

* **turns** — every turn of more than 60° between straight strides on ``_31``–``_35``: the
  estimated stride direction's error (estimate minus footprints) over up to three straight
  strides before and after; a yaw scale-factor error s shows as a step of s × the turn.
  ``scale`` is the least-squares step per degree turned over a log's turns.
* **legs** — on ``_34`` (out 11 strides, a 184° left turn, back 10): the direction error per
  stride, and the foot's own heading at each stance (the world heading of the swing's rotation
  axis, the first principal axis of the gyro above 2 rad/s, averaged over the stance), its
  drift per stride on each leg, with the gait's figures per leg (mean of the vertical in the
  sensor frame over the stride, rms angular rate, mean |a|): a constant error fixed in the
  sensor frame (gyro bias, scale, misalignment, g-sensitivity, clipping) turns the heading by
  the same amount per stride wherever the gait is the same.
* **clipping** — the gyro's y axis reads at most ±8.7 rad/s (500 °/s); the rotation the clipped
  rows lose, estimated by a parabola through three rows either side, rotated into the floor
  frame: its vertical part is the yaw it costs.
* **ablations** — the direction error's mean per leg with the stance gain off (Eq. 12), the tilt
  correction off and the mid-swing tilt from the drift off.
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

from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator.evaluate import errors_against_footfalls  # noqa: E402
from estimator.quaternion import qmatrix_batch  # noqa: E402
from estimator.types import STANDARD_GRAVITY_MPS2  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402
from maps.formats.recording import Recording  # noqa: E402

TURN_MIN_DEG = 60.0
TURNING_DEG = 8.0  # a stride whose direction differs from the previous one's by more is turning
CLIP_RADPS = 8.6  # the 3DM-GX5-25 gyro's ±500 °/s range reads 8.67–8.78 rad/s on these logs
SC34_TURN = (11, 13)  # the turning strides of _34 (found by the turns test, printed)


def _wrap_deg(a: Any) -> Any:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _direction_errors(rec: Recording, s: EstimatorSettings) -> tuple[np.ndarray, np.ndarray, Any]:
    """Per stride: the estimated direction minus the footprints', deg; the footprints'
    direction, deg; and the poses."""
    assert rec.truth is not None and rec.truth.index is not None
    poses = Estimator(s).run(rec.samples)
    idx = rec.truth.index
    ref = rec.truth.position_m[:, :2]
    te = errors_against_footfalls(poses.position_m[idx, :2], ref)
    de = np.diff(te.aligned_xy, axis=0)
    dr = np.diff(ref, axis=0)
    hr = np.degrees(np.arctan2(dr[:, 1], dr[:, 0]))
    return _wrap_deg(np.degrees(np.arctan2(de[:, 1], de[:, 0])) - hr), hr, poses


def turns(rec: Recording) -> list[dict[str, Any]]:
    err, hr, _ = _direction_errors(rec, EstimatorSettings())
    assert rec.truth is not None
    turn = np.r_[0.0, _wrap_deg(np.diff(hr))]
    turning = np.abs(turn) > TURNING_DEG
    out = []
    k = 1
    while k < len(hr):
        if not turning[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(hr) and turning[j + 1]:
            j += 1
        total = float(turn[k : j + 1].sum())
        before = [i for i in range(k - 3, k) if i >= 0 and not turning[i]]
        after = [i for i in range(j + 1, min(j + 4, len(hr))) if not turning[i]]
        if abs(total) > TURN_MIN_DEG and len(before) >= 2 and len(after) >= 2:
            step = float(np.mean(err[after]) - np.mean(err[before]))
            out.append(
                {"t_s": float(rec.truth.t_s[k]), "strides": f"{k}-{j}", "turn_deg": total,
                 "before_deg": float(np.mean(err[before])), "after_deg": float(np.mean(err[after])),
                 "step_deg": step, "ratio": (total + step) / total}
            )  # fmt: skip
        k = j + 1
    return out


def _swing_axis(gyro: np.ndarray) -> np.ndarray:
    """The foot's pitch axis in the sensor frame: the first principal axis of fast rotation."""
    fast = gyro[np.linalg.norm(gyro, axis=1) > 2.0]
    axis: np.ndarray = np.linalg.svd(fast, full_matrices=False)[2][0]
    return axis


def _clip_loss(gyro: np.ndarray) -> np.ndarray:
    """The rotation rate the clipped rows lose (sensor frame, rad/s), from a parabola through
    three rows either side of each clipped run (0 where the parabola is not beyond the reading)."""
    lost = np.zeros_like(gyro)
    for k in range(3):
        clipped = np.abs(gyro[:, k]) >= CLIP_RADPS
        i = 0
        while i < len(clipped):
            if not clipped[i]:
                i += 1
                continue
            j = i
            while j + 1 < len(clipped) and clipped[j + 1]:
                j += 1
            xs = np.r_[i - 3 : i, j + 1 : j + 4]
            xs = xs[(xs >= 0) & (xs < len(clipped))]
            fit = np.polyval(np.polyfit(xs, gyro[xs, k], 2), np.arange(i, j + 1))
            seen = gyro[i : j + 1, k]
            beyond = np.sign(seen) * fit > np.abs(seen)
            lost[i : j + 1, k] = np.where(beyond, fit - seen, 0.0)
            i = j + 1
    return lost


def tilt_gained(rec: Recording) -> list[dict[str, float]]:
    """Per swing, with the gyro alone (Eq. 12 and the tilt correction off): the tilt error gained
    from one stance to the next (the accelerometer's mean direction at the stance against the
    floor's vertical, deg), beside the horizontal part of the rotation a parabola says the
    clipped rows lost there. The foot is flat at both stances, so a clipped peak's lost rotation
    about the pitch axis, mostly horizontal, shows as tilt at the landing."""
    s = EstimatorSettings()
    s = s.with_(
        orientation=replace(s.orientation, gravity_correction=False),
        zupt=replace(s.zupt, tilt_correction=False),
    )
    poses = Estimator(s).run(rec.samples)
    rot = qmatrix_batch(np.ascontiguousarray(poses.orientation))
    gyro = rec.samples.gyro_radps
    t = rec.samples.t_s
    lost_w = np.einsum("nij,nj->ni", rot, _clip_loss(gyro) * np.r_[np.diff(t), 0.0][:, None])
    up = np.einsum("nij,nj->ni", rot, rec.samples.accel_mps2)
    st = poses.stance.astype(np.int64)
    edges = np.r_[0, np.flatnonzero(np.diff(st)) + 1, len(st)]
    stances = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if st[a]]
    out = []
    prev: tuple[int, np.ndarray] | None = None
    for a, b in stances:
        f = up[a:b].mean(axis=0)
        tilt = np.cross(f / np.linalg.norm(f), [0.0, 0.0, 1.0])
        if prev is not None:
            gained = tilt - prev[1]
            lost = lost_w[prev[0] : a].sum(axis=0)
            n_clipped = int(np.sum(np.any(np.abs(gyro[prev[0] : a]) >= CLIP_RADPS, axis=1)))
            out.append(
                {"t_s": float(t[prev[0]]),
                 "clipped_rows": n_clipped,
                 "tilt_gained_deg": math.degrees(float(np.linalg.norm(gained[:2]))),
                 "clip_lost_horizontal_deg": math.degrees(float(np.linalg.norm(lost[:2]))),
                 "clip_lost_vertical_deg": math.degrees(float(lost[2]))}
            )  # fmt: skip
        prev = (b, tilt)
    return out


CLIP_SCALES = (0.0, 1.0, 3.0, 5.0, 10.0)


def clip_scaled(rec: Recording) -> list[dict[str, float]]:
    """The gyro with f times the parabola's loss added back on the clipped rows, per f: the mean
    tilt the clipped swings gain with the gyro alone (the samples' own verdict: a restoration
    nearer the truth leaves less tilt at the landings) and the final error, % of distance."""
    assert rec.truth is not None and rec.truth.index is not None
    lost = _clip_loss(rec.samples.gyro_radps)
    out = []
    for f in CLIP_SCALES:
        samples = replace(rec.samples, gyro_radps=rec.samples.gyro_radps + f * lost)
        restored = replace(rec, samples=samples)
        swings = tilt_gained(restored)
        tilt = [x["tilt_gained_deg"] for x in swings if x["clipped_rows"] > 0]
        poses = Estimator(EstimatorSettings()).run(samples)
        te = errors_against_footfalls(
            poses.position_m[rec.truth.index, :2], rec.truth.position_m[:, :2]
        )
        out.append(
            {"scale": f, "clipped_swings_tilt_deg": float(np.mean(tilt)),
             "final_pct": 100.0 * te.final_error_m / te.distance_m}
        )  # fmt: skip
    return out


def legs(rec: Recording) -> dict[str, Any]:
    assert rec.truth is not None and rec.truth.index is not None
    s = EstimatorSettings()
    err, hr, poses = _direction_errors(rec, s)
    idx = rec.truth.index
    rot = qmatrix_batch(np.ascontiguousarray(poses.orientation))
    gyro = rec.samples.gyro_radps
    t = rec.samples.t_s
    # The foot's heading at each footfall's stance: the swing axis's world heading, circular mean.
    axis_w = rot @ _swing_axis(gyro)
    head = np.arctan2(axis_w[:, 1], axis_w[:, 0])
    st = poses.stance
    foot = []
    for i in idx:
        a = b = int(i)
        while a > 0 and st[a - 1]:
            a -= 1
        while b < len(st) - 1 and st[b + 1]:
            b += 1
        foot.append(math.degrees(float(np.angle(np.mean(np.exp(1j * head[a : b + 1]))))))
    # Foot heading less the footprints' next stride direction, up to a constant (toe-out, axis).
    foot_err = _wrap_deg(np.array(foot[:-1]) + 90.0 - hr)
    foot_err = _wrap_deg(foot_err - foot_err[1])
    t0, t1 = SC34_TURN
    out_rows = np.arange(1, t0)  # the first stride starts from the warm-up's rest
    back_rows = np.arange(t1 + 1, len(hr) - 1)  # the last stride turns into the finish
    lost_w = np.einsum("nij,nj->ni", rot, _clip_loss(gyro) * np.r_[np.diff(t), 0.0][:, None])
    # The estimate's yaw error from the clipping so far: minus the vertical part of what is lost.
    clip_yaw = -np.degrees(np.cumsum(lost_w[:, 2]))[idx]
    up = rot[:, 2, :]  # the floor's z in the sensor frame
    acc = np.linalg.norm(rec.samples.accel_mps2, axis=1)

    def gait(rows: np.ndarray) -> dict[str, Any]:
        sl = np.concatenate([np.arange(idx[k], idx[k + 1]) for k in rows])
        return {
            "up_in_sensor_mean": np.round(up[sl].mean(axis=0), 3).tolist(),
            "rms_rate_radps": round(float(np.sqrt(np.mean(np.sum(gyro[sl] ** 2, axis=1)))), 2),
            "mean_accel_g": round(float(acc[sl].mean() / STANDARD_GRAVITY_MPS2), 3),
            "clipped_rows": int(np.sum(np.any(np.abs(gyro[sl]) >= CLIP_RADPS, axis=1))),
        }

    def slope(rows: np.ndarray) -> float:
        return float(np.polyfit(rows, foot_err[rows], 1)[0])

    def dslope(rows: np.ndarray) -> float:
        return float(np.polyfit(rows, err[rows], 1)[0])

    variants = {
        "default": s,
        "stance gain off (kp_stance 0)": s.with_(orientation=replace(s.orientation, kp_stance=0.0)),
        "tilt correction off": s.with_(zupt=replace(s.zupt, tilt_correction=False)),
        "mid-swing tilt off": s.with_(zupt=replace(s.zupt, tilt_from_drift=False)),
    }
    ablations = {}
    for name, v in variants.items():
        e = _direction_errors(rec, v)[0]
        ablations[name] = {
            "out_deg": round(float(np.mean(e[out_rows])), 2),
            "back_first3_deg": round(float(np.mean(e[back_rows[:3]])), 2),
            "back_rest_deg": round(float(np.mean(e[back_rows[3:]])), 2),
        }
    return {
        "strides": [
            {"k": k, "t_s": round(float(rec.truth.t_s[k]), 2),
             "dir_error_deg": round(float(err[k]), 2),
             "foot_heading_deg": round(float(foot_err[k]), 2),
             "clip_yaw_deg": round(float(clip_yaw[k + 1]), 2)}
            for k in range(len(hr))
        ],  # fmt: skip
        "out": {"rows": f"{out_rows[0]}-{out_rows[-1]}",
                "dir_error_mean_deg": round(float(np.mean(err[out_rows])), 2),
                "dir_error_per_stride_deg": round(dslope(out_rows), 2),
                "foot_heading_per_stride_deg": round(slope(out_rows), 2), **gait(out_rows)},
        "back": {"rows": f"{back_rows[0]}-{back_rows[-1]}",
                 "dir_error_mean_deg": round(float(np.mean(err[back_rows])), 2),
                 "dir_error_per_stride_deg": round(dslope(back_rows), 2),
                 "foot_heading_per_stride_deg": round(slope(back_rows), 2), **gait(back_rows)},
        "ablations": ablations,
    }  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    report: dict[str, Any] = {"turns": {}, "scale_pct": {}}
    recs = {r.name: r for r in FOOT_IMU_RECORDINGS if r.name.startswith("SensorConnect")}
    for name, r in recs.items():
        if not r.available():
            print(f"SKIPPED {name}: not found at {r.path()}", file=sys.stderr)
            continue
        rows = turns(r.load())
        report["turns"][name] = rows
        if rows:
            a = np.array([[x["turn_deg"], x["step_deg"]] for x in rows])
            report["scale_pct"][name] = round(
                100.0 * float(a[:, 0] @ a[:, 1] / (a[:, 0] @ a[:, 0])), 2
            )
    if recs["SensorConnectData_34"].available():
        report["sc34"] = legs(recs["SensorConnectData_34"].load())
        report["sc34_swings"] = tilt_gained(recs["SensorConnectData_34"].load())
    report["clip_scaled"] = {
        name: clip_scaled(recs[name].load())
        for name in ("SensorConnectData_34", "SensorConnectData_35")
        if recs[name].available()
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("turns > 60° (direction error = estimate − footprints, deg; ratio = estimated/true turn)")
    for name, rows in report["turns"].items():
        for x in rows:
            print(f"  {name:22s} t={x['t_s']:5.1f} s strides {x['strides']:6s}"
                  f" turn {x['turn_deg']:+7.1f}"
                  f"  error before {x['before_deg']:+5.1f} after {x['after_deg']:+5.1f}"
                  f"  step {x['step_deg']:+5.1f}  ratio {x['ratio']:.4f}")  # fmt: skip
        if name in report["scale_pct"]:
            print(f"  {name:22s} least-squares step per turn: {report['scale_pct'][name]:+.2f} %")
    if "sc34" in report:
        d = report["sc34"]
        print(
            "\nSensorConnectData_34, per stride (foot heading: relative to stride 1's, minus the"
            " footprints')"
        )
        for x in d["strides"]:
            print(f"  {x['k']:2d} t={x['t_s']:5.1f} s  direction error {x['dir_error_deg']:+6.2f}"
                  f"  foot heading {x['foot_heading_deg']:+6.2f}"
                  f"  yaw error from clipping {x['clip_yaw_deg']:+5.2f}")  # fmt: skip
        for leg in ("out", "back"):
            print(
                f"  {leg:4s} strides {d[leg]['rows']}: "
                + ", ".join(f"{k} {v}" for k, v in d[leg].items() if k != "rows")
            )
        print("  direction error by variant (out / first 3 back / rest back, deg):")
        for k, v in d["ablations"].items():
            print(
                f"    {k:32s} {v['out_deg']:+5.2f} / {v['back_first3_deg']:+5.2f}"
                f" / {v['back_rest_deg']:+5.2f}"
            )
    if "sc34_swings" in report:
        print(
            "  per swing, gyro alone: tilt gained stance to stance against the clipped rows' loss"
        )
        for x in report["sc34_swings"]:
            print(f"    t={x['t_s']:6.2f} s  clipped {x['clipped_rows']:2d}"
                  f"  tilt gained {x['tilt_gained_deg']:5.2f}"
                  f"  parabola's loss horizontal {x['clip_lost_horizontal_deg']:5.2f}"
                  f" vertical {x['clip_lost_vertical_deg']:+5.2f}")  # fmt: skip
        g = np.array([x["tilt_gained_deg"] for x in report["sc34_swings"]])
        c = np.array([x["clipped_rows"] > 0 for x in report["sc34_swings"]])
        print(f"    tilt gained: clipped swings median {np.median(g[c]):.2f} max {g[c].max():.2f};"
              f" unclipped median {np.median(g[~c]):.2f} max {g[~c].max():.2f} deg")  # fmt: skip
    print("\nthe parabola's loss scaled by f: clipped swings' mean tilt gained (gyro alone), final")
    for name, rows in report["clip_scaled"].items():
        print(f"  {name:22s} " + "  ".join(
            f"f={x['scale']:g}: {x['clipped_swings_tilt_deg']:.2f}° {x['final_pct']:.2f} %"
            for x in rows))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
