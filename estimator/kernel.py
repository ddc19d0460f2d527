"""The per-sample loop of the inertial pipeline, compiled: orientation, stance, ZUPT, heading.

Stages 3–5 of the design run here sample by sample, in thesis order, on state arrays that the
:class:`~estimator.pipeline.Estimator` owns (so a snapshot is a copy of arrays). Poses of a swing
are written out only when the swing ends and its drift is known (Eq. 13b); poses at rest at once.
"""

from __future__ import annotations

import math

import numpy as np

from estimator.heading import field_heading, yaw_predict, yaw_update
from estimator.jit import jit
from estimator.orientation import orientation_step_inplace
from estimator.quaternion import (
    qabout_z,
    qconj,
    qfrom_rotvec,
    qmatrix,
    qmul,
    rotate3,
    wrap_angle,
    yaw_of_product,
)
from estimator.stance import ring_push, ring_resum, shoe_from_sums, threshold_statistic
from estimator.types import FloatArray
from estimator.zupt import (
    CLIMB_RING,
    add_lever_velocity,
    correct_swing,
    level_rise,
    level_swing,
    lever_velocity,
)

# The output arrays, one row a final pose: t, position, velocity, orientation, std, stance,
# heading, magnetometer used, stance statistic.
Outputs = tuple[
    FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
    FloatArray, FloatArray, FloatArray, FloatArray,
]  # fmt: skip

# Indices into the parameter vector ``par``.
P_GRAVITY = 0
P_KP_STANCE = 1
P_KP_SWING = 2
P_GRAVITY_CORRECTION = 3
P_DETECTOR = 4
P_THRESHOLD = 5
P_SIGMA_A = 6
P_SIGMA_W = 7
P_GAMMA = 8
P_MIN_STANCE = 9
P_ZUPT = 10
P_DRIFT_FRACTION = 11
P_INITIAL_STD = 12
P_HEADING = 13
P_HEADING_STANCE_ONLY = 14
P_Q_YAW = 15
P_Q_BIAS = 16
P_R_STD = 17
P_GATE_MAG = 18
P_GATE_DIP = 19
P_RING = 20
P_USE_LOWPASS = 21
P_TILT = 22
P_TILT_MAX = 23
P_ADAPT = 24
P_GAMMA_MAX = 25
P_ADAPT_DECAY = 26
P_MIN_SWING = 27
P_ADAPT_MIX = 28
P_MAX_SPEED = 29
P_MAX_AIR = 30
P_RECOVER_GAMMA = 31
P_RECOVER_RATE = 32
P_BIAS_ONLINE = 33
P_STILL_RATE = 34
P_STILL_MIN = 35
P_BIAS_MEMORY = 36
P_LEVEL_MAX = 37
P_STILL_SPREAD = 38
P_REST_STILLEST = 39
P_TILT_PROFILE = 40
P_MAX_TILT_IMPLIED = 41
P_HDE = 42
P_HDE_GRID = 43
P_HDE_MAX_DEV = 44
P_HDE_MAX_TURN = 45
P_HDE_GAIN = 46
P_HDE_MIN_STRIDE = 47
P_HDE_REF_N = 48
P_HDE_DRIFT_GAIN = 49
P_STILL_TILT = 50
P_CLIMB_N = 51
P_CLIMB_MAX_SLOPE = 52
P_CLIMB_MIN_STRIDE = 53
P_CLIMB_MIN_N = 54
P_LEVER = 55
P_LEVER_MIN_S = 56
P_LEVER_RIDGE = 57
P_LEVER_MAX = 58
P_MAX_PEAK_FRAC = 59
P_LEVER_MIN_RATE = 60
N_PAR = 61

# Indices into the scalar state ``sc``.
S_T_PREV = 0
S_IN_SWING = 1
S_N_SWING = 2
S_RAW_RUN = 3
S_RAW_RUN_T0 = 4
S_RING_COUNT = 5
S_RING_POS = 6
S_RAW_RUN_INDEX = 7
S_DIST = 8
S_T_K1 = 9
S_MAG_THETA_REF = 10
S_MAG_NORM_REF = 11
S_MAG_DIP_REF = 12
S_MAG_REF_SET = 13
S_SWINGS = 14
S_SWINGS_FORCED = 15
S_MAG_UPDATES = 16
S_ENV_LO = 17
S_ENV_HI = 18
S_ENV_SET = 19
S_GYRO_PREV_SET = 20
S_PD_HEAD = 21
S_PD_N = 22
S_SWINGS_RECOVERED = 23
S_STILL_T0 = 24
S_BIAS_W = 25
S_BIAS_UPDATES = 26
S_LEVELLED = 27
S_DRIFT_SUM = 28
S_HDE_PREV = 29
S_HDE_C = 30
S_HDE_S = 31
S_HDE_N = 32
S_HDE_UPDATES = 33
S_HDE_SUM = 34
S_HDE_DRIFT = 35
S_STILL_UX = 36
S_STILL_UY = 37
S_STILL_UZ = 38
S_CLIMB_COUNT = 39  # strides in the ring of climbs
S_CLIMB_POS = 40  # where the next one goes
S_CLIMB = 41  # the learnt climb per metre of stride (the ring's median), for the diagnostics
S_CLIMB_RING = 42  # CLIMB_RING slots
# The lever arm of the rolling foot (``_lever_accumulate``): the normal equations' six distinct
# entries N00 N01 N02 N11 N12 N22 and right-hand side (3), the arm solved at the last rest (3),
# the sensor's velocity at the last rest row (3), the previous row's specific force less
# gravity (3), whether that row was at rest, and the rest time gathered, s.
S_LV_N = S_CLIMB_RING + CLIMB_RING
S_LV_C = S_LV_N + 6
S_LV_R = S_LV_C + 3
S_LV_VK1 = S_LV_R + 3
S_LV_FPREV = S_LV_VK1 + 3
S_LV_PREV_RAW = S_LV_FPREV + 3
S_LV_TIME = S_LV_PREV_RAW + 1
N_SC = S_LV_TIME + 1


@jit
def _emit(
    k: int,
    t: float,
    p: FloatArray,
    v: FloatArray,
    q: FloatArray,
    std: float,
    stance: bool,
    head: float,
    mag: bool,
    stat: float,
    out: Outputs,
) -> int:
    o_t, o_p, o_v, o_q, o_std, o_st, o_head, o_mag, o_stat = out
    o_t[k] = t
    o_p[k] = p
    o_v[k] = v
    o_q[k] = q
    o_std[k] = std
    o_st[k] = 1.0 if stance else 0.0
    o_head[k] = head
    o_mag[k] = 1.0 if mag else 0.0
    o_stat[k] = stat
    return k + 1


@jit
def _adaptive_gamma(
    sc: FloatArray,
    stat: float,
    dt: float,
    gamma_min: float,
    gamma_max: float,
    decay: float,
    mix: float,
) -> float:
    """Stance threshold that follows the walker's pace (ours).

    The SHOE statistic is bimodal, low at rest and high in swing, but a fast walker's foot never
    quite stops, so a fixed threshold misses short stances (``SensorConnectData_35``). Envelopes of
    log T that relax at ``decay`` per second track the recent rest and swing levels; the
    threshold lies ``mix`` of the way from the rest level to the swing level in log T (0.5: their
    geometric mean), clipped to [gamma_min, gamma_max].
    """
    lt = math.log(stat + 1e-12)
    if sc[S_ENV_SET] < 0.5:
        sc[S_ENV_LO] = lt
        sc[S_ENV_HI] = lt
        sc[S_ENV_SET] = 1.0
    sc[S_ENV_HI] = max(lt, sc[S_ENV_HI] - decay * dt)
    sc[S_ENV_LO] = min(lt, sc[S_ENV_LO] + decay * dt)
    gamma = math.exp(sc[S_ENV_LO] + mix * (sc[S_ENV_HI] - sc[S_ENV_LO]))
    return min(max(gamma, gamma_min), gamma_max)


