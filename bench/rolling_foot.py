"""The end of stance on the shared foot-IMU logs and on simulated walks, rolling foot off and on.

    .venv/bin/python bench/rolling_foot.py [--routes R1,R2,R3] [--seed 7] [--sensors prototype]
        [--noiseless] [--set stage.field=VALUE ...] [--json]

Not a speed benchmark; nothing is fitted. With the estimator's defaults (and ``--set``
overrides, as in ``bench/bias_sensitivity.py``), for each log and each simulated walk
(``WalkerProfile.rolling_foot`` off and on, typical walker, IMU only): at the last row the
stance test holds before each swing, the median |ω| (rad/s; the gyroscope's reading) and, on
the simulated walks, the sensor's true speed there (m/s); the median angle the foot turns
between a stance's first and last rows (deg, |∑ ω dt|); against the footfalls (after the
evaluation's alignment on the first five): the path ratio (estimated path through the footfalls
over the true one), the per-stride length error (estimated − true, median and standard
deviation, m), the mean and final error; and the lever arm the ``zupt.lever_arm`` fit finds
(run with it on; sensor frame, m) against the simulated one (R_mountᵀ ``toe_lever_m``).
``--noiseless`` simulates with ideal sensors (``simulate_walk(noiseless=True)``).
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
import numpy.typing as npt

# As in bench/bias_sensitivity.py: take this folder off sys.path (bench/estimator.py would shadow
# the ``estimator`` package), put the project's root on it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.evaluation import truth_positions  # noqa: E402
from bench.lever_arm import lever_arm_pair  # noqa: E402
from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator import kernel as K  # noqa: E402, N812
from estimator.evaluate import errors_against_footfalls  # noqa: E402
from estimator.sim.building import demo_building  # noqa: E402
from estimator.sim.gait import PROFILES, foot_state, quat_matrix  # noqa: E402
from estimator.sim.walk import SimulatedWalk, simulate_walk  # noqa: E402
from estimator.types import FloatArray, Samples  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402
from maps.formats.recording import Recording  # noqa: E402


def stance_runs(stance: npt.ArrayLike) -> list[tuple[int, int]]:
    """(first, last) rows of each run of stance rows."""
    edges = np.diff(np.concatenate([[0], np.asarray(stance, dtype=np.int64), [0]]))
    first = np.flatnonzero(edges == 1)
    last = np.flatnonzero(edges == -1) - 1
    return [(int(a), int(b)) for a, b in zip(first, last, strict=True)]


def end_of_stance(samples: Samples, stance: npt.ArrayLike) -> dict[str, Any]:
    runs = stance_runs(stance)
    n = len(samples.t_s)
    # The last stance row before each swing, not the warm-up's.
    ends = np.array([b for a, b in runs[1:] if b < n - 1] if runs and runs[0][0] == 0 else
                    [b for a, b in runs if b < n - 1], dtype=np.int64)  # fmt: skip
    w = np.linalg.norm(samples.gyro_radps, axis=1)
    dt = np.diff(samples.t_s, prepend=samples.t_s[0])
    turned = []
    for a, b in runs:
        if b - a < 2 or samples.t_s[b] - samples.t_s[a] > 3.0:
            continue  # the warm-up, a pause
        rot = (samples.gyro_radps[a + 1 : b + 1] * dt[a + 1 : b + 1, None]).sum(axis=0)
        turned.append(math.degrees(float(np.linalg.norm(rot))))
    return {
        "swings": int(ends.size),
        "end_gyro_radps": float(np.median(w[ends])) if ends.size else math.nan,
        "stance_turn_deg": float(np.median(turned)) if turned else math.nan,
        "_ends": ends,
    }


def stride_figures(est_xy: FloatArray, ref_xy: FloatArray) -> dict[str, float]:
    e = errors_against_footfalls(est_xy, ref_xy)
    d_est = np.linalg.norm(np.diff(est_xy, axis=0), axis=1)
    d_ref = np.linalg.norm(np.diff(ref_xy, axis=0), axis=1)
    walk = d_ref > 0.3  # strides, not shuffles on the spot
    err = (d_est - d_ref)[walk]
    return {
        "path_ratio": e.path_ratio,
        "stride_err_median_m": float(np.median(err)),
        "stride_err_std_m": float(np.std(err)),
        "mean_error_m": e.mean_error_m,
        "final_error_pct": 100.0 * e.final_error_m / e.distance_m,
    }


def arm(est: Estimator) -> list[float]:
    sc = est._arrays["sc"]
    return [round(float(x), 4) for x in sc[K.S_LV_R : K.S_LV_R + 3]]


def measure_sim(w: SimulatedWalk, settings: EstimatorSettings) -> dict[str, Any]:
    est = Estimator(settings)
    poses = est.run(w.samples)
    row = end_of_stance(w.samples, poses.stance)
    ends = row.pop("_ends")
    st = foot_state(w.plan, w.truth.t_s[ends])
    row["end_true_speed_mps"] = float(np.median(np.linalg.norm(st.velocity_mps, axis=1)))
    row["end_true_gyro_radps"] = float(np.median(np.linalg.norm(st.gyro_radps, axis=1)))
    idx = w.truth.footfall_index.astype(int)
    ref = w.to_estimator_frame(w.truth.footfall_xyz_m)[:, :2]
    row.update(stride_figures(poses.position_m[idx, :2], ref))
    if settings.zupt.lever_arm:
        row["arm_m"] = arm(est)
    return row


def measure_real(rec: Recording, est: Estimator) -> dict[str, Any]:
    poses = est.run(rec.samples)
    row = end_of_stance(rec.samples, poses.stance)
    row.pop("_ends")
    pair = truth_positions(rec, poses)
    if pair is not None and not rec.closed_loop:
        row.update(stride_figures(*pair))
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--routes", default="R1,R2,R3")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--sensors", default="prototype")
    p.add_argument("--no-real", action="store_true")
    p.add_argument("--noiseless", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="stage.field=VALUE")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    off, on = lever_arm_pair(args.set)
    out: dict[str, Any] = {}

    def show(name: str, rows: dict[str, Any]) -> None:
        out[name] = rows
        if args.json:
            return
        print(name)
        for k, r in rows.items():
            cells = ", ".join(
                f"{a} {v:.3f}" if isinstance(v, float) else f"{a} {v}" for a, v in r.items()
            )
            print(f"   {k}: {cells}", flush=True)

    if not args.no_real:
        for shared in FOOT_IMU_RECORDINGS:
            if not shared.available():
                print(f"SKIPPED {shared.name}: not found at {shared.path()}", file=sys.stderr)
                continue
            rec = shared.load()
            rows = {}
            for label, st in (("lever off", off), ("lever on", on)):
                est = Estimator(st)
                r = measure_real(rec, est)
                if st.zupt.lever_arm:
                    r["arm_m"] = arm(est)
                rows[label] = r
            show(shared.name, rows)
    b = demo_building()
    for route in args.routes.split(","):
        rows = {}
        for rolling in (False, True):
            prof = replace(PROFILES["typical"], rolling_foot=rolling)
            w = simulate_walk(b, route, prof, args.seed, args.sensors, noiseless=args.noiseless)
            R_m = quat_matrix(w.plan.mount_q[None, :])[0]
            true_arm = R_m.T @ np.asarray(prof.toe_lever_m)
            for label, st in (("lever off", off), ("lever on", on)):
                r = measure_sim(w, st)
                if rolling and st.zupt.lever_arm:
                    r["true_arm_m"] = [round(float(x), 4) for x in true_arm]
                rows[f"rolling {'on' if rolling else 'off'}, {label}"] = r
        noise = " noiseless" if args.noiseless else ""
        show(f"sim {route} typical seed {args.seed} {args.sensors}{noise}", rows)
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
