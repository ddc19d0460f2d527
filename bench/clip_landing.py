"""The clipped gyro restored from the landing: does the next stance say what the clip lost?

    .venv/bin/python bench/clip_landing.py [--json] [--sim N]

Not a speed benchmark, and no setting comes of it: an offline (whole-recording) test of an
idea before it goes into the streaming kernel. The SensorConnect logs' 3DM-GX5-25 gyro clips at
±500 °/s on its pitch axis in fast swings (``estimator/sim/sensors.py``, ``GX5_GYRO``); the
rows on the rail are the only ones where the gyro is known to be wrong. Per swing with clipped
rows, the rotation they lost is modelled as an overshoot beyond the rail about the clipped axis,
a parabola over each clipped run (zero on the rows either side, peak α rad/s in the middle),
one α ≥ 0 for the swing. With the gyro alone (Eq. 12's gravity feedback and the ZUPT stage's
tilt correction off) and the swing levelled at the stance before it, α is the one (grid
0–20 rad/s, 0.5 apart) that best explains, by the attitudes it changes (each clipped row's lost
rotation turns every later row about that row's world axis):

* ``tilt`` — the landing's tilt (the accelerometer's mean direction at the next stance against
  the floor's vertical, 1° weighs as 0.05 m/s);
* ``velocity`` — the velocity the swing has gathered at the landing (Eq. 13b's drift);
* ``both`` — the two.

The gyro restored so goes through the default estimator (``lodestone evaluate``'s final error,
% of distance). ``--sim N`` does the same on N simulated walks per route with the GX5 suite
(tuning seeds 7000+, not the sim suite's 1000+), beside the same walk with an unclipped gyro
(the same seed: the same noise), which says what a perfect restoration would give and how
much of the lost rotation each variant puts back. Results: docs/estimator.md, known
shortfalls.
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
from estimator.types import STANDARD_GRAVITY_MPS2, Samples  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402

G_MPS2 = STANDARD_GRAVITY_MPS2
RAIL_RADPS = math.radians(500.0)  # the 3DM-GX5-25 as the SensorConnect logs ran it
CLIP_RADPS = 0.99 * RAIL_RADPS  # the factory calibration smears the plateau by ±1 %
ALPHAS_RADPS = np.arange(0.0, 20.25, 0.5)
TILT_STD_RAD = math.radians(1.0)
VELOCITY_STD_MPS = 0.05
VARIANTS = {"tilt": (1.0, 0.0), "velocity": (0.0, 1.0), "both": (1.0, 1.0)}


def overshoot_shape(gyro: np.ndarray, clip_radps: float) -> np.ndarray:
    """Per row and axis, the parabola of unit peak over each run of clipped rows (signed as the
    reading), 0 elsewhere: the shape of the rate lost beyond the rail."""
    shape = np.zeros_like(gyro)
    for k in range(3):
        on = np.abs(gyro[:, k]) >= clip_radps
        i = 0
        while i < len(on):
            if not on[i]:
                i += 1
                continue
            j = i
            while j + 1 < len(on) and on[j + 1]:
                j += 1
            rows = np.arange(i, j + 1)
            half = 0.5 * (j - i + 2)
            shape[rows, k] = np.sign(gyro[rows, k]) * (rows - i + 1) * (j + 1 - rows) / half**2
            i = j + 1
    return shape


def _rotation(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad)."""
    th = float(np.linalg.norm(v))
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    m: np.ndarray = np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)
    return m


def _tilt(f: np.ndarray) -> np.ndarray:
    """The rotation vector taking the measured up ``f`` (floor frame) onto the floor's z."""
    t: np.ndarray = np.cross(f / np.linalg.norm(f), [0.0, 0.0, 1.0])
    return t


def _stances(stance: np.ndarray) -> list[tuple[int, int]]:
    st = stance.astype(np.int64)
    edges = np.r_[0, np.flatnonzero(np.diff(st)) + 1, len(st)]
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if st[a]]


