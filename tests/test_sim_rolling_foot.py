"""The simulated foot that rolls over its toes and heel (``WalkerProfile.rolling_foot``): at the
end of stance the sensor turns about the toe's pivot and moves at ω × r; without it the foot is
still until it lifts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from estimator import Estimator
from estimator.quaternion import qmul
from estimator.sim.building import demo_building
from estimator.sim.gait import PROFILES, WalkerProfile, foot_state, quat_matrix
from estimator.sim.walk import SimulatedWalk, simulate_walk

BUILDING = demo_building()
ROLLING = replace(PROFILES["typical"], rolling_foot=True)


def _walk(profile: WalkerProfile, route: str = "R1", seed: int = 3) -> SimulatedWalk:
    return simulate_walk(BUILDING, route, profile, seed, "gx5", noiseless=True)


def _heel_off_times(w: SimulatedWalk, share: tuple[float, float]) -> np.ndarray:
    """Times within each stride's heel-off, at the given shares of it (after the first)."""
    p = w.plan
    H = p.heel_off_s[1:]
    t0 = p.t_move_s[1:] - H
    u = np.linspace(share[0], share[1], 5)
    return np.asarray((t0[:, None] + H[:, None] * u[None, :]).ravel())


def test_off_by_default_and_the_foot_still_until_it_lifts() -> None:
    assert not WalkerProfile().rolling_foot
    assert not any(p.rolling_foot for p in PROFILES.values())
    w = _walk(PROFILES["typical"])
    assert np.all(w.plan.heel_off_s == 0.0)
    # The last 0.08 s before each move (where a rolling foot would be turning): still.
    t = (w.plan.t_move_s[1:, None] - np.linspace(0.005, 0.08, 6)[None, :]).ravel()
    st = foot_state(w.plan, t)
    assert np.all(st.velocity_mps == 0.0)
    assert np.all(st.gyro_radps == 0.0)
    assert np.all(st.at_rest == 1.0)


def test_heel_off_sensor_speed_is_the_lever_arm_times_the_pitch_rate() -> None:
    w = _walk(ROLLING)
    p = w.plan
    assert np.all(p.heel_off_s[1:] > 0.05)
    t = _heel_off_times(w, (0.05, 0.99))
    st = foot_state(p, t)
    assert np.all(st.at_rest == 0.0), "a rolling foot is not at rest"
    # The sensor turns about a point fixed on the ground: v = R (ω × r), r the sensor from the
    # pivot in the sensor frame (R_mountᵀ toe_lever_m).
    R_m = quat_matrix(p.mount_q[None, :])[0]
    r_s = R_m.T @ np.asarray(ROLLING.toe_lever_m)
    R = quat_matrix(st.orientation)
    expected = np.einsum("nij,nj->ni", R, np.cross(st.gyro_radps, r_s))
    assert np.allclose(st.velocity_mps, expected, atol=1e-9)
    # A pitch about the foot's y axis, perpendicular to the arm: |v| = |ω| |r|.
    speed = np.linalg.norm(st.velocity_mps, axis=1)
    rate = np.linalg.norm(st.gyro_radps, axis=1)
    assert np.allclose(speed, rate * float(np.linalg.norm(ROLLING.toe_lever_m)), rtol=1e-9)
    # The pivot (the sensor less R r) does not move from where it was at the flat foot.
    pivot = st.position_m - np.einsum("nij,j->ni", R, r_s)
    s0 = foot_state(p, p.t_move_s[1:] - p.heel_off_s[1:])
    assert np.all(s0.at_rest == 1.0)
    pivot0 = s0.position_m - np.einsum("nij,j->ni", quat_matrix(s0.orientation), r_s)
    assert np.allclose(pivot.reshape(-1, 5, 3), pivot0[:, None, :], atol=1e-12)
    assert float(np.max(np.abs(st.position_m.reshape(-1, 5, 3)[:, -1] - s0.position_m))) > 0.005


