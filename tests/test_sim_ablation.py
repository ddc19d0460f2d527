"""The sim suite's ablation (issue 4, 'the ablation of Table 5 plus every improvement added')."""

from __future__ import annotations

from app.sim_suite import ablation_variants, format_sim
from estimator.fusion import FusionSettings


def test_the_row_marked_defaults_is_the_defaults_and_the_thesis_row_has_no_improvement() -> None:
    base = FusionSettings()
    rows = ablation_variants(base)
    (marked,) = [s for name, s in rows if name.endswith("(defaults)")]
    assert marked == base
    thesis = dict(rows)["IMU + MTS Kalman (thesis: foot attitude)"]
    assert thesis is not None
    assert thesis.mts_attitude == "foot"
    assert not thesis.turn_velocity_bias
    assert thesis.track_yaw_rate_m == 0.0
    assert not thesis.prior_match and not thesis.track_scale
    assert thesis.track_yaw_rate_m == 0.0
    assert thesis.matcher.offset_free_matches == 0


def test_the_ablation_table_keeps_its_columns_whatever_a_label_is_long() -> None:
    base = FusionSettings()
    table = [(name, [0.1, 0.2, 0.3]) for name, _ in ablation_variants(base)]
    table.append(("x" * 60, [0.4, 0.5, 0.6]))
    text = format_sim([], table)
    rows = [ln for ln in text.splitlines() if ln.endswith(("0.300", "0.600"))]
    assert len(rows) == len(table)
    assert len({len(ln) for ln in rows}) == 1  # every row's figures end in the same column