@jit
def _learn_gyro_bias(
    sc: FloatArray,
    gb: FloatArray,
    ring_sums: FloatArray,
    w_raw: FloatArray,
    raw: bool,
    t: float,
    dt: float,
    par: FloatArray,
) -> None:
    """Learn the gyro bias wherever the foot is truly still, not only in the warm-up (ours).

    A foot at rest turns by nothing, so there the gyro reads its bias (plus noise). "Truly
    still": the stance test holds, the angular rate over its window is steady (its spread about
    the window's mean below ``still_max_spread_radps``, a few times the gyro's noise) and near
    the bias learnt so far (the mean's residual below ``still_max_rate_radps``), for at least
    ``still_min_s`` on end (a walking stance rolls the foot; a brief pause of it is not rest).
    The spread, not the residual, does the fine test: a poor warm-up bias must not lock the
    learning out. With ``still_max_tilt_rad``, gravity must also keep its direction in the
    sensor frame since the still time began: a slow sway turns it, a bias does not. Each still
    sample then moves the bias towards its reading by Δt/w, w being the still time gathered so
    far, capped at ``bias_memory_s``: a running mean over all still time, which forgets over
    that horizon as the bias wanders with temperature. ``gb`` is the correction on top of the
    warm-up bias. Causal, and in the state: a live stream learns exactly what an offline run
    learns.
    """
    count = sc[S_RING_COUNT]
    if count < 2.0:
        return
    mx = ring_sums[5] / count
    my = ring_sums[6] / count
    mz = ring_sums[7] / count
    mean2 = mx * mx + my * my + mz * mz
    spread = math.sqrt(max(ring_sums[4] / count - mean2, 0.0))
    if not (raw and spread < par[P_STILL_SPREAD] and math.sqrt(mean2) < par[P_STILL_RATE]):
        sc[S_STILL_T0] = math.nan
        return
    # The window's mean specific force: gravity, in the sensor frame.
    ax = ring_sums[0] / count
    ay = ring_sums[1] / count
    az = ring_sums[2] / count
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if an < 1e-9:
        return
    ax, ay, az = ax / an, ay / an, az / an
    if not math.isnan(sc[S_STILL_T0]):
        # A foot that sways turns gravity in the sensor frame; a bias does not.
        cx = ay * sc[S_STILL_UZ] - az * sc[S_STILL_UY]
        cy = az * sc[S_STILL_UX] - ax * sc[S_STILL_UZ]
        cz = ax * sc[S_STILL_UY] - ay * sc[S_STILL_UX]
        if math.sqrt(cx * cx + cy * cy + cz * cz) > par[P_STILL_TILT]:
            sc[S_STILL_T0] = math.nan
    if math.isnan(sc[S_STILL_T0]):
        sc[S_STILL_T0] = t
        sc[S_STILL_UX] = ax
        sc[S_STILL_UY] = ay
        sc[S_STILL_UZ] = az
    if t - sc[S_STILL_T0] < par[P_STILL_MIN] or dt <= 0.0:
        return
    w = min(sc[S_BIAS_W] + dt, par[P_BIAS_MEMORY])
    sc[S_BIAS_W] = w
    k = dt / w
    gb[0] += k * (w_raw[0] - gb[0])
    gb[1] += k * (w_raw[1] - gb[1])
    gb[2] += k * (w_raw[2] - gb[2])
    sc[S_BIAS_UPDATES] += 1.0


@jit
def _implied_tilt(
    sw_rate: FloatArray, sw_dt: FloatArray, sw_v: FloatArray, jr: int, g: float
) -> float:
    """The mid-swing tilt error (rad) that would explain the horizontal velocity the swing shows
    at row jr as gravity leaking through it (the model of ``zupt.tilt_from_drift``:
    |v_h| = g b H, H = ∫ 4f(1−f) dt on the angle-turned fraction f), or inf for no swing."""
    total = 0.0
    for r in range(jr + 1):
        total += sw_rate[r] * sw_dt[r]
    if total <= 0.0:
        return math.inf
    hsum = 0.0
    done = 0.0
    for r in range(jr + 1):
        done += sw_rate[r] * sw_dt[r]
        f = done / total
        hsum += 4.0 * f * (1.0 - f) * sw_dt[r]
    if hsum <= 0.0:
        return math.inf
    return math.hypot(sw_v[jr, 0], sw_v[jr, 1]) / (g * hsum)


@jit
def _still_at_swing_speed(sw_v: FloatArray, jr: int, speed_mps: float, fraction: float) -> bool:
    """Whether the swing's integrated speed at row jr, ``speed_mps`` (Eq. 13a, before the drift
    removal), is still at least ``fraction`` of its peak over rows 0..jr (ours).

    Between toe-off and foot-flat the foot speeds up to its swing speed and slows to rest again,
    so at a true footfall the integrated velocity is only the swing's drift, well below its peak
    (at most 0.53 of it at the brief stances of the shared real logs, 0.65 on the simulated
    walks). A slow walker's foot can pass mid-swing with little rotation and nearly constant
    velocity, so the stance test holds for a few samples (the simulated cane walker at 0.6 m/s:
    |omega| 0.5-1.3 rad/s, the test below its threshold for 0.04-0.125 s); there the
    integrated speed is still at 0.96-1.0 of its peak: the foot has not slowed down."""
    peak = 0.0
    for r in range(jr + 1):
        peak = max(peak, math.sqrt(sw_v[r, 0] ** 2 + sw_v[r, 1] ** 2 + sw_v[r, 2] ** 2))
    return peak > 0.0 and speed_mps >= fraction * peak


@jit
def stillest_row_from(sw_rate: FloatArray, j: int, n_sw: int) -> int:
    """The row of least angular rate among rows j..n_sw−1 (the first on a tie), where the
    confirmed stance's zero velocity is applied (k2 of Eq. 13b; ours).

    The stance test's trailing window holds a few samples before the foot stops turning (the
    forefoot still slapping down, the foot still rolling): a zero velocity imposed there cuts
    real motion and spreads it, wrongly, over the swing as drift. Among the rows the test has
    held for when the stance is confirmed (``min_stance_s``), the foot is stillest where it
    turns least.
    """
    best = j
    for r in range(j + 1, n_sw):
        if sw_rate[r] < sw_rate[best]:
            best = r
    return best


@jit
def _rotate_by_small(q: FloatArray, px: float, py: float) -> None:
    """q ← exp([px, py, 0]) ⊗ q in place: a rotation about a horizontal floor axis."""
    angle = math.sqrt(px * px + py * py)
    if angle < 1e-15:
        return
    s = math.sin(0.5 * angle) / angle
    cw, cx, cy = math.cos(0.5 * angle), px * s, py * s
    w, x, y, z = q[0], q[1], q[2], q[3]
    q[0] = cw * w - cx * x - cy * y
    q[1] = cw * x + cx * w + cy * z
    q[2] = cw * y - cx * z + cy * w
    q[3] = cw * z + cx * y - cy * x


