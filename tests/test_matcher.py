"""The reference map (build, features, serialisation), the streaming matcher (forward, backward,
unknown start, refusal of ambiguous matches) and the Table 2 position filter."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimator.magmap import MagneticMap, build_map
from estimator.matcher import MapMatcher, Match, MatcherSettings
from estimator.mts import heading_free_features, oriented_features
from estimator.position import PositionFilter, PositionFilterSettings
from estimator.quaternion import qabout_z
from estimator.sim.field import Dipole, FieldModel

rng0 = np.random.default_rng(20)
# A corridor 40 m long along x, with steel and radiators beside it at irregular places.
FIELD = FieldModel(sources=tuple(
    Dipole((float(x), float(rng0.choice([-1.2, 1.3])), float(rng0.uniform(0.0, 1.5))),
           tuple(float(v) for v in rng0.normal(scale=8.0, size=3)))  # type: ignore[arg-type]
    for x in np.sort(rng0.uniform(-2.0, 42.0, size=30))
))  # fmt: skip


def _walk(x0: float, x1: float, step_m: float, seed: int, lateral_m: float = 0.0):  # type: ignore[no-untyped-def]
    """Positions along the corridor from x0 to x1 (either way), field in the floor frame."""
    rng = np.random.default_rng(seed)
    n = int(abs(x1 - x0) / step_m) + 1
    x = np.linspace(x0, x1, n)
    y = lateral_m + 0.01 * rng.normal(size=n)
    pos = np.column_stack([x, y, np.full(n, 1.0)])
    B, G = FIELD.field_and_gradient(pos)
    yaw = 0.0 if x1 > x0 else math.pi
    q = np.tile(qabout_z(yaw), (n, 1))
    return pos, B + 0.05 * rng.normal(size=B.shape), G, q


def _map(with_g: bool = True) -> MagneticMap:
    pos, B, G, q = _walk(0.0, 40.0, 0.13, 1)
    return build_map(pos, B, q, G if with_g else None, spacing_m=0.1)


def test_build_map_resamples_by_arc_length_and_round_trips() -> None:
    m = _map()
    assert m.spacing_m == 0.1
    np.testing.assert_allclose(np.diff(m.s_m), 0.1, atol=1e-9)
    assert m.s_m[-1] == pytest.approx(40.0, abs=0.3)
    assert m.has_tensor and m.features("oriented").shape == (len(m), 8)
    assert m.features("heading_free").shape == (len(m), 6)
    assert m.features("rotation_free").shape == (len(m), 3)
    with pytest.raises(ValueError, match="unknown feature kind"):
        m.features("upside_down")  # type: ignore[arg-type]
    # The field at the resampled positions is close to the exact field there.
    B_true, _ = FIELD.field_and_gradient(m.position_m)
    assert np.median(np.abs(m.b_ut - B_true)) < 0.3
    m2 = MagneticMap.from_arrays(m.to_arrays())
    for k, v in m.to_arrays().items():
        np.testing.assert_array_equal(m2.to_arrays()[k], v)
    # In the survey's sensor frame and back (Eq. 29 and its inverse).
    Bs, Gs = m.in_sensor_frame()
    np.testing.assert_allclose(np.linalg.norm(Bs, axis=1), np.linalg.norm(m.b_ut, axis=1))
    with pytest.raises(ValueError, match="lack"):
        MagneticMap.from_arrays({"s_m": m.s_m})
    with pytest.raises(ValueError, match="long enough"):
        build_map(np.zeros((3, 3)), np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))


def test_segments_continue_arc_length() -> None:
    pos, B, G, q = _walk(0.0, 20.0, 0.1, 2)
    seg = (pos[:, 0] > 10.0).astype(np.int64)
    m = build_map(pos, B, q, G, segment=seg)
    assert set(m.segment.tolist()) == {0, 1}
    assert np.all(np.diff(m.s_m) > 0)


def _run(matcher: MapMatcher, pos: np.ndarray, feats: np.ndarray) -> list[tuple[float, Match]]:
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1))])
    out = []
    for i in range(pos.shape[0]):
        m = matcher.update(float(arc[i]), feats[i])
        if m is not None:
            out.append((float(np.linalg.norm(m.xy_m - pos[i, :2])), m))
    return out


@pytest.mark.parametrize("kind", ["oriented", "heading_free"])
@pytest.mark.parametrize("backwards", [False, True])
def test_a_walk_matches_its_map_either_way_from_an_unknown_start(
    kind: str, backwards: bool
) -> None:
    mmap = _map()
    x0, x1 = (33.0, 8.0) if backwards else (6.0, 31.0)
    pos, B, G, q = _walk(x0, x1, 0.11, 3, lateral_m=0.1)
    feats = heading_free_features(B, G) if kind == "heading_free" else oriented_features(B, G)
    matcher = MapMatcher(MatcherSettings(features=kind), mmap)  # type: ignore[arg-type]
    results = _run(matcher, pos, feats)
    assert results, "no match was attempted"
    first = results[0][1]
    assert first.search == "global"
    accepted = [(e, m) for e, m in results if m.accepted]
    assert len(accepted) >= 0.9 * len(results)
    errors = np.array([e for e, _ in accepted])
    # The walk is 0.1 m beside the survey's line, so 0.1 m is the floor. Heading-free features
    # (no direction of B) tell places apart less sharply than oriented ones.
    median_bar, max_bar = (0.15, 0.5) if kind == "oriented" else (0.25, 1.5)
    assert np.median(errors) < median_bar and errors.max() < max_bar
    assert all(m.direction == (-1 if backwards else 1) for _, m in accepted)
    assert any(m.search == "local" for _, m in accepted)


def test_backwards_needs_both_directions() -> None:
    mmap = _map()
    pos, B, G, q = _walk(33.0, 8.0, 0.11, 4)
    feats = oriented_features(B, G)
    one_way = MapMatcher(MatcherSettings(both_directions=False), mmap)
    errs = [e for e, m in _run(one_way, pos, feats) if m.accepted]
    both = MapMatcher(MatcherSettings(), mmap)
    res2 = _run(both, pos, feats)
    errs2 = [e for e, m in res2 if m.accepted]
    assert len(errs2) >= 0.9 * len(res2) and np.median(errs2) < 0.15
    assert len(errs) < 0.2 * len(errs2) or np.median(errs) > 1.0


def test_ambiguous_and_poor_matches_are_refused() -> None:
    # A map whose field repeats every 5 m: any 4 m window fits several places.
    s = np.arange(0.0, 40.0, 0.1)
    pos = np.column_stack([s, np.zeros_like(s), np.ones_like(s)])
    b = np.column_stack(
        [np.sin(2 * np.pi * s / 5.0), np.cos(2 * np.pi * s / 5.0), -np.ones_like(s)]
    )
    q = np.tile([1.0, 0.0, 0.0, 0.0], (s.shape[0], 1))
    mmap = build_map(pos, 10.0 * b, q)
    matcher = MapMatcher(MatcherSettings(), mmap)
    out = _run(matcher, pos[100:200], oriented_features(10.0 * b[100:200]))
    assert out and not any(m.accepted for _, m in out)
    assert all(m.reason.startswith("ambiguous") for _, m in out)
    # A field unlike anything on the map: poor.
    rng = np.random.default_rng(5)
    noise = np.cumsum(rng.normal(size=(100, 3)), axis=0) * 5.0
    out = _run(MapMatcher(MatcherSettings(), mmap), pos[100:200], noise)
    assert out and all(not m.accepted for _, m in out)
    assert any(m.reason.startswith("poor") for _, m in out)


def test_a_prior_match_is_the_likelihood_as_a_measurement() -> None:
    """With the filter's prior (set_prior), a match reports the likelihood of its cost profile
    as a Gaussian measurement: near the truth with a small std on a distinct field, even when
    the prior is 1.5 m off; the prior divided out (the measurement does not sit on the prior);
    refused as uninformative where the field repeats within the prior."""
    mmap = _map(with_g=False)
    pos, B, _, _ = _walk(6.0, 31.0, 0.11, 3, lateral_m=0.1)
    feats = oriented_features(B)
    st = MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0)
    matcher = MapMatcher(st, mmap)
    errs, stds = [], []
    for i, p in enumerate(pos):
        d = float(p[0] - pos[0, 0])
        if matcher.due(d):
            true_index = (p[0] - mmap.position_m[0, 0]) / mmap.spacing_m
            matcher.set_prior(true_index + 15.0, 1, 1.0)  # 1.5 m ahead of the truth, σ 1 m
        m = matcher.update(d, feats[i])
        if m is not None:
            assert m.search == "prior"
            if m.accepted:
                errs.append(abs(m.xy_m[0] - p[0]))
                stds.append(m.std_m)
    assert len(errs) > 20
    assert np.median(errs) < 0.15 and max(errs) < 0.5
    assert np.median(stds) < 0.3
    # A field that repeats every 2 m: within a 3 m prior the profile has several equal minima.
    s = np.arange(0.0, 40.0, 0.1)
    pos2 = np.column_stack([s, np.zeros_like(s), np.ones_like(s)])
    b = 10.0 * np.column_stack(
        [np.sin(2 * np.pi * s / 2.0), np.cos(2 * np.pi * s / 2.0), -np.ones_like(s)]
    )
    rep = build_map(pos2, b, np.tile([1.0, 0.0, 0.0, 0.0], (s.shape[0], 1)))
    matcher = MapMatcher(st, rep)
    out = []
    for i in range(100, 300):
        d = float(s[i] - s[100])
        if matcher.due(d):
            matcher.set_prior(float(i), 1, 3.0)
        m = matcher.update(d, oriented_features(b[i : i + 1])[0])
        if m is not None:
            out.append(m)
    assert out and not any(m.accepted for m in out)
    assert all(m.reason.startswith("uninformative") for m in out)
    with pytest.raises(ValueError, match="std_m"):
        matcher.set_prior(10.0, 1, 0.0)
    with pytest.raises(ValueError, match="direction"):
        matcher.set_prior(10.0, 0, 1.0)


def test_a_device_offset_is_learnt_under_a_confident_prior() -> None:
    """A walker's MTS reading B_z 1.5 µT above the survey's (two calibrated devices differ by
    about that): under a confident prior the matcher learns the offset and removes it."""
    mmap = _map(with_g=False)
    pos, B, _, _ = _walk(6.0, 36.0, 0.11, 3, lateral_m=0.1)
    feats = oriented_features(B + np.array([0.0, 0.0, 1.5]))
    matcher = MapMatcher(MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0), mmap)
    for i, p in enumerate(pos):
        d = float(p[0] - pos[0, 0])
        if matcher.due(d):
            matcher.set_prior((p[0] - mmap.position_m[0, 0]) / mmap.spacing_m, 1, 0.3)
        matcher.update(d, feats[i])
    np.testing.assert_allclose(matcher.feature_offset, [0.0, 0.0, 1.5], atol=0.3)
    off = MapMatcher(MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0,
                                     offset_gain=0.0), mmap)  # fmt: skip
    for i, p in enumerate(pos):
        off.update(float(p[0] - pos[0, 0]), feats[i])
    np.testing.assert_array_equal(off.feature_offset, np.zeros(3))


def _ramp_map_and_walk(offset_ut: float):  # type: ignore[no-untyped-def]
    """A corridor whose B_z climbs 0.5 µT/m with a bump and a dip on it (x 0-40 m), and a walk
    along it (x 2-30 m) whose device reads B_z ``offset_ut`` above the map."""

    def field(x: np.ndarray) -> np.ndarray:
        bz = (40.0 + 0.5 * x + 3.0 * np.exp(-0.5 * ((x - 14.0) / 0.8) ** 2)
              - 2.0 * np.exp(-0.5 * ((x - 22.0) / 1.0) ** 2))  # fmt: skip
        return np.column_stack([np.full_like(x, 20.0), np.full_like(x, 5.0), bz])

    x = np.arange(0.0, 40.0 + 1e-9, 0.05)
    pos = np.column_stack([x, np.zeros_like(x), np.ones_like(x)])
    mmap = build_map(pos, field(x), np.tile(qabout_z(0.0), (x.size, 1)), None, spacing_m=0.1)
    xw = np.arange(2.0, 30.0, 0.11)
    return mmap, xw, oriented_features(field(xw) + np.array([0.0, 0.0, offset_ut]))


def _prior_matches(settings: MatcherSettings, offset_ut: float) -> list[tuple[float, Match]]:
    """(true map arc, match) of every prior match of ``_ramp_map_and_walk``'s walk, the prior
    at the truth, 1 m."""
    mmap, xw, feats = _ramp_map_and_walk(offset_ut)
    m = MapMatcher(settings, mmap)
    out = []
    for i, x in enumerate(xw):
        d = float(x - xw[0])
        s_true = float(x - mmap.position_m[0, 0])
        if m.due(d):
            m.set_prior(s_true / mmap.spacing_m, 1, 1.0)
        got = m.update(d, feats[i])
        if got is not None:
            out.append((s_true, got))
    return out


def test_an_unlearnt_device_offset_does_not_slide_the_first_matches_along_a_slope() -> None:
    """A device 1 µT off the map on a field that climbs 0.5 µT/m: before the offset is learnt
    the rigid fit would slide 2 m along the slope to meet the level (at a sigma of 0.2 m);
    with each place's own offset removed (``offset_free_matches``) the shape places every
    accepted match within its sigma, and the offset is still learnt."""
    rigid = MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0)
    assert rigid.offset_free_matches > 0
    got = _prior_matches(rigid, 1.0)
    acc = [(s, m) for s, m in got if m.accepted]
    assert len(acc) >= 0.8 * len(got)
    for s, m in acc:
        assert abs(m.s_m - s) <= max(1.5 * m.std_m, 0.05), (s, m.s_m, m.std_m)
    assert max(abs(m.s_m - s) for s, m in acc[-10:]) < 0.05
    # A window on the slope alone says nothing of its place once its level is free: refused.
    assert all(not m.accepted for s, m in got if s < 12.0 - 0.5)
    # The level kept (as before): the first matches metres off at a sigma of 0.2 m.
    level = _prior_matches(replace(rigid, offset_free_matches=0), 1.0)
    worst = max(level, key=lambda t: abs(t[1].s_m - t[0]))
    assert worst[1].accepted and worst[1].s_m - worst[0] > 1.5 and worst[1].std_m < 0.3
    # No offset: the same places either way, to a few cm.
    for (s, a), (_, b) in zip(_prior_matches(rigid, 0.0)[6:],
                              _prior_matches(replace(rigid, offset_free_matches=0), 0.0)[6:],
                              strict=True):  # fmt: skip
        assert abs(a.s_m - s) < 0.05 and abs(b.s_m - s) < 0.05


def test_the_rigid_profile_is_the_banded_dtws_at_band_0() -> None:
    """``MapMatcher._rigid`` without the mean removed is ``banded_subsequence_dtw``'s band-0
    profile (the matcher's ``_align``), and with it, the same profile of each window's
    residual less its mean (brute force, per end)."""
    mmap = _map(with_g=False)
    m = MapMatcher(MatcherSettings(band_m=0.0), mmap)
    rng = np.random.default_rng(5)
    for _ in range(5):
        n = int(rng.integers(5, 60))
        lo = int(rng.integers(0, len(mmap) - n - 1))
        hi = int(rng.integers(lo + n, min(len(mmap), lo + n + 150) + 1))
        a = int(rng.integers(lo, hi - n + 1))
        q = m._ref[a : a + n] + rng.normal(scale=0.3, size=(n, 3)) + rng.normal(size=3)
        plain, own = m._rigid(q, (lo, hi), demean=False), m._rigid(q, (lo, hi), demean=True)
        ref = m._align(q, (lo, hi), 20)
        np.testing.assert_allclose(plain.profile, ref.profile, rtol=1e-9, atol=1e-9)
        assert (plain.start, plain.end) == (ref.start, ref.end)
        for b in range(lo + n - 1, hi):
            r = q - m._ref[b - n + 1 : b + 1]
            r = r - r.mean(axis=0)
            assert own.profile[b - lo] == pytest.approx(float(np.sum(r * r @ m._weights)))
        assert np.all(np.isinf(own.profile[: n - 1]))


def test_matcher_input_errors() -> None:
    mmap = _map(with_g=False)
    m = MapMatcher(MatcherSettings(), mmap)
    with pytest.raises(ValueError, match="entries"):
        m.update(0.0, np.zeros(8))
    m.update(1.0, np.zeros(3))
    with pytest.raises(ValueError, match="backwards"):
        m.update(0.5, np.zeros(3))
    assert m.update(2.0, np.full(3, np.nan)) is None
    with pytest.raises(ValueError, match="non-finite"):
        MapMatcher(MatcherSettings(features="heading_free"), MagneticMap(
            mmap.s_m, mmap.position_m, np.full_like(mmap.b_ut, np.nan), mmap.g5_ut_per_m,
            mmap.orientation, mmap.quality, mmap.segment, mmap.spacing_m))  # fmt: skip


# ------------------------------------------------------------------ position filter (Table 2)


def test_position_filter_dead_reckons_and_removes_a_velocity_bias() -> None:
    rng = np.random.default_rng(7)
    f = PositionFilter(PositionFilterSettings(), np.zeros(2))
    dt = 0.01
    v_true = np.array([1.0, 0.5])
    bias = np.array([0.05, -0.03])  # the ZUPT velocity reads this much too fast
    x_true = np.zeros(2)
    for k in range(6000):
        x_true += v_true * dt
        f.predict(v_true + bias, dt)  # Table 2: u = ZUPT velocity
        if k % 100 == 99:  # a matched position every second, 0.2 m noise
            f.update(x_true + 0.2 * rng.normal(size=2), 0.2)
    np.testing.assert_allclose(f.velocity_bias_mps, bias, atol=0.02)
    assert np.linalg.norm(f.position_m - x_true) < 0.3
    P = f.covariance
    assert P.shape == (2, 2, 2)
    np.testing.assert_allclose(P, np.swapaxes(P, 1, 2))
    assert np.all(np.linalg.eigvalsh(P) > 0)
    assert f.position_std_m < 0.3


def test_position_filter_equations_one_step() -> None:
    f = PositionFilter(PositionFilterSettings(axes=2, position_noise_m2ps=0.0, bias_noise_m2ps3=0.0,
                                              initial_position_std_m=1.0,
                                              initial_bias_std_mps=0.5))  # fmt: skip
    f.x[:, 1] = [0.1, 0.0]
    f.predict(np.array([1.0, 2.0]), 0.5)
    np.testing.assert_allclose(f.position_m, [0.5 - 0.05, 1.0])  # x⁻ = A x + B u
    # P⁻ = A P Aᵀ: P_dd = 1 + Δt² σ_b² = 1.0625
    assert f.covariance[0, 0, 0] == pytest.approx(1.0 + 0.25 * 0.25)
    innov = f.update(np.array([1.45, 1.0]), 1.0)
    np.testing.assert_allclose(innov, [1.0, 0.0])
    k0 = 1.0625 / (1.0625 + 1.0)
    assert f.position_m[0] == pytest.approx(0.45 + k0)
    with pytest.raises(ValueError, match="std_m"):
        f.update(np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="axes"):
        PositionFilter(PositionFilterSettings(axes=4))


def test_respect_segments_keeps_alignments_off_a_join() -> None:
    # Two stretches of the corridor stored end to end in the wrong order (x 20→40, then x 0→20):
    # in the joined sequence x = 40 is followed by x = 0, which no walker can do.
    pa, Ba, Ga, qa = _walk(20.0, 40.0, 0.1, 11)
    pb, Bb, Gb, qb = _walk(0.0, 20.0, 0.1, 12)
    seg = np.concatenate([np.zeros(len(pa)), np.ones(len(pb))]).astype(np.int64)
    m = build_map(np.vstack([pa, pb]), np.vstack([Ba, Bb]), np.vstack([qa, qb]),
                  np.concatenate([Ga, Gb]), segment=seg)  # fmt: skip
    # A "walk" that does exactly that jump: the field of x 37.5→40, then of x 0→2.
    p1, B1, G1, _ = _walk(37.5, 40.0, 0.1, 13)
    p2, B2, G2, _ = _walk(0.1, 2.0, 0.1, 14)
    f = oriented_features(np.vstack([B1, B2]), np.concatenate([G1, G2]))
    d = 0.1 * np.arange(f.shape[0])
    base = MatcherSettings(band_m=0.0, both_directions=False)
    results = {}
    for respect in (False, True):
        mm = MapMatcher(MatcherSettings(**{**base.__dict__, "respect_segments": respect}), m)
        out = [r for i in range(f.shape[0]) if (r := mm.update(float(d[i]), f[i])) is not None]
        results[respect] = out[-1]
    assert results[False].accepted and results[False].mean_cost < 0.1  # fits across the join
    assert results[True].mean_cost > 5 * results[False].mean_cost  # no alignment crosses it
    assert not results[True].accepted or abs(results[True].xy_m[0] - 2.0) > 1.0


def test_distance_scales_absorb_a_short_imu_distance() -> None:
    """A foot IMU that reports 90 % of the distance walked (the suite's walks: 0.98–1.12 of the
    true one): with a rigid 8 m window (band 0, as the fusion) the misfit at the window's start
    is 0.8 m; trying the scales 0.88–1.12 finds 1/0.9 and the place. Without them the matches
    are poorer and further off."""
    mmap = _map()
    pos, B, G, q = _walk(4.0, 36.0, 0.11, 7, lateral_m=0.05)
    feats = oriented_features(B, G)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1))])
    rigid = MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0)
    scales = (0.88, 0.91, 0.94, 0.97, 1.0, 1.03, 1.06, 1.09, 1.12)
    out = {}
    for label, st in (("fixed", rigid), ("scales", replace(rigid, scales=scales))):
        m_ = MapMatcher(st, mmap)
        res = []
        for i in range(pos.shape[0]):
            m = m_.update(0.9 * float(arc[i]), feats[i])
            if m is not None:
                res.append((float(np.linalg.norm(m.xy_m - pos[i, :2])), m))
        out[label] = res
    fixed = [(e, m) for e, m in out["fixed"] if m.accepted]
    found = [(e, m) for e, m in out["scales"] if m.accepted]
    assert len(found) >= 0.9 * len(out["scales"])
    errors = np.array([e for e, _ in found])
    assert np.median(errors) < 0.15 and errors.max() < 0.5, errors
    assert np.median([m.scale for _, m in found]) == pytest.approx(1 / 0.9, abs=0.02)
    cost_fixed = np.median([m.mean_cost for _, m in out["fixed"]])
    cost_scales = np.median([m.mean_cost for _, m in out["scales"]])
    print(f"fixed: {len(fixed)}/{len(out['fixed'])} accepted, median cost {cost_fixed:.3f}, "
          f"median error {np.median([e for e, _ in fixed]) if fixed else math.nan:.3f} m; "
          f"scales: {len(found)}/{len(out['scales'])}, cost {cost_scales:.3f}, "
          f"error {np.median(errors):.3f} m")  # fmt: skip
    assert cost_scales < 0.5 * cost_fixed, (cost_scales, cost_fixed)
    assert not fixed or np.median([e for e, _ in fixed]) > np.median(errors)
    with pytest.raises(ValueError, match="scales"):
        MapMatcher(replace(rigid, scales=()), mmap)


def test_prior_candidates_in_several_segments_pick_the_one_that_holds_the_window() -> None:
    """A floor map's junction: chain A (x 0→20) ends at a node where chain B (x 20→40) starts,
    and a junction segment J (x 8→32) holds the walk through it. A walker at x ≈ 26 is matched
    within each candidate's own segment (``set_priors``): A's prior lies past its end
    (refused, not clamped to the end), B cannot hold the 8 m window that began at x 18, J fits;
    the best is J's, at the walker's place. One candidate is ``set_prior`` exactly."""
    parts = [_walk(0.0, 20.0, 0.1, 21), _walk(20.0, 40.0, 0.1, 22), _walk(8.0, 32.0, 0.1, 23)]
    seg = np.concatenate([np.full(len(p[0]), k) for k, p in enumerate(parts)]).astype(np.int64)
    m = build_map(np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts]),
                  np.vstack([p[3] for p in parts]), None, segment=seg)  # fmt: skip
    st = MatcherSettings(window_m=8.0, min_window_m=8.0, band_m=0.0, respect_segments=True,
                         rivals_by_position=True, offset_gain=0.0)  # fmt: skip
    pos, B, _, _ = _walk(10.0, 30.0, 0.1, 24, lateral_m=0.1)
    feats = oriented_features(B)
    x = m.position_m[:, 0]

    def nearest(k: int, xq: float) -> float:
        ix = np.flatnonzero(m.segment == k)
        return float(ix[np.argmin(np.abs(x[ix] - xq))])

    got: dict[str, Match] = {}
    for name, ks in (("A", [0]), ("B", [1]), ("J", [2]), ("all", [0, 1, 2])):
        mm = MapMatcher(st, m)
        for i, p in enumerate(pos):
            d = float(p[0] - pos[0, 0])
            if mm.due(d) and abs(p[0] - 26.0) < 0.05:
                mm.set_priors([(nearest(k, p[0]), 1) for k in ks], 0.5)
            r = mm.update(d, feats[i])
            if r is not None and r.search == "prior":
                got[name] = r
                break
    assert set(got) == {"A", "B", "J", "all"}
    assert not got["A"].accepted and "segment's end" in got["A"].reason
    assert got["J"].accepted and abs(got["J"].xy_m[0] - 26.0) < 0.3
    assert got["B"].mean_cost > 2 * got["J"].mean_cost or not got["B"].accepted
    assert got["all"].index == got["J"].index and m.segment[int(got["all"].index)] == 2
    # One candidate on a map of one segment: exactly set_prior's match.
    one = _map(with_g=False)
    a, b = MapMatcher(replace(st, respect_segments=False), one), MapMatcher(
        replace(st, respect_segments=False), one)  # fmt: skip
    f1 = oriented_features(_walk(6.0, 20.0, 0.11, 3)[1])
    for i in range(f1.shape[0]):
        d = 0.11 * i
        if a.due(d):
            a.set_prior(60.0 + 1.1 * i, 1, 1.0)
            b.set_priors([(60.0 + 1.1 * i, 1)], 1.0)
        ra, rb = a.update(d, f1[i]), b.update(d, f1[i])
        assert (ra is None) == (rb is None)
        if ra is not None and rb is not None:
            assert ra.index == rb.index and ra.std_m == rb.std_m and ra.accepted == rb.accepted
    with pytest.raises(ValueError, match="places"):
        a.set_priors([], 1.0)
