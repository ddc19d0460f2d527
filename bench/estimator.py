"""Speed of the whole foot-IMU pipeline against imufusion's AHRS loop, on the same samples.

    .venv/bin/python bench/estimator.py [--json] [--repeats N] [--write-docs docs/benchmarks.md]

Loads the shared foot-IMU logs (``maps.formats.datasets.FOOT_IMU_RECORDINGS``; units already SI,
parsing not timed) and measures, in the same run and interleaved (the machine is shared and
noisy):

* **pipeline** — ``Estimator(EstimatorSettings()).run(samples)`` on every log: calibration,
  low-pass filters, attitude, stance, ZUPT, heading: everything that makes the final poses. One
  warm-up call first, so numba's compilation (or loading its cache) is not timed.
* **imufusion** — the anchor of issue 2: x-io's Fusion AHRS (C) as its Python users call it, one
  ``ahrs.update_no_magnetometer(gyro_deg_s, accel_g)`` per sample from a Python loop, its period
  set once to the log's median (imufusion 1.3 takes no Δt per call). Its inputs are converted
  to °/s and g before timing. This is an attitude filter alone, no position.
* **imufusion, Δt per sample** (for information) — the same loop with ``set_sample_period(dt)``
  before each update, which is what variable time stamps need with this version.

Each repetition times all logs with each contender once, alternating which goes first; the
figures are medians over the repetitions; ``ratio`` = pipeline / imufusion (≥ 1 means the whole
pipeline keeps up with the AHRS loop alone).
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Run as a script, this file's folder comes first on sys.path, where this very file would shadow
# the ``estimator`` package: take it off before importing anything of the project's.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import imufusion  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from bench import _report  # noqa: E402
from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator.types import STANDARD_GRAVITY_MPS2, Samples  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS, recordings_dir  # noqa: E402


@dataclass(frozen=True)
class Log:
    """One recording, in the pipeline's units and in imufusion's."""

    name: str
    samples: Samples
    gyro_dps: NDArray[np.float64]
    accel_g: NDArray[np.float64]
    dt_s: NDArray[np.float64]
    period_s: float


def load_logs() -> list[Log]:
    logs = []
    for r in FOOT_IMU_RECORDINGS:
        if not r.available():
            print(f"SKIPPED {r.name}: not found at {r.path()} ({r.repository})", file=sys.stderr)
            continue
        s = r.load().samples
        dt = np.diff(s.t_s, prepend=s.t_s[0])
        dt[0] = float(np.median(dt[1:]))
        logs.append(
            Log(
                r.name,
                s,
                np.ascontiguousarray(np.rad2deg(s.gyro_radps)),
                np.ascontiguousarray(s.accel_mps2 / STANDARD_GRAVITY_MPS2),
                np.ascontiguousarray(dt),
                float(np.median(dt[1:])),
            )
        )
    return logs


def _ahrs(period_s: float) -> Any:
    """Fusion's AHRS with the settings of x-io's Gait-Tracking example (gain 0.5, 2000 °/s,
    acceleration rejection 10°), started without the start-up ramp."""
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(
            sample_rate=1.0 / period_s,
            convention=imufusion.CONVENTION_NWU,
            gain=0.5,
            gyroscope_range=2000.0,
            acceleration_rejection=10.0,
        )
    )
    return ahrs


def run_pipeline(logs: list[Log]) -> float:
    """Seconds to run the whole pipeline over every log."""
    t0 = time.perf_counter()
    for log in logs:
        Estimator(EstimatorSettings()).run(log.samples)
    return time.perf_counter() - t0


def run_imufusion(logs: list[Log]) -> float:
    """Seconds for imufusion's per-sample update loop over every log (fixed period)."""
    t0 = time.perf_counter()
    for log in logs:
        ahrs = _ahrs(log.period_s)
        update = ahrs.update_no_magnetometer
        for g, a in zip(log.gyro_dps, log.accel_g, strict=True):
            update(g, a)
    return time.perf_counter() - t0


def run_imufusion_dt(logs: list[Log]) -> float:
    """The same loop with the sample period set before every update (variable Δt)."""
    t0 = time.perf_counter()
    for log in logs:
        ahrs = _ahrs(log.period_s)
        update = ahrs.update_no_magnetometer
        set_period = ahrs.set_sample_period
        for g, a, dt in zip(log.gyro_dps, log.accel_g, log.dt_s.tolist(), strict=True):
            set_period(dt)
            update(g, a)
    return time.perf_counter() - t0