@jit
def _integrate_swing(
    sw_q: FloatArray,
    sw_acc: FloatArray,
    sw_dt: FloatArray,
    sw_v: FloatArray,
    n: int,
    vx: float,
    vy: float,
    vz: float,
    lx: float,
    ly: float,
    lz: float,
    g: float,
) -> tuple[float, float, float]:
    """Velocity of swing rows 0..n−1 by the trapezoid of Eq. 13a, from the velocity (vx, vy, vz)
    and floor-frame acceleration (lx, ly, lz) before row 0, on the rows' present attitudes;
    fills ``sw_v`` and returns the last velocity."""
    for r in range(n):
        ax, ay, az = rotate3(sw_q[r], sw_acc[r, 0], sw_acc[r, 1], sw_acc[r, 2])
        az -= g
        vx += 0.5 * (lx + ax) * sw_dt[r]
        vy += 0.5 * (ly + ay) * sw_dt[r]
        vz += 0.5 * (lz + az) * sw_dt[r]
        lx, ly, lz = ax, ay, az
        sw_v[r, 0] = vx
        sw_v[r, 1] = vy
        sw_v[r, 2] = vz
    return vx, vy, vz


@jit
def _open_swing_with_pending(
    pd_t: FloatArray,
    pd_dt: FloatArray,
    pd_q: FloatArray,
    pd_acc: FloatArray,
    pd_head: FloatArray,
    pd_mag: FloatArray,
    pd_stat: FloatArray,
    head: int,
    n_pd: int,
    sw_t: FloatArray,
    sw_dt: FloatArray,
    sw_q: FloatArray,
    sw_acc: FloatArray,
    sw_rate: FloatArray,
    sw_head: FloatArray,
    sw_mag: FloatArray,
    sw_stat: FloatArray,
    sw_v: FloatArray,
    v_hat: FloatArray,
    g: float,
    sw_w: FloatArray,
) -> None:
    """Move the held rest rows, oldest first, to the head of the swing buffer and integrate their
    velocity (Eq. 13a, trapezoid) from rest; ``v_hat`` ends at their last velocity."""
    cap = pd_t.shape[0]
    for r in range(n_pd):
        k = (head + r) % cap
        sw_t[r] = pd_t[k]
        sw_dt[r] = pd_dt[k]
        sw_q[r] = pd_q[k]
        sw_acc[r] = pd_acc[k]
        sw_rate[r] = 0.0  # a foot at rest turns by nothing: no share of the tilt correction
        sw_w[r] = 0.0
        sw_head[r] = pd_head[k]
        sw_mag[r] = pd_mag[k]
        sw_stat[r] = pd_stat[k]
    vx, vy, vz = _integrate_swing(sw_q, sw_acc, sw_dt, sw_v, n_pd, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g)
    v_hat[0] = vx
    v_hat[1] = vy
    v_hat[2] = vz


@jit
def _remove_tilt_drift(
    sw_t: FloatArray,
    sw_dt: FloatArray,
    sw_q: FloatArray,
    sw_acc: FloatArray,
    sw_rate: FloatArray,
    sw_v: FloatArray,
    j: int,
    n_sw: int,
    up_lo: int,
    up_hi: int,
    t_k1: float,
    v_seg: FloatArray,
    a_k1: FloatArray,
    q: FloatArray,
    g: float,
    max_angle_rad: float,
    profile: bool,
    ox: float = 0.0,
    oy: float = 0.0,
) -> None:
    """Attitude drift removal over a swing, the rotational twin of Eq. 13b (ours).

    Rows ``up_lo..up_hi−1`` are at rest and show "up"; rows 0..j are the swing, rows after j
    were gathered since and turn with the present attitude.

    At the new stance the accelerometer shows where "up" really is; the tilt the gyro gathered
    over the swing is spread over it in proportion to the angle turned, and the swing's
    accelerations are rotated again and re-integrated (Eq. 13a). A tilt error ε left in the
    swing leaks ε·a_forward into the vertical: a floor rising by 1–2 cm a stride on the x-io logs
    without this. (``ox``, ``oy``): the horizontal velocity the swing should end with less the
    one it starts with (the sensor's on the rolling foot), which is no drift. A mid-swing tilt
    b of ``max_angle_rad`` or more is not taken out: its drift is left for Eq. 13b.
    """
    ux = 0.0
    uy = 0.0
    uz = 0.0
    for r in range(up_lo, up_hi):
        a = qmatrix(sw_q[r]) @ sw_acc[r]
        ux += a[0]
        uy += a[1]
        uz += a[2]
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    if un < 1e-9:
        return
    ux, uy, uz = ux / un, uy / un, uz / un
    s = math.hypot(ux, uy)
    angle = math.atan2(s, uz)
    if angle > max_angle_rad:
        return
    # Rotation taking the measured up (in the estimated floor frame) onto +z: axis u × e_z.
    phi = np.zeros(3)
    if s > 1e-12:
        phi[0] = uy / s * angle
        phi[1] = -ux / s * angle
    # Gyro errors grow with rotation (scale factor, and a saturated axis during the fastest
    # part of the swing) more than with time: spread the correction by the angle turned.
    total = 0.0
    for r in range(j + 1):
        total += sw_rate[r] * sw_dt[r]
    if total <= 0.0:
        return
    done = 0.0
    for r in range(j + 1):
        done += sw_rate[r] * sw_dt[r]
        f = done / total
        _rotate_by_small(sw_q[r], phi[0] * f, phi[1] * f)
    # Eq. 13a again, on the corrected attitude
    vx, vy, vz = _integrate_swing(
        sw_q, sw_acc, sw_dt, sw_v, j + 1, v_seg[0], v_seg[1], v_seg[2], a_k1[0], a_k1[1], a_k1[2], g
    )
    if profile:
        # The horizontal velocity drift left at the rest is put down to a tilt error ψ(t) =
        # b h(t) in mid-swing, which the accelerometer cannot see at either rest: h = 4 f (1 − f)
        # on the angle-turned fraction f vanishes at both. Gravity leaks through it as
        # g (ψ_y, −ψ_x), so the drift is g H (b_y, −b_x) with H = ∫ h dt: solve for b, take
        # ψ out of the attitudes and integrate again (Eq. 13a). Eq. 13b then removes what is
        # left (the vertical, and what the tilt cannot explain).
        hsum = 0.0
        done = 0.0
        for r in range(j + 1):
            done += sw_rate[r] * sw_dt[r]
            f = done / total
            hsum += 4.0 * f * (1.0 - f) * sw_dt[r]
        if hsum > 1e-6:
            by = (vx - ox) / (g * hsum)
            bx = -(vy - oy) / (g * hsum)
            if math.hypot(bx, by) < max_angle_rad:
                done = 0.0
                for r in range(j + 1):
                    done += sw_rate[r] * sw_dt[r]
                    f = done / total
                    h = 4.0 * f * (1.0 - f)
                    _rotate_by_small(sw_q[r], -bx * h, -by * h)
                _integrate_swing(
                    sw_q, sw_acc, sw_dt, sw_v, j + 1,
                    v_seg[0], v_seg[1], v_seg[2], a_k1[0], a_k1[1], a_k1[2], g,
                )  # fmt: skip
    c = qfrom_rotvec(phi)
    for r in range(j + 1, n_sw):
        sw_q[r] = qmul(c, sw_q[r])
    q[:] = qmul(c, q)


