"""``lodestone evaluate --suite kok``: magnetic map matching on real data (Kok et al.'s walks).

Each walk (square, eight, library: a hand-held iPad at 10 Hz, field in µT, ARKit pose) serves as
its own survey and its own test, as issue 4 asks: the first pass over each place is the map, the
later passes are the queries; the recorded orientation levels the field and the recorded position
increments stand in for the foot IMU's distance walked.

Definitions, from the ARKit positions only and the same for every walk (``KokSuiteSettings``):

* a sample is a **later pass** when some earlier sample, at least ``revisit_gap_m`` before it
  along the walk, lies within ``revisit_radius_m`` of it (horizontally) and was walked along
  the same line, either way (``revisit_max_crossing_deg``: a path crossed at an angle, as at
  the waist of the eight, is not walked again); else it is a **first pass**. The map is built
  from the first-pass samples (each contiguous stretch a segment, resampled every 0.1 m); for
  matching, each segment is carried on across its ends where the map's own geometry joins it
  to another stretch of the map (:func:`extend_segments`: a loop closing on its start);
* a **query** is a later-pass sample at the end of at least ``window_m`` walked entirely on
  later-pass samples; its truth is its ARKit position. The matcher is reset (no prior) at the
  start of every later-pass stretch, so nothing learnt while walking the map helps it.

The field is levelled as R(q) · Rz(+90°) · (m − o): the iPad's magnetometer axes are the ARKit
body axes turned by 90° about z (the Kok repository's ``prepareData.m``), and o is the iPad's
hard-iron offset, fitted on each walk's own readings and orientations (no positions;
:mod:`estimator.hard_iron`). Uncorrected, o turns with the iPad and adds up to ~12 µT to the
levelled horizontal field (the eight), which then depends on the heading more than on the place.

Two methods on the same queries, side by side:

* **anchor** — a plain global subsequence DTW (:func:`estimator.dtw.subsequence_dtw`) of the last
  ``window_m`` (resampled by distance) on two heading-free components, |B_h| and B_z, each scaled
  by its spread on the map; every query answered (nothing refused).
* **lodestone** — :class:`estimator.matcher.MapMatcher` with its default settings except three
  (``KokSuiteSettings.matcher``): oriented features (B in the floor frame, Eq. 28–29), both
  walking directions, a local search around the previous accepted match, poor or ambiguous
  matches refused; no alignment across a segment join, rivals judged by place on the floor
  (a joined map holds some places twice), a rigid match (band 0).

Reported per walk: median and 90th-percentile horizontal error of accepted matches (m), the share
of queries accepted, and the number of queries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from app.docs_sections import write_section
from estimator.dtw import resample_by_distance, subsequence_dtw
from estimator.hard_iron import fit_hard_iron
from estimator.magmap import MagneticMap, build_map
from estimator.matcher import MapMatcher, MatcherSettings
from estimator.quaternion import qmatrix_batch
from maps.formats.datasets import KOK, MAGNETIC_WALKS, recordings_dir
from maps.formats.public import MagneticWalk, read_kok

RZ_PLUS_90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""The iPad magnetometer frame → ARKit body frame (prepareData.m of the Kok repository)."""


@dataclass(frozen=True)
class KokSuiteSettings:
    revisit_radius_m: float = 1.0
    """A sample within this of an earlier one (horizontally) is over a place already visited."""
    revisit_gap_m: float = 5.0
    """… provided that earlier sample is at least this far back along the walk …"""
    revisit_max_crossing_deg: float | None = 45.0
    """… and (unless None) was walked along the same line, within this angle of parallel or
    antiparallel (a crossing is not a revisit)."""
    spacing_m: float = 0.1
    """Map and query resampling step."""
    self_calibrate: bool = True
    """Remove the iPad magnetometer's hard-iron offset, fitted on the walk's own readings and
    orientations (:func:`estimator.hard_iron.fit_hard_iron`; no positions), before levelling."""
    join_segments: bool = True
    """Carry each map segment on across its ends where the map's own geometry joins it to
    another stretch of the map (:func:`extend_segments`, ``window_m`` of map each way)."""
    matcher: MatcherSettings = MatcherSettings(
        respect_segments=True, rivals_by_position=True, band_m=0.0
    )
    """The matcher's defaults but for a map of several segments (the first passes are
    stretches of the walk that do not adjoin) and a rigid match (band 0: the query is
    resampled by the distance ARKit walked, good to a few cm, so one step of it is one step
    of the map, as the fusion's foot IMU; ``MatcherSettings.band_m``)."""


