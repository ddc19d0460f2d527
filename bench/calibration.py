"""Is the fused ``position_std_m`` honest? Per walk of the guidance suite's walks (R1–R3 × four
trials, the wrong-turn and turn-back scenarios), at every footfall: the fused error against the
truth over the filter's 1-sigma, and guidance measured on the same fused poses.

    .venv/bin/python bench/calibration.py [--seeds tuning|suite] [--routes R1,R2,R3]
        [--trials 4] [--scenarios wrong_turn,turn_back] [--set position.scale_error_std=0.03]
        [--anchor PATH] [--jobs 2] [--json]

Printed per route (and for all walks): RMS(error/std) (1: honest; above: overconfident), the
share of footfalls with error > 2·std (≈ 4.6 % for a Gaussian 2-D error over its √(σx²+σy²)
... see below), the share flagged uncertain, the share over 0.5 m off *and not flagged* (the
dangerous kind), the worst unflagged error, the mean error, and guidance's turns guided and
walks meeting every bar. ``--anchor PATH`` runs the same walks with the code of another
worktree (its own ``PYTHONPATH``) in the same run, side by side.

Tune on ``--seeds tuning`` (7000+), never on the suite's seeds. For a circular 2-D Gaussian error
with std = √(σx² + σy²) (``position_std_m``), |e|/std has RMS 1 and P(|e| > 2 std) =
exp(−4) ≈ 1.8 %; for an error all along one axis it is 4.6 %.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = Path(os.environ.get("CALIB_ROOT", _HERE.parent))  # --anchor: the anchor's code
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402


def _settings(sets: list[str]) -> Any:
    """FusionSettings with ``a.b=value`` overrides (value parsed as JSON)."""
    from estimator.fusion import FusionSettings

    st = FusionSettings()
    for s in sets:
        key, val = s.split("=", 1)
        v = json.loads(val)
        parts = key.split(".")
        if len(parts) == 1:
            st = replace(st, **{parts[0]: v})
        else:
            inner = getattr(st, parts[0])
            st = replace(st, **{parts[0]: replace(inner, **{parts[1]: v})})
    return st


def _one(args: tuple[str, str, int, str, list[str]]) -> dict[str, Any]:
    """One walk: fused once, measured at its footfalls and by guidance."""
    kind, name, trial, seeds, sets = args
    from app.guidance.heading import travel_headings
    from app.guidance_suite import GuidedPoses, _rows, measure_walk, suite_walks
    from app.sim_suite import device_calibration, initial_pose
    from estimator.fusion import FusedEstimator

    st = _settings(sets)
    if kind == "route":
        sel = suite_walks(st, routes=(name,), trials=trial + 1, scenarios=(), seeds=seeds)
    else:
        sel = suite_walks(st, routes=(), scenarios=(name,), scenario_trials=trial + 1,
                          seeds=seeds)  # fmt: skip
    sw = list(sel)[trial]
    w = sw.walk
    fe = FusedEstimator(st, sw.map, device_calibration(w), initial_pose(w))
    fused: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, z, R) of every fused match
    if fe.filter is not None:
        upd = fe.filter.update_general

        def record(z: np.ndarray, R: np.ndarray) -> np.ndarray:
            fused.append((fe._f_t, np.array(z, dtype=float), np.array(R, dtype=float)))
            return upd(z, R)

        fe.filter.update_general = record  # type: ignore[method-assign, assignment]
    out = fe.run(w.samples)
    along, cross = _match_errors(w, fused)
    idx = np.clip(w.truth.footfall_index.astype(np.int64), 0, len(out) - 1)
    e = np.linalg.norm(out.position_m[idx, :2] - w.truth.footfall_xyz_m[:, :2], axis=1)
    std = out.position_std_m[idx]
    unc = out.uncertain[idx]
    k = _rows(w)
    poses = GuidedPoses(out.t_s[k], out.position_m[k, :2], out.position_std_m[k],
                        out.uncertain[k].copy(), w.truth.position_m[k, :2],
                        travel_headings(out.t_s[k], out.imu_position_m[k, :2]))  # fmt: skip
    g = measure_walk(sw, poses, "fused")
    return {"name": sw.name, "route": sw.route, "scenario": sw.scenario, "e": e.tolist(),
            "std": std.tolist(), "unc": unc.tolist(),
            "turns": len(g.turns), "guided": sum(t.guided for t in g.turns),
            "bars_met": g.bars_met, "passed": g.passed, "wrong": len(g.wrong),
            "along": along, "cross": cross,
            "bias_max_mps": float(np.max(np.abs(fe.filter.velocity_bias_mps)))
            if fe.filter is not None else float("nan")}  # fmt: skip


def _match_errors(w: Any, fused: list[tuple[float, np.ndarray, np.ndarray]]
                  ) -> tuple[list[list[float]], list[list[float]]]:  # fmt: skip
    """Each fused match's error against the true foot at its time, along and across its R's
    axes (R's smaller and larger eigenvectors), with R's 1-sigma on each: [error, sigma]."""
    t = w.samples.t_s
    along, cross = [], []
    for tm, z, R in fused:
        i = min(int(np.searchsorted(t, tm)), len(t) - 1)
        e = z - w.truth.position_m[i, :2]
        ev, V = np.linalg.eigh(R)
        along.append([float(V[:, 0] @ e), float(np.sqrt(ev[0]))])
        cross.append([float(V[:, 1] @ e), float(np.sqrt(ev[1]))])
    return along, cross


def _autocorrelation(rows: list[dict[str, Any]], key: str, lag: int) -> float:
    """Correlation of fused matches' errors ``lag`` matches apart, pooled over walks."""
    a, b = [], []
    for r in rows:
        x = np.array([e for e, _ in r[key]])
        if len(x) > lag:
            a.append(x[:-lag])
            b.append(x[lag:])
    if not a:
        return float("nan")
    return float(np.corrcoef(np.concatenate(a), np.concatenate(b))[0, 1])


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    e = np.concatenate([r["e"] for r in rows])
    s = np.concatenate([r["std"] for r in rows])
    u = np.concatenate([r["unc"] for r in rows]).astype(bool)
    z = e / s
    ok = np.isfinite(z)
    unflag = ~u & np.isfinite(e)
    return {
        "walks": len(rows),
        "footfalls": int(e.size),
        "rms_z": float(np.sqrt(np.mean(z[ok] ** 2))) if ok.any() else float("nan"),
        "over_2std": float(np.mean(z[ok] > 2.0)) if ok.any() else float("nan"),
        "flagged": float(np.mean(u)),
        "bad_unflagged": float(np.mean((e > 0.5) & unflag)),
        "false_alarm": float(np.mean(u[e <= 0.5])) if (e <= 0.5).any() else float("nan"),
        "missed_bad": float(np.mean(~u[e > 0.5])) if (e > 0.5).any() else float("nan"),
        "worst_unflagged_m": float(np.max(e[unflag])) if unflag.any() else 0.0,
        "mean_error_m": float(np.mean(e[np.isfinite(e)])),
        "turns_guided": f"{sum(r['guided'] for r in rows)}/{sum(r['turns'] for r in rows)}",
        "bars_met": f"{sum(r['bars_met'] for r in rows)}/{len(rows)}",
        "passed": f"{sum(r['passed'] for r in rows)}/{len(rows)}",
        "wrong": sum(r["wrong"] for r in rows),
        **_match_summary(rows),
    }


def _match_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The fused matches' errors: RMS along and across the route and over R's 1-sigma, and
    their correlation 1, 2, 4, 8 and 16 matches apart (along)."""
    out: dict[str, Any] = {}
    for key in ("along", "cross"):
        m = np.array([x for r in rows for x in r[key]]).reshape(-1, 2)
        out[f"match_{key}_rms_m"] = float(np.sqrt(np.mean(m[:, 0] ** 2))) if len(m) else 0.0
        out[f"match_{key}_rms_z"] = (float(np.sqrt(np.mean((m[:, 0] / m[:, 1]) ** 2)))
                                     if len(m) else 0.0)  # fmt: skip
    out["match_along_corr"] = [round(_autocorrelation(rows, "along", k), 3)
                               for k in (1, 2, 4, 8, 16)]  # fmt: skip
    return out


def run(a: argparse.Namespace) -> dict[str, Any]:
    jobs = [("route", r, k, a.seeds, a.set) for r in a.routes.split(",") if r
            for k in range(a.trials)]  # fmt: skip
    jobs += [("scenario", s, k, a.seeds, a.set) for s in a.scenarios.split(",") if s
             for k in range(a.scenario_trials)]  # fmt: skip
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(_one, jobs))
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["route"] if r["scenario"] == "route" else r["scenario"], []).append(r)
    out = {g: _summary(v) for g, v in groups.items()}
    routes = [r for r in rows if r["scenario"] == "route"]
    if routes:
        out["routes"] = _summary(routes)
    out["all"] = _summary(rows)
    out["per_walk"] = {r["name"]: {**_summary([r]), "bias_max_mps": r["bias_max_mps"]}
                       for r in rows}  # fmt: skip
    return out


def _print(label: str, res: dict[str, Any]) -> None:
    cols = ("rms_z", "over_2std", "flagged", "false_alarm", "missed_bad", "bad_unflagged",
            "worst_unflagged_m", "match_along_rms_z", "match_cross_rms_z",
            "mean_error_m", "turns_guided", "bars_met", "passed", "wrong")  # fmt: skip
    print(f"== {label}")
    print(f"{'':24s}" + " ".join(f"{c[:12]:>12s}" for c in cols))
    keys = [k for k in res if k != "per_walk"] + list(res["per_walk"])
    for k in keys:
        r = res[k] if k in res else res["per_walk"][k]
        cells = [f"{r[c]:12.3f}" if isinstance(r[c], float) else f"{r[c]!s:>12s}" for c in cols]
        print(f"{k:24s}" + " ".join(cells))
    for k in ("routes", "all"):
        if k in res:
            print(
                f"{k}: fused matches' along-route error correlation 1, 2, 4, 8, 16 matches "
                f"apart: {res[k]['match_along_corr']}"
            )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="tuning")
    ap.add_argument("--routes", default="R1,R2,R3")
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--scenarios", default="wrong_turn,turn_back")
    ap.add_argument("--scenario-trials", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], help="FusionSettings override a.b=json")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--anchor", default="", help="another worktree, run alongside")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    proc = None
    if a.anchor:
        rest = list(argv if argv is not None else sys.argv[1:])
        if "--anchor" in rest:  # the anchor runs the same walks without an anchor of its own
            k = rest.index("--anchor")
            del rest[k : k + 2]
        rest = [x for x in rest if not x.startswith("--anchor=")]
        child = [
            sys.executable,
            str(Path(a.anchor) / "bench" / "calibration.py"),
            "--_child",
            *rest,
        ]
        if not (Path(a.anchor) / "bench" / "calibration.py").exists():
            child[1] = str(Path(__file__).resolve())
        env = {**os.environ, "PYTHONPATH": a.anchor, "CALIB_ROOT": a.anchor}
        proc = subprocess.Popen(child + ["--json"], stdout=subprocess.PIPE, env=env)
    res = run(a)
    if a._child or a.json and proc is None:
        print(json.dumps(res))
        return 0
    anchor = json.loads(proc.communicate()[0]) if proc is not None else None
    if a.json:
        print(json.dumps({"new": res, "anchor": anchor}))
        return 0
    if anchor is not None:
        _print(f"anchor {a.anchor}", anchor)
    _print("this tree" + (f" {a.set}" if a.set else ""), res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
