"""The DTW matches the fused estimator makes on a past session (for replay): its own decisions.

The live hub runs the IMU estimator (``estimator.Estimator``): no match is made while a session
streams, so neither the bus nor the database holds match diagnostics. For a past session the
fused estimator itself (:class:`estimator.fusion.FusedEstimator`, default settings, start
unknown) is run here on the session's stored raw batches, one batch at a time as they arrived,
once per edge of the floor that has a map (its current version, B only as the simulated suite
matches: ``app.sim_suite.route_map``, ``with_tensor=False``). Nothing is matched here: every row
is one of the estimator's own match records (``FusedEstimator.matches``: cost, confidence,
accepted, reason, search), stamped with the device time of the batch whose push made it (when
the estimator decided), and what the fusion then did with it, from the change of its counters
(``diagnostics()``) over that push: ``fused``, ``gated`` (refused by the innovation gate),
``placing`` (an unknown start being fitted) or ``refused`` (by the matcher).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from maps import repository as repo
from maps.arrays import unpack_arrays
from maps.errors import NotFoundError


@dataclass(frozen=True)
class MatchRow:
    """One match attempt of the estimator: session time s (from the session's first sample) of
    the batch that made it, the estimator's walked distance m, the edge whose map it ran with,
    the matched arc length s_m / floor position on it, and the match's own figures."""

    t_s: float
    distance_m: float
    edge_id: int
    s_m: float
    xy_m: tuple[float, float]
    mean_cost: float
    confidence: float
    accepted: bool
    reason: str
    search: str = ""
    outcome: str = ""  # fused, gated, placing, accepted (several in one push), refused


@dataclass(frozen=True)
class MatchReport:
    rows: list[MatchRow]
    edges_with_maps: list[int]
    max_mean_cost: float
    t0_s: float
    diagnostics: dict[int, dict[str, float]] = dataclasses.field(default_factory=dict)
    """Per edge: the fused estimator's ``diagnostics()`` at the session's end."""

    def best_per_step(self) -> list[MatchRow]:
        """At each batch that made matches, the lowest-cost attempt over the edges — accepted
        ones first."""
        by_t: dict[float, MatchRow] = {}
        for r in self.rows:
            cur = by_t.get(r.t_s)
            if cur is None or (r.accepted, -r.mean_cost) > (cur.accepted, -cur.mean_cost):
                by_t[r.t_s] = r
        return [by_t[t] for t in sorted(by_t)]


def floor_maps(db: Any, floor_id: int) -> dict[int, MagneticMap]:
    """The current map of every edge on the floor that has one."""
    f = repo.get_floor(db, floor_id)
    out = {}
    for e in repo.list_edges(db, f.building_id, floor_id=floor_id):
        try:
            row = repo.get_map_version(db, e.id)
            out[e.id] = MagneticMap.from_arrays(repo.map_arrays(row))
        except (NotFoundError, ValueError, KeyError):
            continue
    return out


def b_only(mm: MagneticMap) -> MagneticMap:
    """The map without its tensor (G at w = 1 cm is dominated by the BMC050's noise)."""
    return dataclasses.replace(mm, g5_ut_per_m=np.full_like(mm.g5_ut_per_m, np.nan))


def session_batches(db: Any, session_id: int) -> list[Any]:
    """The session's stored raw batches as ``Samples``, in sequence order (as they arrived)."""
    from web.survey_rec import samples_of

    out: list[Any] = []
    after = -1
    while True:
        chunks = repo.list_raw_chunks(db, session_id, after_seq=after)
        if not chunks:
            return out
        out += [samples_of(unpack_arrays(c.data)) for c in chunks]
        after = chunks[-1].seq


def estimator_matches(fe: FusedEstimator, batches: list[Any], t0_s: float,
                      edge_id: int) -> list[MatchRow]:  # fmt: skip
    """Push ``batches`` into ``fe`` one by one; every match record it makes, as a row."""
    rows: list[MatchRow] = []
    for b in batches:
        n0, c0 = len(fe.matches), fe.diagnostics()
        fe.push(b)
        new, c1 = fe.matches[n0:], fe.diagnostics()
        fused, gated = c1["fused"] - c0["fused"], c1["gated"] - c0["gated"]
        n_acc = sum(m.accepted for m in new)
        for m in new:
            if not m.accepted:
                outcome = "refused"
            elif fused == n_acc or gated == n_acc or fused + gated == 0:
                outcome = "fused" if fused else "gated" if gated else "placing"
            else:  # several accepted in one push, some fused and some gated: which is unknown
                outcome = "accepted"
            rows.append(MatchRow(float(b.t_s[-1]) - t0_s, m.distance_m, edge_id, m.s_m,
                                 (float(m.xy_m[0]), float(m.xy_m[1])), m.mean_cost,
                                 m.confidence, m.accepted, m.reason, m.search,
                                 outcome))  # fmt: skip
    return rows


def session_matches(db: Any, session_id: int, floor_id: int,
                    settings: FusionSettings | None = None) -> MatchReport:  # fmt: skip
    """The fused estimator's matches on a stored session, once per edge map of the floor."""
    st = settings or FusionSettings()
    maps = floor_maps(db, floor_id)
    batches = session_batches(db, session_id)
    t0 = float(batches[0].t_s[0]) if batches else 0.0
    rows: list[MatchRow] = []
    diags: dict[int, dict[str, float]] = {}
    for edge_id, mm in sorted(maps.items()):
        fe = FusedEstimator(st, b_only(mm))  # start unknown: heading-free, global search
        rows += estimator_matches(fe, batches, t0, edge_id)
        diags[edge_id] = fe.diagnostics()
    return MatchReport(rows, sorted(maps), st.matcher.max_mean_cost, t0, diags)
