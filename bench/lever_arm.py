"""The rolling foot's lever arm (``zupt.lever_arm``) on the shared foot-IMU logs, off against on.

    .venv/bin/python bench/lever_arm.py [--set stage.field=VALUE ...] [--json]

Not a speed benchmark and nothing is fitted to the footprints. For each log, with the defaults
(``lever_arm`` off) and with ``lever_arm`` on (both with the ``--set`` overrides, as in
``bench/bias_sensitivity.py``): the x-io loops' loop closure (m); the SensorConnect logs' final
error (% of distance), mean error over the footfalls (m) and path ratio (estimated path through
the footfalls over the true one; 1 = strides the right length), all after the evaluation's
alignment on the first five footfalls; and the arm the estimator fitted to the rest rows by the
end (sensor frame, m) with the rest time that went into it (s). The same arm on every log of one
sensor mounting says the fit sees the foot, not noise.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

# As in bench/bias_sensitivity.py: take this folder off sys.path (bench/estimator.py would shadow
# the ``estimator`` package), put the project's root on it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.evaluation import truth_positions  # noqa: E402
from bench.bias_sensitivity import with_overrides  # noqa: E402
from estimator import Estimator, EstimatorSettings  # noqa: E402
from estimator import kernel as K  # noqa: E402, N812
from estimator.evaluate import errors_against_footfalls, loop_closure_m  # noqa: E402
from maps.formats.datasets import FOOT_IMU_RECORDINGS  # noqa: E402
from maps.formats.recording import Recording  # noqa: E402


def measure(rec: Recording, settings: EstimatorSettings) -> dict[str, Any]:
    est = Estimator(settings)
    poses = est.run(rec.samples)
    sc = est._arrays["sc"]
    row: dict[str, Any] = {
        "arm_m": [round(float(x), 4) for x in sc[K.S_LV_R : K.S_LV_R + 3]],
        "rest_s": round(float(sc[K.S_LV_TIME]), 1),
    }
    pair = truth_positions(rec, poses)
    if rec.closed_loop or pair is None:
        row["loop_closure_m"] = loop_closure_m(poses.position_m)
        return row
    e = errors_against_footfalls(*pair)
    row["final_error_pct"] = 100.0 * e.final_error_m / e.distance_m
    row["mean_error_m"] = e.mean_error_m
    row["path_ratio"] = e.path_ratio
    return row


def _cell(r: dict[str, Any]) -> str:
    if "loop_closure_m" in r:
        fig = f"loop {r['loop_closure_m']:.3f} m"
    else:
        fig = (
            f"final {r['final_error_pct']:.2f} %, mean {r['mean_error_m']:.3f} m, "
            f"path × {r['path_ratio']:.3f}"
        )
    return f"{fig}; arm {r['arm_m']} m over {r['rest_s']} s"


def lever_arm_pair(overrides: list[str]) -> tuple[EstimatorSettings, EstimatorSettings]:
    """The defaults with ``--set`` overrides, with ``zupt.lever_arm`` off and on."""
    base = with_overrides(EstimatorSettings(), overrides)
    return (base.with_(zupt=replace(base.zupt, lever_arm=False)),
            base.with_(zupt=replace(base.zupt, lever_arm=True)))  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", action="append", default=[], metavar="stage.field=VALUE")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    off, on = lever_arm_pair(args.set)
    out: dict[str, Any] = {}
    for shared in FOOT_IMU_RECORDINGS:
        if not shared.available():
            print(f"SKIPPED {shared.name}: not found at {shared.path()}", file=sys.stderr)
            continue
        rec = shared.load()
        out[shared.name] = {"off": measure(rec, off), "on": measure(rec, on)}
        if not args.json:
            print(f"{shared.name}\n   off: {_cell(out[shared.name]['off'])}")
            print(f"   on:  {_cell(out[shared.name]['on'])}", flush=True)
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
