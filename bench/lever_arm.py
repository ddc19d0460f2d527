"""The rolling foot's lever arm (``zupt.lever_arm``) on the shared foot-IMU logs, off against on.

    .venv/bin/python bench/lever_arm.py [--legs] [--set stage.field=VALUE ...] [--json]

Not a speed benchmark and nothing is fitted to the footprints. For each log, with the defaults
(``lever_arm`` off) and with ``lever_arm`` on (both with the ``--set`` overrides, as in
``bench/bias_sensitivity.py``): the x-io loops' loop closure (m); the SensorConnect logs' final
error (% of distance), mean error over the footfalls (m) and path ratio (estimated path through
the footfalls over the true one; 1 = strides the right length), all after the evaluation's
alignment on the first five footfalls; and the arm the estimator fitted to the rest rows by the
end (sensor frame, m) with the rest time that went into it (s). The same arm on every log of one
sensor mounting says the fit sees the foot, not noise.

``--legs`` (SensorConnect logs only) splits each log's final error into where it was made: a
log's strides (footfall to footfall) are cut into straight legs and turns (runs of strides
whose true direction changes by more than ``TURNING_DEG`` a stride and ``TURN_MIN_DEG`` in
all, as in ``bench/heading_turns.py``), and for each piece the sum of its strides' errors
(estimated less true displacement, aligned as above; m, x y) off and on. The pieces and the
first footfall's offset add up to the final error, so a small final error made of large pieces
that cancel shows as such.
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

# As in bench/bias_sensitivity.py: take this folder off sys.path (bench/estimator.py would shadow
# the ``estimator`` package), put the project's root on it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.evaluation import truth_positions  # noqa: E402
from bench.bias_sensitivity import with_overrides  # noqa: E402
from bench.heading_turns import TURN_MIN_DEG, TURNING_DEG  # noqa: E402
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


def pieces(ref_xy: np.ndarray) -> list[tuple[str, int, int, float]]:
    """(kind, first stride, last stride, turned deg) of the straight legs and the turns of a
    walk through the footfalls ``ref_xy`` (stride k goes from footfall k to k + 1)."""
    d = np.diff(ref_xy, axis=0)
    hdg = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    turn = np.r_[0.0, (np.diff(hdg) + 180.0) % 360.0 - 180.0]
    turning = np.abs(turn) > TURNING_DEG
    out: list[tuple[str, int, int, float]] = []
    leg_start = 0
    k = 1
    while k < len(hdg):
        j = k
        while j < len(hdg) and turning[j]:
            j += 1
        if j > k and abs(float(turn[k:j].sum())) > TURN_MIN_DEG:
            if k > leg_start:
                out.append(("leg", leg_start, k - 1, float(turn[leg_start + 1 : k].sum())))
            out.append(("turn", k, j - 1, float(turn[k:j].sum())))
            leg_start = j
        k = j + 1 if j == k else j
    if leg_start < len(hdg):
        out.append(("leg", leg_start, len(hdg) - 1, float(turn[leg_start + 1 :].sum())))
    return out


def leg_errors(rec: Recording, settings: EstimatorSettings) -> dict[str, Any]:
    """The final error of a log with footfalls split by :func:`pieces`: the first footfall's
    offset and each piece's summed stride error (m, x y, after the evaluation's alignment)."""
    assert rec.truth is not None
    pair = truth_positions(rec, Estimator(settings).run(rec.samples))
    assert pair is not None
    ref = pair[1]
    e = errors_against_footfalls(*pair)
    err = np.diff(e.aligned_xy, axis=0) - np.diff(ref, axis=0)
    return {
        "start_m": [round(float(x), 3) for x in e.aligned_xy[0] - ref[0]],
        "pieces": [
            {
                "kind": kind,
                "strides": f"{a}-{b}",
                "turn_deg": round(t, 1),
                "error_m": [round(float(x), 3) for x in err[a : b + 1].sum(axis=0)],
            }
            for kind, a, b, t in pieces(ref)
        ],  # fmt: skip
        "final_m": [round(float(x), 3) for x in e.aligned_xy[-1] - ref[-1]],
        "final_error_pct": round(100.0 * e.final_error_m / e.distance_m, 2),
    }


def _legs_table(name: str, off: dict[str, Any], on: dict[str, Any]) -> str:
    def norm(v: list[float]) -> float:
        return math.hypot(*v)

    lines = [f"{name}: final {off['final_error_pct']:.2f} % off, {on['final_error_pct']:.2f} % on"]
    lines.append(f"   {'first footfall':<22} off {off['start_m']} on {on['start_m']}")
    for a, b in zip(off["pieces"], on["pieces"], strict=True):
        label = f"{a['kind']} {a['strides']} ({a['turn_deg']:+.0f}°)"
        lines.append(
            f"   {label:<22} off {a['error_m']} ({norm(a['error_m']):.3f} m) "
            f"on {b['error_m']} ({norm(b['error_m']):.3f} m)"
        )
    lines.append(f"   {'final':<22} off {off['final_m']} on {on['final_m']}")
    return "\n".join(lines)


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
    p.add_argument("--legs", action="store_true", help="the final error split into legs and turns")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    off, on = lever_arm_pair(args.set)
    out: dict[str, Any] = {}
    for shared in FOOT_IMU_RECORDINGS:
        if not shared.available():
            print(f"SKIPPED {shared.name}: not found at {shared.path()}", file=sys.stderr)
            continue
        rec = shared.load()
        if args.legs:
            if rec.closed_loop or rec.truth is None or len(rec.truth.t_s) < 2:
                continue
            out[shared.name] = {"off": leg_errors(rec, off), "on": leg_errors(rec, on)}
            if not args.json:
                print(_legs_table(shared.name, out[shared.name]["off"], out[shared.name]["on"]))
                sys.stdout.flush()
            continue
        out[shared.name] = {"off": measure(rec, off), "on": measure(rec, on)}
        if not args.json:
            print(f"{shared.name}\n   off: {_cell(out[shared.name]['off'])}")
            print(f"   on:  {_cell(out[shared.name]['on'])}", flush=True)
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
