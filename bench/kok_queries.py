"""Where the kok suite's errors and refusals are: per query, against the place on the walk.

    .venv/bin/python bench/kok_queries.py [--walks eight,square,library] [--table] [--plain]
        [--json]

Not a speed benchmark and no setting is fitted: ``lodestone evaluate --suite kok`` as it
stands (``app.kok_suite.evaluate_walk``, default settings), each query's outcome set beside
its place. Per walk:

* **per query** (``--table``): walked distance, the map arc of the truth (its nearest map
  sample), accepted or the refusal's reason, the error and its parts along / across the map
  (signed: along < 0 is a match behind the walker), the anchor's error;
* **by place on the map** (bins of map arc): queries, refusals, median error, median signed
  along error — a stretch of the map that every later pass disagrees with shows here;
* **the field's own floor**: a rigid sliding match of the last ``window_m`` on the whole map
  at every query (nothing refused, no local search) with three feature sets — the levelled
  field with the iPad's offset removed (the suite's), the levelled field without (a heading
  "compass" of ~12 µT on the eight, a different noise altogether) and the heading-free pair
  |B_h|, B_z. Where all three put the walker at the same wrong place (their signed along
  errors correlate), the field and the ARKit positions disagree there, whatever the matcher;
  each set's shift of the floor as below (eight: (−0.17, +0.18..0.20) m, every query, no
  matcher; it means little where many matches are metres off, as on the library);
* **accepted error vectors**: match − truth on the floor, their mean, the mean per quarter of
  the walker's heading, and a least-squares split into a shift of the floor and parts along
  and across the way walked. A matcher's faults turn with the walker; a shift that stays put
  whatever his heading is the map's ARKit positions against the later passes' (on the eight
  (−0.20, +0.20) m, 0.28 m: the median with the mean taken out is 0.165 m);
* **issue 4's plain baseline** (``--plain``): a global subsequence DTW with free warping on
  two heading-free components, nothing refused, in a fixed grid of 32 constructions (pair,
  map joined or not, one or both directions, offset removed or not, 4 or 8 m), so whether
  any construction gives the issue's 0.24 / 0.28 / 0.45 m shows;
* **the second pass as the map** (a diagnostic, not the suite's protocol): the same walk cut
  at its first revisit, so the first pass is gone and the second becomes the map. On the
  eight and the square the error then falls by a third or more: what the matcher meets is
  the first pass (the session's first 12–20 s) disagreeing with every later one;
* **revisits against the map by the map's time**: levelled-field rms difference, |B|
  difference and tilt difference at places walked again (ARKit positions within 0.2 m),
  for map samples from the walk's first 3 s, 3–6 s and later (the session's start).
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

_ROOT = Path(__file__).resolve().parent.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _ROOT / "bench"]
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from scipy.spatial import cKDTree  # noqa: E402

from app.kok_suite import (  # noqa: E402
    KokSuiteSettings,
    evaluate_walk,
    extend_segments,
    kok_paths,
    later_pass,
    levelled_field,
    sensor_to_world,
    walking_direction,
)
from estimator.dtw import (  # noqa: E402
    banded_subsequence_dtw,
    resample_by_distance,
    subsequence_dtw,
)
from estimator.hard_iron import fit_hard_iron  # noqa: E402
from estimator.magmap import MagneticMap, build_map  # noqa: E402
from maps.formats.public import MagneticWalk, read_kok  # noqa: E402

MAP_BIN_M = {"square": 2.0, "eight": 1.0, "library": 6.0}
"""Width of the map-arc bins of the by-place summary, per walk (its map is 20, 11, 72 m)."""


def _cut(walk: MagneticWalk) -> MagneticWalk:
    T = min(walk.mag_ut.shape[0], walk.position_m.shape[0], walk.orientation.shape[0])
    return replace(walk, t_s=walk.t_s[:T], mag_ut=walk.mag_ut[:T],
                   orientation=walk.orientation[:T], position_m=walk.position_m[:T])  # fmt: skip


def _arc(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


def _first_pass_map(walk: MagneticWalk, field: np.ndarray, st: KokSuiteSettings) -> MagneticMap:
    """The suite's map (first passes, each a segment) from ``field`` (T, 3)."""
    pos = walk.position_m
    later = later_pass(pos, st.revisit_radius_m, st.revisit_gap_m, st.revisit_max_crossing_deg)
    first = ~later
    seg = np.cumsum(np.concatenate([[1], np.diff(first.astype(np.int64)) != 0])).astype(np.int64)
    return build_map(pos[first], field[first], walk.orientation[first], None, st.spacing_m,
                     seg[first])  # fmt: skip