def measure(logs: list[Log], repeats: int) -> dict[str, Any]:
    n = sum(len(log.samples) for log in logs)
    # Warm-up: numba compiles (or loads its cache) on first call; imufusion is warmed alike.
    run_pipeline(logs)
    run_imufusion(logs)
    contenders: dict[str, Callable[[list[Log]], float]] = {
        "pipeline": run_pipeline,
        "imufusion": run_imufusion,
        "imufusion_dt": run_imufusion_dt,
    }
    times: dict[str, list[float]] = {k: [] for k in contenders}
    order = list(contenders)
    for rep in range(repeats):
        for name in order if rep % 2 == 0 else order[::-1]:
            times[name].append(contenders[name](logs))
    rate = {k: n / statistics.median(v) for k, v in times.items()}
    per_rep_ratio = [b / a for a, b in zip(times["pipeline"], times["imufusion"], strict=True)]
    return {
        "pipeline_samples_per_s": round(rate["pipeline"], 1),
        "imufusion_samples_per_s": round(rate["imufusion"], 1),
        "ratio": round(rate["pipeline"] / rate["imufusion"], 3),
        "samples": n,
        "repeats": repeats,
        "imufusion_dt_samples_per_s": round(rate["imufusion_dt"], 1),
        "ratio_min_over_repeats": round(min(per_rep_ratio), 3),
        "ratio_max_over_repeats": round(max(per_rep_ratio), 3),
        "seconds": {k: [round(x, 4) for x in v] for k, v in times.items()},
        "recordings": {log.name: len(log.samples) for log in logs},
        "machine": _report.machine("numpy", "numba", "imufusion"),
    }


def format_text(r: dict[str, Any]) -> str:
    lines = [
        f"{r['samples']} samples from {len(r['recordings'])} shared foot-IMU logs, median of "
        f"{r['repeats']} interleaved repetitions;",
        "numba compilation excluded (one warm-up pass over every log before timing).",
        "",
        f"{'':44s} {'samples/s':>12s}",
        f"{'whole IMU pipeline (Estimator.run)':44s} {r['pipeline_samples_per_s']:12,.0f}",
        f"{'imufusion AHRS loop, per sample from Python':44s} "
        f"{r['imufusion_samples_per_s']:12,.0f}",
        f"{'  (same, set_sample_period(dt) per sample)':44s} "
        f"{r['imufusion_dt_samples_per_s']:12,.0f}",
        "",
        f"ratio pipeline / imufusion: {r['ratio']:.2f} "
        f"(per repetition {r['ratio_min_over_repeats']:.2f}–{r['ratio_max_over_repeats']:.2f})",
        f"machine: {_report.machine_text(r['machine'])}",
    ]
    return "\n".join(lines)


def write_docs(path: Path, r: dict[str, Any]) -> None:
    """Write (or replace) this benchmark's section of ``path``, leaving other sections be."""
    _report.write_bench_section(
        path,
        "bench/estimator.py",
        "## Estimator: the whole IMU pipeline against imufusion's AHRS loop",
        format_text(r),
        "The pipeline is `Estimator(EstimatorSettings()).run(samples)`: calibration, low-pass "
        "filters, attitude, stance, ZUPT (and the heading filter where the settings enable "
        "it), up to the final poses; parsing the files is not timed. The anchor is x-io's "
        "Fusion AHRS (`imufusion`, C), one `update_no_magnetometer(gyro_deg_s, accel_g)` per "
        "sample from a Python loop with its period set once (imufusion 1.3 takes no Δt per "
        "call), inputs converted to °/s and g before timing; it estimates attitude only. "
        "Both run on the same samples in the same process; each repetition times every log "
        "with each contender in turn, alternating which goes first, and the figures are "
        "medians. The machine is shared: rerun the command rather than trust one figure.",
    )


def main(argv: list[str] | None = None) -> int:
    p = _report.arguments(__doc__, 5, "interleaved repetitions (median)")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be at least 1")
    logs = load_logs()
    if not logs:
        print(f"no shared foot-IMU logs found under {recordings_dir()}", file=sys.stderr)
        return 1
    r = measure(logs, args.repeats)
    _report.report(r, args, format_text, write_docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
