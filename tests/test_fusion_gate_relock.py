"""FusedEstimator's gate re-lock (``gate_relock_matches``): an uncertain filter that has drifted
off gates every true match; a run of gated matches that agree with each other on the floor is
fused past the gate, a run that does not agree, or a confident filter, never is."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from estimator.matcher import Match
from tests.fusion_support import short_map

MAP = short_map()


def _match(mmap: MagneticMap, d_m: float, s_m: float) -> Match:
    index = float(np.interp(s_m, mmap.s_m, np.arange(len(mmap))))
    return Match(d_m, index, s_m, mmap.xy_at(index), 1, 0.01, 0.9, "prior", True, "",
                 std_m=0.05)  # fmt: skip


def _drifted(std_m: float = 1.5, **kw: Any) -> FusedEstimator:
    """A filter at the map's sample 200 with a 1-sigma ``std_m`` (uncertain above 0.5 m); each
    match goes straight to the gate (``relock_matches`` 1: the gate's re-lock alone)."""
    xy = MAP.xy_at(200.0)
    kw = {"relock_matches": 1, **kw}
    fe = FusedEstimator(replace(FusionSettings(), **kw), MAP, None, (xy[0], xy[1], 0.0))
    assert fe.filter is not None
    fe.filter.C[0, 0] = fe.filter.C[2, 2] = std_m**2
    return fe


def _walk_on(fe: FusedEstimator, s0_m: float, steps: list[float]) -> None:
    """Matches 1 m of walking apart, at s0 + each step's cumulative place along the map."""
    s = s0_m
    for k, ds in enumerate(steps):
        s += ds
        fe._fuse_match(_match(MAP, 10.0 + k, s), 10.0 + k)


def _far_s() -> float:
    """A place along the map ≥ 8 m from sample 200 on the floor, on a straight stretch."""
    xy0 = MAP.xy_at(200.0)
    for i in range(len(MAP) - 40):
        xy = MAP.position_m[i : i + 40, :2]
        far = bool(np.all(np.linalg.norm(xy - xy0, axis=1) > 8.0))
        # Straight: 4 m along the map is 4 m on the floor.
        chord = float(np.linalg.norm(xy[-1] - xy[0]))
        if far and abs(chord - (MAP.s_m[i + 39] - MAP.s_m[i])) < 0.05:
            return float(MAP.s_m[i])
    raise AssertionError("the short map has no straight stretch 8 m from sample 200")


def test_agreeing_gated_matches_are_fused_past_the_gate_after_the_run() -> None:
    s0 = _far_s()
    off = _drifted()
    _walk_on(off, s0, [0.0, 1.0, 1.0, 1.0])
    assert off._counts["fused"] == 0 and off._counts["gated"] == 4  # off: all gated
    fe = _drifted(gate_relock_matches=3)
    assert fe.filter is not None
    before = fe.filter.position_m.copy()
    _walk_on(fe, s0, [0.0, 1.0, 1.0])
    assert fe._counts["gated"] == 2 and fe._counts["fused"] == 1
    assert fe._counts["gate_overruled"] == 1
    target = MAP.xy_at(float(np.interp(s0 + 2.0, MAP.s_m, np.arange(len(MAP)))))
    after = fe.filter.position_m
    assert np.linalg.norm(after - target) < 0.5 * np.linalg.norm(before - target)


def test_disagreeing_runs_and_a_confident_filter_are_never_overruled() -> None:
    s0 = _far_s()
    jumpy = _drifted(gate_relock_matches=3)
    _walk_on(jumpy, s0, [0.0, 2.5, -2.0, 2.5, -2.0])  # 1 m walked, the places jump about
    assert jumpy._counts["fused"] == 0 and "gate_overruled" not in jumpy._counts
    sure = _drifted(std_m=0.2, gate_relock_matches=3)  # not uncertain: the gate holds
    _walk_on(sure, s0, [0.0, 1.0, 1.0, 1.0])
    assert sure._counts["fused"] == 0 and sure._counts["gated"] == 4


def test_the_gated_run_survives_snapshot_and_restore() -> None:
    s0 = _far_s()
    fe = _drifted(gate_relock_matches=3)
    _walk_on(fe, s0, [0.0, 1.0])
    back = FusedEstimator.restore(fe.snapshot())
    assert list(back._gated) == list(fe._gated) and len(back._gated) == 2
    back._fuse_match(_match(MAP, 12.0, s0 + 2.0), 12.0)
    assert back._counts["gate_overruled"] == 1