def _along_across(mxy: np.ndarray, truth: np.ndarray, got: np.ndarray) -> tuple[float, float, int]:
    """(along, across, k): got − truth split by the map's direction at the map sample k
    nearest the truth (along > 0: ahead of the walker along the map)."""
    k = int(np.argmin(np.linalg.norm(mxy - truth, axis=1)))
    u = mxy[min(k + 1, len(mxy) - 1)] - mxy[max(k - 1, 0)]
    u = u / max(float(np.linalg.norm(u)), 1e-9)
    d = got - truth
    return float(d @ u), float(u[0] * d[1] - u[1] * d[0]), k


def _features(kind: str, field: np.ndarray) -> np.ndarray:
    if kind == "heading_free":
        return np.column_stack([np.hypot(field[:, 0], field[:, 1]), field[:, 2]])
    return field


def field_floor(walk: MagneticWalk, st: KokSuiteSettings, queries: list[int]) -> dict[str, Any]:
    """The rigid sliding match on the whole (joined) map at every query, per feature set:
    median error, the signed along errors and the shift of the floor of the error vectors
    (:func:`split_errors`; see the module docstring)."""
    R = sensor_to_world(walk)
    offset = fit_hard_iron(walk.mag_ut, R).offset_ut
    xy = walk.position_m[:, :2]
    arc = _arc(xy)
    window = st.matcher.window_m
    n = int(round(window / st.spacing_m)) + 1
    out: dict[str, Any] = {}
    for label, o, kind in (("calibrated B", offset, "oriented"), ("raw B", None, "oriented"),
                           ("|B_h|, B_z", offset, "heading_free")):  # fmt: skip
        field = levelled_field(walk, o)
        mmap = extend_segments(_first_pass_map(walk, field, st), st.revisit_radius_m, window)
        ref = _features(kind, mmap.b_ut)
        centre, scale = ref.mean(axis=0), 1.0 / np.maximum(ref.std(axis=0), 1e-12)
        ref = np.ascontiguousarray((ref - centre) * scale)
        feats = (_features(kind, field) - centre) * scale
        mxy = mmap.position_m[:, :2]
        errs, along, vec = [], [], []
        for i in queries:
            lo = max(int(np.searchsorted(arc, arc[i] - window - 0.2)), 0)
            _, q = resample_by_distance(arc[lo : i + 1], feats[lo : i + 1], st.spacing_m)
            r = banded_subsequence_dtw(np.ascontiguousarray(q[-n:]), ref, None, 0)
            got = mxy[r.end]
            errs.append(float(np.linalg.norm(got - xy[i])))
            along.append(_along_across(mxy, xy[i], got)[0])
            vec.append(got - xy[i])
        split = split_errors(np.array(vec), walking_direction(walk.position_m)[queries])
        out[label] = {"median_error_m": float(np.median(errs)), "along_m": along,
                      "floor_shift_m": split["floor_shift_m"]}  # fmt: skip
    a = np.array([v["along_m"] for v in out.values()])
    out["along_correlation"] = np.corrcoef(a).round(3).tolist()
    return out


PLAIN_PAIRS = ("|B_h|,B_z", "|B|,B_z")
"""The two heading-free pairs of the plain baseline (issue 4's "two heading-free components")."""


def _pair(kind: str, field: np.ndarray) -> np.ndarray:
    h = np.hypot(field[:, 0], field[:, 1])
    first = h if kind == "|B_h|,B_z" else np.linalg.norm(field, axis=1)
    return np.column_stack([first, field[:, 2]])


