"""``lodestone evaluate --suite sim``: full fusion on the simulator's demo building (thesis 4.2).

For each of the three routes (R1–R3, after the thesis's 119, 98 and 105 m routes):

* the **map** is built from a simulated *survey* walk (:func:`estimator.sim.walk.simulate_survey`,
  its own seed): the surveyor's yaw-corrected IMU track placed on the route polyline by the
  checkpoint marks and the route's straight lines, the MTS projected onto it
  (:func:`estimator.survey.survey_map`, ``placement="track"``; an ablation row keeps the
  distance stretched between marks, as before). The map is *not* the simulator's truth field;
* **four trials** are walked with other seeds and walker profiles (typical, cane, brisk,
  typical), the thesis prototype's sensors (GY-85 foot IMU, BMC050-class MTS); every device's
  MTS is calibrated first from its own simulated calibration recordings (thesis 3.2, Eq. 31–35);
* the suite knows where each walk starts (the simulator's start position and the estimator
  frame's heading) and gives it to :class:`estimator.fusion.FusedEstimator` as ``initial_pose``.

The error is the horizontal distance between the estimated and the true foot position at every
footfall (mid-stance), in the floor frame, with no alignment: IMU-only is the same run's inner
estimator track placed by the same initial pose. Beside it, ``route_error_m``: the distance of
the fused position from the route's line at the same footfalls, which is what the thesis could
measure ("the error ... with reference to [the] reference route", 4.2; it had no ground truth
along the route), shown for comparison with its figures, not as the issue's bar. The ablation
repeats all walks with the variants of :func:`ablation_variants` (Table 5's two rows, then each
improvement).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.docs_sections import write_section
from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from estimator.mts_calibration import MtsCalibration, calibrate_mts
from estimator.sim.building import Building, demo_building, route_path
from estimator.sim.gait import PROFILES, WalkerProfile
from estimator.sim.sensors import SUITES
from estimator.sim.walk import (
    SimulatedWalk,
    mts_calibration_recordings,
    simulate_survey,
    simulate_walk,
)
from estimator.survey import Placement, survey_map

ROUTES = ("R1", "R2", "R3")
TRIAL_PROFILES = ("typical", "cane", "brisk", "typical")
THESIS_MEAN_ERROR_M = {"R1": 0.092, "R2": 0.186, "R3": 0.058}
SCALES = (0.88, 0.91, 0.94, 0.97, 1.0, 1.03, 1.06, 1.09, 1.12)
"""Distance scales of the ablation's scale-search rows (``MatcherSettings.scales``): the foot
IMU's distance is 0.98-1.12 of the true one on the suite's walks."""
STRETCH_ROW = "defaults, survey stretched (before)"
HONEST_MAP_STD_M, HONEST_COST_STD_M = 0.18, 2.0
"""``FusionSettings.map_std_m`` and ``cost_std_m`` of the ablation's honest-sigma rows: measured
on the tuning seeds 7000+ (see ``FusionSettings.map_std_m``), not on the suite's trials."""
SENSORS = "prototype"


@dataclass(frozen=True)
class SimRun:
    route: str
    trial: int
    profile: str
    seed: int
    distance_m: float
    mean_error_m: float
    imu_only_mean_error_m: float
    final_error_m: float
    uncertain_share: float
    accepted: int
    fused: int
    seconds: float
    route_error_m: float = math.nan

    def as_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else round(float(v), 4)

        return {"name": f"{self.route}-t{self.trial}-{self.profile}", "route": self.route,
                "trial": self.trial, "profile": self.profile, "seed": self.seed,
                "distance_m": num(self.distance_m), "mean_error_m": num(self.mean_error_m),
                "imu_only_mean_error_m": num(self.imu_only_mean_error_m),
                "final_error_m": num(self.final_error_m),
                "uncertain_share": round(self.uncertain_share, 4),
                "route_error_m": num(self.route_error_m),
                "accepted_matches": self.accepted, "fused_matches": self.fused,
                "seconds": round(self.seconds, 3)}  # fmt: skip


def device_calibration(walk: SimulatedWalk, seed: int = 7) -> MtsCalibration | None:
    """The walk's MTS calibrated from its own simulated calibration recordings (Eq. 31–35)."""
    mts = SUITES[SENSORS].mts
    if walk.mts_errors is None or mts is None:
        return None
    return calibrate_mts(*mts_calibration_recordings(mts, walk.mts_errors, seed))