@jit
def _stillest_row(
    sw_t: FloatArray,
    sw_stat: FloatArray,
    sw_rate: FloatArray,
    n_sw: int,
    t_from: float,
    tail: int,
    gamma: float,
    max_rate: float,
) -> int:
    """The row of a long swing where a stance was missed, or −1 (ours).

    A foot lands once a stride: a swing that has lasted longer than any step must hold a stance
    the test did not confirm (a runner's foot rests for 2–4 samples, too briefly to confirm).
    It is the row of least test statistic from ``t_from`` on, at least ``tail`` rows before the
    newest (so that the statistic has risen again after it), below ``gamma``, where the foot
    turns slower than ``max_rate`` rad/s (mid-swing the statistic can dip too, but the foot
    turns there at 2–4 rad/s). The swing's integrated velocity is no guide: where the gyro
    clips, the attitude and so the velocity are off by metres per second.
    """
    best = -1
    best_stat = gamma
    for r in range(n_sw - tail):
        if sw_t[r] < t_from or sw_stat[r] >= best_stat:
            continue
        if sw_rate[r] < max_rate:
            best = r
            best_stat = sw_stat[r]
    return best


@jit
def _learnt_climb(sc: FloatArray) -> float:
    """The climb per metre of stride that the accelerometer's errors add (ours): the median
    of the recent strides' climbs per metre, 0 before any (see ``zupt.level_swing``).

    A foot moves through about the same motion every stride, so errors fixed in the sensor's
    frame (per-axis scale, misalignment, and a bias the attitude from gravity hides at rest)
    leak about the same fraction of it into the vertical each time. Indoors most strides are
    level: the median of the last strides is the sensor's, which a short ramp or a flight of
    stairs (whose strides do not enter the ring) does not move.
    """
    count = int(sc[S_CLIMB_COUNT])
    if count == 0:
        return 0.0
    return float(np.median(sc[S_CLIMB_RING : S_CLIMB_RING + count]))


@jit
def _learn_climb(sc: FloatArray, rise_m: float, run_m: float, par: FloatArray) -> None:
    """Put a rest-to-rest stride's climb per metre (rise over horizontal run) into the ring of
    ``_learnt_climb``, unless it is short or steep (a turn on the spot, a stair)."""
    n = int(par[P_CLIMB_N])
    if n <= 0 or run_m < par[P_CLIMB_MIN_STRIDE]:
        return
    slope = rise_m / run_m
    if abs(slope) > par[P_CLIMB_MAX_SLOPE]:
        return
    pos = int(sc[S_CLIMB_POS])
    sc[S_CLIMB_RING + pos] = slope
    sc[S_CLIMB_POS] = (pos + 1) % n
    sc[S_CLIMB_COUNT] = min(sc[S_CLIMB_COUNT] + 1.0, float(n))
    sc[S_CLIMB] = _learnt_climb(sc)


@jit
def _straight_walk(sc: FloatArray, dx: float, dy: float, par: FloatArray) -> float:
    """Heuristic drift elimination (Borenstein, Ojeda and Kwanmuang 2009), as a proportional
    correction: the yaw correction (rad, about the floor's z) for a stride (dx, dy) from rest to
    rest, 0 when there is none.

    Indoors most strides run along a corridor, and corridors run along a few dominant directions
    ``straight_grid_rad`` apart. While the walker goes straight (this stride's direction within
    ``straight_max_turn_rad`` of the previous one's), a stride within
    ``straight_max_deviation_rad`` of a dominant direction is taken to lie along it, and
    ``straight_gain`` of its deviation is turned out of the yaw. The dominant directions are
    not known from a map here: they are the length-weighted circular mean, with period the grid,
    of the straight strides' directions (the first ``straight_reference_strides`` of them).
    A slow gyro drift is turned back; a turn, a diagonal or a curve is left as the gyro saw it.

    The yaw drift a stride gathers is learnt too (the integral term of the controller, by
    ``straight_drift_gain`` of each deviation, Borenstein's integrator counted per stride rather
    than per sample, since a foot's drift comes with its motion): it is turned out at every
    stride, straight or not, so that a steady drift leaves no steady deviation.
    """
    length = math.hypot(dx, dy)
    if length < par[P_HDE_MIN_STRIDE]:
        return 0.0
    h = math.atan2(dy, dx)
    prev = sc[S_HDE_PREV]
    sc[S_HDE_PREV] = h
    corr = float(sc[S_HDE_DRIFT])
    if math.isnan(prev) or abs(wrap_angle(h - prev)) > par[P_HDE_MAX_TURN]:
        return corr
    grid = par[P_HDE_GRID]
    k = 2.0 * math.pi / grid
    if sc[S_HDE_N] >= par[P_HDE_REF_N]:
        # The reference is complete: corrections made before it was would pull the strides
        # it is learnt from towards its first, noisy, guess.
        ref = math.atan2(sc[S_HDE_S], sc[S_HDE_C]) / k
        e = ref - h
        e = (e + 0.5 * grid) % grid - 0.5 * grid  # to the nearest dominant direction
        if abs(e) < par[P_HDE_MAX_DEV]:
            corr += par[P_HDE_GAIN] * e
            sc[S_HDE_DRIFT] += par[P_HDE_DRIFT_GAIN] * e
            sc[S_HDE_UPDATES] += 1.0
            sc[S_HDE_SUM] += abs(par[P_HDE_GAIN] * e)
    if sc[S_HDE_N] < par[P_HDE_REF_N]:
        sc[S_HDE_C] += length * math.cos(k * h)
        sc[S_HDE_S] += length * math.sin(k * h)
        sc[S_HDE_N] += 1.0
    return corr


@jit
def _reopen_swing(
    sw_t: FloatArray,
    sw_dt: FloatArray,
    sw_q: FloatArray,
    sw_acc: FloatArray,
    sw_rate: FloatArray,
    sw_head: FloatArray,
    sw_mag: FloatArray,
    sw_stat: FloatArray,
    sw_v: FloatArray,
    j: int,
    n_sw: int,
    v_hat: FloatArray,
    a_k1: FloatArray,
    g: float,
    sw_w: FloatArray,
) -> int:
    """Rows after a recovered stance at row j become the head of a new swing, their velocity
    integrated again from rest at row j (Eq. 13a, trapezoid). Returns the new row count."""
    ax, ay, az = rotate3(sw_q[j], sw_acc[j, 0], sw_acc[j, 1], sw_acc[j, 2])
    az -= g
    a_k1[0] = ax
    a_k1[1] = ay
    a_k1[2] = az
    m = n_sw - j - 1
    for r in range(m):
        k = j + 1 + r
        sw_t[r] = sw_t[k]
        sw_dt[r] = sw_dt[k]
        sw_q[r] = sw_q[k]
        sw_acc[r] = sw_acc[k]
        sw_rate[r] = sw_rate[k]
        sw_w[r] = sw_w[k]
        sw_head[r] = sw_head[k]
        sw_mag[r] = sw_mag[k]
        sw_stat[r] = sw_stat[k]
    vx, vy, vz = _integrate_swing(sw_q, sw_acc, sw_dt, sw_v, m, 0.0, 0.0, 0.0, ax, ay, az, g)
    v_hat[0] = vx
    v_hat[1] = vy
    v_hat[2] = vz
    return m