def plain_baseline(walk: MagneticWalk, st: KokSuiteSettings) -> list[dict[str, Any]]:
    """Issue 4's plain baseline, every construction of a small fixed grid: a global
    subsequence DTW (free warping, Eq. 18-21, no search window, nothing refused) of the last
    ``window_m`` walked (resampled by distance) on two heading-free components, each scaled by
    its spread on the map; pair × map (the first passes as the suite builds them, or carried
    on across their joins) × direction (forward only, or the reversed query too, the cheaper
    kept) × field (the iPad's offset removed or not) × window (the suite's 4 m, or 8 m).
    Queries as the suite's (later-pass samples ``window_m`` into a later-pass stretch), so a
    longer window has fewer of them. Returns one row per construction: median and p90 error."""
    pos = walk.position_m
    xy = pos[:, :2]
    arc = _arc(xy)
    later = later_pass(pos, st.revisit_radius_m, st.revisit_gap_m, st.revisit_max_crossing_deg)
    start = np.full(len(arc), -1)
    for i in np.flatnonzero(later):
        start[i] = i if i == 0 or not later[i - 1] else start[i - 1]
    offset = fit_hard_iron(walk.mag_ut, sensor_to_world(walk)).offset_ut
    rows = []
    for calibrated in (True, False):
        field = levelled_field(walk, offset if calibrated else None)
        base = _first_pass_map(walk, field, st)
        for window in (st.matcher.window_m, 8.0):
            n = int(round(window / st.spacing_m)) + 1
            is_query = later & (arc - arc[np.maximum(start, 0)] >= window - 1e-9)
            queries = np.flatnonzero(is_query)
            for joined in (False, True):
                mmap = extend_segments(base, st.revisit_radius_m, window) if joined else base
                for kind in PLAIN_PAIRS:
                    ref = _pair(kind, mmap.b_ut)
                    scale = 1.0 / np.maximum(ref.std(axis=0), 1e-12)
                    ref = np.ascontiguousarray(ref * scale)
                    feats = _pair(kind, field) * scale
                    fwd_err, both_err = [], []
                    for i in queries:
                        lo = max(int(np.searchsorted(arc, arc[i] - window - 1e-9)) - 1, start[i])
                        _, q = resample_by_distance(arc[lo : i + 1], feats[lo : i + 1],
                                                    st.spacing_m)  # fmt: skip
                        q = np.ascontiguousarray(q[-n:])
                        f = subsequence_dtw(q, ref)
                        # Reversed: the walker is at the map sample his query's last sample (now
                        # the reversed query's first) aligns with, the alignment's start.
                        b = subsequence_dtw(np.ascontiguousarray(q[::-1]), ref)
                        e_f = float(np.linalg.norm(mmap.xy_at(f.end) - xy[i]))
                        e_b = float(np.linalg.norm(mmap.xy_at(b.start) - xy[i]))
                        fwd_err.append(e_f)
                        both_err.append(e_f if f.cost <= b.cost else e_b)
                    for both, err in ((False, fwd_err), (True, both_err)):
                        rows.append({
                            "pair": kind, "map": "joined" if joined else "first passes",
                            "directions": "both" if both else "forward",
                            "field": "offset removed" if calibrated else "raw",
                            "window_m": window, "queries": len(err),
                            "median_error_m": float(np.median(err)) if err else None,
                            "p90_error_m": float(np.percentile(err, 90)) if err else None,
                        })  # fmt: skip
    return rows


def frame_offset(walk: MagneticWalk, trace: list[dict[str, Any]]) -> dict[str, Any]:
    """The accepted matches' error vectors (match − truth, floor frame): their mean, the mean
    per quarter of the walker's heading, and the median error with the mean taken out. A
    matcher's own faults (a lag, the iPad's lever arm, a window too rigid) point along the
    walker's way and turn with his heading; a mean that stays put whatever the heading is the
    map's ARKit positions shifted against the later passes' (the VIO's drift before it first
    closed the loop), which a matcher finding every place exactly would still show. Also the
    least-squares split of the error vectors into a shift of the floor and parts along and
    across the way walked."""
    u = walking_direction(walk.position_m)
    err, way = [], []
    for tr in trace:
        m = tr["match"]
        if m is not None and m.accepted:
            err.append(np.asarray(m.xy_m) - tr["truth_xy_m"])
            way.append(u[tr["index"]])
    if not err:
        return {}
    return split_errors(np.array(err), np.array(way))