@dataclass(frozen=True)
class MethodResult:
    median_error_m: float | None
    p90_error_m: float | None
    accepted_share: float
    accepted: int
    queries: int

    def as_json(self) -> dict[str, Any]:
        def num(v: float | None) -> float | None:
            return None if v is None or not math.isfinite(v) else round(float(v), 4)

        return {"median_error_m": num(self.median_error_m), "p90_error_m": num(self.p90_error_m),
                "accepted_share": round(self.accepted_share, 4), "accepted": self.accepted,
                "queries": self.queries}  # fmt: skip


@dataclass(frozen=True)
class KokResult:
    name: str
    samples: int
    distance_m: float
    map_m: float
    lodestone: MethodResult
    anchor: MethodResult
    raw_field: MethodResult | None = None
    """Ablation: lodestone on the field levelled without removing the iPad's offset."""

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "samples": self.samples,
                               "distance_m": round(self.distance_m, 3),
                               "map_length_m": round(self.map_m, 3)}  # fmt: skip
        out.update(self.lodestone.as_json())
        out["anchor"] = self.anchor.as_json()
        if self.raw_field is not None:
            out["raw_field"] = self.raw_field.as_json()
        return out


def sensor_to_world(walk: MagneticWalk) -> np.ndarray:
    """(T, 3, 3) R(q) · Rz(+90°): the iPad magnetometer's axes in the ARKit world frame."""
    out: np.ndarray = np.einsum("nij,jk->nik", qmatrix_batch(walk.orientation), RZ_PLUS_90)
    return out


def levelled_field(walk: MagneticWalk, offset_ut: np.ndarray | None = None) -> np.ndarray:
    """The field (T, 3) µT in the ARKit world frame (z up): R(q) · Rz(+90°) · (m − offset)."""
    m = walk.mag_ut if offset_ut is None else walk.mag_ut - np.asarray(offset_ut)
    out: np.ndarray = np.einsum("nij,nj->ni", sensor_to_world(walk), m)
    return out


def walking_direction(position_m: np.ndarray, half_chord_m: float = 0.4) -> np.ndarray:
    """(T, 2) unit horizontal direction of travel: the chord from ``half_chord_m`` back to
    ``half_chord_m`` on along the walk; (0, 0) where the walker stood (no chord)."""
    xy = position_m[:, :2]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    lo = np.clip(np.searchsorted(arc, arc - half_chord_m, side="left"), 0, len(xy) - 1)
    hi = np.clip(np.searchsorted(arc, arc + half_chord_m, side="right") - 1, 0, len(xy) - 1)
    chord = xy[hi] - xy[lo]
    norm = np.linalg.norm(chord, axis=1, keepdims=True)
    out: np.ndarray = np.where(norm > 0.5 * half_chord_m, chord / np.maximum(norm, 1e-12), 0.0)
    return out


def later_pass(
    position_m: np.ndarray, radius_m: float, gap_m: float, max_crossing_deg: float | None = None
) -> np.ndarray:
    """(T,) bool: True where an earlier sample ≥ gap_m back along the walk is within radius_m
    and, with ``max_crossing_deg``, was walked along the same line (either way: the directions
    of travel within that angle of parallel or antiparallel). A path crossed at an angle is not
    walked again: a 1-D map holds the field along its line, not across it."""
    xy = position_m[:, :2]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    tree = cKDTree(xy)
    u = walking_direction(position_m)
    cos_min = -1.0 if max_crossing_deg is None else math.cos(math.radians(max_crossing_deg))
    out = np.zeros(xy.shape[0], dtype=bool)
    for i, near in enumerate(tree.query_ball_point(xy, radius_m)):
        # Where either stood still there is no direction to compare: any nearness counts.
        out[i] = any(
            j < i
            and arc[i] - arc[j] >= gap_m
            and (not (u[i].any() and u[j].any()) or abs(float(u[i] @ u[j])) >= cos_min)
            for j in near
        )
    return out


