"""The sim suite's ablation (issue 4, 'the ablation of Table 5 plus every improvement added')."""

from __future__ import annotations

from app.sim_suite import ablation_variants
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
    assert not thesis.prior_match and not thesis.track_scale