def split_errors(e: np.ndarray, w: np.ndarray) -> dict[str, Any]:
    """:func:`frame_offset`'s figures from error vectors ``e`` (N, 2) and the unit ways walked
    ``w`` (N, 2) at them."""
    h = np.degrees(np.arctan2(w[:, 1], w[:, 0]))
    mean = e.mean(axis=0)
    # e = D + a·u + b·n (u the way walked, n its left): a shift of the floor, D, apart from
    # errors along and across the way the walker went, which turn with him.
    n = np.column_stack([-w[:, 1], w[:, 0]])
    A = np.zeros((2 * len(e), 4))
    A[0::2, 0], A[1::2, 1] = 1.0, 1.0
    A[0::2, 2], A[1::2, 2] = w[:, 0], w[:, 1]
    A[0::2, 3], A[1::2, 3] = n[:, 0], n[:, 1]
    fit = np.linalg.lstsq(A, e.ravel(), rcond=None)[0]
    quarters = []
    for lo in (-180, -90, 0, 90):
        sel = (h >= lo) & (h < lo + 90)
        if sel.any():
            quarters.append({"heading_deg": [lo, lo + 90], "matches": int(sel.sum()),
                             "mean_error_m": e[sel].mean(axis=0).round(3).tolist()})  # fmt: skip
    return {
        "mean_error_m": mean.round(3).tolist(),
        "floor_shift_m": fit[:2].round(3).tolist(),
        "along_m": round(float(fit[2]), 3),
        "across_left_m": round(float(fit[3]), 3),
        "median_error_m": float(np.median(np.linalg.norm(e, axis=1))),
        "median_error_without_mean_m": float(np.median(np.linalg.norm(e - mean, axis=1))),
        "by_heading": quarters,
    }


def revisit_by_map_time(walk: MagneticWalk, st: KokSuiteSettings) -> list[dict[str, Any]]:
    """Later-pass samples against their nearest first-pass sample (within 0.2 m), split by
    the map sample's time since the walk's start (see the module docstring)."""
    pos = walk.position_m
    xy = pos[:, :2]
    R = sensor_to_world(walk)
    offset = fit_hard_iron(walk.mag_ut, R).offset_ut
    field = levelled_field(walk, offset)
    mag = np.linalg.norm(walk.mag_ut - offset, axis=1)
    tilt_deg = np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0)))
    later = later_pass(pos, st.revisit_radius_m, st.revisit_gap_m, st.revisit_max_crossing_deg)
    first, again = np.flatnonzero(~later), np.flatnonzero(later)
    d, j = cKDTree(xy[first]).query(xy[again])
    a, b = again[d < 0.2], first[j[d < 0.2]]
    t = walk.t_s - walk.t_s[0]
    rows = []
    for label, sel in (("map t < 3 s", t[b] < 3.0), ("map t 3-6 s", (t[b] >= 3.0) & (t[b] < 6.0)),
                       ("map t >= 6 s", t[b] >= 6.0)):  # fmt: skip
        if not sel.any():
            continue
        e = field[a[sel]] - field[b[sel]]
        rows.append({"part": label, "pairs": int(sel.sum()),
                     "levelled_rms_ut": np.sqrt(np.mean(e**2, axis=0)).round(3).tolist(),
                     "magnitude_mean_ut": round(float(np.mean(mag[a[sel]] - mag[b[sel]])), 3),
                     "tilt_diff_deg": round(float(np.median(tilt_deg[a[sel]] - tilt_deg[b[sel]])),
                                            2)})  # fmt: skip
    return rows


def second_pass_as_map(walk: MagneticWalk, st: KokSuiteSettings) -> dict[str, Any]:
    """The suite on the walk cut at its first later-pass sample (see the module docstring)."""
    pos = walk.position_m
    later = later_pass(pos, st.revisit_radius_m, st.revisit_gap_m, st.revisit_max_crossing_deg)
    a = int(np.argmax(later)) if later.any() else 0
    cut = replace(walk, t_s=walk.t_s[a:], mag_ut=walk.mag_ut[a:],
                  orientation=walk.orientation[a:], position_m=pos[a:])  # fmt: skip
    out = evaluate_walk(cut, st).as_json()
    out["cut_at_s"] = round(float(walk.t_s[a] - walk.t_s[0]), 2)
    return out