@jit
def _lever_accumulate(
    sc: FloatArray,
    wp: FloatArray,
    wi: FloatArray,
    a: FloatArray,
    q: FloatArray,
    g: float,
    dt: float,
    raw: bool,
    min_rate: float,
) -> None:
    """Gather the rolling foot's lever arm from the rows at rest (ours).

    A stance's zero velocity holds where the foot touches the ground, not at the sensor: the
    foot rolls over its heel and its toes, and a sensor at r from the point it rolls about
    (sensor frame) accelerates at ω̇ × r + ω × (ω × r) = ([ω̇]× + [ω]×²) r, what the
    accelerometer reads less gravity. Over consecutive rest rows (``raw``; ω̇ from their two
    rates, the rest at their midpoint) turning at ``min_rate`` (rad/s) or more, the normal
    equations of that linear fit are summed; ``S_LV_TIME`` counts every pair of rest rows.
    """
    r2x = 2.0 * (q[1] * q[3] - q[0] * q[2])  # third row of R (Eq. 8): the floor's up, sensor frame
    r2y = 2.0 * (q[2] * q[3] + q[0] * q[1])
    r2z = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
    fx = a[0] - g * r2x
    fy = a[1] - g * r2y
    fz = a[2] - g * r2z
    if raw and sc[S_LV_PREV_RAW] > 0.5 and dt > 0.0:
        sc[S_LV_TIME] += dt
        dx = (wi[0] - wp[0]) / dt
        dy = (wi[1] - wp[1]) / dt
        dz = (wi[2] - wp[2]) / dt
        mx = 0.5 * (wi[0] + wp[0])
        my = 0.5 * (wi[1] + wp[1])
        mz = 0.5 * (wi[2] + wp[2])
        m2 = mx * mx + my * my + mz * mz
        # A foot that hardly turns tells nothing of r (ω × r ≈ 0) and its ω̇ is noise.
        if m2 >= min_rate * min_rate:
            # M = [ω̇]× + ω ωᵀ − |ω|² I
            m00 = mx * mx - m2
            m01 = mx * my - dz
            m02 = mx * mz + dy
            m10 = my * mx + dz
            m11 = my * my - m2
            m12 = my * mz - dx
            m20 = mz * mx - dy
            m21 = mz * my + dx
            m22 = mz * mz - m2
            bx = 0.5 * (fx + sc[S_LV_FPREV])
            by = 0.5 * (fy + sc[S_LV_FPREV + 1])
            bz = 0.5 * (fz + sc[S_LV_FPREV + 2])
            n = S_LV_N
            sc[n] += m00 * m00 + m10 * m10 + m20 * m20
            sc[n + 1] += m00 * m01 + m10 * m11 + m20 * m21
            sc[n + 2] += m00 * m02 + m10 * m12 + m20 * m22
            sc[n + 3] += m01 * m01 + m11 * m11 + m21 * m21
            sc[n + 4] += m01 * m02 + m11 * m12 + m21 * m22
            sc[n + 5] += m02 * m02 + m12 * m12 + m22 * m22
            sc[S_LV_C] += m00 * bx + m10 * by + m20 * bz
            sc[S_LV_C + 1] += m01 * bx + m11 * by + m21 * bz
            sc[S_LV_C + 2] += m02 * bx + m12 * by + m22 * bz
    sc[S_LV_FPREV] = fx
    sc[S_LV_FPREV + 1] = fy
    sc[S_LV_FPREV + 2] = fz
    sc[S_LV_PREV_RAW] = 1.0 if raw else 0.0


@jit
def _lever_solve(sc: FloatArray, par: FloatArray) -> None:
    """The lever arm from the gathered normal equations into ``sc[S_LV_R:+3]`` (sensor frame, m).

    A foot turns mostly about one axis, along which the arm is not seen (nor does it matter:
    ω × r ignores it), so a ridge of ``P_LEVER_RIDGE`` times the mean diagonal pulls what the
    rows cannot tell towards zero. Zero until ``P_LEVER_MIN_S`` of rest is gathered, and zero if
    the fit is longer than ``P_LEVER_MAX`` (no foot is that long: the model does not hold).
    """
    n = S_LV_N
    r = S_LV_R
    sc[r] = 0.0
    sc[r + 1] = 0.0
    sc[r + 2] = 0.0
    if sc[S_LV_TIME] < par[P_LEVER_MIN_S]:
        return
    lam = par[P_LEVER_RIDGE] * (sc[n] + sc[n + 3] + sc[n + 5]) / 3.0
    a00 = sc[n] + lam
    a01 = sc[n + 1]
    a02 = sc[n + 2]
    a11 = sc[n + 3] + lam
    a12 = sc[n + 4]
    a22 = sc[n + 5] + lam
    c0, c1, c2 = sc[S_LV_C], sc[S_LV_C + 1], sc[S_LV_C + 2]
    # Cramer's rule on the symmetric 3 × 3
    k00 = a11 * a22 - a12 * a12
    k01 = a02 * a12 - a01 * a22
    k02 = a01 * a12 - a02 * a11
    det = a00 * k00 + a01 * k01 + a02 * k02
    if not abs(det) > 1e-300:
        return
    k11 = a00 * a22 - a02 * a02
    k12 = a01 * a02 - a00 * a12
    k22 = a00 * a11 - a01 * a01
    x = (k00 * c0 + k01 * c1 + k02 * c2) / det
    y = (k01 * c0 + k11 * c1 + k12 * c2) / det
    z = (k02 * c0 + k12 * c1 + k22 * c2) / det
    if math.sqrt(x * x + y * y + z * z) > par[P_LEVER_MAX]:
        return
    sc[r] = x
    sc[r + 1] = y
    sc[r + 2] = z


@jit
def _set_rest_lever_velocity(sc: FloatArray, q: FloatArray, w: FloatArray, on: bool) -> None:
    """The sensor's velocity on the rolling foot at the latest rest row (where the next swing's
    Eq. 13b starts), from the arm solved at the last rest."""
    if not on:
        return
    vx, vy, vz = lever_velocity(q, w[0], w[1], w[2], sc[S_LV_R : S_LV_R + 3])
    sc[S_LV_VK1] = vx
    sc[S_LV_VK1 + 1] = vy
    sc[S_LV_VK1 + 2] = vz


