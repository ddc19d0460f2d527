"""How much of each shared foot-IMU log's figure is its gyro bias's luck, and is a change better
whatever the bias.

    .venv/bin/python bench/bias_sensitivity.py [--sigma-mradps 1,2] [--draws 20] [--seed 0]
        [--set stage.field=VALUE ...] [--names a,b] [--json]

Not a speed benchmark and nothing is fitted. The default estimator runs each log (the x-io
loops' loop closure in m, the SensorConnect logs' final error in % of distance) with its gyro
less a random constant offset, N(0, σ) on each sensor axis, on the rows after the warm-up (so
the calibration still sees the raw warm-up: the offset is an error of the bias it takes). A
1.5 s warm-up of a fidgeting foot cannot take the bias to better than a few mrad/s: the x-io
logs' warm-up biases are 5.2 and 14.1 mrad/s off the standing foot's (``bench/loop_breakdown.py``,
where gravity's direction says which is right), and 1 mrad/s about the vertical is 2.3° of
heading over 40 s. The spread of a log's figure over the draws says how far a change of its figure
can be luck.

With ``--set`` (a field of ``EstimatorSettings``' stages, JSON value; repeatable) the variant
runs on the same draws beside the defaults, paired: per log the variant's median and the share
of draws it improves, so a change is judged over the bias's plausible errors rather than at one
point of it (docs/estimator.md, known shortfalls).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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

from app.evaluation import evaluate_recording  # noqa: E402
from estimator import EstimatorSettings  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402
from maps.formats.recording import Recording  # noqa: E402


def with_overrides(base: EstimatorSettings, sets: list[str]) -> EstimatorSettings:
    """``stage.field=VALUE`` (VALUE as JSON; a bare word for a string field) applied to base."""
    s = base
    for item in sets:
        key, _, raw = item.partition("=")
        stage_name, _, field_name = key.partition(".")
        stage = getattr(s, stage_name)
        current = getattr(stage, field_name)
        value: Any = raw if isinstance(current, str) else json.loads(raw)
        if isinstance(current, float):
            value = float(value)
        s = dataclasses.replace(
            s, **{stage_name: dataclasses.replace(stage, **{field_name: value})}
        )
    return s


def figure(rec: Recording, settings: EstimatorSettings) -> float:
    """Loop closure (m) of a closed walk, else the final error in % of distance."""
    r = evaluate_recording(rec, settings)
    if r.loop_closure_m is not None:
        return float(r.loop_closure_m)
    pct = r.final_error_percent
    return float("nan") if pct is None else float(pct)


def perturbed(rec: Recording, offset_radps: np.ndarray, warmup_s: float) -> Recording:
    s = rec.samples
    gyro = s.gyro_radps.copy()
    gyro[s.t_s - s.t_s[0] > warmup_s] -= offset_radps
    return replace(rec, samples=replace(s, gyro_radps=gyro))


def _stats(x: np.ndarray) -> dict[str, float]:
    q10, q50, q90 = (float(v) for v in np.percentile(x, [10, 50, 90]))
    return {"median": q50, "p10": q10, "p90": q90, "min": float(x.min()), "max": float(x.max())}


def sensitivity(
    sigmas_radps: list[float], draws: int, seed: int, variant: EstimatorSettings | None,
    names: list[str] | None,
) -> dict[str, Any]:  # fmt: skip
    base = EstimatorSettings()
    warm = base.calibration.warmup_s
    rng = np.random.default_rng(seed)
    # One set of draws per σ, the same for every log and for the defaults and the variant.
    offsets = {sg: rng.normal(0.0, sg, size=(draws, 3)) for sg in sigmas_radps}
    out: dict[str, Any] = {}
    for shared in FOOT_IMU_RECORDINGS:
        if names and shared.name not in names:
            continue
        if not shared.available():
            print(f"SKIPPED {shared.name}: not found at {shared.path()}", file=sys.stderr)
            continue
        rec = shared.load()
        row: dict[str, Any] = {"unit": "m" if rec.closed_loop else "%",
                               "default": figure(rec, base)}  # fmt: skip
        if variant is not None:
            row["variant"] = figure(rec, variant)
        for sg, offs in offsets.items():
            d = np.array([figure(perturbed(rec, o, warm), base) for o in offs])
            cell: dict[str, Any] = {"default": _stats(d)}
            if variant is not None:
                v = np.array([figure(perturbed(rec, o, warm), variant) for o in offs])
                cell["variant"] = _stats(v)
                cell["variant_better_share"] = float(np.mean(v < d))
                cell["median_change"] = float(np.median(v - d))
            row[f"sigma_{1e3 * sg:g}_mradps"] = cell
        out[shared.name] = row
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sigma-mradps", default="1,2", help="comma-separated σ of the offsets")
    p.add_argument("--draws", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="stage.field=VALUE")
    p.add_argument("--names", default="", help="comma-separated log names (default: all)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    sigmas = [1e-3 * float(x) for x in args.sigma_mradps.split(",") if x]
    variant = with_overrides(EstimatorSettings(), args.set) if args.set else None
    names = [n for n in args.names.split(",") if n] or None
    report = sensitivity(sigmas, args.draws, args.seed, variant, names)
    if args.json:
        meta = {"sigmas_mradps": [1e3 * s for s in sigmas], "draws": args.draws,
                "seed": args.seed, "set": args.set}  # fmt: skip
        print(json.dumps({**meta, "logs": report}, indent=2))
        return 0
    print(f"gyro offset N(0, σ) an axis after the warm-up, {args.draws} draws (seed {args.seed})"
          + (f"; variant {' '.join(args.set)}" if args.set else ""))  # fmt: skip
    for name, row in report.items():
        u = row["unit"]
        head = f"{name:22s} default {row['default']:.3f} {u}"
        if "variant" in row:
            head += f", variant {row['variant']:.3f} {u}"
        print(head)
        for key, cell in row.items():
            if not key.startswith("sigma_"):
                continue
            d = cell["default"]
            line = (f"   σ {key[6:-7]} mrad/s: default median {d['median']:.3f} p10 {d['p10']:.3f}"
                    f" p90 {d['p90']:.3f}")  # fmt: skip
            if "variant" in cell:
                v = cell["variant"]
                line += (f" | variant median {v['median']:.3f} p10 {v['p10']:.3f} p90"
                         f" {v['p90']:.3f}, better on {100 * cell['variant_better_share']:.0f} %"
                         f" of draws, median change {cell['median_change']:+.3f}")  # fmt: skip
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