def route_map(
    building: Building,
    route: str,
    seed: int,
    settings: FusionSettings | None = None,
    placement: Placement = "track",
) -> MagneticMap:
    """The route's reference map from a simulated survey walk (see the module docstring);
    ``placement`` as :attr:`estimator.survey.SurveySettings.placement`."""
    rp = route_path(building, route)
    sv = simulate_survey(building, route, seed, SENSORS)
    return survey_map(sv.samples, [t for _, t in sv.marks], rp.xy_m, rp.node_arc_m, settings,
                      device_calibration(sv), with_tensor=False,
                      placement=placement)  # fmt: skip


def distance_to_polyline(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Horizontal distance (N,) of points (N, 2) from a polyline (K, 2), m (NaN stays NaN)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    f = np.clip(np.einsum("nkj,kj->nk", xy[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    near = a[None] + f[..., None] * ab[None]
    out: np.ndarray = np.min(np.linalg.norm(xy[:, None, :] - near, axis=2), axis=1)
    return out


def initial_pose(walk: SimulatedWalk) -> tuple[float, float, float]:
    """Where the walk starts (floor x, y) and the floor yaw of the estimator frame's x axis."""
    o = walk.truth.estimator_origin_m
    return float(o[0]), float(o[1]), float(walk.truth.estimator_yaw_rad)


def evaluate_walk(
    walk: SimulatedWalk, mmap: MagneticMap, settings: FusionSettings, trial: int = 0
) -> SimRun:
    t0 = time.perf_counter()
    fe = FusedEstimator(settings, mmap, device_calibration(walk), initial_pose(walk))
    out = fe.run(walk.samples)
    seconds = time.perf_counter() - t0
    tr = walk.truth
    idx = np.clip(tr.footfall_index.astype(np.int64), 0, len(out) - 1)
    truth = tr.footfall_xyz_m[:, :2]
    e = np.linalg.norm(out.position_m[idx, :2] - truth, axis=1)
    e = np.where(np.isfinite(e), e, np.inf)
    ei = np.linalg.norm(out.imu_position_m[idx, :2] - truth, axis=1)
    sim = walk.meta["simulator"]
    d = fe.diagnostics()
    line = route_path(demo_building(), sim["route"]).xy_m[:, :2]
    er = distance_to_polyline(out.position_m[idx, :2], line)
    er = np.where(np.isfinite(er), er, np.inf)
    return SimRun(sim["route"], trial, sim["profile"], int(sim["seed"]), tr.distance_m,
                  float(np.mean(e)), float(np.mean(ei)), float(e[-1]),
                  float(np.mean(out.uncertain[idx])), int(d["accepted"]), int(d["fused"]),
                  seconds, float(np.mean(er)))  # fmt: skip


def ablation_variants(base: FusionSettings) -> list[tuple[str, FusionSettings | None]]:
    """Table 5's rows (IMU only; IMU + MTS Kalman as the thesis), then one improvement each."""
    # The thesis's row and the improvements before the rotation-free features: heading-free
    # features, one distance scale, the matcher's own sigma, every match fused at once.
    before = replace(base, map_std_m=0.0, cost_std_m=0.0, relock_matches=1,
                     relock_confirm_m=0.0, turn_velocity_bias=False, track_yaw_rate_m=0.0,
                     matcher=replace(base.matcher, features="heading_free",
                                     scales=(1.0,), offset_free_matches=0))  # fmt: skip
    thesis = replace(before, mts_attitude="foot", map_heading=False, confidence_std=False,
                     innovation_gate_sigma=math.inf, prior_match=False, track_scale=False,
                     foot_lateral_m=0.0)  # fmt: skip
    walking = replace(thesis, mts_attitude="walking")
    conf = replace(walking, confidence_std=True)
    gate = replace(conf, innovation_gate_sigma=base.innovation_gate_sigma)
    heading = replace(gate, map_heading=base.map_heading)
    prior = replace(heading, prior_match=base.prior_match)
    scale = replace(prior, track_scale=base.track_scale)
    lateral = replace(scale, foot_lateral_m=base.foot_lateral_m)
    rotation = replace(lateral, matcher=replace(lateral.matcher, features="rotation_free"))
    rot_scales = replace(rotation, matcher=replace(rotation.matcher, scales=SCALES))
    honest = replace(rot_scales, map_std_m=HONEST_MAP_STD_M, cost_std_m=HONEST_COST_STD_M)
    relock = replace(honest, relock_matches=2)
    confirm = replace(relock, relock_confirm_m=base.relock_confirm_m)
    turned = replace(confirm, turn_velocity_bias=base.turn_velocity_bias)
    rate = replace(turned, track_yaw_rate_m=base.track_yaw_rate_m)
    shape = replace(rate, matcher=replace(
        rate.matcher, offset_free_matches=base.matcher.offset_free_matches))
    return [
        ("IMU only", None),
        ("IMU + MTS Kalman (thesis: foot attitude)", thesis),
        ("+ level MTS, walking-direction yaw", walking),
        ("+ match std from confidence", conf),
        ("+ innovation gate", gate),
        ("+ likelihood within the filter's prior", prior),
        ("+ IMU distance scale from the matches", scale),
        (f"+ foot {base.foot_lateral_m:.2f} m right of body (old defaults)", lateral),
        ("+ rotation-free features (|B|)", rotation),
        ("+ distance scales 0.88-1.12 tried", rot_scales),
        ("+ match std + map 0.18 m, 2 m/cost", honest),
        ("+ re-lock on 2 agreeing matches", relock),
        (f"+ re-lock confirmed {base.relock_confirm_m:g} m on", confirm),
        ("+ velocity bias turned with the walk", turned),
        ("+ track yaw carried on at its drift rate", rate),
        (f"+ field's shape, not level, for {base.matcher.offset_free_matches} matches (defaults)",
         shape),
        ("+ snap to the mapped route", replace(shape, snap_to_map_m=0.5)),
        ("defaults, cross-track 1-sigma 0.15 m", replace(base, cross_track_std_m=0.15)),
    ]  # fmt: skip


def trial_seed(route: str, trial: int) -> int:
    return 1000 + 100 * ROUTES.index(route) + trial


def walker_profile(name: str, overrides: dict[str, Any] | None = None) -> WalkerProfile:
    """The named walker profile with ``overrides`` (profile field → value) applied."""
    return replace(PROFILES[name], **(overrides or {}))


def parse_walker_overrides(items: list[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings (``rolling_foot=true``, ``toe_lever_m=-0.06,0,0.04``) as
    WalkerProfile overrides, each value of its field's type."""
    defaults = WalkerProfile()
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not hasattr(defaults, name) or name == "name":
            raise ValueError(f"--walker {item!r}: expected FIELD=VALUE with a WalkerProfile field")
        cur = getattr(defaults, name)
        if isinstance(cur, bool):
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"--walker {item!r}: expected true or false")
            out[name] = text.lower() in ("true", "1")
        elif isinstance(cur, tuple):
            out[name] = tuple(float(x) for x in text.split(","))
        elif isinstance(cur, (int, float)):
            out[name] = type(cur)(float(text))
        else:
            raise ValueError(f"--walker {item!r}: {name} cannot be set from the command line")
    return out


def run_suite(
    settings: FusionSettings | None = None,
    routes: tuple[str, ...] = ROUTES,
    trials: int = 4,
    ablation: bool = True,
    walker: dict[str, Any] | None = None,
) -> tuple[list[SimRun], list[tuple[str, list[float]]]]:
    """All routes × trials with the defaults; the ablation's per-route mean errors. ``walker``:
    overrides of every trial's walker profile (e.g. ``{"rolling_foot": True}``)."""
    st = settings or FusionSettings()
    b = demo_building()
    runs: list[SimRun] = []
    variants = ablation_variants(st) if ablation else []
    abl: dict[str, list[list[float]]] = {label: [] for label, _ in variants}
    if ablation:
        abl[STRETCH_ROW] = []
    for route in routes:
        ri = ROUTES.index(route)
        mmap = route_map(b, route, 100 + ri, st)
        walks = [simulate_walk(b, route,
                               walker_profile(TRIAL_PROFILES[k % len(TRIAL_PROFILES)], walker),
                               trial_seed(route, k), SENSORS) for k in range(trials)]  # fmt: skip
        route_runs = [evaluate_walk(w, mmap, st, k) for k, w in enumerate(walks)]
        runs.extend(route_runs)
        for label, v in variants:
            if v is None:
                abl[label].append([r.imu_only_mean_error_m for r in route_runs])
            elif v == st:
                abl[label].append([r.mean_error_m for r in route_runs])
            else:
                abl[label].append([evaluate_walk(w, mmap, v, k).mean_error_m
                                   for k, w in enumerate(walks)])  # fmt: skip
        if ablation:  # the map placed as before (estimator/survey.py, SurveySettings.placement)
            old = route_map(b, route, 100 + ri, st, placement="stretch")
            abl[STRETCH_ROW].append([evaluate_walk(w, old, st, k).mean_error_m
                                     for k, w in enumerate(walks)])  # fmt: skip
    table = [(label, [float(np.mean(x)) for x in per_route]) for label, per_route in abl.items()]
    return runs, table


def route_summary(runs: list[SimRun]) -> list[dict[str, Any]]:
    b = demo_building()
    out = []
    for route in dict.fromkeys(r.route for r in runs):
        rs = [r for r in runs if r.route == route]
        out.append({"route": route, "trials": len(rs),
                    "length_m": round(route_path(b, route).length_m, 3),
                    "mean_error_m": round(float(np.mean([r.mean_error_m for r in rs])), 4),
                    "imu_only_mean_error_m":
                        round(float(np.mean([r.imu_only_mean_error_m for r in rs])), 4),
                    "route_error_m": round(float(np.mean([r.route_error_m for r in rs])), 4),
                    "thesis_mean_error_m": THESIS_MEAN_ERROR_M.get(route)})  # fmt: skip
    return out


def format_sim(runs: list[SimRun], table: list[tuple[str, list[float]]]) -> str:
    lines = ["Full fusion on the demo building (prototype sensors), map from a survey walk",
             f"{'route':5s} {'trials':>6s} {'length m':>8s} {'fused m':>8s} {'IMU m':>8s} "
             f"{'ratio':>6s} {'to line m':>9s} {'thesis m':>8s}"]  # fmt: skip
    for s in route_summary(runs):
        ratio = s["imu_only_mean_error_m"] / max(s["mean_error_m"], 1e-9)
        lines.append(f"{s['route']:5s} {s['trials']:6d} {s['length_m']:8.1f} "
                     f"{s['mean_error_m']:8.3f} {s['imu_only_mean_error_m']:8.3f} {ratio:6.1f} "
                     f"{s['route_error_m']:9.3f} {s['thesis_mean_error_m']:8.3f}")  # fmt: skip
    lines += ["", f"{'run':20s} {'dist m':>7s} {'fused m':>8s} {'IMU m':>8s} {'final m':>8s} "
              f"{'uncert':>6s} {'fused#':>6s}"]  # fmt: skip
    for r in runs:
        lines.append(f"{r.route + '-t' + str(r.trial) + '-' + r.profile:20s} {r.distance_m:7.1f} "
                     f"{r.mean_error_m:8.3f} {r.imu_only_mean_error_m:8.3f} {r.final_error_m:8.3f} "
                     f"{100 * r.uncertain_share:5.0f}% {r.fused:6d}")  # fmt: skip
    if table:
        routes = list(dict.fromkeys(r.route for r in runs))
        width = max([len("variant")] + [len(label) for label, _ in table])  # keeps columns
        lines += ["", "Ablation (thesis Table 5, then each improvement): mean error per route, m",
                  f"{'variant':{width}s} " + " ".join(f"{x:>7s}" for x in routes)]  # fmt: skip
        for label, vals in table:
            lines.append(f"{label:{width}s} " + " ".join(f"{v:7.3f}" for v in vals))
    lines += [
        "",
        "Error: horizontal distance to the true foot position at every footfall, floor "
        "frame, no alignment; the start position and heading are given (initial_pose).",
        "'to line m': the fused position's distance from the route's line at the same "
        "footfalls, the error the thesis could measure (no ground truth along the route); "
        "for comparison with its figures, not the issue's bar.",
    ]
    return "\n".join(lines)


def write_sim_docs(path: Path, runs: list[SimRun], table: list[tuple[str, list[float]]]) -> None:
    write_section(path, "lodestone evaluate --suite sim", [
        "## Full fusion on simulated walks (thesis 4.2, Table 5)", "",
        "Written by `lodestone evaluate --suite sim --write-docs docs/accuracy.md`.", "",
        "```", format_sim(runs, table), "```", "",
        "Maps from simulated survey walks (the surveyor's IMU track placed on the route by the "
        "checkpoint marks and the route's straight lines), not from the simulator's field; "
        "four trials per route with other seeds and walker profiles. Thesis figures (its "
        "routes of 119, 98, 105 m): 0.092, 0.186, 0.058 m; bars of issue 4: ≤ 0.10 m on "
        "each route, fused ≥ 5× better than IMU-only. "
        "The thesis's figures are distances from the reference route (it had no ground truth "
        "along it): compare them with 'to line m', not with 'fused m'.",
    ])  # fmt: skip


def run_sim_command(args: Any) -> int:
    """``lodestone evaluate --suite sim [--json] [--no-ablation] [--write-docs MD]``."""
    import json

    walker = parse_walker_overrides(getattr(args, "walker", None) or [])
    runs, table = run_suite(ablation=not args.no_ablation, walker=walker)
    if args.json:
        out: dict[str, Any] = {"suite": "sim", "runs": [r.as_json() for r in runs],
                               "routes": route_summary(runs)}  # fmt: skip
        if table:
            out["ablation"] = [{"variant": label, "mean_error_m": [round(v, 4) for v in vals]}
                               for label, vals in table]  # fmt: skip
        print(json.dumps(out, indent=2))
    else:
        print(format_sim(runs, table))
    if args.write_docs:
        write_sim_docs(args.write_docs, runs, table)
    return 0