def extend_segments(
    mmap: MagneticMap, radius_m: float, extend_m: float, max_crossing_deg: float = 80.0
) -> MagneticMap:
    """The map with each segment carried on across its ends where the map itself says where
    it goes: a segment's last (first) sample within ``radius_m`` of a sample of the map walked
    along nearly the same line (within ``max_crossing_deg`` of parallel or antiparallel: wide,
    as a segment often ends in a turn, e.g. a loop closing at a corner; only a path crossed
    square on is not a way on) and not its own neighbour (≥ 2 ``radius_m`` along the
    segment) joins it at the nearest such sample, and the ``extend_m`` of map that follow
    (lead in) that sample, the way it was walked, are copied after (before) the segment. So a
    query that runs off a segment's end into a place mapped elsewhere (a loop closing on its
    start, an aisle rejoining the route) still finds one contiguous stretch to align with.
    From the map's own positions only; copies keep their position and field. A loop that
    closes exactly at a right-angled corner has no sample within that angle and stays open."""
    n = len(mmap)
    sp = mmap.spacing_m
    xy = mmap.position_m[:, :2]
    seg = mmap.segment
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(seg) != 0) + 1, [n]])
    u = walking_direction(mmap.position_m)
    cos_min = math.cos(math.radians(max_crossing_deg))
    k_ext = int(round(extend_m / sp))
    tree = cKDTree(xy)

    def stretch(at: int, forward: bool) -> list[int]:
        """Up to k_ext samples from ``at`` on (forward) or back, within its segment."""
        k = int(np.searchsorted(bounds, at, side="right")) - 1
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        idx = range(at, min(hi, at + k_ext)) if forward else range(at, max(lo - 1, at - k_ext), -1)
        return list(idx)

    def junction(end: int, k: int, outward: np.ndarray) -> list[int]:
        """Samples that carry segment k on past sample ``end`` walking ``outward``."""
        own_lo, own_hi = int(bounds[k]), int(bounds[k + 1])
        best: tuple[float, int, float] | None = None
        for j in tree.query_ball_point(xy[end], radius_m):
            if own_lo <= j < own_hi and abs(mmap.s_m[j] - mmap.s_m[end]) < 2.0 * radius_m:
                continue
            c = float(u[j] @ outward)
            if abs(c) < cos_min:
                continue
            d = float(np.linalg.norm(xy[j] - xy[end]))
            if best is None or d < best[0]:
                best = (d, j, c)
        if best is None:
            return []
        _, j, c = best
        return stretch(j, forward=c > 0)

    rows: list[int] = []
    labels: list[int] = []
    for k in range(len(bounds) - 1):
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        if not (u[lo].any() and u[hi - 1].any()):
            before, after = [], []
        else:
            before = junction(lo, k, -u[lo])[::-1]  # the lead-in, in walking order
            after = junction(hi - 1, k, u[hi - 1])
        part = before + list(range(lo, hi)) + after
        rows += part
        labels += [k] * len(part)
    r = np.asarray(rows, dtype=np.int64)
    return MagneticMap(
        sp * np.arange(r.shape[0], dtype=np.float64), mmap.position_m[r], mmap.b_ut[r],
        mmap.g5_ut_per_m[r], mmap.orientation[r], mmap.quality[r],
        np.asarray(labels, dtype=np.int64), sp,
    )  # fmt: skip


def _stats(errors: list[float], accepted: int, queries: int) -> MethodResult:
    e = np.asarray(errors)
    return MethodResult(
        float(np.median(e)) if e.size else None,
        float(np.percentile(e, 90)) if e.size else None,
        accepted / queries if queries else 0.0,
        accepted,
        queries,
    )


