"""The fusion's settings (stages 5–8 on top of the IMU estimator's): what a session is made
with, apart from its state."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from estimator.matcher import MatcherSettings
from estimator.mts_attitude import HandAhrsSettings
from estimator.position import PositionFilterSettings
from estimator.settings import EstimatorSettings

MtsAttitude = Literal["walking", "foot", "imu"]


@dataclass(frozen=True)
class FusionSettings:
    """Stages 5–8 on top of the IMU estimator's settings; distances in m, angles in rad."""

    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    matcher: MatcherSettings = field(
        default_factory=lambda: MatcherSettings(
            features="rotation_free",
            window_m=8.0,
            min_window_m=8.0,
            band_m=0.0,
            min_confidence=0.5,
            max_mean_cost=0.3,
            scales=(0.88, 0.91, 0.94, 0.97, 1.0, 1.03, 1.06, 1.09, 1.12),
        )  # fmt: skip
    )
    """An 8 m window matched rigidly (band 0) after resampling by the foot IMU's distance: a
    4 m window or free warping put over half the global matches metres off (a few µT of
    field variation over 4 m fits many places). Rotation-free features (|B|, with a tensor
    also G's invariants): the foot IMU's yaw drifts by degrees over a walk, and B_h turned by
    that no longer matches its map (``oriented``); the hand's unmeasured tilt moves B_z and
    |B_h| but not |B| (``heading_free``, the default before: on R3, where |B_h| spans only
    ~2 µT, the cane walker's 4° wobble kept every heading-free window's cost above
    ``max_mean_cost`` and the walk was never matched, 7.8 m mean error; on the tuning seeds
    7000+ R1/R2/R3 0.210/0.363/3.943 m with heading-free, 0.175/0.217/0.208 m with this
    configuration). Distance scales 0.88-1.12 tried per window (the foot IMU's distance is
    0.98-1.12 of the true one on the simulated walks). |B| alone re-locks a look-alike
    stretch in tests/test_fusion_robustness.py's moved-anomalies case (a run of mutually
    consistent matches 1.2-1.6 m off after the second moved source, the moved cabinet's
    field being the map's pattern shifted): the honest match sigma (``map_std_m``,
    ``cost_std_m``), the two-match re-lock (``relock_matches``) and the re-lock confirmed only
    a window later (``relock_confirm_m``) together keep that case's footfalls where it is
    certain at 0.16 m mean (0.31 m without the confirmation; heading-free passed it by
    flagging 98 % of the footfalls uncertain, fusing nothing). Stricter than the matcher's
    own defaults for the global search (no prior): on the prototype's MTS a look-alike place
    fused with confidence puts the walker metres off, and a blind walker is better told
    "uncertain" than guided from a wrong place."""
    position: PositionFilterSettings = field(
        default_factory=lambda: PositionFilterSettings(
            initial_position_std_m=0.1,
            position_noise_m2ps=0.01,
            position_noise_m2pm=0.04,
            bias_relative_noise_pm=0.1,
            match_error_std_m=0.12,
            match_error_correlation_m=8.0,
        )
    )
    """The process noise mostly per metre walked (q_s 0.04 m²/m over a floor of q_t 0.01 m²/s),
    a large learnt bias trusted less (``bias_relative_noise_pm`` 0.1 /m) and the correlated
    part of a match's error a state of the filter (``match_error_std_m`` 0.12 m,
    ``match_error_correlation_m`` 8 m; estimator/position.py's docstring). Before, Q_dd was
    0.05 m²/s by time alone and every match white: a cane walker's std (0.6 m/s) grew by
    0.083 m²/m, twice a typical walker's, and passed guidance's tolerances with the error
    small (the suite's R2-t1 cane at its last turn at 2bec8a8: 0.65 m along the route, 0.19 m
    off). Chosen on the tuning seeds 7000+ (bench/calibration.py --seeds tuning, the guidance
    suite's 18 walks, guidance there judged by the std alone), at 7fed7f9, before -> now,
    R1-R3 x 4: RMS error/std 0.51 -> 0.51, footfalls flagged 26.0 -> 17.1 % (within 0.5 m of
    the truth 24.2 -> 15.0 %), over 0.5 m off unflagged 0.3 -> 0.4 % (worst 0.59 m either
    way), mean error 0.154 -> 0.153 m, turns guided 50 -> 50 of 52, walks meeting every bar
    11 -> 11 of 12, wrong instructions 0 -> 0; all 18 walks: RMS 0.69 -> 0.69, flagged 35.8 ->
    27.2 %, unflagged over 0.5 m 0.7 -> 1.0 % (the turn-back walks 0.5 -> 3.3 %, worst 0.51 ->
    0.72 m), turns 53 -> 54 of 58, walks 17 -> 17 of 18, wrong 0. Tried there at d44549c (the
    commit before the corner placement): q_br 0.05 /m, the same guidance but R2-t1 cane 0.93 m
    off unflagged as it runs off past its last matches (0.56 m with 0.1); that without the
    state: RMS 0.59 against 0.54, the rest alike; q_t 0.02 m²/s with q_s 0.03 m²/m: 49 turns,
    10 walks. At 44eacf1 (the 30 m track fit), q_t 0.02 with q_s 0.03 alone or with the state:
    R3-t1 cane a wrong instruction, its foot IMU running off once the matches stop with the
    learnt bias unflagged (RMS error/std 1.36 on that walk); q_t 0 with q_s 0.05: worst
    unflagged 0.93 m.

    The earlier, time-based figures: Q_dd 0.05 m²/s outgrew the position filter's own
    default of 0.01 m²/s on the prototype IMU's measured drift; on the tuning seeds 7000+
    (suite_walks(seeds="tuning"), R1-R3 x 4 and the scenarios) q_s 0.06 m²/m, σ_ψ 0.08 rad,
    σ_k 0.04, bias 0.03 m/s and 3e-4 (m/s)²/m with no time terms had the fused error over the
    std at RMS 1.00 (0.96 with the time-based Q), 20 % of the footfalls flagged (23 %), 50/52
    turns guided (48/52), but 4.1 % of the footfalls over 0.5 m off unflagged (3.5 %) and one
    more wrong message: the cane walker R3-t1 ends up to 7 m behind with the std under 0.5 m,
    the velocity bias learnt up to 0.6 m/s (its own sigma 0.05) running the estimate off once
    the matches stop, which time-based Q_dd flagged within seconds and a bias trusted the less
    the larger it is flags now.

    ``bias_relative_noise_pm`` (a large learnt bias trusted less, the position module's
    docstring) with the time-based Q, as measured then: chosen at 0.05 /m on the tuning
    seeds (bench/calibration.py, the guidance suite's 18 walks, at 3f3db95; 0.02 and 0.1
    beside it) it was safer and more
    accurate there (unflagged footfalls over 0.5 m off 0.9 -> 0.5 %, over 2 std 4.5 -> 0.9 %,
    mean error 0.59 -> 0.43 m, routes 0.203 -> 0.183 m, R3-t1 cane meeting every bar: 15 ->
    16 of 18 walks), at 26.7 -> 32.4 % of the footfalls within 0.5 m flagged; on the suite's
    seeds, once, the same way for safety and accuracy (unflagged over 0.5 m 2.0 -> 1.4 %;
    ``lodestone evaluate --suite sim`` 0.189/0.265/0.207 -> 0.186/0.238/0.203 m) but guidance
    lost 2 of 58 turns and 2 of 18 walks meeting every bar (R1-t3 and R3-t0, typical walkers:
    the bias's variance lifts the std over turn_std_m at their last turn, 0.44 -> 0.63 m
    with 0.07 m along-route error), so it was not adopted then. With the distance-based Q above
    instead of the time one, 0.05 /m flags fewer (23 % within 0.5 m) but leaves 2.4 % of the
    footfalls over 0.5 m off unflagged. Bounding the bias (``bias_correlation_m`` 10 m,
    ``bias_std_mps`` 0.03) did worse still: R3-t1 11 m off at its end, 3 wrong instructions."""
    mts_baseline_m: float = 0.01
    """w of the MTS (thesis 3.1: 10 mm)."""
    mts_attitude: MtsAttitude = "walking"
    """``foot``: the MTS has the foot's slerped stance attitude (thesis 2.5.2); ``walking``:
    level, yaw = slerped foot yaw − the foot's learnt offset from the walking direction;
    ``imu``: the attitude of an IMU on the MTS (``Samples.hand_imu``, estimator.mts_attitude),
    its yaw anchored to that walking yaw; ``walking`` until the hand IMU has samples."""
    hand_yaw_offset_rad: float = 0.0
    """Assumed yaw of the MTS relative to the walking direction (before the map refines it)."""
    field_window_s: float = 0.1
    """B and G are averaged over this centred window of MTS samples, s (0: none)."""
    map_heading: bool = True
    """Estimate the MTS yaw correction from the map after accepted matches (step 4)."""
    heading_gate_ut_per_m: float = 60.0
    """Use a sample for the map heading only while S (Eq. 27, window-averaged G) is below this."""
    heading_gain: float = 0.3
    """Share of the measured yaw difference applied per accepted match."""
    match_std_m: float = 0.15
    """1-sigma of a match of confidence 1; a match of confidence c gets match_std_m / c."""
    confidence_std: bool = True
    """Scale a match's std by 1/confidence (else every accepted match gets ``match_std_m``)."""
    innovation_gate_sigma: float = 3.0
    """Refuse a match whose innovation exceeds this many sigma of H P Hᵀ + R (inf: off)."""
    uncertain_std_m: float = 0.5
    """Poses whose std exceeds this are flagged ``uncertain``."""
    snap_to_map_m: float = 0.0
    """Output positions within this of the mapped route snap onto it (0: off)."""
    track_heading: bool = True
    """Correct the IMU track's yaw from the fused matches (``_fit_track_heading``)."""
    track_heading_m: float = 20.0
    """… over the matches of the last this many metres walked (fitted once they span half).
    The foot IMU's yaw error steps at turns (tuning walk R2-t2: 4-6° at each of its right-hand
    corners, 23° by the end), so a fit over 30 m mixes two legs' errors, its residual fails
    ``acquire_max_residual_m`` and the yaw stays as it was (8-10° off on R2-t2's later legs, the
    estimate on the route's line rather than the foot's 0.09 m right of it, a velocity bias of
    0.1 m/s learnt to make up for it). On the tuning seeds 7000+ (bench/fusion_error_budget.py,
    fused mean error R1/R2/R3): 30 m 0.166/0.190/0.219, 20 m 0.155/0.161/0.158, 15 m
    0.159/0.156/0.155, 12 m 0.160/0.156/0.160, 10 m 0.167/0.160/0.164; bench/calibration.py
    (the guidance suite's 18 walks), 30 -> 20 m: mean error 0.59 -> 0.33 m (turn-back walks
    2.28 -> 0.48 m), footfalls over 2 std 4.5 -> 1.2 %, turns guided 53 -> 53 of 58 (15 m: 51),
    walks meeting every bar 15 -> 16 of 18 (15 m: 14)."""
    track_yaw_rate_m: float = 20.0
    """Carry the fitted track yaw on at its drift rate (``FusedEstimator._yaw_ahead``): the rate
    is the slope of the track-yaw fits of the last this much walking against the mean arc of
    each fit's matches, m; 0: off (the fit's yaw, the mean over its window, is used as it is).
    The foot IMU's yaw drifts steadily, one sign per walk (tuning walks 7000+: 0.2-0.9 °/m,
    up to 79° by a cane walk's end), and the fit over ``track_heading_m`` is its mean over the
    window, ~10 m behind: with the match oracle (bench/fusion_error_budget.py --oracles match)
    the yaw left after it was on average -4.1/-5.4/+7.6° on the three walks drifting most
    (R1-t0, R2-t1, R3-t1), -1.1/-2.7/+2.3° with this. On the tuning seeds 7000+
    (bench/fusion_error_budget.py, fused mean error R1/R2/R3): 0.130/0.129/0.145 ->
    0.128/0.129/0.143 m (match oracle 0.099/0.103/0.107 -> 0.095/0.101/0.104 m); 12 m
    0.127/0.129/0.143, 30 m 0.129/0.128/0.143; with ``track_heading_m`` 15 m
    0.133/0.125/0.146. The sim suite (``lodestone evaluate --suite sim``): 0.1503/0.1584/0.1633
    -> 0.1486/0.1575/0.1629 m (9 of its 12 walks better, the worst change +0.002 m; IMU only
    unchanged); tests/test_guidance_fused.py passes. bench/calibration.py (tuning seeds, the
    guidance suite's 18 walks, ``--set track_yaw_rate_m=0`` against the default in one tree):
    the routes' mean error 0.137 -> 0.134 m, flagged 15.5 -> 15.0 %, their worst unflagged
    error 0.59 -> 0.52 m, RMS error/std 0.46 -> 0.46; turns guided 57 -> 57 of 58, walks
    meeting every bar 17 -> 17 of 18, no wrong instruction either way."""
    max_track_yaw_rate_rad_pm: float = 0.03
    """… that rate kept within ± this, rad/m (0.03: 1.7 °/m; the tuning walks' foot IMUs drift
    0.2-0.9 °/m)."""
    turn_velocity_bias: bool = True
    """Turn the position filter's learnt velocity bias (Table 2's ḋ_b, floor frame) with the
    walking direction (``FusedEstimator._turn_velocity_bias``): what the matches teach it is
    mostly the IMU track's heading error ψ J v (``PositionFilterSettings.bias_relative_noise_pm``),
    which turns with v, so a bias kept in the floor frame is right on one leg and wrong on the
    next one (after a 90° corner it points across the route). On the tuning seeds 7000+
    (bench/fusion_error_budget.py, fused mean error R1/R2/R3): 0.134/0.132/0.148 ->
    0.130/0.129/0.145 m, R2's across-route bias 0.040 -> 0.028 m left; the sim suite
    (``lodestone evaluate --suite sim``): 0.157/0.163/0.161 -> 0.150/0.158/0.163 m (IMU only
    unchanged); the guidance suite's route walks all guided either way."""
    corner_place: bool = True
    """A match near a corner places the body on the circle the matcher rounds the corner on
    (``MapMatcher.rounded_place``, ``MatcherSettings.corner_radius_m``), not on the map's line:
    the walker cuts the corner (0.41 m inside the vertex at a 90° corner rounded on 1 m), and
    the map's place is only the nearest point of the line; only while his last stride runs
    within 45° of the circle (``_rounded_body``: a walker who goes on past the corner, a wrong
    turn, is not put on it). False: on the line. Within 1 m of a corner's vertex the fused
    measurement's across-route spread on the line was 0.21-0.23 m, against 0.09 m elsewhere.
    On the tuning seeds 7000+, bench/fusion_error_budget.py (fused mean error R1/R2/R3):
    0.155/0.161/0.158 -> 0.148/0.147/0.149 m; bench/calibration.py (18 walks): the routes'
    mean error 0.164 -> 0.154 m, walks meeting every bar 16 -> 17, turns guided 53 -> 53 of
    58, the wrong-turn walks' worst unflagged error 1.30 -> 1.38 m (without the 45° check
    1.51 m, and a turn-back walk's mean error 0.24 -> 0.72 m)."""
    foot_offset_min_stride_m: float = 0.4
    """Strides shorter than this do not teach the foot's yaw offset."""
    acquire_min_m: float = 8.0
    """Unknown start: the placement is fitted once accepted matches span this much walking."""
    acquire_max_residual_m: float = 0.5
    """… and only if the fitted matches lie within this (rms) of the placed IMU track."""
    track_scale: bool = True
    """Also fit the IMU's distance scale with the track yaw (the least-squares similarity of the
    same matches) and apply it to the time update and to the distance the matcher resamples
    by: a foot IMU's stride length is a few % off (6 % on some simulated walks), which over an
    8 m rigid window is 0.5 m of misfit at its ends."""
    max_scale_error: float = 0.15
    """The fitted scale is kept within 1 ± this."""
    prior_match: bool = True
    """While the filter is confident (``prior_max_std_m``), match within its prior and fuse the
    likelihood of the DTW cost profile as a Gaussian measurement (``MapMatcher.set_prior``)
    instead of the best fit gated by a confidence threshold."""
    prior_max_std_m: float = 3.0
    """The prior is used while the filter's 1-sigma per axis is at most this, m."""
    prior_continuity_m: float = 20.0
    """The prior's place on the map is sought near the last accepted match (moved on by the
    distance walked since) while that match is at most this far behind, m."""
    cross_track_std_m: float = 0.3
    """1-sigma of a match across the route, m: the map's places are on the route's line, the
    foot walks a step-width beside the body and the body wanders about the line."""
    min_match_std_m: float = 0.05
    """Floor of a prior match's 1-sigma, m (the map's own placement error)."""
    mts_ahead_m: float = 0.35
    """The hand-held MTS is carried this far ahead of the body along the walk, m: a map sample
    is where the MTS was (``estimator.survey.SurveySettings.mts_ahead_m``), so the body is this
    far behind the matched place; the foot is then placed by the IMU's own foot-to-body offset
    at that instant."""
    map_std_m: float = 0.18
    """1-sigma of the map's own placement along the route, added to every match's (in
    quadrature, ``_match_std``), m; 0: off (the matcher's figure alone). Measured on the
    tuning seeds 7000+ (rotation-free features with the scale search, the suite's routes):
    the matched place is 0.19 m rms off along the route where the fit is good (mean cost
    < 0.01), 0.27-0.41 m at costs 0.01-0.2, while the prior match's own sigma is 0.05 m
    (median): 4-6× overconfident. Most of it is the survey's placement (the same places are
    off by the same 0.2-0.6 m on every trial), which the DTW cannot see. 0.18 m and
    ``cost_std_m`` 2 m fit those figures. (With heading-free features the larger sigma left
    the filter above ``uncertain_std_m`` most of the time: the tuning seeds' cane trials
    34-38 % → 63-89 % of footfalls uncertain.)"""
    cost_std_m: float = 2.0
    """… plus this many metres per unit of the match's mean cost (the misfit), m."""
    match_correlation_m: float = 0.0
    """Consecutive matches' errors are correlated over this much walking, m: each fused match
    counts as only the share min(1, Δ / L) of an independent one (Δ: the walking since the last
    fused match; R divided by that share, ``_fuse_match``); 0: every match independent (the
    default). See ``_overlap_share`` for the derivation. Not used, as measured on the tuning
    seeds 7000+ (bench/calibration.py, R1-R3 x 4 and the scenarios): with this Q the std is
    already pessimistic on the routes (RMS error/std 0.63/0.74/0.84), and L 2/4/8 m raise the
    footfalls flagged from 38 % to 60/83/97 % and cut the turns guided from 55 to 44/23/4 of
    58; with the distance-based Q of ``position``'s docstring, L 8 m leaves the mean error at
    0.22/0.32/0.36 m (0.18/0.22/0.26 m without): the weaker corrections let the IMU's drift
    through. The overlap is real; what it needs is a filter whose gain keeps every match and
    whose covariance counts only the new part (the match error as a state, a Gauss-Markov in
    the distance walked), not a larger R. Measured (bench/calibration.py, tuning seeds, at
    3f3db95): the fused matches' error against the truth correlates 0.76/0.64/0.51/0.35/0.27
    at 0.5/1/2/4/8 m apart (pooled over walks, so the map's own placement error, shared by
    every walk of a route, is in the long tail), and is smaller than R says: RMS error over
    R's sigma 0.60 along the route, 0.38 across (``cross_track_std_m`` 0.3 m for a 0.11 m
    error). R from those figures (``cross_track_std_m`` 0.15, L 1.5 m) is safer (worst
    unflagged error 1.43 -> 0.67 m, footfalls over 0.5 m off unflagged 5.5 -> 0.4 % of
    them) but flags more where right (26.7 -> 37.9 % of the footfalls within 0.5 m) and
    guides fewer turns (54 -> 51 of 58); with less Q to match (q_t 0.01-0.035 m²/s with q_s
    0.015-0.04 m²/m), R3-t1 cane got a wrong instruction in 4 of the 5 pairs tried."""
    relock_matches: int = 2
    """While the filter is uncertain (std above ``uncertain_std_m``), fuse a match only once
    this many consecutive accepted matches agree (``_relocked``); 1: fuse each at once. On the
    moved-anomalies robustness case 2 holds back the disagreeing matches 1-4 m off after the
    case's first gap; the wrong re-lock after its second gap is a run of matches 1.2-1.6 m off
    that agree with each other, which only ``relock_confirm_m`` flags."""
    relock_tolerance_m: float = 0.3
    """… their places apart by the distance walked between them within this (plus 5 %), m."""
    relock_span_m: float = 6.0
    """… all within this much walking, m."""
    relock_confirm_m: float = 8.0
    """After a re-lock (a match fused while the filter's std was above ``uncertain_std_m``),
    the output stays flagged ``uncertain`` until a match made at least this much walking
    later is fused too, m; 0: off. The matches in between share most of their window with
    the re-locking one (an 8 m window every 0.5 m), so they are not independent
    confirmations of it: a look-alike stretch (a moved cabinet's field, the map's pattern
    shifted by a metre) fits all of them alike, and fusing them as independent shrinks the
    filter's std below ``uncertain_std_m`` within a few. One ``window_m`` on, the window no
    longer overlaps the re-locking one (8 m: ``matcher.window_m``). It changes only the flag,
    never a position. On the tuning seeds 7000+ it raises the footfalls flagged uncertain
    from 10-22 % to 17-58 % (the cane walkers most: they re-lock most often) and lowers the
    worst error shown as certain on 5 of the 12 walks, raising it on none (1.13 → 0.27 m
    on R1's cane walk)."""
    relock_confirm_first: bool = False
    """Also hold the flag after the first lock of a known start (the first match fused after the
    start's first ``min_window_m``, the std having grown past ``uncertain_std_m`` from the
    start's own); False: the first lock of a known start is taken as confirmed (the start
    placed the filter, so its prior already rules out a look-alike beyond the gate). It
    changes only the flag. On the tuning seeds 7000+ (bench/calibration.py at cd4fade, the
    guidance suite's 18 walks) False flags 37.6 % of the footfalls (40.3 % with True), 26.7 %
    of those within 0.5 m of the truth (29.9 %), with the same 0.9 % over 0.5 m off unflagged,
    the same worst unflagged error (1.43 m, a wrong-turn walk off the map) and the same
    guidance (54 of 58 turns, 15 of 18 walks meeting every bar); at the commit before it,
    55 turns against 53."""
    gate_relock_matches: int = 0
    """While the filter is uncertain (std above ``uncertain_std_m``): once this many consecutive
    accepted matches were gated out (``innovation_gate_sigma``) and agree with each other on
    the floor (each pair's places apart by the distance walked between them, within
    ``relock_tolerance_m`` plus 10 %, all within ``relock_span_m``), the last is fused past the
    gate: the filter has drifted off (a foot-IMU heading error at a turn) and would otherwise
    gate every true match from then on. 0: off (the default: the sim suite's route maps never
    need it); the live fusion on a floor map uses 3 (bench/live_fusion.py: R1's fourth trial)."""
    foot_lateral_m: float = 0.09
    """The IMU's foot walks this far to the right of the body's path, m (half the step width;
    negative for an IMU on the left foot). The map's places are on the route's line, where the
    body walks on average: without this the fused foot sits on the line, a half step width
    from the true foot (0.15 m mean cross-track error on the tuning seeds 7000+). 0.09 m is the
    simulator's walker (``estimator.sim.gait.WalkerProfile.foot_lateral_m``), as
    ``mts_ahead_m`` is its hand; a deployment sets both from how the devices are worn."""
    hand_ahrs: HandAhrsSettings = field(default_factory=HandAhrsSettings)
    """The hand IMU's attitude filter (``mts_attitude="imu"``)."""
    anchor_keep_m: float = 10.0
    """Stance anchors more than this much walking behind the oldest one a pending MTS sample
    can still ask for are dropped (``_prune_anchors``), so that a session's memory and
    snapshot stay bounded (+~50 anchors a minute otherwise), m. The look-ups reach back at most
    1.2 m (``_set_prior``'s last stride): any value above that leaves the output unchanged
    (tests/test_fusion_bounded.py); inf keeps them all."""