@jit
def process(
    t_in: FloatArray,
    acc: FloatArray,
    gyr: FloatArray,
    acc_lp: FloatArray,
    mag_lp: FloatArray,
    mag_fresh: FloatArray,
    par: FloatArray,
    sc: FloatArray,
    q: FloatArray,
    q0: FloatArray,
    v_hat: FloatArray,
    p: FloatArray,
    v_seg: FloatArray,
    gyro_prev: FloatArray,
    gb: FloatArray,
    a_prev: FloatArray,
    a_k1: FloatArray,
    kf_x: FloatArray,
    kf_P: FloatArray,
    ring_a: FloatArray,
    ring_g: FloatArray,
    ring_sums: FloatArray,
    sw_t: FloatArray,
    sw_dt: FloatArray,
    sw_v: FloatArray,
    sw_q: FloatArray,
    sw_head: FloatArray,
    sw_mag: FloatArray,
    sw_stat: FloatArray,
    sw_acc: FloatArray,
    sw_rate: FloatArray,
    sw_w: FloatArray,
    pd_t: FloatArray,
    pd_dt: FloatArray,
    pd_q: FloatArray,
    pd_acc: FloatArray,
    pd_head: FloatArray,
    pd_mag: FloatArray,
    pd_stat: FloatArray,
    tmp_v: FloatArray,
    tmp_p: FloatArray,
    o_t: FloatArray,
    o_p: FloatArray,
    o_v: FloatArray,
    o_q: FloatArray,
    o_std: FloatArray,
    o_st: FloatArray,
    o_head: FloatArray,
    o_mag: FloatArray,
    o_stat: FloatArray,
) -> int:
    """Process rows of one block; returns how many final poses were written to the ``o_*`` arrays.

    All arrays but the inputs and outputs are state, updated in place.
    """
    g = par[P_GRAVITY]
    ring_n = int(par[P_RING])
    cap = sw_t.shape[0]
    zupt = par[P_ZUPT] > 0.5
    heading_on = par[P_HEADING] > 0.5
    n_out = 0
    out = (o_t, o_p, o_v, o_q, o_std, o_st, o_head, o_mag, o_stat)
    zero3 = np.zeros(3)
    q0c = qconj(q0)
    w_i = np.empty(3)  # this sample's angular rate less the learnt bias, rad/s
    w_p = np.empty(3)  # the previous sample's
    lever = par[P_LEVER] > 0.5
    lv_a = np.zeros(3)  # the sensor's velocity on the rolling foot at a swing's start, m/s
    lv_b = np.zeros(3)  # ... and at its end
    for i in range(t_in.shape[0]):
        t = t_in[i]
        dt = 0.0 if math.isnan(sc[S_T_PREV]) else max(t - sc[S_T_PREV], 0.0)
        sc[S_T_PREV] = t
        w_i[0] = gyr[i, 0] - gb[0]
        w_i[1] = gyr[i, 1] - gb[1]
        w_i[2] = gyr[i, 2] - gb[2]

        # Stance test (2.3.1) on a trailing window.
        pos = int(sc[S_RING_POS])
        if sc[S_RING_COUNT] >= ring_n:
            ring_push(ring_sums, ring_a[pos], ring_g[pos], -1.0)
        ring_a[pos] = acc[i]
        ring_g[pos] = w_i
        ring_push(ring_sums, ring_a[pos], ring_g[pos], 1.0)
        sc[S_RING_POS] = (pos + 1) % ring_n
        sc[S_RING_COUNT] = min(sc[S_RING_COUNT] + 1, ring_n)
        if sc[S_RING_POS] == 0:
            ring_resum(ring_sums, ring_a, ring_g, int(sc[S_RING_COUNT]))  # no drift of the sums
        if par[P_DETECTOR] < 0.5:
            stat = threshold_statistic(acc_lp[i], g)
            raw = stat < par[P_THRESHOLD]
        else:
            stat = shoe_from_sums(
                ring_sums, int(sc[S_RING_COUNT]), g, par[P_SIGMA_A], par[P_SIGMA_W]
            )
            gamma = par[P_GAMMA]
            if par[P_ADAPT] > 0.5:
                gamma = _adaptive_gamma(
                    sc,
                    stat,
                    dt,
                    par[P_GAMMA],
                    par[P_GAMMA_MAX],
                    par[P_ADAPT_DECAY],
                    par[P_ADAPT_MIX],
                )
            raw = stat < gamma

        if par[P_BIAS_ONLINE] > 0.5:
            _learn_gyro_bias(sc, gb, ring_sums, gyr[i], raw, t, dt, par)

        # Orientation (Eq. 9–12), gains by gait phase.
        kp = par[P_KP_STANCE] if raw else par[P_KP_SWING]
        if par[P_GRAVITY_CORRECTION] < 0.5:
            kp = 0.0
        fb = acc_lp if par[P_USE_LOWPASS] > 0.5 else acc
        yaw_before = yaw_of_product(q, q0c)
        # The rate over the interval ending at this sample: the mean of its two end samples
        # (trapezoid). The newest sample alone leads the attitude by half a sample, which at
        # 10 rad/s and 200 Hz leaks gravity into the swing's velocity (0.6 % of distance).
        if sc[S_GYRO_PREV_SET] < 0.5:
            gyro_prev[:] = w_i
            sc[S_GYRO_PREV_SET] = 1.0
        w_p[:] = gyro_prev
        wx = 0.5 * (gyro_prev[0] + w_i[0])
        wy = 0.5 * (gyro_prev[1] + w_i[1])
        wz = 0.5 * (gyro_prev[2] + w_i[2])
        # Second-order (coning) term of the rotation over the step for a rate varying linearly
        # across it: θ = ω̄ Δt + (Δt²/12) ω(t−1) × ω(t).
        c = dt / 12.0
        wx += c * (gyro_prev[1] * w_i[2] - gyro_prev[2] * w_i[1])
        wy += c * (gyro_prev[2] * w_i[0] - gyro_prev[0] * w_i[2])
        wz += c * (gyro_prev[0] * w_i[1] - gyro_prev[1] * w_i[0])
        gyro_prev[0] = w_i[0]
        gyro_prev[1] = w_i[1]
        gyro_prev[2] = w_i[2]
        orientation_step_inplace(q, wx, wy, wz, fb[i, 0], fb[i, 1], fb[i, 2], dt, kp)

        # Heading (Table 1): yaw of the foot frame (the sensor as it sat at warm-up), Eq. 24c.
        mag_used = False
        yaw_now = yaw_of_product(q, q0c)
        if heading_on:
            qn = q.copy()
            rate = wrap_angle(yaw_now - yaw_before) / dt if dt > 0.0 else 0.0
            kf_x[0] = yaw_before
            yaw_predict(kf_x, kf_P, rate, dt, par[P_Q_YAW], par[P_Q_BIAS])  # Eq. 25
            qp = qmul(qabout_z(wrap_angle(kf_x[0] - yaw_now)), qn)
            if mag_fresh[i] > 0.5 and (raw or par[P_HEADING_STANCE_ONLY] < 0.5):
                theta, norm, dip = field_heading(qmatrix(qp) @ mag_lp[i])
                if sc[S_MAG_REF_SET] < 0.5:
                    sc[S_MAG_THETA_REF] = theta
                    sc[S_MAG_REF_SET] = 1.0
                ok = abs(norm / sc[S_MAG_NORM_REF] - 1.0) < par[P_GATE_MAG]
                ok = ok and abs(dip - sc[S_MAG_DIP_REF]) < par[P_GATE_DIP]
                if ok:
                    z = wrap_angle(kf_x[0] - (theta - sc[S_MAG_THETA_REF]))  # Eq. 23, levelled
                    yaw_update(kf_x, kf_P, z, par[P_R_STD])  # Eq. 26
                    mag_used = True
                    sc[S_MAG_UPDATES] += 1.0
            q[:] = qmul(qabout_z(wrap_angle(kf_x[0] - yaw_now)), qn)
            yaw_now = kf_x[0]

        # Gravity-free acceleration in the floor frame (Eq. 7).
        anx, any_, anz = rotate3(q, acc[i, 0], acc[i, 1], acc[i, 2])
        anz -= g
        # Velocity by the trapezoid over the interval (Eq. 13a with the interval's mean).
        amx = 0.5 * (a_prev[0] + anx)
        amy = 0.5 * (a_prev[1] + any_)
        amz = 0.5 * (a_prev[2] + anz)
        apx, apy, apz = a_prev[0], a_prev[1], a_prev[2]
        a_prev[0] = anx
        a_prev[1] = any_
        a_prev[2] = anz
        if lever:
            # Only rows of a confirmed stance (flat foot, heel-off: the roll over the toes that
            # the next swing starts from), not those still held in the swing (the heel strike's
            # impact and sole compression, which no fixed pivot explains).
            _lever_accumulate(
                sc, w_p, w_i, acc[i], q, g, dt, raw and sc[S_IN_SWING] < 0.5, par[P_LEVER_MIN_RATE]
            )
        std0 = par[P_INITIAL_STD]
        frac = par[P_DRIFT_FRACTION]

        if not zupt:
            # Plain double integration (thesis Table 3, first row).
            dpx = (v_hat[0] + 0.5 * amx * dt) * dt
            dpy = (v_hat[1] + 0.5 * amy * dt) * dt
            dpz = (v_hat[2] + 0.5 * amz * dt) * dt
            p[0] += dpx
            p[1] += dpy
            p[2] += dpz
            v_hat[0] += amx * dt
            v_hat[1] += amy * dt
            v_hat[2] += amz * dt
            sc[S_DIST] += math.hypot(dpx, dpy)
            std = math.sqrt(std0 * std0 + (frac * sc[S_DIST]) ** 2)
            n_out = _emit(
                n_out,
                t,
                p,
                v_hat,
                q,
                std,
                raw,
                yaw_now,
                mag_used,
                stat,
                out,
            )
            continue

        if raw:
            if sc[S_RAW_RUN] == 0:
                sc[S_RAW_RUN_T0] = t
                sc[S_RAW_RUN_INDEX] = sc[S_N_SWING]
            sc[S_RAW_RUN] += 1
        else:
            sc[S_RAW_RUN] = 0

        if sc[S_IN_SWING] < 0.5:
            if raw:
                std = math.sqrt(std0 * std0 + (frac * sc[S_DIST]) ** 2)
                pd_cap = pd_t.shape[0]
                if pd_cap == 0:
                    n_out = _emit(
                        n_out, t, p, zero3, q, std, True, yaw_now, mag_used, stat, out
                    )  # fmt: skip
                    sc[S_T_K1] = t
                    _set_rest_lever_velocity(sc, q, w_i, lever)
                    continue
                # Hold the last rest rows back: when the foot lifts, the test notices only
                # some samples later, and those samples belong to the swing.
                head = int(sc[S_PD_HEAD])
                n_pd = int(sc[S_PD_N])
                if n_pd == pd_cap:
                    n_out = _emit(
                        n_out, pd_t[head], p, zero3, pd_q[head], std, True, pd_head[head],
                        pd_mag[head] > 0.5, pd_stat[head], out,
                    )  # fmt: skip
                    sc[S_T_K1] = pd_t[head]
                    head = (head + 1) % pd_cap
                    n_pd -= 1
                slot = (head + n_pd) % pd_cap
                pd_t[slot] = t
                pd_dt[slot] = dt
                pd_q[slot] = q
                pd_acc[slot] = acc[i]
                pd_head[slot] = yaw_now
                pd_mag[slot] = 1.0 if mag_used else 0.0
                pd_stat[slot] = stat
                sc[S_PD_HEAD] = head
                sc[S_PD_N] = n_pd + 1
                continue
            sc[S_IN_SWING] = 1.0
            sc[S_N_SWING] = 0
            v_hat[:] = 0.0
            v_seg[:] = 0.0
            a_k1[0] = apx  # the last rest sample's, for a re-integration
            a_k1[1] = apy
            a_k1[2] = apz
            n_pd = int(sc[S_PD_N])
            if n_pd > 0:
                # The held rest rows open the swing (their drift is removed with it, Eq. 13b).
                a_k1[:] = 0.0
                _open_swing_with_pending(
                    pd_t, pd_dt, pd_q, pd_acc, pd_head, pd_mag, pd_stat, int(sc[S_PD_HEAD]),
                    n_pd, sw_t, sw_dt, sw_q, sw_acc, sw_rate, sw_head, sw_mag, sw_stat, sw_v,
                    v_hat, g, sw_w,
                )  # fmt: skip
                # The held rows are taken as not turning (above): the swing starts from rest.
                sc[S_LV_VK1 : S_LV_VK1 + 3] = 0.0
                sc[S_N_SWING] = n_pd
                sc[S_PD_N] = 0
                sc[S_PD_HEAD] = 0

        # In swing: integrate (Eq. 13a) and hold the row until the swing's end is known.
        v_hat[0] += amx * dt  # Eq. 13a
        v_hat[1] += amy * dt
        v_hat[2] += amz * dt
        k = int(sc[S_N_SWING])
        sw_t[k] = t
        sw_dt[k] = dt
        sw_v[k] = v_hat
        sw_q[k] = q
        sw_head[k] = yaw_now
        sw_mag[k] = 1.0 if mag_used else 0.0
        sw_stat[k] = stat
        sw_acc[k] = acc[i]
        sw_rate[k] = math.sqrt(w_i[0] ** 2 + w_i[1] ** 2 + w_i[2] ** 2)
        sw_w[k] = w_i
        sc[S_N_SWING] = k + 1
        n_sw = k + 1

        # A step's swing lasts a few tenths of a second; a short dip of the test statistic sooner
        # than ``min_swing_s`` after toe-off is mid-swing, not a stance (a long one is a stance:
        # a shuffle, a turn on the spot).
        held = t - sc[S_RAW_RUN_T0]
        early = (sc[S_RAW_RUN_T0] - sw_t[0]) < par[P_MIN_SWING]
        sure = held >= 3 * par[P_MIN_STANCE]
        confirmed = raw and held >= par[P_MIN_STANCE] and (not early or sure)
        if confirmed and not sure:
            # The integrated velocity drifts by little over one swing: a foot that the inertial
            # solution sees moving fast is still in the air, however still it looks (late swing).
            # Judged by speed, and by the mid-swing tilt error that speed would take: a slow
            # swing (a turn through a door) passes through a moment of no rotation at about g.
            jr = int(sc[S_RAW_RUN_INDEX])
            speed = math.sqrt(sw_v[jr, 0] ** 2 + sw_v[jr, 1] ** 2 + sw_v[jr, 2] ** 2)
            confirmed = speed < par[P_MAX_SPEED]
            if confirmed:
                confirmed = _implied_tilt(sw_rate, sw_dt, sw_v, jr, g) < par[P_MAX_TILT_IMPLIED]
            if confirmed and math.isfinite(par[P_MAX_PEAK_FRAC]):
                # A foot that comes to rest has slowed down from its swing: a brief stance where
                # the integrated speed is still near its peak over the swing is mid-swing.
                confirmed = not _still_at_swing_speed(sw_v, jr, speed, par[P_MAX_PEAK_FRAC])

        recovered = -1
        if (not confirmed) and par[P_MAX_AIR] > 0.0 and t - sw_t[0] >= par[P_MAX_AIR]:
            recovered = _stillest_row(
                sw_t, sw_stat, sw_rate, n_sw, sw_t[0] + par[P_MIN_SWING], ring_n,
                par[P_RECOVER_GAMMA], par[P_RECOVER_RATE],
            )  # fmt: skip
        forced = (not confirmed) and recovered < 0 and n_sw >= cap
        if not (confirmed or forced or recovered >= 0):
            continue
        rest = confirmed or recovered >= 0
        if confirmed:
            j = int(sc[S_RAW_RUN_INDEX])
            if par[P_REST_STILLEST] > 0.5:
                j = stillest_row_from(sw_rate, j, n_sw)
            up_lo, up_hi = j, n_sw
        elif recovered >= 0:
            j = recovered
            up_lo, up_hi = max(0, j - ring_n + 1), j + 1  # the rows of its stance window
        else:
            j = n_sw - 1
            up_lo, up_hi = 0, 0
        start_at_rest = v_seg[0] == 0.0 and v_seg[1] == 0.0 and v_seg[2] == 0.0
        lv_a[:] = 0.0
        lv_b[:] = 0.0
        if rest and lever:
            # Zero velocity at the contact point: the sensor ends (and, from a rest, starts) the
            # swing at the rolling foot's ω × r, not at zero.
            _lever_solve(sc, par)
            if start_at_rest:
                lv_a[:] = sc[S_LV_VK1 : S_LV_VK1 + 3]
            bx, by, bz = lever_velocity(
                sw_q[j], sw_w[j, 0], sw_w[j, 1], sw_w[j, 2], sc[S_LV_R : S_LV_R + 3]
            )
            lv_b[0] = bx
            lv_b[1] = by
            lv_b[2] = bz
        if rest and par[P_TILT] > 0.5:
            _remove_tilt_drift(
                sw_t, sw_dt, sw_q, sw_acc, sw_rate, sw_v, j, n_sw, up_lo, up_hi, sc[S_T_K1],
                v_seg, a_k1, q, g, par[P_TILT_MAX], par[P_TILT_PROFILE] > 0.5,
                lv_b[0] - lv_a[0], lv_b[1] - lv_a[1],
            )  # fmt: skip
        # Close the swing at row j (k2): drift removal (Eq. 13b) and positions (Eq. 14).
        if rest:
            # The velocity drift this stance removes (Eq. 13b's v̂(k2)), for the diagnostics.
            sc[S_DRIFT_SUM] += math.sqrt(sw_v[j, 0] ** 2 + sw_v[j, 1] ** 2 + sw_v[j, 2] ** 2)
        length = correct_swing(sw_t, sw_dt, sw_v, j + 1, sc[S_T_K1], p, v_seg, rest, tmp_v, tmp_p)
        if rest and lever:
            length = add_lever_velocity(
                sw_t, sw_dt, tmp_v, tmp_p, j + 1, sc[S_T_K1], p, lv_a, lv_b
            )  # fmt: skip
        if rest and start_at_rest and par[P_LEVEL_MAX] > 0.0:
            run_m = math.hypot(tmp_p[j, 0] - p[0], tmp_p[j, 1] - p[1])
            rise_m = tmp_p[j, 2] - p[2]
            # The gate takes the climb from the first stride on; a stride that is not level
            # loses it only once a few strides agree on it (one stride's is noise).
            climb_m = sc[S_CLIMB] * run_m if par[P_CLIMB_N] > 0.0 else 0.0
            known = sc[S_CLIMB_COUNT] >= par[P_CLIMB_MIN_N]
            level_swing(
                sw_t, tmp_v, tmp_p, j + 1, sc[S_T_K1], p[2], par[P_LEVEL_MAX], climb_m,
                climb_m if known else 0.0,
            )  # fmt: skip
            if level_rise(rise_m, climb_m, par[P_LEVEL_MAX]):
                sc[S_LEVELLED] += 1.0
            _learn_climb(sc, rise_m, run_m, par)
        d0 = sc[S_DIST]
        for r in range(j + 1):
            step = math.hypot(
                tmp_p[r, 0] - (p[0] if r == 0 else tmp_p[r - 1, 0]),
                tmp_p[r, 1] - (p[1] if r == 0 else tmp_p[r - 1, 1]),
            )
            d0 += step
            std = math.sqrt(std0 * std0 + (frac * d0) ** 2)
            n_out = _emit(
                n_out,
                sw_t[r],
                tmp_p[r],
                tmp_v[r],
                sw_q[r],
                std,
                rest and r == j,
                sw_head[r],
                sw_mag[r] > 0.5,
                sw_stat[r],
                out,
            )
        sc[S_DIST] += length
        if rest and par[P_HDE] > 0.5:
            turn = _straight_walk(sc, tmp_p[j, 0] - p[0], tmp_p[j, 1] - p[1], par)
            if turn != 0.0:
                # From row j on, the attitude turns about the floor's z (the rows after j are
                # at rest or open the next swing, which is integrated again from them).
                cz = qabout_z(turn)
                for r in range(j + 1, n_sw):
                    sw_q[r] = qmul(cz, sw_q[r])
                q[:] = qmul(cz, q)
        p[:] = tmp_p[j]
        # The newest row's floor-frame acceleration on its attitude as corrected above (the
        # tilt correction's c, the straight-walk turn): the next row's trapezoid (Eq. 13a)
        # starts from it, so the attitudes the poses carry are those the positions integrate.
        anx, any_, anz = rotate3(q, acc[i, 0], acc[i, 1], acc[i, 2])
        a_prev[0] = anx
        a_prev[1] = any_
        a_prev[2] = anz - g
        if confirmed:
            std = math.sqrt(std0 * std0 + (frac * sc[S_DIST]) ** 2)
            for r in range(j + 1, n_sw):
                n_out = _emit(
                    n_out,
                    sw_t[r],
                    p,
                    zero3,
                    sw_q[r],
                    std,
                    True,
                    sw_head[r],
                    sw_mag[r] > 0.5,
                    sw_stat[r],
                    out,
                )
            sc[S_IN_SWING] = 0.0
            sc[S_SWINGS] += 1.0
            sc[S_T_K1] = t
            _set_rest_lever_velocity(sc, q, w_i, lever)
            v_hat[:] = 0.0
            v_seg[:] = 0.0
            sc[S_N_SWING] = 0
            sc[S_RAW_RUN] = 0
        elif recovered >= 0:
            # The foot rested at row j and is in the air again: the later rows open a new swing.
            sc[S_SWINGS] += 1.0
            sc[S_SWINGS_RECOVERED] += 1.0
            sc[S_T_K1] = sw_t[j]
            sc[S_LV_VK1 : S_LV_VK1 + 3] = lv_b
            v_seg[:] = 0.0
            m = _reopen_swing(
                sw_t, sw_dt, sw_q, sw_acc, sw_rate, sw_head, sw_mag, sw_stat, sw_v, j, n_sw,
                v_hat, a_k1, g, sw_w,
            )  # fmt: skip
            sc[S_N_SWING] = m
            if sc[S_RAW_RUN] > 0:
                # A run of the test under way began after row j: its row moves with the rows.
                sc[S_RAW_RUN_INDEX] = max(sc[S_RAW_RUN_INDEX] - (j + 1), 0.0)
        else:
            # A swing too long to be a step: pass it through uncorrected and flag it.
            sc[S_SWINGS_FORCED] += 1.0
            sc[S_T_K1] = sw_t[j]
            sc[S_LV_VK1 : S_LV_VK1 + 3] = 0.0
            v_seg[:] = tmp_v[j]
            v_hat[:] = tmp_v[j]
            sc[S_N_SWING] = 0
            sc[S_RAW_RUN] = 0
    return n_out