def evaluate_walk(
    walk: MagneticWalk,
    settings: KokSuiteSettings | None = None,
    trace: list[dict[str, Any]] | None = None,
) -> KokResult:
    """Both methods on one walk (see the module docstring). ``trace``, when given, receives
    one row per query: walked distance, sample index, our match (or None) and its error, the
    anchor's."""
    st = settings or KokSuiteSettings()
    ms = replace(st.matcher)
    T = min(walk.mag_ut.shape[0], walk.position_m.shape[0], walk.orientation.shape[0])
    pos = walk.position_m[:T]
    offset = None
    if st.self_calibrate:
        cut = replace(walk, mag_ut=walk.mag_ut[:T], orientation=walk.orientation[:T])
        offset = fit_hard_iron(cut.mag_ut, sensor_to_world(cut)).offset_ut
    field = levelled_field(walk, offset)[:T]
    q = walk.orientation[:T]
    xy = pos[:, :2]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    later = later_pass(pos, st.revisit_radius_m, st.revisit_gap_m, st.revisit_max_crossing_deg)
    first = ~later
    seg = np.cumsum(np.concatenate([[1], np.diff(first.astype(np.int64)) != 0])).astype(np.int64)
    mmap = build_map(pos[first], field[first], q[first], None, st.spacing_m, seg[first])

    # Stretches of later-pass samples; a query ends window_m into one, or later.
    stretch_start = np.full(T, -1)
    for i in range(T):
        if later[i]:
            stretch_start[i] = i if i == 0 or not later[i - 1] else stretch_start[i - 1]
    is_query = later & (arc - arc[np.maximum(stretch_start, 0)] >= ms.window_m - 1e-9)

    ours_err: list[float] = []
    ours_acc = 0
    match_map = mmap
    if st.join_segments:
        match_map = extend_segments(mmap, st.revisit_radius_m, ms.window_m)
    matcher = MapMatcher(replace(ms, match_every_m=0.0), match_map)
    feats = _features(field, ms.features)
    anchor_ref, anchor_scale = _anchor_reference(mmap)
    anchor_err: list[float] = []
    n_query = 0
    for i in range(T):
        if not later[i]:
            continue
        if stretch_start[i] == i:
            matcher.reset()
        m = matcher.update(float(arc[i]), feats[i])
        if not is_query[i]:
            continue
        n_query += 1
        if m is not None and m.accepted:
            ours_acc += 1
            ours_err.append(float(np.linalg.norm(m.xy_m - xy[i])))
        # The anchor on the same window.
        lo = int(np.searchsorted(arc, arc[i] - ms.window_m - 1e-9))
        lo = max(lo - 1, int(stretch_start[i]))
        _, qa = resample_by_distance(arc[lo : i + 1], _anchor_features(field[lo : i + 1]),
                                     st.spacing_m)  # fmt: skip
        qa = qa[-int(round(ms.window_m / st.spacing_m)) - 1 :] * anchor_scale
        r = subsequence_dtw(qa, anchor_ref)
        anchor_err.append(float(np.linalg.norm(mmap.xy_at(r.end) - xy[i])))
        if trace is not None:
            trace.append({"distance_m": float(arc[i]), "index": i, "match": m,
                          "anchor_error_m": anchor_err[-1],
                          "error_m": None if m is None else float(np.linalg.norm(m.xy_m - xy[i])),
                          "truth_xy_m": xy[i].copy()})  # fmt: skip
    return KokResult(
        walk.name, T, float(arc[-1]), float(mmap.s_m[-1]) if len(mmap) else 0.0,
        _stats(ours_err, ours_acc, n_query), _stats(anchor_err, len(anchor_err), n_query),
    )  # fmt: skip


def _features(field: np.ndarray, kind: str) -> np.ndarray:
    from estimator.mts import heading_free_features, oriented_features

    out: np.ndarray = heading_free_features(field) if kind == "heading_free" \
        else oriented_features(field)  # fmt: skip
    return out


