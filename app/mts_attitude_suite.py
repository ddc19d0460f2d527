"""``lodestone evaluate --suite mts-attitude``: how the MTS is oriented (thesis 2.5.2 and its first
item of future work, ch. 5), measured on the simulator.

The sim suite's walks (:mod:`app.sim_suite`: routes R1–R3, the same trial seeds and walker
profiles, the same surveyed maps and MTS calibrations), each walked once more with an MPU-6050
class IMU on the MTS (:data:`estimator.sim.sensors.MPU6050`; it draws from its own random
stream, so every other reading is the sim suite's), then fused with each way of orienting the
MTS:

* ``foot``: the thesis's: the foot's slerped stance attitude;
* ``walking``: the default: level, the walking direction's yaw;
* ``imu``: the hand IMU's AHRS (:mod:`estimator.mts_attitude`), uncalibrated;
* ``imu, calibrated``: the same after the hand IMU's two still poses (P1 and P3 of the MTS's
  calibration, 3.2) removed the accelerometer's offset and the chip's tilt on the board.

For each: the RMS tilt error (angle between the estimated and the true vertical in the MTS
frame) and yaw error (the estimated against the true MTS yaw, Eq. 24c) over every MTS sample
after the warm-up, against the simulator's truth, as fused *with* the map (the yaw includes the
map's corrections of the IMU track's yaw and the hand's unknown hold offset, which nothing here
measures); and the mean fused position error at the footfalls, as in the sim suite. The map is
the default survey's (walking attitude; a surveyor holds the MTS steady) for every variant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from app.docs_sections import write_section
from app.sim_suite import (
    ROUTES,
    SENSORS,
    TRIAL_PROFILES,
    device_calibration,
    initial_pose,
    route_map,
    trial_seed,
)
from estimator.fusion import FusedEstimator, FusionSettings, MtsAttitude
from estimator.magmap import MagneticMap
from estimator.mts_attitude import HandImuCalibration, calibrate_hand_imu
from estimator.quaternion import qmatrix_batch
from estimator.sim.building import demo_building
from estimator.sim.hand_imu import hand_imu_calibration_recordings
from estimator.sim.sensors import MPU6050
from estimator.sim.walk import SimulatedWalk, simulate_walk

VARIANTS = ("foot", "walking", "imu", "imu, calibrated")
SECTION = "lodestone evaluate --suite mts-attitude"


@dataclass(frozen=True)
class AttitudeRun:
    route: str
    trial: int
    profile: str
    variant: str
    tilt_rms_deg: float
    yaw_rms_deg: float
    mean_error_m: float

    def as_json(self) -> dict[str, Any]:
        return {"route": self.route, "trial": self.trial, "profile": self.profile,
                "variant": self.variant, "tilt_rms_deg": round(self.tilt_rms_deg, 3),
                "yaw_rms_deg": round(self.yaw_rms_deg, 3),
                "mean_error_m": round(self.mean_error_m, 4)
                if math.isfinite(self.mean_error_m) else None}  # fmt: skip


def hand_calibration(walk: SimulatedWalk, seed: int = 8) -> HandImuCalibration | None:
    """The walk's hand IMU calibrated from its own simulated still poses (P1, P3 of 3.2)."""
    if walk.hand_imu_errors is None:
        return None
    return calibrate_hand_imu(*hand_imu_calibration_recordings(MPU6050, walk.hand_imu_errors, seed))


def _yaw(q: np.ndarray) -> np.ndarray:
    R = qmatrix_batch(q)
    out: np.ndarray = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return out


def attitude_errors(
    walk: SimulatedWalk, log: list[tuple[float, np.ndarray]]
) -> tuple[float, float]:
    """RMS tilt and yaw error (degrees) of the logged MTS attitudes against the truth, after
    the 2 s warm-up. The log has one row per MTS sample in order, as the truth does."""
    tr = walk.truth
    q = np.array([r[1] for r in log])
    n = min(len(q), len(tr.mts_t_s))
    q, qt = q[:n], tr.mts_orientation[:n]
    late = tr.mts_t_s[:n] > 3.0
    up_e, up_t = qmatrix_batch(q)[:, 2, :], qmatrix_batch(qt)[:, 2, :]
    tilt = np.degrees(np.arccos(np.clip(np.sum(up_e * up_t, axis=1), -1.0, 1.0)))[late]
    dyaw = np.degrees((_yaw(q) - _yaw(qt) + np.pi) % (2 * np.pi) - np.pi)[late]
    return float(np.sqrt(np.mean(tilt**2))), float(np.sqrt(np.mean(dyaw**2)))


def evaluate_variant(
    walk: SimulatedWalk, mmap: MagneticMap, base: FusionSettings, variant: str
) -> tuple[float, float, float]:
    """(tilt rms °, yaw rms °, mean footfall error m) of one walk fused with ``variant``."""
    mode = cast(MtsAttitude, variant.split(",")[0])
    st = replace(base, mts_attitude=mode)
    cal = hand_calibration(walk) if variant.endswith("calibrated") else None
    fe = FusedEstimator(st, mmap, device_calibration(walk), initial_pose(walk), cal)
    fe.attitude_log = []
    out = fe.run(walk.samples)
    tilt, yaw = attitude_errors(walk, fe.attitude_log)
    tr = walk.truth
    idx = np.clip(tr.footfall_index.astype(np.int64), 0, len(out) - 1)
    e = np.linalg.norm(out.position_m[idx, :2] - tr.footfall_xyz_m[:, :2], axis=1)
    return tilt, yaw, float(np.mean(np.where(np.isfinite(e), e, np.inf)))


