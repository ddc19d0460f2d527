"""Where the fused error of the sim suite comes from (issue 4, bar 1): an error budget.

    .venv/bin/python bench/fusion_error_budget.py [--routes R1,R2,R3] [--trials 4]
        [--seeds tuning|suite] [--oracles none,map,match,every1,every2]
        [--survey NAME=V] [--walker-corner-radius M] [--track] [--json]

Not a speed benchmark: it walks the sim suite's routes (``app.sim_suite``: the survey map, the
trial walks, ``initial_pose``) through :class:`estimator.fusion.FusedEstimator` with probes on
the matcher and the position filter, and splits the error against the simulator's truth:

(a) **map** — the survey's own placement: the arc along the route each survey MTS sample was
    mapped at (``estimator.survey.align_survey``) minus the arc of the true MTS centre at that
    instant projected on the route (+: the map holds the field ahead of where it was measured);
    apart within 1 m of a corner (20-135°), 1-3 m past one, and elsewhere;
(b) **match** — each accepted match's place on the map minus the true arc of the walker's MTS
    at the match's instant, in the walking sense (+: ahead), its bias and spread; less the
    map's own error at the matched place, the DTW's share; apart for windows on a straight
    and windows over a corner (20-135°) of the route; and the measurement fused (the
    foot implied by the match, ``FusedEstimator._foot_from_match``) minus the true foot at that
    instant, along and across the route;
(c) **between matches** — the footfall error against the distance walked since the last fused
    match, and at the first footfall after each;
(d) **along / across** — each footfall's error split along the route's tangent at the true
    foot (walking sense) and across it (+: right of the walking direction);
(e) **by corner** — the same split binned by the true foot's arc past the last corner of the
    route (20-135°; negative: the last 3 m before the next one), with each bin's share of the
    error sum: what the lag after a turn costs against the straights;
(f) **start and end** — the footfalls binned by the true foot's arc from the route's start and
    to its end (``EDGE_BINS_M``), each bin's mean error, share of the error sum and excess (the
    drop of the walk's mean error were that bin's footfalls as good as the middle's, the
    footfalls over ``EDGE_BINS_M[-1]`` from both ends); and the accepted matches whose true place
    lies in the first / last ``EDGE_BINS_M[-1]`` m: their error's bias and spread, and scale;
(g) **matches by corner** — the accepted matches binned by their true place's arc past the last
    corner of the route (``MATCH_CORNER_BINS_M``; the MTS's arc, so 0-1 m is the window's end
    just past the bisector, where the map's place jumps ahead), each bin's match error (as in
    b) and the along-route error of the foot fused from it (as z in b), to see where over a
    corner the matches sit behind and whether the fusion's conversion to the foot carries it.

Oracles (``--oracles``), each a full re-run with one part made perfect: ``map`` the survey's
samples placed at their true arc (the same readings, sensor noise and surveyor's sideways
offset kept); ``match`` every accepted match's place replaced by the truth (its sigma kept);
``everyK`` a match every K m of walking instead of every ``match_every_m`` (0.5 m).
``--walker-corner-radius M``: every walker rounds the corners on M (a copy of each profile;
the simulator's profiles all round on 1 m, the matcher's ``corner_radius_m``); ``--track``:
each prior the matcher is set comes with the walker's recent IMU track (``matcher_track``), the
fusion's part of ``MatcherSettings.corner_radius_from_track`` done here.
``--seeds tuning`` (the default) are the walks and maps of ``seeds="tuning"`` in
``app.guidance_suite`` (7000+), not the suite's: explore on these.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

# Run as a script, this file's folder comes first on sys.path, where bench/estimator.py would
# shadow the ``estimator`` package: take it off before importing anything of the project's.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from app.guidance_suite import TUNING_SEED, walk_seed  # noqa: E402
from app.sim_suite import (  # noqa: E402
    ROUTES,
    SENSORS,
    TRIAL_PROFILES,
    device_calibration,
    initial_pose,
)
from estimator.fusion import FusedEstimator, FusionSettings  # noqa: E402
from estimator.magmap import MagneticMap  # noqa: E402
from estimator.matcher import Match  # noqa: E402
from estimator.sim.building import demo_building, route_path  # noqa: E402
from estimator.sim.gait import PROFILES  # noqa: E402
from estimator.sim.walk import SimulatedWalk, simulate_survey, simulate_walk  # noqa: E402
from estimator.survey import (  # noqa: E402
    SurveySettings,
    _combine,
    _Pass,
    align_survey,
    polyline_between,
)
from estimator.types import FloatArray  # noqa: E402

DIST_BINS_M = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)
"""Bins of the distance walked since the last fused match, m (part c)."""
CORNER_BINS_M = (-3.0, -1.0, 0.0, 1.0, 2.0, 4.0, 7.0, 12.0, math.inf)
"""Bins of the true foot's arc past the last corner, m (part e; negative: before the next)."""
EDGE_BINS_M = (0.0, 2.0, 4.0, 8.0, 12.0)
"""Bins of the true foot's arc from the route's start and to its end, m (part f)."""
MATCH_CORNER_BINS_M = (-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
"""Bins of an accepted match's true MTS arc past the last corner, m (part g; -1..0: just before
the next); matches past every bin count as straight."""


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Route:
    """A route's polyline with its arc per vertex, for projecting points onto it."""

    xy: FloatArray
    arc: FloatArray

    @staticmethod
    def of(xy: FloatArray) -> Route:
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        return Route(xy, np.concatenate([[0.0], np.cumsum(steps)]))

    def corner_arcs(self) -> FloatArray:
        """Arcs of the vertices where the route turns by 20-135° (a corner walked round, not a
        turn back), m."""
        d = np.diff(self.xy, axis=0)
        head = np.arctan2(d[:, 1], d[:, 0])
        turn = np.abs((np.diff(head) + math.pi) % (2 * math.pi) - math.pi)
        out: FloatArray = self.arc[1:-1][(turn > math.radians(20)) & (turn < math.radians(135))]
        return out

    def project(
        self, p: FloatArray, hint_s: FloatArray | None = None, reach_m: float = 3.0
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Points (N, 2) → arc along the route (N,), m; signed offset (N,), m (+: left of the
        route's direction); the route's unit tangent there (N, 2). ``hint_s`` (N,): the point
        is sought only on the route's parts within ``reach_m`` of that arc (a route that
        passes a place twice has two nearest parts there)."""
        a, b = self.xy[:-1], self.xy[1:]
        ab = b - a
        L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
        f = np.clip(np.einsum("nkj,kj->nk", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
        near = a[None] + f[..., None] * ab[None]
        d = np.linalg.norm(p[:, None, :] - near, axis=2)
        if hint_s is not None:
            s_near = self.arc[:-1][None] + f * np.sqrt(L2)[None]
            d = np.where(np.abs(s_near - np.asarray(hint_s)[:, None]) <= reach_m, d, np.inf)
        k = np.argmin(d, axis=1)
        rows = np.arange(p.shape[0])
        tan = ab[k] / np.sqrt(L2[k])[:, None]
        s = self.arc[k] + f[rows, k] * np.sqrt(L2[k])
        rel = p - near[rows, k]
        off = tan[:, 0] * rel[:, 1] - tan[:, 1] * rel[:, 0]
        return s, off, tan

    def project_track(self, p: FloatArray, step_m: float = 1.0) -> FloatArray:
        """Arcs (N,) of a walk's points (N, 2) in order along the route: each sought within
        ``step_m`` of the arc of the point before it (``project``'s hint) from the route's
        start, so that a place passed twice is taken on the pass being walked."""
        out = np.empty(p.shape[0])
        s = 0.0
        for i in range(p.shape[0]):
            s = float(self.project(p[i : i + 1], np.array([s]), step_m)[0][0])
            out[i] = s
        return out


def _interp_rows(t: FloatArray, tt: FloatArray, v: FloatArray) -> FloatArray:
    return np.column_stack([np.interp(t, tt, v[:, j]) for j in range(v.shape[1])])


# --------------------------------------------------------------------------- maps


@dataclass
class RouteMap:
    """A route's survey map, its placement error per survey sample (part a) and the truth."""

    map: MagneticMap
    perfect: MagneticMap
    chain_s: FloatArray  # mapped arc of each usable survey sample, m
    error_m: FloatArray  # its placement error (mapped − true arc), m
    lateral_m: FloatArray  # the survey MTS's true offset from the route's line, m

    def error_at(self, s: FloatArray) -> FloatArray:
        """The map's placement error at map arcs s: the mean error of the survey samples
        mapped within the map's averaging window (±0.1 m) of each, interpolated between."""
        order = np.argsort(self.chain_s)
        cs, e = self.chain_s[order], self.error_m[order]
        grid = np.arange(cs[0], cs[-1], 0.1)
        cum = np.concatenate([[0.0], np.cumsum(e)])
        lo = np.searchsorted(cs, grid - 0.1)
        hi = np.searchsorted(cs, grid + 0.1)
        mean = np.where(hi > lo, (cum[hi] - cum[lo]) / np.maximum(hi - lo, 1), np.nan)
        good = np.isfinite(mean)
        out: FloatArray = np.interp(s, grid[good], mean[good])
        return out


def route_map(
    route: str, seed: int, settings: FusionSettings, survey: dict[str, float] | None = None
) -> RouteMap:
    """``app.sim_suite.route_map``'s map, rebuilt step by step so that the survey samples'
    placement can be compared with the truth, and the same map with every sample at its true
    arc (the ``map`` oracle)."""
    b = demo_building()
    rp = route_path(b, route)
    geo = Route.of(rp.xy_m[:, :2])
    sv = simulate_survey(b, route, seed, SENSORS)
    st = SurveySettings(fusion=settings, spacing_m=0.1, placement="track")
    st = replace(st, **(survey or {}))  # type: ignore[arg-type]
    node_s = np.asarray(rp.node_arc_m, dtype=np.float64)
    stretches = [polyline_between(rp.xy_m, float(a), float(c))
                 for a, c in zip(node_s[:-1], node_s[1:], strict=True)]  # fmt: skip
    al = align_survey(sv.samples, [t for _, t in sv.marks], stretches, st, device_calibration(sv))
    tr = sv.truth
    centre = _interp_rows(al.t_s, tr.mts_t_s, tr.mts_centre_m[:, :2])
    s_true, lateral, _ = geo.project(centre, geo.project_track(centre[::10]).repeat(10)[
        : centre.shape[0]])  # fmt: skip
    half = 0.5 * st.average_m

    def build(chain: FloatArray) -> MagneticMap:
        rows = np.flatnonzero(al.usable & (chain >= -half) & (chain <= al.node_chain_m[-1] + half))
        s = chain[rows] + node_s[0]
        order = np.argsort(s, kind="stable")
        rows, s = rows[order], s[order]
        ps = [_Pass(s, al.b_ut[rows], al.g5_ut_per_m[rows], al.orientation[rows])]
        m = _combine(0, rp.xy_m, ps, st, [float(v) for v in al.stretch_scale]).map
        return replace(m, g5_ut_per_m=np.full_like(m.g5_ut_per_m, np.nan))  # with_tensor=False

    use = al.usable & (al.chain_m >= 0.0) & (al.chain_m <= al.node_chain_m[-1])
    chain_s = al.chain_m + node_s[0]
    return RouteMap(build(al.chain_m), build(s_true - node_s[0]), chain_s[use],
                    (chain_s - s_true)[use], lateral[use])  # fmt: skip


# --------------------------------------------------------------------------- probed runs


@dataclass
class Probe:
    """What one run's matcher and filter did: per match attempt (t, match, true MTS arc), per
    fusion (t, z, the match's record index)."""

    matches: list[tuple[float, Match, float]] = field(default_factory=list)
    fused: list[tuple[float, FloatArray, int]] = field(default_factory=list)


TRACK_BACK_M = 8.0
"""The walk before the window's end given to the matcher as the walker's track, m."""


def matcher_track(fe: FusedEstimator) -> tuple[FloatArray, FloatArray]:
    """The walker's recent track as the matcher takes it (``MapMatcher.set_prior``'s
    ``track``), from the fusion's IMU anchors: the matcher's distance at the current MTS
    sample back ``TRACK_BACK_M``, every 0.1 m, and the IMU position there (estimator frame),
    both in the matcher's metres (the IMU's times the fitted scale)."""
    d, dm, k = fe._dm_d, fe._dm, fe._scale
    arcs = np.arange(d - TRACK_BACK_M, d + 1e-9, 0.1)
    an_arc = fe._sync_arcs()
    # The anchors about the track (``_imu_xy_at``'s interpolation, all at once).
    lo = max(bisect.bisect_left(an_arc, float(arcs[0])) - 1, 0)
    hi = min(bisect.bisect_left(an_arc, d) + 1, len(an_arc))
    a_arc = np.array(an_arc[lo:hi])
    a_xy = np.array([a.xy_m for a in fe._anchors[lo:hi]]).reshape(-1, 2)
    if a_arc.size < 2:
        xy = np.array([fe._imu_xy_at(float(a)) for a in arcs])
    else:
        xy = np.column_stack(
            [np.interp(arcs, a_arc, a_xy[:, 0]), np.interp(arcs, a_arc, a_xy[:, 1])]
        )
    dist = np.asarray(dm - k * (d - arcs), dtype=np.float64)
    return dist, k * xy


def with_track(fe: FusedEstimator) -> None:
    """Give every prior the matcher is set the walker's track (``matcher_track``): the
    fusion's part of the measured corner radius (``corner_radius_from_track``), done here."""
    m = fe.matcher
    assert m is not None
    set_prior, set_priors = m.set_prior, m.set_priors

    def one(index: float, direction: int, std_m: float, track: Any = None) -> None:
        set_prior(index, direction, std_m, matcher_track(fe))

    def many(places: list[tuple[float, int]], std_m: float, track: Any = None) -> None:
        set_priors(places, std_m, matcher_track(fe))

    m.set_prior = one  # type: ignore[method-assign]
    m.set_priors = many  # type: ignore[method-assign]


def probed_run(
    walk: SimulatedWalk, mmap: MagneticMap, settings: FusionSettings, geo: Route, oracle: str,
    track: bool = False,
) -> tuple[Any, Probe]:  # fmt: skip
    """The fusion of ``walk`` on ``mmap`` with probes (``oracle == "match"``: each accepted
    match's place replaced by the truth of the walker's MTS at its instant)."""
    fe = FusedEstimator(settings, mmap, device_calibration(walk), initial_pose(walk))
    if track:
        with_track(fe)
    tr = walk.truth
    probe = Probe()
    assert fe.matcher is not None and fe.filter is not None
    matcher, filt = fe.matcher, fe.filter
    update, update_general = matcher.update, filt.update_general
    sp = mmap.spacing_m

    centre = tr.mts_centre_m[:, :2]
    hint = np.interp(np.arange(centre.shape[0]), np.arange(0, centre.shape[0], 5),
                     geo.project_track(centre[::5], 2.5))  # fmt: skip
    mts_arc = geo.project(centre, hint)[0]

    def true_mts_arc(t: float) -> float:
        return float(np.interp(t, tr.mts_t_s, mts_arc))

    def on_update(distance_m: float, features: FloatArray) -> Match | None:
        m = update(distance_m, features)
        if m is None:
            return None
        t = fe._due_t
        s_true = true_mts_arc(t)
        if oracle == "match" and m.accepted:
            idx = min(max(s_true / sp, 0.0), len(mmap) - 1.0)
            m = replace(m, index=idx, s_m=idx * sp, xy_m=mmap.xy_at(idx))
            matcher._last = m
        probe.matches.append((t, m, s_true))
        return m

    def on_fuse(z: FloatArray, R: FloatArray) -> FloatArray:
        probe.fused.append((fe._due_t, np.asarray(z, dtype=np.float64).copy(),
                            len(probe.matches) - 1))  # fmt: skip
        return update_general(z, R)

    matcher.update = on_update  # type: ignore[method-assign]
    filt.update_general = on_fuse  # type: ignore[method-assign, assignment]
    out = fe.run(walk.samples)
    return out, probe


def _stats(x: FloatArray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "bias": math.nan, "std": math.nan, "rms": math.nan, "mean_abs": math.nan}
    return {"n": int(x.size), "bias": float(x.mean()), "std": float(x.std()),
            "rms": float(np.sqrt(np.mean(x * x))),
            "mean_abs": float(np.mean(np.abs(x)))}  # fmt: skip


def budget_walk(
    walk: SimulatedWalk, rm: RouteMap, settings: FusionSettings, geo: Route, oracle: str,
    track: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """One walk's budget (parts b–d) under ``oracle`` (``track``: ``with_track``)."""
    mmap = rm.perfect if oracle == "map" else rm.map
    out, probe = probed_run(walk, mmap, settings, geo, oracle, track)
    tr = walk.truth
    idx = np.clip(tr.footfall_index.astype(np.int64), 0, len(out) - 1)
    truth = tr.footfall_xyz_m[:, :2]
    est = out.position_m[idx, :2]
    err = est - truth
    e = np.linalg.norm(err, axis=1)
    s_f, off_true, tan_f = geo.project(truth, geo.project_track(truth, 2.5))
    _, off_est, _ = geo.project(np.where(np.isfinite(est), est, truth), s_f)
    # The walking sense along the route: the true foot's progress (a route is walked forwards).
    along = np.sum(err * tan_f, axis=1)
    across = -(tan_f[:, 0] * err[:, 1] - tan_f[:, 1] * err[:, 0])  # + right of walking
    # (b) matches: the matched place against the truth, in the walking sense.
    acc = [(t, m, s) for t, m, s in probe.matches if m.accepted]
    m_err = np.array([m.direction * (m.s_m - s) for _, m, s in acc])
    map_err = np.array([m.direction * float(rm.error_at(np.array([m.s_m]))[0]) for _, m, _ in acc])
    # Matches whose window (window_m back from the true place, 1 m on) holds a corner.
    va = geo.corner_arcs()
    w_m = settings.matcher.window_m
    corner = np.array(
        [bool(np.any((va > s - w_m) & (va < s + 1.0))) for _, _, s in acc], dtype=bool
    )
    # The measurement fused (foot) against the true foot at its instant.
    if probe.fused:
        ft = np.array([f[0] for f in probe.fused])
        z = np.array([f[1] for f in probe.fused])
        foot = _interp_rows(ft, tr.t_s, tr.position_m[:, :2])
        _, _, tan_z = geo.project(foot, np.interp(ft, tr.footfall_t_s, s_f))
        dz = z - foot
        z_along = np.sum(dz * tan_z, axis=1)
        z_across = -(tan_z[:, 0] * dz[:, 1] - tan_z[:, 1] * dz[:, 0])
    else:
        ft = np.zeros(0)
        z_along = z_across = np.zeros(0)
    # (g) the accepted matches by their true place past the last corner, and the foot fused
    # from each (z along the route, by the match's record index).
    z_of = {int(f[2]): float(za) for f, za in zip(probe.fused, z_along, strict=True)}
    acc_i = [i for i, (_, m, _) in enumerate(probe.matches) if m.accepted]
    z_acc = np.array([z_of.get(i, math.nan) for i in acc_i])
    s_acc_g = np.array([s for _, _, s in acc])
    if va.size and s_acc_g.size:
        rel_g = s_acc_g[:, None] - va[None]
        rel_g = np.where((rel_g >= MATCH_CORNER_BINS_M[0]) & (rel_g < MATCH_CORNER_BINS_M[-1]),
                         rel_g, np.inf).min(axis=1)  # fmt: skip
    else:
        rel_g = np.full(s_acc_g.shape, np.inf)
    match_corner_bins = []
    for lo_g, hi_g in zip(MATCH_CORNER_BINS_M[:-1], MATCH_CORNER_BINS_M[1:], strict=True):
        sel = (rel_g >= lo_g) & (rel_g < hi_g)
        match_corner_bins.append({"from_m": lo_g, "to_m": hi_g,
                                  "match": _stats(m_err[sel] if acc else m_err),
                                  "z_along": _stats(z_acc[sel] if acc else z_acc)})  # fmt: skip
    straight_g = ~np.isfinite(rel_g)
    match_corner_bins.append({"from_m": None, "to_m": None,  # straight: past every bin
                              "match": _stats(m_err[straight_g] if acc else m_err),
                              "z_along": _stats(z_acc[straight_g] if acc else z_acc)})  # fmt: skip
    # (c) error against the distance walked since the last fused match (true foot arc).
    t_ff = tr.footfall_t_s
    k = np.searchsorted(ft, t_ff, side="right") - 1
    arc_at_fuse = np.interp(ft, t_ff, s_f) if ft.size else np.zeros(0)
    since = np.where(k >= 0, s_f - arc_at_fuse[np.maximum(k, 0)], np.inf) if ft.size else (
        np.full(e.shape, np.inf))  # fmt: skip
    bins = []
    for lo, hi in zip(DIST_BINS_M[:-1], DIST_BINS_M[1:], strict=True):
        sel = (since >= lo) & (since < hi)
        bins.append({"from_m": lo, "to_m": hi, "n": int(sel.sum()),
                     "mean_error_m": float(e[sel].mean()) if sel.any() else math.nan})  # fmt: skip
    # (e) the footfalls by their arc past the last corner (or before the next, within 3 m).
    va_f = geo.corner_arcs()
    if va_f.size:
        rel = s_f[:, None] - va_f[None]
        past = np.where(rel >= 0, rel, np.inf).min(axis=1)
        before = np.where(rel < 0, -rel, np.inf).min(axis=1)
        from_corner = np.where(before <= -CORNER_BINS_M[0], -before, past)
    else:
        from_corner = np.full(e.shape, np.inf)
    corner_bins = []
    for lo, hi in zip(CORNER_BINS_M[:-1], CORNER_BINS_M[1:], strict=True):
        sel = (from_corner >= lo) & (from_corner < hi) & np.isfinite(e)
        corner_bins.append({"from_m": lo, "to_m": hi, "n": int(sel.sum()),
                            "along": _stats(along[sel]), "across": _stats(across[sel]),
                            "error_sum_m": float(e[sel].sum())})  # fmt: skip
    # (f) the first and last metres of the route.
    length = float(geo.arc[-1])
    edge = EDGE_BINS_M[-1]
    mid = (s_f > edge) & (s_f < length - edge) & np.isfinite(e)
    mid_mean = float(e[mid].mean()) if mid.any() else math.nan
    edge_bins = []
    for where, arc in (("start", s_f), ("end", length - s_f)):
        for lo, hi in zip(EDGE_BINS_M[:-1], EDGE_BINS_M[1:], strict=True):
            sel = (arc >= lo) & (arc < hi) & np.isfinite(e)
            excess = float(np.sum(e[sel] - mid_mean)) / e.shape[0]
            edge_bins.append({"where": where, "from_m": lo, "to_m": hi, "n": int(sel.sum()),
                              "error_sum_m": float(e[sel].sum()), "excess_m": excess})  # fmt: skip
    s_acc = np.array([s for _, _, s in acc])
    at_start = s_acc < edge if acc else np.zeros(0, dtype=bool)
    at_end = s_acc > length - edge if acc else np.zeros(0, dtype=bool)
    scales = np.array([m.scale for _, m, _ in acc])
    first = np.zeros(e.shape, dtype=bool)
    if ft.size:
        kk = np.searchsorted(t_ff, ft, side="right")  # the first footfall after each fusion
        first[kk[kk < e.shape[0]]] = True
    return {
        "mean_error_m": float(np.mean(e)),
        "along": _stats(along),
        "across": _stats(across),
        "true_right_of_line": _stats(-off_true),
        "est_right_of_line": _stats(-off_est),
        "match": _stats(m_err),
        "match_minus_map": _stats(m_err - map_err),
        "match_straight": _stats(m_err[~corner] if acc else m_err),
        "match_corner": _stats(m_err[corner] if acc else m_err),
        "matches": len(probe.matches),
        "accepted": len(acc),
        "fused": len(probe.fused),
        "z_along": _stats(z_along),
        "z_across": _stats(z_across),
        "since_bins": bins,
        "corner_bins": corner_bins,
        "edge_bins": edge_bins,
        "middle_mean_error_m": mid_mean,
        "error_sum_m": float(e[np.isfinite(e)].sum()),
        "match_start": _stats(m_err[at_start] if acc else m_err),
        "match_end": _stats(m_err[at_end] if acc else m_err),
        "scale_start": _stats(scales[at_start] if acc else scales),
        "after_fusion_mean_error_m": float(e[first].mean()) if first.any() else math.nan,
        "scale_mean": float(np.mean([m.scale for _, m, _ in acc])) if acc else math.nan,
        "match_corner_bins": match_corner_bins,
    }


def _seeds(route: str, trial: int, seeds: str) -> tuple[int, int]:
    """(walk seed, map seed) as ``app.guidance_suite.suite_walks``."""
    ri = ROUTES.index(route)
    map_seed = (100 if seeds == "suite" else TUNING_SEED + 100) + ri
    return walk_seed("route", route, trial, seeds), map_seed


def oracle_settings(base: FusionSettings, oracle: str) -> FusionSettings:
    if oracle.startswith("every"):
        every = float(oracle[len("every") :])
        return replace(base, matcher=replace(base.matcher, match_every_m=every))
    return base


def _mean_stats(parts: list[dict[str, float]]) -> dict[str, float]:
    """Pooled over walks: bias and rms weighted by count, std from them."""
    n = np.array([p["n"] for p in parts], dtype=np.float64)
    if n.sum() == 0:
        return {"n": 0, "bias": math.nan, "std": math.nan, "rms": math.nan, "mean_abs": math.nan}
    w = n / n.sum()

    def pool(key: str) -> float:
        v = np.array([p[key] if p["n"] else 0.0 for p in parts])
        return float(np.sum(w * v))

    b = pool("bias")
    ms = float(np.sum(w * np.array([p["rms"] ** 2 if p["n"] else 0.0 for p in parts])))
    return {"n": int(n.sum()), "bias": b, "std": math.sqrt(max(ms - b * b, 0.0)),
            "rms": math.sqrt(ms), "mean_abs": pool("mean_abs")}  # fmt: skip


def run_budget(
    routes: tuple[str, ...], trials: int, seeds: str, oracles: tuple[str, ...],
    settings: FusionSettings | None = None, walker_corner_radius_m: float | None = None,
    track: bool = False, survey: dict[str, float] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """``walker_corner_radius_m``: every trial's walker rounds the corners on this radius
    (``WalkerProfile.corner_radius_m``; None: the profiles' own, 1 m); ``track``: the matcher
    is given the walker's track with each prior (``with_track``); ``survey``: SurveySettings
    fields of the maps' survey."""
    st = settings or FusionSettings()
    b = demo_building()
    out: dict[str, Any] = {"seeds": seeds, "trials": trials, "routes": {}}
    for route in routes:
        geo = Route.of(route_path(b, route).xy_m[:, :2])
        _, map_seed = _seeds(route, 0, seeds)
        rm = route_map(route, map_seed, st, survey)
        walks = []
        for k in range(trials):
            ws, _ = _seeds(route, k, seeds)
            prof = PROFILES[TRIAL_PROFILES[k % len(TRIAL_PROFILES)]]
            if walker_corner_radius_m is not None:
                prof = replace(prof, corner_radius_m=walker_corner_radius_m)
            walks.append(simulate_walk(b, route, prof, ws, SENSORS))
        # Each survey sample's true arc from the nearest corner (+: past it), m.
        va = geo.corner_arcs()
        s_true = rm.chain_s - rm.error_m
        rel = s_true - va[np.argmin(np.abs(s_true[:, None] - va[None]), axis=1)] if va.size else (
            np.full_like(s_true, np.inf))  # fmt: skip
        near = np.abs(rel) <= 1.0
        r: dict[str, Any] = {"placement": {
            **_stats(rm.error_m), "lateral": _stats(rm.lateral_m),
            "near_corner": _stats(rm.error_m[near]), "past_corner": _stats(
                rm.error_m[(rel > 1.0) & (rel <= 3.0)]), "elsewhere": _stats(rm.error_m[~near]),
        }}  # fmt: skip
        for oracle in oracles:
            per = [budget_walk(w, rm, oracle_settings(st, oracle), geo, oracle, track)
                   for w in walks]  # fmt: skip
            agg: dict[str, Any] = {
                "mean_error_m": float(np.mean([p["mean_error_m"] for p in per])),
                "per_trial_m": [round(p["mean_error_m"], 4) for p in per],
                "after_fusion_mean_error_m": float(np.nanmean(
                    [p["after_fusion_mean_error_m"] for p in per])),
                "matches": int(sum(p["matches"] for p in per)),
                "accepted": int(sum(p["accepted"] for p in per)),
                "fused": int(sum(p["fused"] for p in per)),
                "scale_mean": float(np.nanmean([p["scale_mean"] for p in per])),
            }  # fmt: skip
            for key in ("along", "across", "true_right_of_line", "est_right_of_line", "match",
                        "match_minus_map", "match_straight", "match_corner", "z_along",
                        "z_across", "match_start", "match_end", "scale_start"):  # fmt: skip
                agg[key] = _mean_stats([p[key] for p in per])
            bins = []
            for j, bn in enumerate(per[0]["since_bins"]):
                n = sum(p["since_bins"][j]["n"] for p in per)
                tot = sum(p["since_bins"][j]["n"] * p["since_bins"][j]["mean_error_m"]
                          for p in per if p["since_bins"][j]["n"])  # fmt: skip
                bins.append({"from_m": bn["from_m"], "to_m": bn["to_m"], "n": n,
                             "mean_error_m": tot / n if n else math.nan})  # fmt: skip
            agg["since_bins"] = bins
            total = sum(sum(c["error_sum_m"] for c in p["corner_bins"]) for p in per)
            cbins = []
            for j, cb in enumerate(per[0]["corner_bins"]):
                parts = [p["corner_bins"][j] for p in per]
                n = sum(c["n"] for c in parts)
                esum = sum(c["error_sum_m"] for c in parts)
                cbins.append({"from_m": cb["from_m"], "to_m": cb["to_m"], "n": n,
                              "along": _mean_stats([c["along"] for c in parts]),
                              "across": _mean_stats([c["across"] for c in parts]),
                              "mean_error_m": esum / n if n else math.nan,
                              "error_share": esum / total if total > 0 else math.nan})  # fmt: skip
            agg["corner_bins"] = cbins
            agg["match_corner_bins"] = [
                {"from_m": mb["from_m"], "to_m": mb["to_m"],
                 "match": _mean_stats([p["match_corner_bins"][j]["match"] for p in per]),
                 "z_along": _mean_stats([p["match_corner_bins"][j]["z_along"] for p in per])}
                for j, mb in enumerate(per[0]["match_corner_bins"])
            ]  # fmt: skip
            esum = sum(p["error_sum_m"] for p in per)
            agg["middle_mean_error_m"] = float(np.nanmean([p["middle_mean_error_m"] for p in per]))
            agg["edge_bins"] = [
                {**{k: eb[k] for k in ("where", "from_m", "to_m")},
                 "n": sum(p["edge_bins"][j]["n"] for p in per),
                 "mean_error_m": sum(p["edge_bins"][j]["error_sum_m"] for p in per)
                 / max(sum(p["edge_bins"][j]["n"] for p in per), 1),
                 "error_share": sum(p["edge_bins"][j]["error_sum_m"] for p in per) / esum,
                 "excess_m": float(np.mean([p["edge_bins"][j]["excess_m"] for p in per]))}
                for j, eb in enumerate(per[0]["edge_bins"])
            ]  # fmt: skip
            r[oracle] = agg
        out["routes"][route] = r
    return out


def _f(v: float) -> str:
    return "   nan" if not math.isfinite(v) else f"{v:+6.3f}"


def format_budget(r: dict[str, Any]) -> str:
    lines = [f"Fused error budget, seeds {r['seeds']}, {r['trials']} trials per route "
             "(m; along: + ahead in the walking sense; across: + right)"]  # fmt: skip
    for route, rr in r["routes"].items():
        mp = rr["placement"]
        lines += ["", f"{route}: (a) map placement (mapped - true arc of the survey MTS): "
                  f"bias {_f(mp['bias'])} std {_f(mp['std'])} rms {_f(mp['rms'])}; "
                  f"surveyor's MTS off the line rms {_f(mp['lateral']['rms'])}",
                  f"  (a) within 1 m of a corner: bias {_f(mp['near_corner']['bias'])} std "
                  f"{mp['near_corner']['std']:.3f}; 1-3 m past one: bias "
                  f"{_f(mp['past_corner']['bias'])} std {mp['past_corner']['std']:.3f}; "
                  f"elsewhere: bias {_f(mp['elsewhere']['bias'])} std "
                  f"{mp['elsewhere']['std']:.3f}"]  # fmt: skip
        lines.append(f"  {'oracle':8s} {'fused':>6s} {'after':>6s} {'al.bias':>7s} {'al.std':>6s} "
                     f"{'ac.bias':>7s} {'ac.std':>6s} | {'match b':>7s} {'std':>6s} "
                     f"{'-map b':>6s} {'std':>6s} | {'z al.b':>6s} {'std':>6s} {'z ac.b':>6s} "
                     f"{'std':>6s} | {'acc':>4s} {'fused':>5s} scale")  # fmt: skip
        for oracle, o in rr.items():
            if oracle == "placement":
                continue
            lines.append(
                f"  {oracle:8s} {o['mean_error_m']:6.3f} {o['after_fusion_mean_error_m']:6.3f} "
                f"{_f(o['along']['bias']):>7s} {o['along']['std']:6.3f} "
                f"{_f(o['across']['bias']):>7s} {o['across']['std']:6.3f} | "
                f"{_f(o['match']['bias']):>7s} {o['match']['std']:6.3f} "
                f"{_f(o['match_minus_map']['bias'])} {o['match_minus_map']['std']:6.3f} | "
                f"{_f(o['z_along']['bias'])} {o['z_along']['std']:6.3f} "
                f"{_f(o['z_across']['bias'])} {o['z_across']['std']:6.3f} | "
                f"{o['accepted']:4d} {o['fused']:5d} {o['scale_mean']:.3f}"
            )  # fmt: skip
        for oracle, o in rr.items():
            if "since_bins" not in o:
                continue
            ms, mc = o["match_straight"], o["match_corner"]
            lines.append(f"  (b) {oracle:8s} matches on straight windows: n {ms['n']} bias "
                         f"{_f(ms['bias'])} std {ms['std']:.3f}; windows over a corner: n "
                         f"{mc['n']} bias {_f(mc['bias'])} std {mc['std']:.3f}")  # fmt: skip
            t, e = o["true_right_of_line"], o["est_right_of_line"]
            lines.append(f"  (d) {oracle:8s} right of the route's line: true foot bias "
                         f"{_f(t['bias'])} std {t['std']:.3f}; estimate bias {_f(e['bias'])} "
                         f"std {e['std']:.3f}")  # fmt: skip
            cells = " ".join(f"{bn['from_m']:g}-{bn['to_m']:g}:{bn['mean_error_m']:.3f}"
                             f"({bn['n']})" for bn in o["since_bins"])  # fmt: skip
            lines.append(f"  (c) {oracle:8s} error by m walked since a fusion: {cells}")
            for cb in o["corner_bins"]:
                if not cb["n"]:
                    continue
                al, ac = cb["along"], cb["across"]
                lines.append(f"  (e) {oracle:8s} {cb['from_m']:+5g}..{cb['to_m']:+5g} m past a "
                             f"corner: n {cb['n']:4d} mean {cb['mean_error_m']:.3f} (share "
                             f"{cb['error_share']:.3f}) along bias {_f(al['bias'])} rms "
                             f"{al['rms']:.3f} across bias {_f(ac['bias'])} rms "
                             f"{ac['rms']:.3f}")  # fmt: skip
            if "match_corner_bins" in o:
                cells = " ".join(
                    ("straight" if mb["from_m"] is None else
                     f"{mb['from_m']:g}..{mb['to_m']:g}") + f": n {mb['match']['n']} "
                    f"{_f(mb['match']['bias'])} (z {_f(mb['z_along']['bias'])})"
                    for mb in o["match_corner_bins"]
                )  # fmt: skip
                lines.append(f"  (g) {oracle:8s} matches by m past a corner: bias (of the "
                             f"foot fused from them, along): {cells}")  # fmt: skip
            if "edge_bins" in o:
                cells = " ".join(f"{eb['where']} {eb['from_m']:g}-{eb['to_m']:g}: "
                                 f"{eb['mean_error_m']:.3f} ({eb['error_share']:.3f}, "
                                 f"{eb['excess_m']:+.4f})" for eb in o["edge_bins"])  # fmt: skip
                lines.append(f"  (f) {oracle:8s} error by m from the start / to the end: mean "
                             f"(share of the sum, excess on the walk's mean): {cells}; middle "
                             f"{o['middle_mean_error_m']:.3f}")  # fmt: skip
                a, z, k = o["match_start"], o["match_end"], o["scale_start"]
                lines.append(f"  (f) {oracle:8s} matches in the first {EDGE_BINS_M[-1]:g} m: n "
                             f"{a['n']} bias {_f(a['bias'])} std {a['std']:.3f}, scale mean "
                             f"{k['bias']:.3f}; in the last: n {z['n']} bias {_f(z['bias'])} "
                             f"std {z['std']:.3f}")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--routes", default=",".join(ROUTES))
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--seeds", choices=("tuning", "suite"), default="tuning")
    ap.add_argument(
        "--oracles",
        default="none,map,match,every1,every2",
        help="comma-separated: none, map, match, everyK (a match every K m)",
    )
    ap.add_argument(
        "--matcher",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a MatcherSettings field of the fusion's matcher set to a number "
        "(repeatable), e.g. scale_std=0.03",
    )
    ap.add_argument(
        "--fusion",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a FusionSettings field set to a number (repeatable), e.g. cross_track_std_m=0.15",
    )
    ap.add_argument(
        "--survey",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a SurveySettings field of the maps' survey set to a number, e.g. mts_right_m=0.1",
    )
    ap.add_argument(
        "--walker-corner-radius",
        type=float,
        default=None,
        metavar="M",
        help="every walker rounds the corners on this radius (default: the profiles' 1 m)",
    )
    ap.add_argument(
        "--track",
        action="store_true",
        help="give the matcher the walker's track with each prior (its measured corner radius)",
    )
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    st = FusionSettings()
    for item in a.matcher:
        name, _, value = item.partition("=")
        st = replace(st, matcher=replace(st.matcher, **{name: float(value)}))  # type: ignore[arg-type]
    for item in a.fusion:
        name, _, value = item.partition("=")
        st = replace(st, **{name: float(value)})  # type: ignore[arg-type]
    routes = tuple(x for x in a.routes.split(",") if x)
    oracles = tuple(x for x in a.oracles.split(",") if x)
    survey = {n: float(v) for n, _, v in (x.partition("=") for x in a.survey)}
    r = run_budget(routes, a.trials, a.seeds, oracles, st, a.walker_corner_radius, a.track, survey)
    print(json.dumps(r, indent=2) if a.json else format_budget(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
