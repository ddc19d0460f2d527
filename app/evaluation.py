"""``lodestone evaluate``: run the pipeline on recordings, measure it, and print the tables.

The metrics are in :mod:`estimator.evaluate`; this module reads recordings, runs the variants of
the ablation (thesis Tables 3–4) and formats the results as text, JSON and Markdown.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from estimator import Estimator, EstimatorSettings
from estimator.evaluate import (
    ALIGN_FOOTFALLS,
    errors_against_footfalls,
    loop_closure_m,
    path_length_m,
)
from estimator.types import PoseBatch
from maps.formats.recording import Recording


@dataclass(frozen=True)
class RunResult:
    name: str
    samples: int
    duration_s: float
    distance_m: float
    final_error_m: float | None
    mean_error_m: float | None
    loop_closure_m: float | None
    seconds: float
    path_ratio: float | None = None
    """Estimated over true path length through the ground-truth points (None without them)."""

    def as_json(self) -> dict[str, Any]:
        def num(v: float | None) -> float | None:
            return None if v is None or not math.isfinite(v) else round(float(v), 6)

        return {
            "name": self.name,
            "samples": self.samples,
            "duration_s": num(self.duration_s),
            "distance_m": num(self.distance_m),
            "final_error_m": num(self.final_error_m),
            "mean_error_m": num(self.mean_error_m),
            "loop_closure_m": num(self.loop_closure_m),
            "seconds": num(self.seconds),
            "path_ratio": num(self.path_ratio),
        }

    @property
    def final_error_percent(self) -> float | None:
        if self.final_error_m is None or self.distance_m <= 0:
            return None
        return 100.0 * self.final_error_m / self.distance_m


def truth_positions(rec: Recording, poses: PoseBatch) -> tuple[np.ndarray, np.ndarray] | None:
    """Estimated and true horizontal positions at the ground-truth points, or None."""
    truth = rec.truth
    if truth is None or len(truth.t_s) == 0:
        return None
    if truth.index is not None:
        idx = np.clip(truth.index, 0, len(poses) - 1)
    else:
        idx = np.clip(np.searchsorted(poses.t_s, truth.t_s), 0, len(poses) - 1)
    return poses.position_m[idx, :2], truth.position_m[:, :2]


def evaluate_recording(rec: Recording, settings: EstimatorSettings | None = None) -> RunResult:
    """Run one recording through a fresh estimator and measure it."""
    t0 = time.perf_counter()
    poses = Estimator(settings).run(rec.samples)
    seconds = time.perf_counter() - t0
    duration = float(rec.samples.t_s[-1] - rec.samples.t_s[0]) if len(rec.samples) else 0.0
    final = mean = loop = ratio = None
    pair = truth_positions(rec, poses)
    if pair is not None and pair[0].shape[0] >= 2:
        errs = errors_against_footfalls(*pair)
        final, mean, distance = errs.final_error_m, errs.mean_error_m, errs.distance_m
        ratio = errs.path_ratio
    else:
        distance = path_length_m(poses.position_m[:, :2])
    if rec.closed_loop:
        loop = loop_closure_m(poses.position_m)
    return RunResult(
        rec.name, len(rec.samples), duration, distance, final, mean, loop, seconds, ratio
    )


def ablation_variants(base: EstimatorSettings) -> list[tuple[str, EstimatorSettings]]:
    """Thesis Tables 3–4 row by row, then each improvement of ours.

    The thesis rows use its threshold stance test and no tilt drift removal; our rows start from
    the thesis's pitch/roll-corrected row without the magnetometer (which the defaults leave off:
    indoors it made the heading worse) and add one change each. Then the defaults, and the
    defaults with an option they leave off (measured, not adopted).
    """
    ungated = replace(base.stance, max_implied_tilt_rad=math.inf, max_stance_peak_fraction=math.inf)
    thesis_stance = replace(ungated, detector="threshold", max_airborne_s=0.0)
    tilt_at_rests = replace(base.zupt, tilt_from_drift=False)
    first_row_rest = replace(tilt_at_rests, rest_at_stillest=False)
    unlevelled = replace(first_row_rest, level_max_rise_m=0.0)
    level_only = replace(first_row_rest, level_climb_strides=0)
    no_tilt = replace(unlevelled, tilt_correction=False)
    no_corr = replace(base.orientation, gravity_correction=False)
    raw_corr = replace(base.orientation, use_lowpass=False)
    lp_corr = replace(base.orientation, use_lowpass=True)
    no_hde = replace(base.heading, straight_walk=False)
    mag_on = replace(no_hde, enabled=True)
    fixed_shoe = replace(ungated, detector="shoe", shoe_adaptive=False, max_airborne_s=0.0)
    adaptive_shoe = replace(ungated, detector="shoe", shoe_adaptive=True, max_airborne_s=0.0)
    recovering = replace(adaptive_shoe, max_airborne_s=base.stance.max_airborne_s)
    gated = replace(recovering, max_implied_tilt_rad=base.stance.max_implied_tilt_rad)
    speed_gated = replace(gated, max_stance_peak_fraction=base.stance.max_stance_peak_fraction)
    thesis = base.with_(stance=thesis_stance, zupt=no_tilt, heading=no_hde)
    rows: list[tuple[str, EstimatorSettings]] = [
        ("integration, no ZUPT",
         thesis.with_(zupt=replace(no_tilt, enabled=False), orientation=no_corr)),
        ("ZUPT (thesis threshold stance)", thesis.with_(orientation=no_corr)),
        ("+ pitch/roll correction (raw accel)", thesis.with_(orientation=raw_corr)),
        ("+ low-pass filtered correction", thesis.with_(orientation=lp_corr)),
        ("+ magnetometer yaw correction", thesis.with_(orientation=lp_corr, heading=mag_on)),
        ("raw-accel row + SHOE stance (ours)",
         thesis.with_(orientation=raw_corr, stance=fixed_shoe)),
        ("  + pace-adaptive SHOE threshold",
         thesis.with_(orientation=raw_corr, stance=adaptive_shoe)),
        ("  + tilt drift removal per swing",
         thesis.with_(orientation=raw_corr, stance=adaptive_shoe, zupt=unlevelled)),
        ("  + missed-stance recovery",
         thesis.with_(orientation=raw_corr, stance=recovering, zupt=unlevelled)),
        ("  + level-floor constraint per stride",
         thesis.with_(orientation=raw_corr, stance=recovering, zupt=level_only)),
        ("  + learnt climb in the level floor",
         thesis.with_(orientation=raw_corr, stance=recovering, zupt=first_row_rest)),
        ("  + zero velocity at the stillest row",
         thesis.with_(orientation=raw_corr, stance=recovering, zupt=tilt_at_rests)),
        ("  + mid-swing tilt from the drift",
         thesis.with_(orientation=raw_corr, stance=recovering, zupt=base.zupt)),
        ("  + implied-tilt gate on brief stances",
         thesis.with_(orientation=raw_corr, stance=gated, zupt=base.zupt)),
        ("  + swing-speed gate on brief stances",
         thesis.with_(orientation=raw_corr, stance=speed_gated, zupt=base.zupt)),
    ]  # fmt: skip
    rows.append(("defaults", base))
    learning = replace(base.calibration, online_gyro_bias=True)
    rows.append(("defaults + gyro bias learnt when still", base.with_(calibration=learning)))
    gated_bias = replace(learning, still_max_tilt_rad=0.01)
    rows.append(("  … and still means gravity steady", base.with_(calibration=gated_bias)))
    hde = replace(base.heading, straight_walk=True)
    rows.append(("defaults + straight-walk heading (HDE)", base.with_(heading=hde)))
    drift = replace(hde, straight_drift_gain=0.02)
    rows.append(("  … and its drift learnt per stride", base.with_(heading=drift)))
    # The trailing stance test sees the lift up to one window late; those rows join the swing.
    lookback = replace(base.stance, swing_lookback_s=base.stance.shoe_window_s)
    rows.append(("defaults + swing look-back (1 window)", base.with_(stance=lookback)))
    rows.append(("  … and the straight-walk heading", base.with_(stance=lookback, heading=hde)))
    return rows


def format_table(results: Sequence[RunResult]) -> str:
    lines = [
        f"{'recording':24s} {'samples':>8s} {'dur s':>7s} {'dist m':>7s} {'final m':>8s} "
        f"{'final %':>8s} {'mean m':>7s} {'loop m':>7s} {'path ×':>7s} {'run s':>6s}"
    ]

    def f(v: float | None, w: int, p: int) -> str:
        return f"{'—':>{w}s}" if v is None else f"{v:{w}.{p}f}"

    for r in results:
        lines.append(
            f"{r.name:24s} {r.samples:8d} {r.duration_s:7.1f} {r.distance_m:7.1f} "
            f"{f(r.final_error_m, 8, 3)} {f(r.final_error_percent, 8, 2)} "
            f"{f(r.mean_error_m, 7, 3)} {f(r.loop_closure_m, 7, 3)} {f(r.path_ratio, 7, 3)} "
            f"{r.seconds:6.2f}"
        )
    return "\n".join(lines)


ALIGNMENT_NOTE = (
    f"Per-stride ground truth is compared after aligning the estimate to it by the least-squares "
    f"rotation about z and translation fitted on the first {ALIGN_FOOTFALLS} footfalls; distances "
    f"are along the ground-truth path where there is one, else along the estimate; loop closure "
    f"is the 3-D distance between the start and end positions; path × is the estimated path's "
    f"length through the ground-truth points over the true path's (no alignment enters it)."
)