def run_suite(
    settings: FusionSettings | None = None,
    routes: tuple[str, ...] = ROUTES,
    trials: int = 4,
    variants: tuple[str, ...] = VARIANTS,
) -> list[AttitudeRun]:
    st = settings or FusionSettings()
    b = demo_building()
    runs: list[AttitudeRun] = []
    for ri, route in enumerate(routes):
        mmap = route_map(b, route, 100 + ri, st)
        for k in range(trials):
            prof = TRIAL_PROFILES[k % len(TRIAL_PROFILES)]
            w = simulate_walk(b, route, prof, trial_seed(route, k), SENSORS, hand_imu=MPU6050)
            for v in variants:
                runs.append(AttitudeRun(route, k, prof, v, *evaluate_variant(w, mmap, st, v)))
    return runs


def summary(runs: list[AttitudeRun]) -> list[dict[str, Any]]:
    """Per variant: tilt and yaw RMS over all runs (root mean square of the runs' RMS) and the
    mean position error per route."""
    out = []
    routes = list(dict.fromkeys(r.route for r in runs))
    for v in dict.fromkeys(r.variant for r in runs):
        rs = [r for r in runs if r.variant == v]
        out.append({
            "variant": v,
            "tilt_rms_deg": round(float(np.sqrt(np.mean([r.tilt_rms_deg**2 for r in rs]))), 3),
            "yaw_rms_deg": round(float(np.sqrt(np.mean([r.yaw_rms_deg**2 for r in rs]))), 3),
            "mean_error_m": {rt: round(float(np.mean([r.mean_error_m for r in rs
                                                       if r.route == rt])), 4)
                             for rt in routes},
        })  # fmt: skip
    return out


def format_table(runs: list[AttitudeRun]) -> str:
    routes = list(dict.fromkeys(r.route for r in runs))
    lines = ["MTS attitude on the sim suite's walks, an MPU-6050-class IMU on the MTS",
             f"{'variant':18s} {'tilt °':>7s} {'yaw °':>7s} "
             + " ".join(f"{rt + ' m':>8s}" for rt in routes)]  # fmt: skip
    for s in summary(runs):
        lines.append(f"{s['variant']:18s} {s['tilt_rms_deg']:7.2f} {s['yaw_rms_deg']:7.2f} "
                     + " ".join(f"{s['mean_error_m'][rt]:8.3f}" for rt in routes))  # fmt: skip
    lines += ["", f"{'run':20s} " + " ".join(f"{v:>22s}" for v in VARIANTS),
              f"{'':20s} " + " ".join(f"{'tilt° yaw°   m':>22s}" for _ in VARIANTS)]  # fmt: skip
    for key in dict.fromkeys((r.route, r.trial, r.profile) for r in runs):
        rs = {r.variant: r for r in runs if (r.route, r.trial, r.profile) == key}
        cells = [f"{rs[v].tilt_rms_deg:6.2f} {rs[v].yaw_rms_deg:5.2f} {rs[v].mean_error_m:7.3f}"
                 if v in rs else "" for v in VARIANTS]  # fmt: skip
        lines.append(f"{key[0] + '-t' + str(key[1]) + '-' + key[2]:20s} "
                     + " ".join(f"{c:>22s}" for c in cells))  # fmt: skip
    lines += [
        "",
        "tilt, yaw: RMS over every MTS sample after the warm-up against the "
        "simulator's true MTS attitude (yaw includes the hand's unknown hold offset, "
        "1-sigma 5°); m: mean fused position error at the footfalls, as --suite sim.",
    ]
    return "\n".join(lines)


def write_docs(path: Path, runs: list[AttitudeRun]) -> None:
    write_section(path, SECTION, [
        "## Orientation of the MTS: foot, walking direction, an IMU on the MTS", "",
        "Written by `lodestone evaluate --suite mts-attitude --write-docs docs/accuracy.md`.", "",
        "```", format_table(runs), "```", "",
        "The thesis gives the MTS the foot's stance attitude, interpolated (2.5.2); the default "
        "keeps it level with the walking direction's yaw; the first item of the thesis's future "
        "work is an IMU on the MTS (here MPU-6050 class, estimator/sim/sensors.py). Same walks, "
        "maps and MTS calibrations as --suite sim; 'calibrated' adds the hand IMU's two still "
        "poses (accelerometer offset and chip tilt). The default features are rotation-free "
        "(|B|; with a tensor also G's invariants), which no attitude of the MTS changes, so "
        "every variant here gives the same position error; the attitude matters to the "
        "heading-free features (its tilt moves |B_h| and B_z: with them, the defaults before "
        "commit d410f0c, the IMU on the MTS took R3 from 2.378 to 0.308 m), the oriented "
        "features and the map-heading step (its yaw as well). With the heading-free features: "
        "uncalibrated, the hand "
        "IMU's tilt error is mostly constant (the accelerometer's zero-g offset, the chip's "
        "tilt), which the matcher's learnt device offset (MatcherSettings.offset_gain) can "
        "absorb, unlike the level assumption's error, which follows the hand's wobble. Run "
        "with offset_gain 0 on two of these walks (R1-t0, R3-t3), the uncalibrated IMU was "
        "worse than the level assumption on one, the calibrated IMU better on both (figures "
        "in the commit that wrote this section).",
    ])  # fmt: skip


def run_mts_attitude_command(args: Any) -> int:
    """``lodestone evaluate --suite mts-attitude [--json] [--write-docs MD]``."""
    import json

    runs = run_suite()
    if args.json:
        print(json.dumps({"suite": "mts-attitude", "runs": [r.as_json() for r in runs],
                          "variants": summary(runs)}, indent=2))  # fmt: skip
    else:
        print(format_table(runs))
    if args.write_docs:
        write_docs(args.write_docs, runs)
    return 0