def _anchor_features(field: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.column_stack([np.hypot(field[:, 0], field[:, 1]), field[:, 2]])
    return out


def _anchor_reference(mmap: MagneticMap) -> tuple[np.ndarray, np.ndarray]:
    ref = _anchor_features(mmap.b_ut)
    scale = 1.0 / np.maximum(ref.std(axis=0), 1e-12)
    return np.ascontiguousarray(ref * scale), scale


def kok_paths() -> dict[str, Path]:
    return {name: recordings_dir() / rel for name, rel in MAGNETIC_WALKS.items()}


def run_suite(settings: KokSuiteSettings | None = None) -> tuple[list[KokResult], list[str]]:
    """Every Kok walk that is present; the second list names the missing ones (and why)."""
    results, missing = [], []
    for name, path in kok_paths().items():
        if not path.exists():
            missing.append(f"SKIPPED {name}: not found at {path}; it comes from {KOK}")
            continue
        walk = read_kok(path)
        st = settings or KokSuiteSettings()
        r = evaluate_walk(walk, st)
        if st.self_calibrate:
            raw = evaluate_walk(walk, replace(st, self_calibrate=False)).lodestone
            r = replace(r, raw_field=raw)
        results.append(r)
    return results, missing


ANCHOR_MEDIANS_M = {"square": 0.24, "eight": 0.28, "library": 0.45}
"""Issue 4's figures for a plain global subsequence DTW on two heading-free components."""


def format_kok(results: list[KokResult]) -> str:
    lines = [
        "Magnetic map matching on Kok et al.'s walks: first pass = map, later passes = queries",
        f"{'walk':8s} {'dist m':>7s} {'map m':>6s} {'queries':>7s} | {'median m':>8s} "
        f"{'p90 m':>6s} {'accepted':>8s} | {'anchor med':>10s} {'p90':>6s} | {'issue anchor':>12s}",
    ]

    def f(v: float | None, w: int) -> str:
        return f"{'—':>{w}s}" if v is None else f"{v:{w}.3f}"

    for r in results:
        lines.append(
            f"{r.name:8s} {r.distance_m:7.1f} {r.map_m:6.1f} {r.lodestone.queries:7d} | "
            f"{f(r.lodestone.median_error_m, 8)} {f(r.lodestone.p90_error_m, 6)} "
            f"{100 * r.lodestone.accepted_share:7.1f}% | {f(r.anchor.median_error_m, 10)} "
            f"{f(r.anchor.p90_error_m, 6)} | {ANCHOR_MEDIANS_M.get(r.name, math.nan):12.2f}"
        )
    if any(r.raw_field is not None for r in results):
        note = (
            "ablation: lodestone on the field levelled without removing the iPad's offset "
            "(o turns with the iPad: a compass of the heading, not the place's field)"
        )
        lines += ["", note]
        for r in results:
            if r.raw_field is not None:
                a = r.raw_field
                lines.append(f"{r.name:8s} {'':7s} {'':6s} {a.queries:7d} | "
                             f"{f(a.median_error_m, 8)} {f(a.p90_error_m, 6)} "
                             f"{100 * a.accepted_share:7.1f}%")  # fmt: skip
    lines += [
        "",
        "lodestone: MapMatcher (oriented B in the floor frame, both directions, local search "
        "after a match, poor or ambiguous matches refused; segments kept apart, rivals by "
        "place, rigid match); errors of accepted matches.",
        "anchor: plain global subsequence DTW on |B_h| and B_z, every query answered (this run); "
        "'issue anchor' is the median issue 4 quotes for it.",
    ]
    return "\n".join(lines)


def write_kok_docs(path: Path, results: list[KokResult]) -> None:
    """Replace (or append) this suite's section of ``path``, leaving the rest as it is."""
    write_section(path, "lodestone evaluate --suite kok", [
        "## Magnetic map matching on real data (Kok et al.)", "",
        "Written by `lodestone evaluate --suite kok --write-docs docs/accuracy.md`.", "",
        "```", format_kok(results), "```", "",
        "Map = first pass over each place, queries = later passes (a sample is a later pass when "
        f"an earlier sample ≥ {KokSuiteSettings.revisit_gap_m} m back along the walk lies within "
        f"{KokSuiteSettings.revisit_radius_m} m of it and was walked along the same line, within "
        f"{KokSuiteSettings.revisit_max_crossing_deg}° of parallel either way; ARKit positions); "
        "map segments carried on across their ends where the map's geometry joins them (a loop "
        "closing); the field levelled as R(q)·Rz(+90°)·(m − o), o the iPad's hard-iron offset "
        "fitted on the walk's own readings and orientations (no positions); distance walked "
        "from the ARKit position increments.", "",
        "The anchor matches issue 4's square figure but not its eight and library ones under any "
        "construction tried (query 4–12 m, one or both directions, offset removed or not, "
        "revisit radius 0.5 or 1 m): most later passes of the library walk its aisles the other "
        "way, which a forward-only DTW cannot match (0.89 m with both directions). "
        "`bench/kok_queries.py --plain` runs it in 32 constructions (|B_h| or |B| with B_z, the "
        "map joined or not, one or both directions, offset removed or not, 4 or 8 m): the best "
        "are 0.23 m (square), 0.39 m (eight), 0.56 m (library).", "",
        "On the eight the accepted matches' error is mostly a shift of the floor, the same "
        "whatever the walker's heading: fitted as a shift plus parts along and across the way "
        "walked it is (−0.20, +0.20) m (0.28 m) + −0.09 m along; with the mean error vector "
        "taken out the median is 0.165 m. The first pass's ARKit positions sit that far from "
        "the later passes' (with the second pass as the map the mean shift is 0.12 m), so a "
        "matcher that found every place exactly would still show about 0.28 m there "
        "(`bench/kok_queries.py`, 'accepted error vectors').",
    ])  # fmt: skip


def run_kok_command(args: Any) -> int:
    """``lodestone evaluate --suite kok [--json] [--write-docs MD]``."""
    import json
    import sys

    results, missing = run_suite()
    for line in missing:
        print(line, file=sys.stderr)
    if not results:
        print(f"no Kok walks found under {recordings_dir()}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"suite": "kok", "runs": [r.as_json() for r in results]}, indent=2))
    else:
        print(format_kok(results))
    if args.write_docs:
        write_kok_docs(args.write_docs, results)
    return 0