def _landing(
    rot: np.ndarray, acc: np.ndarray, dt: np.ndarray, shape: np.ndarray, n_swing: int, alpha: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rows 0..n_swing−1 a swing, the rest its landing stance, attitudes ``rot`` levelled at the
    swing's start: with α times ``shape`` added to the gyro, the landing's tilt (rad, floor
    frame), the swing's velocity at the landing (m/s) and the yaw the added rotation makes (rad,
    about the floor's vertical, small-angle sum)."""
    out = np.empty_like(rot)
    c = np.eye(3)
    yaw = 0.0
    for r in range(rot.shape[0]):
        out[r] = c @ rot[r]
        if alpha > 0.0 and np.any(shape[r] != 0.0):
            axis_w = out[r] @ (alpha * shape[r] * dt[r])  # the lost rotation, world frame
            yaw += float(axis_w[2])
            c = _rotation(axis_w) @ c
    f = np.einsum("nij,nj->ni", out, acc) - [0.0, 0.0, G_MPS2]
    v = (f[:n_swing] * dt[:n_swing, None]).sum(axis=0)
    up = np.einsum("nij,nj->ni", out[n_swing:], acc[n_swing:]).mean(axis=0)
    return _tilt(up), v, yaw


def restore(samples: Samples, variant: str) -> tuple[np.ndarray, list[dict[str, float]]]:
    """The gyro with each clipped swing's overshoot added back, and per swing α (rad/s), the
    tilt (deg) and velocity (m/s) at its landing before and after, and the yaw added (deg)."""
    gyro = samples.gyro_radps
    shape = overshoot_shape(gyro, CLIP_RADPS)
    if not np.any(shape):
        return gyro, []
    s = EstimatorSettings()
    s = s.with_(
        orientation=replace(s.orientation, gravity_correction=False),
        zupt=replace(s.zupt, tilt_correction=False),
    )
    poses = Estimator(s).run(samples)
    rot = qmatrix_batch(np.ascontiguousarray(poses.orientation))
    acc = samples.accel_mps2
    dt = np.r_[np.diff(samples.t_s), 0.0]
    wt, wv = VARIANTS[variant]
    out = gyro.copy()
    swings = []
    st = _stances(poses.stance)
    for (pa, pb), (a, b) in zip(st[:-1], st[1:], strict=True):
        lo = pb - 1
        if not np.any(shape[lo:a]):
            continue
        up0 = np.einsum("nij,nj->ni", rot[pa:pb], acc[pa:pb]).mean(axis=0)
        levelled = _rotation(_tilt(up0)) @ rot[lo:b]
        args = (levelled, acc[lo:b], dt[lo:b], shape[lo:b], a - lo)
        costs = []
        for x in ALPHAS_RADPS:
            tilt, v, _ = _landing(*args, float(x))
            costs.append(
                wt * tilt[:2] @ tilt[:2] / TILT_STD_RAD**2 + wv * v @ v / VELOCITY_STD_MPS**2
            )
        alpha = float(ALPHAS_RADPS[int(np.argmin(costs))])
        t0, v0, _ = _landing(*args, 0.0)
        t1, v1, yaw = _landing(*args, alpha)
        out[lo:a] += alpha * shape[lo:a]
        swings.append(
            {"t_s": float(samples.t_s[lo]), "alpha_radps": alpha,
             "tilt_deg": math.degrees(float(np.linalg.norm(t0[:2]))),
             "tilt_after_deg": math.degrees(float(np.linalg.norm(t1[:2]))),
             "velocity_mps": float(np.linalg.norm(v0)),
             "velocity_after_mps": float(np.linalg.norm(v1)), "yaw_deg": math.degrees(yaw)}
        )  # fmt: skip
    return out, swings


def _final_pct(samples: Samples, index: np.ndarray, ref_xy: np.ndarray) -> float:
    poses = Estimator(EstimatorSettings()).run(samples)
    idx = np.clip(index.astype(np.int64), 0, len(poses) - 1)
    te = errors_against_footfalls(poses.position_m[idx, :2], ref_xy)
    return 100.0 * te.final_error_m / te.distance_m


def real_logs() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for r0 in FOOT_IMU_RECORDINGS:
        if not r0.name.startswith("SensorConnect"):
            continue
        if not r0.available():
            print(f"SKIPPED {r0.name}: not found at {r0.path()}", file=sys.stderr)
            continue
        rec = r0.load()
        assert rec.truth is not None and rec.truth.index is not None
        ref = rec.truth.position_m[:, :2]
        row: dict[str, Any] = {"default_pct": _final_pct(rec.samples, rec.truth.index, ref)}
        for v in VARIANTS:
            gyro, swings = restore(rec.samples, v)
            if not swings:
                continue
            restored = replace(rec.samples, gyro_radps=gyro)
            row[v] = {
                "final_pct": _final_pct(restored, rec.truth.index, ref),
                "alpha_median_radps": float(np.median([x["alpha_radps"] for x in swings])),
                "tilt_deg": float(np.mean([x["tilt_deg"] for x in swings])),
                "tilt_after_deg": float(np.mean([x["tilt_after_deg"] for x in swings])),
                "velocity_mps": float(np.mean([x["velocity_mps"] for x in swings])),
                "velocity_after_mps": float(np.mean([x["velocity_after_mps"] for x in swings])),
                "yaw_added_deg": float(sum(x["yaw_deg"] for x in swings)),
                "swings": swings,
            }
        out[rec.name] = row
    return out


def sim_walks(n: int) -> list[dict[str, Any]]:
    from app.sim_suite import ROUTES, TRIAL_PROFILES
    from estimator.sim.building import demo_building
    from estimator.sim.sensors import GX5_25, GX5_GYRO
    from estimator.sim.walk import simulate_walk

    unclipped = replace(GX5_25, gyro=replace(GX5_GYRO, range_=math.inf))
    b = demo_building()
    out = []
    for route in ROUTES:
        for k in range(n):
            seed = 7000 + 100 * ROUTES.index(route) + k
            prof = TRIAL_PROFILES[k % len(TRIAL_PROFILES)]
            wc = simulate_walk(b, route, prof, seed, GX5_25, with_mts=False)
            wu = simulate_walk(b, route, prof, seed, unclipped, with_mts=False)
            lost = wu.samples.gyro_radps - wc.samples.gyro_radps
            if not np.any(lost):
                continue
            ref = wc.to_estimator_frame(wc.truth.footfall_xyz_m)[:, :2]
            idx = wc.truth.footfall_index
            row: dict[str, Any] = {
                "route": route, "profile": prof, "seed": seed,
                "clipped_rows": int(np.sum(np.any(lost != 0.0, axis=1))),
                "clipped_pct": _final_pct(wc.samples, idx, ref),
                "unclipped_pct": _final_pct(wu.samples, idx, ref),
            }  # fmt: skip
            for v in VARIANTS:
                gyro, _ = restore(wc.samples, v)
                added = gyro - wc.samples.gyro_radps
                m = lost != 0.0
                row[v] = {
                    "final_pct": _final_pct(replace(wc.samples, gyro_radps=gyro), idx, ref),
                    "restored_of_lost": float(
                        np.sum(added[m] * np.sign(lost[m])) / np.sum(np.abs(lost[m]))
                    ),
                }
            out.append(row)
            print(f"  sim {route} {prof} {seed} done", file=sys.stderr, flush=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--sim", type=int, default=0, help="simulated walks per route (0: none)")
    args = p.parse_args()
    report: dict[str, Any] = {"real": real_logs()}
    if args.sim > 0:
        report["sim"] = sim_walks(args.sim)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("final error, % of distance: default; per variant: restored (median α, landing tilt")
    print("before -> after, velocity drift before -> after, yaw the restoration adds)")
    for name, row in report["real"].items():
        print(f"  {name:22s} default {row['default_pct']:.2f} %")
        for v in VARIANTS:
            if v in row:
                x = row[v]
                print(f"    {v:9s} {x['final_pct']:5.2f} %  α {x['alpha_median_radps']:4.1f} rad/s"
                      f"  tilt {x['tilt_deg']:.2f} -> {x['tilt_after_deg']:.2f}°"
                      f"  v {x['velocity_mps']:.2f} -> {x['velocity_after_mps']:.2f} m/s"
                      f"  yaw {x['yaw_added_deg']:+.2f}°")  # fmt: skip
    for row in report.get("sim", []):
        print(f"  sim {row['route']} {row['profile']:8s} seed {row['seed']}"
              f" clipped rows {row['clipped_rows']:4d}: clipped {row['clipped_pct']:.2f} %,"
              f" unclipped {row['unclipped_pct']:.2f} %, "
              + ", ".join(f"{v} {row[v]['final_pct']:.2f} % ({row[v]['restored_of_lost']:.2f}"
                          " of the lost)" for v in VARIANTS))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