def test_rolling_walk_signals_are_the_derivatives_of_the_pose() -> None:
    w = _walk(ROLLING, "R3", 4)
    t = w.truth.t_s[::5]
    h = 1e-6
    a, p, m = foot_state(w.plan, t), foot_state(w.plan, t + h), foot_state(w.plan, t - h)
    assert np.allclose((p.position_m - m.position_m) / (2 * h), a.velocity_mps, atol=1e-5)
    # The height's onset at each move's start grows as τ^2.2 (an acceleration ∝ τ^0.2, with or
    # without rolling): a central difference across that instant is off; leave it out.
    # The same holds for the toe-down lobe's onset at each heel-off's start.
    onsets = np.concatenate([w.plan.t_move_s, w.plan.t_move_s - w.plan.heel_off_s])
    edge = np.min(np.abs(t[:, None] - onsets[None, :]), axis=1) < 1e-4
    fd = (p.velocity_mps - m.velocity_mps) / (2 * h)
    assert np.allclose(fd[~edge], a.accel_mps2[~edge], atol=1e-3)
    assert edge.sum() <= 2
    dq = np.array(
        [qmul(x, y) for x, y in zip(m.orientation * np.array([1, -1, -1, -1]), p.orientation,
                                    strict=True)]
    )  # fmt: skip
    assert np.allclose(dq[:, 1:] * 2 / (2 * h), a.gyro_radps, atol=1e-4)


def test_rolling_foot_is_still_when_flat_and_keeps_the_footfalls() -> None:
    a, b = _walk(PROFILES["typical"]), _walk(ROLLING)
    assert np.array_equal(a.truth.footfall_xyz_m, b.truth.footfall_xyz_m)
    assert np.allclose(a.plan.footfall_t_s, b.plan.footfall_t_s, rtol=0.0, atol=1e-9)
    # Heel-off is the move's first part: the flat foot keeps its length.
    assert np.allclose(b.plan.t_move_s - b.plan.heel_off_s, a.plan.t_move_s, rtol=0, atol=1e-9)
    rest = b.truth.at_rest > 0.5
    assert np.all(b.samples.gyro_radps[rest] == 0.0)
    st = foot_state(b.plan, b.truth.t_s[rest])
    assert np.all(st.velocity_mps == 0.0)
    # The footfall rows compared against are flat-foot rows.
    assert np.all(b.truth.at_rest[b.truth.footfall_index.astype(int)] == 1.0)


@pytest.mark.parametrize("rolling", [False, True])
def test_where_the_stance_test_lets_go(rolling: bool) -> None:
    """The estimator's last stance row before each swing: on a rolling foot, inside heel-off,
    where the foot turns (noiseless: 1.45 rad/s, median; the shared logs 1.5–2.3 rad/s, median
    per log) and the sensor moves at |ω| |r| (0.10 m/s; the logs 0.09–0.17); on a still one, a
    few ms after the lift (the trailing test's lag), the sensor barely moving yet (the swing's
    onset is τ^3.2)."""
    w = _walk(ROLLING if rolling else PROFILES["typical"])
    poses = Estimator().run(w.samples)
    s = poses.stance.astype(np.int64)
    last = np.flatnonzero((s[:-1] == 1) & (s[1:] == 0))[1:]  # not the warm-up's
    t = w.truth.t_s[last]
    st = foot_state(w.plan, t)
    speed = np.linalg.norm(st.velocity_mps, axis=1)
    rate = np.linalg.norm(st.gyro_radps, axis=1)
    j = np.searchsorted(w.plan.t_move_s, t, side="right") - 1  # the move begun last
    lifted = (j >= 0) & (t < w.plan.t_move_s[j] + w.plan.move_s[j])
    if not rolling:
        assert np.all(speed[~lifted] == 0.0)
        assert np.all(rate[~lifted] == 0.0)
        assert float(np.median(speed)) < 0.03
        return
    assert lifted.mean() < 0.1
    lever = float(np.linalg.norm(ROLLING.toe_lever_m))
    assert float(np.mean(rate[~lifted] > 0.0)) > 0.9, "inside heel-off the foot turns"
    assert np.allclose(speed[~lifted], lever * rate[~lifted], rtol=1e-9)
    assert 1.0 < float(np.median(rate)) < 2.5
    assert 0.07 < float(np.median(speed)) < 0.18


def test_the_sim_suites_walker_switch() -> None:
    from app.sim_suite import parse_walker_overrides, walker_profile

    over = parse_walker_overrides(["rolling_foot=true", "toe_lever_m=-0.05,0,0.03"])
    assert over == {"rolling_foot": True, "toe_lever_m": (-0.05, 0.0, 0.03)}
    prof = walker_profile("cane", over)
    assert prof.rolling_foot and prof.name == "cane"
    assert prof.speed_mps == PROFILES["cane"].speed_mps
    assert walker_profile("brisk") == PROFILES["brisk"]
    for bad in ("rolling_foot=maybe", "no_such_field=1", "rolling_foot"):
        with pytest.raises(ValueError):
            parse_walker_overrides([bad])