def analyse(
    name: str, walk: MagneticWalk, st: KokSuiteSettings, plain: bool = False
) -> dict[str, Any]:
    walk = _cut(walk)
    trace: list[dict[str, Any]] = []
    result = evaluate_walk(walk, st, trace)
    xy = walk.position_m[:, :2]
    arc = _arc(xy)
    # The unjoined map's line, for the truth's place on it (as the suite builds it).
    mmap = _first_pass_map(walk, np.zeros_like(walk.mag_ut), st)
    mxy = mmap.position_m[:, :2]
    rows, queries = [], []
    for tr in trace:
        i = int(tr["index"])
        queries.append(min(i, len(arc) - 1))
        m = tr["match"]
        along = across = math.nan
        _, _, k = _along_across(mxy, tr["truth_xy_m"], tr["truth_xy_m"])
        if m is not None:
            along, across, _ = _along_across(mxy, tr["truth_xy_m"], m.xy_m)
        rows.append({
            "distance_m": round(tr["distance_m"], 2), "map_s_m": round(float(mmap.s_m[k]), 2),
            "accepted": bool(m is not None and m.accepted),
            "reason": "" if m is None else m.reason,
            "error_m": None if tr["error_m"] is None else round(tr["error_m"], 3),
            "along_m": round(along, 3), "across_m": round(across, 3),
            "search": "" if m is None else m.search,
            "mean_cost": None if m is None else round(m.mean_cost, 3),
            "anchor_error_m": round(tr["anchor_error_m"], 3),
        })  # fmt: skip
    width = MAP_BIN_M.get(name, 2.0)
    by_place = []
    s = np.array([r["map_s_m"] for r in rows])
    for lo in np.arange(0.0, float(mmap.s_m[-1]) + width, width):
        sel = [r for r, v in zip(rows, s, strict=True) if lo <= v < lo + width]
        if not sel:
            continue
        acc = [r for r in sel if r["accepted"]]
        by_place.append({
            "map_s_m": [round(float(lo), 1), round(float(lo + width), 1)], "queries": len(sel),
            "refused": len(sel) - len(acc),
            "median_error_m": float(np.median([r["error_m"] for r in acc])) if acc else None,
            "median_along_m": float(np.median([r["along_m"] for r in acc])) if acc else None,
        })  # fmt: skip
    acc = [r for r in rows if r["accepted"]]
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["accepted"]:
            key = r["reason"].split(":")[0] or "no match"
            reasons[key] = reasons.get(key, 0) + 1
    out = {
        "name": name, "result": result.as_json(), "queries": rows, "by_place": by_place,
        "refusals": reasons,
        "median_along_m": float(np.median([r["along_m"] for r in acc])) if acc else None,
        "median_abs_across_m": float(np.median([abs(r["across_m"]) for r in acc])) if acc else None,
        "field_floor": field_floor(walk, st, queries),
        "frame_offset": frame_offset(walk, trace),
        "revisits_by_map_time": revisit_by_map_time(walk, st),
        "second_pass_as_map": second_pass_as_map(walk, st),
    }  # fmt: skip
    if plain:
        out["plain_baseline"] = plain_baseline(walk, st)
    return out


def _fmt(v: float | None, w: int = 6) -> str:
    return f"{'—':>{w}s}" if v is None or not math.isfinite(v) else f"{v:{w}.2f}"


