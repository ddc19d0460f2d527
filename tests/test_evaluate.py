"""`lodestone evaluate`: the JSON contract, and the accuracy bars of issue 2 on the real logs.

One set of default settings for every recording. Bars not yet met are strict xfails that
state the shortfall: they fail loudly the day the estimator meets them, so the marker goes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.cli import main
from app.evaluation import ablation_variants, evaluate_recording
from estimator import EstimatorSettings
from estimator.evaluate import errors_against_footfalls
from maps.formats.recording import write_recording
from tests.conftest import shared_recording

KEYS = {
    "name", "samples", "duration_s", "distance_m", "final_error_m", "mean_error_m",
    "loop_closure_m", "seconds", "path_ratio",
}  # fmt: skip


def _loop(name: str) -> float:
    r = evaluate_recording(shared_recording(name), EstimatorSettings())
    assert r.loop_closure_m is not None
    return r.loop_closure_m


def _final_percent(name: str) -> float:
    r = evaluate_recording(shared_recording(name), EstimatorSettings())
    assert r.final_error_percent is not None
    return r.final_error_percent


@pytest.mark.xfail(strict=True, reason="loop closure 0.116 m on short_walk, bar 0.082 m")
def test_short_walk_loop_closure() -> None:
    assert _loop("short_walk") <= 0.082


def test_long_walk_loop_closure() -> None:
    assert _loop("long_walk") <= 0.421


@pytest.mark.parametrize("n", [31, 32, 33])
def test_sensorconnect_final_error_within_one_percent(n: int) -> None:
    assert _final_percent(f"SensorConnectData_{n}") <= 1.0


@pytest.mark.xfail(strict=True, reason="2.7 % on SensorConnectData_34 (varying pace), bar 1 %")
def test_sensorconnect_34_final_error() -> None:
    assert _final_percent("SensorConnectData_34") <= 1.0


def test_sensorconnect_35_fast_pace() -> None:
    assert _final_percent("SensorConnectData_35") <= 5.0


def test_the_thesis_threshold_fails_where_shoe_holds() -> None:
    """The baseline stance test loses the fast walker; the default detector does far better."""
    from dataclasses import replace

    rec = shared_recording("SensorConnectData_35")
    base = EstimatorSettings()
    thesis_stance = replace(base.stance, detector="threshold", max_airborne_s=0.0)
    thesis = evaluate_recording(rec, base.with_(stance=thesis_stance))
    ours = evaluate_recording(rec, base)
    assert thesis.final_error_percent is not None and ours.final_error_percent is not None
    assert ours.final_error_percent < 0.25 * thesis.final_error_percent


def test_evaluate_json_on_a_csv_recording(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = shared_recording("SensorConnectData_34")
    path = tmp_path / "walk.csv"
    write_recording(path, rec.samples, {"mts_baseline_m": 0.01})
    assert rec.truth is not None
    truth = tmp_path / "walk.truth.csv"
    with truth.open("w") as f:
        f.write("t,x,y\n")
        for t, (x, y, _z) in zip(rec.truth.t_s, rec.truth.position_m, strict=True):
            f.write(f"{float(t)!r},{float(x)!r},{float(y)!r}\n")
    assert main(["evaluate", str(path), "--truth", str(truth), "--json", "--no-ablation"]) == 0
    out = json.loads(capsys.readouterr().out)
    (run,) = out["runs"]
    assert set(run) == KEYS
    assert run["samples"] == len(rec.samples)
    # The truth given by time must give the same figure as the stride indices do.
    direct = evaluate_recording(rec, EstimatorSettings())
    assert direct.final_error_m is not None
    assert run["final_error_m"] == pytest.approx(direct.final_error_m, abs=0.05)
    assert run["loop_closure_m"] is None


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    angle=st.floats(-math.pi, math.pi),
    scale=st.floats(0.5, 2.0),
)
def test_path_ratio_sees_scale_and_nothing_else(seed: int, angle: float, scale: float) -> None:
    """The stride-length diagnostic: a rotated, shifted copy of the truth has ratio 1, a scaled
    one the scale, whatever the alignment on the first footfalls does."""
    truth = np.cumsum(np.random.default_rng(seed).normal(size=(12, 2)), axis=0)
    c, s = math.cos(angle), math.sin(angle)
    moved = truth @ np.array([[c, s], [-s, c]]) + np.array([3.0, -7.0])
    assert errors_against_footfalls(moved, truth).path_ratio == pytest.approx(1.0, rel=1e-9)
    scaled = errors_against_footfalls(scale * moved, truth).path_ratio
    assert scaled == pytest.approx(scale, rel=1e-9)


def test_ablation_adds_each_improvement_up_to_the_defaults() -> None:
    """The cumulative rows of the ablation must end at the defaults (an improvement added to the
    defaults without its row would hide in every row above), and the thesis rows must carry
    none of our stance gates."""
    base = EstimatorSettings()
    rows = ablation_variants(base)
    names = [n for n, _ in rows]
    last_ours = rows[names.index("defaults") - 1][1]
    assert last_ours == base
    thesis = dict(rows)["ZUPT (thesis threshold stance)"].stance
    assert thesis.detector == "threshold"
    assert math.isinf(thesis.max_implied_tilt_rad)
    assert math.isinf(thesis.max_stance_peak_fraction)