def format_text(reports: list[dict[str, Any]], table: bool) -> str:
    lines: list[str] = []
    for rep in reports:
        r = rep["result"]
        lines += [
            f"== {rep['name']}: median {_fmt(r['median_error_m'])} m, "
            f"{100 * r['accepted_share']:.1f} % of {r['queries']} accepted; anchor "
            f"{_fmt(r['anchor']['median_error_m'])} m",
            f"   refusals {rep['refusals']}; accepted: median along "
            f"{_fmt(rep['median_along_m'])} m, |across| {_fmt(rep['median_abs_across_m'])} m",
        ]
        if table:
            lines.append("   walked   map s  ok  error  along across search   cost anchor reason")
            for q in rep["queries"]:
                lines.append(
                    f"   {q['distance_m']:6.1f} {q['map_s_m']:7.1f} "
                    f"{'yes' if q['accepted'] else ' no'} {_fmt(q['error_m'])} "
                    f"{_fmt(q['along_m'])} {_fmt(q['across_m'])} {q['search']:6s} "
                    f"{_fmt(q['mean_cost'])} {_fmt(q['anchor_error_m'])} {q['reason']}"
                )
        lines.append("   by place on the map:   map s m  queries refused  median m  along m")
        for b in rep["by_place"]:
            lo, hi = b["map_s_m"]
            lines.append(
                f"   {'':20s} {lo:5.1f}-{hi:5.1f} {b['queries']:8d} {b['refused']:7d} "
                f"{_fmt(b['median_error_m'], 9)} {_fmt(b['median_along_m'], 8)}"
            )
        ff = rep["field_floor"]
        floor = ", ".join(f"{k} {v['median_error_m']:.3f} m (shift {v['floor_shift_m']})"
                          for k, v in ff.items()
                          if isinstance(v, dict))  # fmt: skip
        corr = ff["along_correlation"]
        lines.append(
            f"   field floor (rigid, whole map, every query): {floor}; signed along "
            f"errors correlate {corr[0][1]:.2f} (cal/raw), {corr[0][2]:.2f} (cal/|B_h|,B_z)"
        )
        fo = rep["frame_offset"]
        if fo:
            quarters = ", ".join(f"{q['heading_deg'][0]}..{q['heading_deg'][1]}° "
                                 f"{q['mean_error_m']}" for q in fo["by_heading"])  # fmt: skip
            lines.append(
                f"   accepted error vectors: mean {fo['mean_error_m']} m (by heading: {quarters}); "
                f"median {fo['median_error_m']:.3f} m, {fo['median_error_without_mean_m']:.3f} m "
                f"with the mean taken out; fitted as a floor shift {fo['floor_shift_m']} m + "
                f"{fo['along_m']:+.3f} m along the way walked + {fo['across_left_m']:+.3f} m to "
                "its left"
            )
        for v in rep["revisits_by_map_time"]:
            lines.append(
                f"   revisits, {v['part']:12s}: {v['pairs']:4d} pairs, levelled rms "
                f"{v['levelled_rms_ut']} µT, |B| mean {v['magnitude_mean_ut']:+.2f} µT, "
                f"tilt {v['tilt_diff_deg']:+.1f}°"
            )
        c = rep["second_pass_as_map"]
        lines.append(
            f"   second pass as the map (cut at {c['cut_at_s']:.1f} s; not the protocol): median "
            f"{_fmt(c['median_error_m'])} m, {100 * c['accepted_share']:.1f} % of {c['queries']} "
            f"accepted; anchor {_fmt(c['anchor']['median_error_m'])} m"
        )
        if "plain_baseline" in rep:
            lines.append("   plain baseline (global subsequence DTW, free warping, every query "
                         "answered): median / p90 m")  # fmt: skip
            for v in rep["plain_baseline"]:
                lines.append(
                    f"     {v['pair']:10s} {v['map']:12s} {v['directions']:7s} {v['field']:14s} "
                    f"{v['window_m']:4.1f} m {v['queries']:4d} q  {_fmt(v['median_error_m'])} "
                    f"{_fmt(v['p90_error_m'])}"
                )
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--walks", default="square,eight,library")
    p.add_argument("--table", action="store_true", help="print every query")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plain", action="store_true", help="issue 4's plain baseline, a grid")
    args = p.parse_args()
    st = KokSuiteSettings()
    paths = kok_paths()
    reports = []
    for name in args.walks.split(","):
        path = paths[name]
        if not path.exists():
            print(f"SKIPPED {name}: not found at {path}", file=sys.stderr)
            continue
        reports.append(analyse(name, read_kok(path), st, args.plain))
    if args.json:
        print(json.dumps(reports, indent=1))
    else:
        print(format_text(reports, args.table))
    return 0 if reports else 1


if __name__ == "__main__":
    raise SystemExit(main())
