"""A walker: footfalls along a route, the foot's pose through each stride, and the hand's pose.

The gait cycle of thesis 2.3 — stance, heel-off, swing, heel-strike — is modelled for the foot
that carries the IMU. Between two foot-flat stances the foot moves along closed-form curves of the
stride phase τ ∈ [0, 1] (regularised incomplete beta functions and polynomial bumps), so that
position, velocity and acceleration, and the Euler angles and their rates, are all known
exactly at any time; the IMU's true specific force and angular rate follow from them without
numerical differentiation. At stance the foot is exactly at rest (zero velocity, zero rate).

Foot orientation: R = Rz(ψ) Ry(θ) Rx(φ) (thesis Eq. 1a), ψ yaw, θ pitch (positive = toe down,
as at heel-off), φ roll, then a fixed mounting rotation from sensor to foot. Quaternions are
Hamilton [w, x, y, z], sensor-to-floor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.special import beta as beta_fn
from scipy.special import betainc

from estimator.sim.sway import StanceMotion
from estimator.types import FloatArray


@dataclass(frozen=True)
class WalkerProfile:
    """How a person walks. Speeds in m/s, lengths in m, angles in degrees, times in s."""

    name: str = "typical"
    speed_mps: float = 1.2
    """Cruising speed on a straight corridor (0.5–1.5 m/s)."""
    speed_jitter: float = 0.04
    """Stride-to-stride relative variation of speed (1-sigma)."""
    stride_coef: float = 1.22
    """Stride length L = stride_coef · v^0.6 (m, v in m/s): 0.81 m at 0.5 m/s, 1.22 m at 1,
    1.55 m at 1.5 (normal adult gait; stride time L/v falls from 1.6 s to 1.0 s)."""
    flat_fraction_at_1mps: float = 0.30
    """Share of a stride the foot is flat and still at 1 m/s; it shrinks with speed."""
    flat_fraction_per_mps: float = -0.15
    toe_off_pitch_deg: float = 68.0
    heel_strike_pitch_deg: float = 28.0
    clearance_m: float = 0.12
    """Peak height of the sensor above its stance height during swing."""
    roll_deg: float = 2.0
    twist_deg: float = 12.0
    """Peak external/internal rotation (yaw) of the foot through the swing."""
    impact_mm: float = 1.2
    """Amplitude of the heel-strike transient (sole compression), mm; gives the sharp
    acceleration peaks of real foot IMUs."""
    impact_width_s: float = 0.018
    foot_lateral_m: float = 0.09
    """The IMU foot (right) walks this far right of the body's path."""
    toe_out_deg: float = 6.0
    pause_probability: float = 0.01
    """Chance, per stride, of stopping for a while (looking, listening)."""
    pause_s: tuple[float, float] = (1.0, 3.0)
    door_hesitation_s: float = 0.8
    """Stop at a door before passing it (finding the handle)."""
    door_slowdown: float = 0.65
    """Speed factor within ``door_zone_m`` of a door."""
    door_zone_m: float = 1.5
    turn_slowdown_per_rad: float = 0.25
    """Speed falls by this fraction per radian of turn within the next stride."""
    corner_radius_m: float = 1.0
    turn_around_deg: float = 135.0
    """Turns sharper than this are made on a tight circle that reaches the node: a walker turning
    back walks up to the node (a surveyor marks it there) instead of rounding the corner, which
    for a U-turn would cut up to half of both edges."""
    turn_around_radius_m: float = 0.2
    wander_m: float = 0.08
    """Lateral wander about the route (1-sigma), slow (wavelengths of 6–20 m)."""
    drift_m: float = 0.0
    """Extra slow drift off the route (amplitude, m): a walker who strays."""
    hand_height_m: float = 1.0
    hand_forward_m: float = 0.35
    hand_lateral_m: float = 0.2
    hand_yaw_lag_s: float = 0.4
    """The hand turns this long after the walking direction does."""
    hand_yaw_wobble_deg: float = 4.0
    hand_tilt_wobble_deg: float = 3.0
    hand_bob_m: float = 0.012
    hand_hold_yaw_deg: float = 5.0
    """1-sigma of the constant offset between the MTS's heading and the walking direction."""
    stance_motion: StanceMotion = StanceMotion()
    """The foot's micro-motion while it is on the ground (postural sway, the heel-to-forefoot
    rock of a walking stance, tremor; estimator/sim/sway.py); added to readings, never to the
    truth."""
    mount_tilt_deg: tuple[float, float, float] = (3.0, 30.0, 0.0)
    """Fixed sensor-to-foot rotation (roll, pitch, yaw) of the strapped-on IMU: on the instep,
    whose surface slopes down to the toes by about 30° (the shared logs' sensors sit 28–37°
    from level at rest), so its x axis points forward and down."""

    rolling_foot: bool = False
    """The foot rolls over its toes (ours; off by default while its figures are judged): each
    move begins with heel-off (``heel_off_fraction`` of the stride before the swing's
    translation), a heel rise about the metatarsal heads that grows slowly (τ^2.2) to
    ``heel_rise_deg`` at toe-off, the sensor ``toe_lever_m`` from that pivot; so in the last part
    of stance, as on a real foot, the sensor turns (1.45 rad/s where the estimator's stance test
    lets go on the noisy GX5 walks; the shared logs 1.5–2.3) and moves (ω × r, 0.10 m/s; the
    logs 0.09–0.17). Off: the sensor's path and attitude are drawn independently and the foot is
    still until the swing."""
    heel_off_fraction: float = 0.08
    """Heel-off to the start of the swing's translation, as a share of the stride (taken from
    the start of the move, the flat foot keeping its length): heel rise to toe-off is then
    ~28 % of the stride (gait studies: ~30 % → 60 % of the cycle, terminal stance and
    pre-swing), the flat foot ~24 % (the shared logs' still share, ``lodestone sim realism``)."""
    toe_lever_m: tuple[float, float, float] = (-0.06, 0.0, 0.04)
    """The sensor from the point the foot rolls about at heel-off (the metatarsal heads), foot
    frame (x forward, z up), m: an instep sensor 6 cm behind and 4 cm above them (7.2 cm; the
    lever-arm fit of ``zupt.lever_arm`` finds 6–8 cm on the shared logs)."""
    heel_rise_deg: float = 20.0
    """Pitch the heel rise alone reaches at toe-off, deg (the rest of ``toe_off_pitch_deg`` is
    the swing's toe-down lobe): from heel-off it grows as τ^2.2, so that the foot turns a few
    degrees at 1–2 rad/s before its lift, as real foot IMUs show (the shared logs turn
    7.7–9.1° over a stance the estimator holds and let go at 1.5–2.3 rad/s)."""

    def stride_length_m(self, speed_mps: FloatArray | float) -> FloatArray:
        return np.asarray(self.stride_coef * np.power(speed_mps, 0.6), dtype=np.float64)

    def flat_fraction(self, speed_mps: FloatArray | float) -> FloatArray:
        f = self.flat_fraction_at_1mps + self.flat_fraction_per_mps * (np.asarray(speed_mps) - 1.0)
        return np.asarray(np.clip(f, 0.15, 0.5), dtype=np.float64)


PROFILES: dict[str, WalkerProfile] = {
    "typical": WalkerProfile(),
    "cane": WalkerProfile(
        name="cane", speed_mps=0.6, speed_jitter=0.08, toe_off_pitch_deg=45.0,
        heel_strike_pitch_deg=18.0, clearance_m=0.09, impact_mm=0.6, pause_probability=0.04,
        pause_s=(1.0, 4.0), door_hesitation_s=1.8, door_slowdown=0.6, turn_slowdown_per_rad=0.3,
        wander_m=0.15, hand_yaw_wobble_deg=6.0, hand_tilt_wobble_deg=4.0,
    ),
    "brisk": WalkerProfile(
        name="brisk", speed_mps=1.45, toe_off_pitch_deg=72.0, heel_strike_pitch_deg=30.0,
        clearance_m=0.14, impact_mm=1.5, pause_probability=0.0, door_hesitation_s=0.4,
        door_slowdown=0.8, turn_slowdown_per_rad=0.2,
    ),
    "surveyor": WalkerProfile(
        name="surveyor", speed_mps=1.0, speed_jitter=0.02, pause_probability=0.0,
        door_hesitation_s=0.0, door_slowdown=0.9, turn_slowdown_per_rad=0.1, wander_m=0.03,
        hand_yaw_wobble_deg=1.5, hand_tilt_wobble_deg=1.0, hand_bob_m=0.005,
        hand_hold_yaw_deg=1.0, hand_yaw_lag_s=0.2,
    ),
}  # fmt: skip
"""Walker profiles by name: slow with a cane, typical, brisk, and a steady surveyor."""

# Shape exponents of the stride (dimensionless; chosen so that the phases fall where gait
# studies put them: heel-off and toe-off in the first third, heel-strike at ~85 % of the motion).
_FWD_A, _FWD_B = 3.2, 2.4
_Z_P, _Z_R = 2.2, 3.0  # height bump: peak at 42 %
_TOE_P, _TOE_R = 2.2, 4.8  # toe-down lobe (heel-off → toe-off): peak at 31 %
_HEEL_P, _HEEL_R = 18.0, 2.5  # toe-up lobe (heel-strike): peak at 88 %, then the foot slaps flat
_YAW_A = 3.0  # yaw and lateral changes I_τ(3, 3): smooth steps
# A yaw twist of the foot (external then internal rotation) whose rate peaks where the pitch
# rate changes sign at toe-off (~31 %): real feet rotate in 3-D, so their angular rate never
# vanishes mid-swing. Roll is kept small: roll and pitch rates together cone, and a 10° roll
# makes a first-order 200 Hz strapdown drift by 0.5 % of distance on its own.
_TWIST_P1, _TWIST_R1 = 2.2, 8.8  # external-rotation lobe, peak at 20 %
_TWIST_P2, _TWIST_R2 = 4.5, 5.5  # internal-rotation lobe, peak at 45 %: steepest between
_ROLL_P = 3.0
_IMPACT_AT = 0.89  # heel-strike transient centred at this phase


@dataclass(frozen=True)
class BodyPath:
    """The path the walker's body follows: dense samples by arc length with heading."""

    s_m: FloatArray
    xy_m: FloatArray
    heading_rad: FloatArray  # unwrapped

    def at(self, s_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(xy (N, 2), heading (N,)) at arc lengths s."""
        s = np.clip(s_m, 0.0, self.s_m[-1])
        x = np.interp(s, self.s_m, self.xy_m[:, 0])
        y = np.interp(s, self.s_m, self.xy_m[:, 1])
        return np.column_stack([x, y]), np.interp(s, self.s_m, self.heading_rad)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])


@dataclass(frozen=True)
class GaitPlan:
    """Every stride of the IMU foot, and what is needed to place the hand.

    Stride k moves the foot from footfall k to footfall k+1 during [t_move_s[k], t_move_s[k] +
    move_s[k]]; the foot is flat and still otherwise. Footfall 0 is the standing start.
    """

    profile: WalkerProfile
    path: BodyPath
    footfall_xyz_m: FloatArray  # (K+1, 3)
    footfall_yaw_rad: FloatArray  # (K+1,)
    footfall_s_m: FloatArray  # (K+1,) body arc length at each footfall
    t_move_s: FloatArray  # (K,)
    move_s: FloatArray  # (K,)
    toe_pitch_rad: FloatArray  # (K,)
    heel_pitch_rad: FloatArray  # (K,)
    clearance_m: FloatArray  # (K,)
    roll_rad: FloatArray  # (K,)
    twist_rad: FloatArray  # (K,)
    impact_m: FloatArray  # (K,)
    mount_q: FloatArray  # (4,) sensor-to-foot
    heel_off_s: FloatArray  # (K,) roll before each move (0 without ``rolling_foot``)
    duration_s: float
    body_t_s: FloatArray  # knots of the body's arc length over time
    body_s_m: FloatArray
    hand_phase: FloatArray  # (6,) random phases of the hand's wobble
    hand_hold_yaw_rad: float

    @property
    def footfall_t_s(self) -> FloatArray:
        """The time each footfall's foot-flat begins (0 for the standing start)."""
        return np.concatenate([[0.0], self.t_move_s + self.move_s])


@dataclass(frozen=True)
class FootState:
    """The IMU's true motion at times t: floor-frame position (N, 3) m, velocity m/s,
    acceleration m/s², orientation (N, 4) sensor-to-floor, body-frame angular rate (N, 3) rad/s,
    and whether the foot is flat and still."""

    t_s: FloatArray
    position_m: FloatArray
    velocity_mps: FloatArray
    accel_mps2: FloatArray
    orientation: FloatArray
    gyro_radps: FloatArray
    at_rest: FloatArray

    def specific_force_mps2(self, gravity_mps2: float) -> FloatArray:
        """What an ideal accelerometer reads: Rᵀ (a + [0, 0, g]), sensor frame."""
        R = quat_matrix(self.orientation)
        f_floor = self.accel_mps2 + np.array([0.0, 0.0, gravity_mps2])
        return np.asarray(np.einsum("nji,nj->ni", R, f_floor), dtype=np.float64)


# --------------------------------------------------------------------------- small maths


def quat_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices (N, 3, 3), v_floor = R v_sensor, of Hamilton quaternions (N, 4)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quat_mul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of (..., 4) arrays (Eq. 5)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_zyx(yaw: FloatArray, pitch: FloatArray, roll: FloatArray) -> FloatArray:
    """q of R = Rz(yaw) Ry(pitch) Rx(roll) (Eq. 1a), (N, 4)."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=-1,
    )


def _beta_step(tau: FloatArray, a: float, b: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """I_τ(a, b) and its first two derivatives in τ (a, b ≥ 2: all vanish at both ends)."""
    norm = 1.0 / float(beta_fn(a, b))
    one = 1.0 - tau
    f = betainc(a, b, tau)
    d1 = norm * tau ** (a - 1) * one ** (b - 1)
    d2 = norm * (
        (a - 1) * tau ** (a - 2) * one ** (b - 1) - (b - 1) * tau ** (a - 1) * one ** (b - 2)
    )
    return f, d1, d2


def _bump(
    tau: FloatArray, p: float, r: float | FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """τ^p (1−τ)^r scaled to a peak of 1, and its first two derivatives (p, r ≥ 2)."""
    peak_at = p / (p + r)
    k = 1.0 / (peak_at**p * (1 - peak_at) ** r)
    one = 1.0 - tau
    f = k * tau**p * one**r
    d1 = k * (p * tau ** (p - 1) * one**r - r * tau**p * one ** (r - 1))
    d2 = k * (
        p * (p - 1) * tau ** (p - 2) * one**r
        - 2 * p * r * tau ** (p - 1) * one ** (r - 1)
        + r * (r - 1) * tau**p * one ** (r - 2)
    )
    return f, d1, d2


def _impact(u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(1 − u²)⁴ on |u| < 1 (a compact, C³ bump) and its derivatives in u."""
    inside = np.abs(u) < 1.0
    v = np.where(inside, 1.0 - u * u, 0.0)
    f = v**4
    d1 = -8.0 * u * v**3
    d2 = -8.0 * v**3 + 48.0 * u * u * v**2
    return f, np.where(inside, d1, 0.0), np.where(inside, d2, 0.0)


def _lever_motion(
    toe_lever_m: FloatArray,
    toe_down: tuple[FloatArray, FloatArray, FloatArray],
    yaw: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Where the foot's roll puts the sensor, and its two time derivatives, (N, 3) each (floor
    frame, m, m/s, m/s²): Rz(ψ) (Ry(θ) − I) r, θ the heel rise's pitch (turning about the
    metatarsal heads), r the sensor from that pivot (foot frame), each angle given with its first
    two derivatives."""
    th, w, al = toe_down
    r = toe_lever_m
    c, s = np.cos(th), np.sin(th)
    # (Ry(θ) − I) r and its θ-derivatives; Ry(θ) r = (c rx + s rz, ry, −s rx + c rz).
    zero = np.zeros_like(c)
    out_p = np.column_stack([r[0] * (c - 1) + r[2] * s, zero, -r[0] * s + r[2] * (c - 1)])
    du = np.column_stack([-r[0] * s + r[2] * c, zero, -r[0] * c - r[2] * s])
    ddu = np.column_stack([-r[0] * c - r[2] * s, zero, r[0] * s - r[2] * c])
    out_v = du * w[:, None]
    out_a = ddu * (w * w)[:, None] + du * al[:, None]
    # Turned by Rz(ψ): d/dt Rz v = Rz (ψ̇ J v + v̇), J = [e_z]×; the second derivative likewise.
    psi, psi1, psi2 = yaw

    def jz(x: FloatArray) -> FloatArray:
        return np.column_stack([-x[:, 1], x[:, 0], np.zeros(x.shape[0])])

    flat = np.column_stack([out_p[:, 0], out_p[:, 1], np.zeros(out_p.shape[0])])
    v_loc = psi1[:, None] * jz(out_p) + out_v
    a_loc = (
        -(psi1 * psi1)[:, None] * flat
        + psi2[:, None] * jz(out_p)
        + 2.0 * psi1[:, None] * jz(out_v)
        + out_a
    )
    cz, sz = np.cos(psi), np.sin(psi)

    def rz(x: FloatArray) -> FloatArray:
        return np.column_stack([cz * x[:, 0] - sz * x[:, 1], sz * x[:, 0] + cz * x[:, 1], x[:, 2]])

    return rz(out_p), rz(v_loc), rz(a_loc)


# --------------------------------------------------------------------------- planning


U_TURN_WIDTH_M = 0.6
"""A walker turning back goes round a loop this wide (two tight quarter turns), not about a
point: an arc tangent to two opposite segments does not exist."""


def _widen_u_turns(pts: FloatArray) -> FloatArray:
    """Replace each vertex where the route turns back (> 150°) by two vertices
    ``U_TURN_WIDTH_M`` apart, to the left of the way in."""
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[i - 1], pts[i], pts[i + 1]
        u1 = (b - a) / np.linalg.norm(b - a)
        u2 = (c - b) / np.linalg.norm(c - b)
        out.append(b)
        if float(u1 @ u2) < math.cos(math.radians(150.0)):
            out.append(b + U_TURN_WIDTH_M * np.array([-u1[1], u1[0]]))
    out.append(pts[-1])
    return np.array(out)


def body_path(
    route_xy_m: FloatArray, profile: WalkerProfile, rng: np.random.Generator, ds_m: float = 0.05
) -> BodyPath:
    """The route with rounded corners, lateral wander and drift, sampled every ``ds_m``."""
    pts = np.asarray(route_xy_m, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
    pts = _widen_u_turns(pts[keep])
    out: list[FloatArray] = [pts[:1]]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[i - 1], pts[i], pts[i + 1]
        u1 = (b - a) / np.linalg.norm(b - a)
        u2 = (c - b) / np.linalg.norm(c - b)
        turn = math.atan2(u1[0] * u2[1] - u1[1] * u2[0], float(u1 @ u2))
        if abs(turn) < 1e-3:
            out.append(b[None, :])
            continue
        # A circular arc tangent to both segments, its radius limited by the segments' halves;
        # a turn-around is a tight circle begun r before the node, so that its far point is at
        # the node (r·tan(turn/2) would cut most of both edges).
        lim = 0.45 * min(float(np.linalg.norm(b - a)), float(np.linalg.norm(c - b)))
        if abs(turn) > math.radians(profile.turn_around_deg):
            r = d = min(profile.turn_around_radius_m, lim)
        else:
            r = min(profile.corner_radius_m, lim / max(math.tan(0.5 * abs(turn)), 1e-9))
            d = r * math.tan(0.5 * abs(turn))
        p0 = b - d * u1
        n1 = np.array([-u1[1], u1[0]]) * math.copysign(1.0, turn)
        centre = p0 + r * n1
        a0 = math.atan2(p0[1] - centre[1], p0[0] - centre[0])
        k = max(4, int(abs(turn) * r / 0.05))
        ang = a0 + np.linspace(0.0, turn, k)
        out.append(centre + r * np.column_stack([np.cos(ang), np.sin(ang)]))
    out.append(pts[-1:])
    poly = np.concatenate(out)
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(s[-1] / ds_m) + 1)
    s_u = np.linspace(0.0, s[-1], n)
    xy = np.column_stack([np.interp(s_u, s, poly[:, 0]), np.interp(s_u, s, poly[:, 1])])
    tangent = np.gradient(xy, s_u, axis=0)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    # Lateral offset: wander (a few slow sinusoids) plus drift, tapered in at the start and
    # out at the end (the walker starts and ends where the route does).
    offset = np.zeros(n)
    for amp, lo, hi in ((profile.wander_m, 6.0, 20.0), (profile.drift_m, 25.0, 60.0)):
        if amp <= 0.0:
            continue
        for _ in range(3):
            wl = rng.uniform(lo, hi)
            phase = rng.uniform(0, 2 * np.pi)
            offset += amp / math.sqrt(1.5) * np.sin(2 * np.pi * s_u / wl + phase)
    taper = np.clip(np.minimum(s_u, s_u[-1] - s_u) / 3.0, 0.0, 1.0)
    offset *= taper * taper * (3 - 2 * taper)
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    xy = xy + offset[:, None] * normal
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s2 = np.concatenate([[0.0], np.cumsum(seg)])
    tangent = np.gradient(xy, s2, axis=0)
    heading = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    return BodyPath(s2, xy, heading)


def plan_walk(
    route_xy_m: FloatArray,
    profile: WalkerProfile,
    rng: np.random.Generator,
    doors_m: FloatArray | None = None,
    warmup_s: float = 2.0,
    end_rest_s: float = 1.5,
    pauses: bool = True,
    speed_mps: float | None = None,
) -> GaitPlan:
    """Footfalls and stride timing for a walk along ``route_xy_m`` (K, 2) m.

    ``warmup_s`` of standing still first (the estimator calibrates on it); ``doors_m`` arc
    lengths where the walker slows and hesitates; ``pauses`` False for a steady pace (surveys).
    """
    if warmup_s < 0.0 or end_rest_s < 0.0:
        raise ValueError("warmup_s and end_rest_s must not be negative")
    v0 = profile.speed_mps if speed_mps is None else speed_mps
    if not 0.3 <= v0 <= 2.0:
        raise ValueError(f"speed_mps {v0} is outside 0.3–2.0 m/s")
    path = body_path(route_xy_m, profile, rng)
    total = path.length_m
    doors = np.zeros(0) if doors_m is None else np.asarray(doors_m, dtype=np.float64)
    # Arc lengths where the body path passes each door (the offset path is slightly longer).
    base_len = float(np.sum(np.linalg.norm(np.diff(route_xy_m, axis=0), axis=1)))
    doors = doors * (total / base_len) if base_len > 0 else doors

    s_list = [0.0]
    speeds: list[float] = []
    hesitate: list[float] = []
    s = 0.0
    first = True
    while s < total - 1e-6:
        v = v0 * (1.0 + profile.speed_jitter * float(rng.normal()))
        L_nom = float(profile.stride_length_m(v))
        _, h_now = path.at(np.array([s]))
        _, h_next = path.at(np.array([s + L_nom]))
        turn = abs(float(h_next[0] - h_now[0]))
        factor = max(0.45, 1.0 - profile.turn_slowdown_per_rad * turn)
        gap = np.abs(doors - (s + 0.5 * L_nom))
        near_door = doors.size > 0 and bool(np.any(gap < profile.door_zone_m))
        if near_door:
            factor *= profile.door_slowdown
        v = float(np.clip(v * factor, 0.3, 2.0))
        L = float(profile.stride_length_m(v))
        # Turning strides are shorter still (the foot pivots): cap the yaw change per stride.
        if turn > 0.5:
            L *= max(0.6, 1.0 - 0.3 * turn)
        if first:
            L *= 0.6  # the first step from standing is short
            first = False
        remaining = total - s
        if remaining < 1.3 * L:
            L = remaining if remaining < 0.8 * L or remaining < 0.4 else 0.5 * remaining
        s = min(total, s + L)
        s_list.append(s)
        speeds.append(v)
        # Hesitate before a door that the next stride would pass.
        hes = 0.0
        passing = bool(np.any((doors > s) & (doors <= s + L)))
        if doors.size and profile.door_hesitation_s > 0 and passing:
            hes = profile.door_hesitation_s * float(rng.uniform(0.6, 1.4))
        if pauses and profile.pause_probability > 0 and rng.uniform() < profile.pause_probability:
            hes += float(rng.uniform(*profile.pause_s))
        hesitate.append(hes)

    s_arr = np.array(s_list)
    v_arr = np.array(speeds)
    K = len(speeds)
    xy, heading = path.at(s_arr)
    normal = np.column_stack([-np.sin(heading), np.cos(heading)])
    foot_xy = xy - profile.foot_lateral_m * normal  # the right foot
    yaw = heading - math.radians(profile.toe_out_deg)
    L_arr = np.diff(s_arr)
    T_stride = np.maximum(L_arr, 0.2) / v_arr
    flat = profile.flat_fraction(v_arr) * T_stride
    move = T_stride - flat
    # A turning stride takes a little longer (the foot is re-oriented mid-air).
    move = move * (1.0 + 0.1 * np.minimum(np.abs(np.diff(yaw)), 1.5))
    t_move = np.empty(K)
    t = warmup_s
    for k in range(K):
        t_move[k] = t
        t += move[k] + flat[k] + hesitate[k]
    duration = float(t_move[-1] + move[-1] + end_rest_s) if K else warmup_s + end_rest_s

    def jit(scale: float) -> FloatArray:
        """Per-stride variation: 1 + scale · N(0, 1)."""
        return np.asarray(1.0 + scale * rng.normal(size=K), dtype=np.float64)

    speed_scale = np.clip(v_arr / 1.2, 0.5, 1.25)
    toe = np.radians(profile.toe_off_pitch_deg) * jit(0.06) * (0.7 + 0.3 * speed_scale)
    heel = np.radians(profile.heel_strike_pitch_deg) * jit(0.08) * (0.7 + 0.3 * speed_scale)
    clearance = profile.clearance_m * jit(0.08)
    roll = np.radians(profile.roll_deg) * jit(0.3)
    impact = 1e-3 * profile.impact_mm * np.clip(jit(0.25), 0.2, 2.0) * speed_scale
    # Very short moves (the last shuffle) get gentle shapes.
    short = np.clip(L_arr / 0.6, 0.2, 1.0)
    toe, heel, clearance, impact = toe * short, heel * short, clearance * short, impact * short

    # Heel-off: the first part of each move (the flat foot keeps its length; heel rise to toe-off
    # then takes ~28 % of the stride, as in gait studies); the swing's translation takes the rest.
    if profile.rolling_foot:
        heel_off = np.minimum(profile.heel_off_fraction * T_stride, 0.3 * move)
        t_move = t_move + heel_off
        move = move - heel_off
    else:
        heel_off = np.zeros(K)

    r, p, y = (math.radians(a) for a in profile.mount_tilt_deg)
    mount = quat_zyx(np.array([y]), np.array([p]), np.array([r]))[0]

    # Body progress over time: it stands during the warm-up and pauses, and otherwise moves
    # smoothly through the footfall arcs (monotone interpolation: never backwards).
    knots_t = [0.0, warmup_s]
    knots_s = [0.0, 0.0]
    for k in range(K):
        t_flat0 = t_move[k] + move[k]
        t_flat1 = t_flat0 + flat[k] + hesitate[k]
        mid = 0.5 * (t_flat0 + t_flat1)
        if hesitate[k] > 0.5:
            knots_t += [t_flat0 + 0.25, t_flat1 - 0.25]
            knots_s += [s_arr[k + 1], s_arr[k + 1] + 1e-6]
        else:
            knots_t.append(mid)
            knots_s.append(s_arr[k + 1])
    knots_t.append(duration)
    knots_s.append(total + 1e-6)
    kt = np.array(knots_t)
    ks = np.maximum.accumulate(np.array(knots_s))
    order = np.concatenate([[True], np.diff(kt) > 1e-6])
    return GaitPlan(
        profile=profile,
        path=path,
        footfall_xyz_m=np.column_stack([foot_xy, np.zeros(K + 1)]),
        footfall_yaw_rad=yaw,
        footfall_s_m=s_arr,
        t_move_s=t_move,
        move_s=move,
        toe_pitch_rad=toe,
        heel_pitch_rad=heel,
        clearance_m=clearance,
        roll_rad=roll,
        twist_rad=np.radians(profile.twist_deg) * jit(0.3),
        impact_m=impact,
        mount_q=mount,
        heel_off_s=heel_off,
        duration_s=duration,
        body_t_s=kt[order],
        body_s_m=ks[order],
        hand_phase=rng.uniform(0.0, 2 * np.pi, size=6),
        hand_hold_yaw_rad=math.radians(profile.hand_hold_yaw_deg) * float(rng.normal()),
    )


# --------------------------------------------------------------------------- evaluation


def foot_state(plan: GaitPlan, t_s: FloatArray) -> FootState:
    """The IMU's exact pose and its derivatives at times ``t_s`` (any order, vectorised)."""
    t = np.asarray(t_s, dtype=np.float64)
    K = plan.t_move_s.shape[0]
    n = t.shape[0]
    if K == 0:
        k = np.zeros(n, dtype=np.int64)
    rolling = plan.profile.rolling_foot and K > 0
    # Stride k begins at its heel-off (at its move without ``rolling_foot``).
    starts = plan.t_move_s - plan.heel_off_s if rolling else plan.t_move_s
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, max(K - 1, 0))
    before = t < (starts[0] if K else np.inf)
    T = plan.move_s[k] if K else np.ones(n)
    tau = np.clip((t - plan.t_move_s[k]) / T, 0.0, 1.0) if K else np.zeros(n)
    tau = np.where(before, 0.0, tau)
    moving = (tau > 0.0) & (tau < 1.0)
    p0 = plan.footfall_xyz_m[k]
    p1 = plan.footfall_xyz_m[k + 1] if K else p0
    psi0 = plan.footfall_yaw_rad[k]
    dpsi = (plan.footfall_yaw_rad[k + 1] - psi0) if K else np.zeros(n)
    dpsi = np.where(before, 0.0, dpsi)
    p1 = np.where(before[:, None], p0, p1)
    inv_T = 1.0 / T
    inv_T2 = inv_T * inv_T

    # Forward progress along the chord (Eq.-free: a smooth monotone step).
    f, f1, f2 = _beta_step(tau, _FWD_A, _FWD_B)
    chord = p1 - p0
    pos = p0 + f[:, None] * chord
    vel = (f1 * inv_T)[:, None] * chord
    acc = (f2 * inv_T2)[:, None] * chord
    # Height: one bump through the swing, plus the heel-strike transient.
    z, z1, z2 = _bump(tau, _Z_P, _Z_R)
    h = plan.clearance_m[k]
    pos[:, 2] += h * z
    vel[:, 2] += h * z1 * inv_T
    acc[:, 2] += h * z2 * inv_T2
    w = plan.profile.impact_width_s * inv_T  # half-width in phase units
    u = (tau - _IMPACT_AT) / w
    im, im1, im2 = _impact(u)
    amp = -plan.impact_m[k]
    pos[:, 2] += amp * im
    vel[:, 2] += amp * im1 / w * inv_T
    acc[:, 2] += amp * im2 / (w * w) * inv_T2
    # Orientation: yaw step, toe-down lobe then toe-up lobe, a little roll.
    g, g1, g2 = _beta_step(tau, _YAW_A, _YAW_A)
    yaw = psi0 + dpsi * g
    yaw_rate = dpsi * g1 * inv_T
    a_, a1, a2 = _bump(tau, _TOE_P, _TOE_R)
    if rolling:
        # Heel rise: the foot turns about the metatarsal heads from heel-off, slowly at first
        # (τ^2.2), to ``heel_rise_deg`` at toe-off (where the toe-down lobe peaks), and back to
        # zero by the heel strike; the toe-down lobe is lowered by as much.
        H = plan.heel_off_s[k]
        W = T + H
        sig = np.clip((t - starts[k]) / W, 0.0, 1.0)
        sig = np.where(before, 0.0, sig)
        peak = (H + T * _TOE_P / (_TOE_P + _TOE_R)) / W
        h_, h1, h2 = _bump(sig, _TOE_P, _TOE_P * (1.0 / peak - 1.0))
        # (Half the stride's toe-off pitch at most: a shuffle's foot barely rises.)
        rise = np.minimum(math.radians(plan.profile.heel_rise_deg), 0.5 * plan.toe_pitch_rad[k])
        th_r = (rise * h_, rise * h1 / W, rise * h2 / (W * W))
        moving = moving | ((sig > 0.0) & (sig < 1.0))
    else:
        rise = np.zeros(n)
        th_r = (rise, rise, rise)
    b_, b1, b2 = _bump(tau, _HEEL_P, _HEEL_R)
    toe, heel = plan.toe_pitch_rad[k] - rise, plan.heel_pitch_rad[k]
    pitch = toe * a_ - heel * b_
    pitch_rate = (toe * a1 - heel * b1) * inv_T
    if rolling:
        pitch = pitch + th_r[0]
        pitch_rate = pitch_rate + th_r[1]
    c_, c1, _ = _bump(tau, _ROLL_P, _ROLL_P)
    roll = plan.roll_rad[k] * c_
    roll_rate = plan.roll_rad[k] * c1 * inv_T
    d_, d1, d2 = _bump(tau, _TWIST_P1, _TWIST_R1)
    e_, e1, e2 = _bump(tau, _TWIST_P2, _TWIST_R2)
    yaw = yaw + plan.twist_rad[k] * (d_ - e_)
    yaw_rate = yaw_rate + plan.twist_rad[k] * (d1 - e1) * inv_T
    if rolling:
        # The sensor turns about the toe's pivot with the heel rise (in the air, after toe-off,
        # this is just a smooth part of the path, gone by the heel strike).
        yaw_acc = (dpsi * g2 + plan.twist_rad[k] * (d2 - e2)) * inv_T2
        lever = _lever_motion(
            np.asarray(plan.profile.toe_lever_m, dtype=np.float64), th_r, (yaw, yaw_rate, yaw_acc)
        )
        pos += lever[0]
        vel += lever[1]
        acc += lever[2]
    # Body-frame rate of R = Rz(ψ) Ry(θ) Rx(φ): ω = Rxᵀ Ryᵀ ψ̇ e_z + Rxᵀ θ̇ e_y + φ̇ e_x.
    sp, cp = np.sin(pitch), np.cos(pitch)
    sr, cr = np.sin(roll), np.cos(roll)
    omega_foot = np.column_stack(
        [
            roll_rate - yaw_rate * sp,
            pitch_rate * cr + yaw_rate * sr * cp,
            -pitch_rate * sr + yaw_rate * cr * cp,
        ]
    )
    q_foot = quat_zyx(yaw, pitch, roll)
    q = quat_mul(q_foot, np.broadcast_to(plan.mount_q, q_foot.shape))
    # Sensor-frame rate: ω_s = R_mountᵀ ω_foot.
    R_m = quat_matrix(plan.mount_q[None, :])[0]
    gyro = omega_foot @ R_m
    rest = ~moving
    vel[rest] = 0.0
    acc[rest] = 0.0
    gyro[rest] = 0.0
    return FootState(t, pos, vel, acc, q, gyro, rest.astype(np.float64))


def body_arc_m(plan: GaitPlan, t_s: FloatArray) -> FloatArray:
    """Arc length the body has covered along its path at times t, m."""
    f = PchipInterpolator(plan.body_t_s, plan.body_s_m, extrapolate=True)
    s = np.asarray(f(np.asarray(t_s, dtype=np.float64)), dtype=np.float64)
    return np.asarray(np.clip(s, 0.0, plan.path.length_m), dtype=np.float64)


def hand_pose(plan: GaitPlan, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The MTS's centre (N, 3) m and orientation (N, 4) MTS-to-floor at times t.

    The hand is ahead of and right of the body, bobbing with the steps; it turns after the
    walking direction does (yaw lag) and wobbles in yaw, pitch and roll.
    """
    t = np.asarray(t_s, dtype=np.float64)
    pr = plan.profile
    s = body_arc_m(plan, t)
    xy, heading = plan.path.at(s)
    s_lag = body_arc_m(plan, t - pr.hand_yaw_lag_s)
    _, heading_lag = plan.path.at(s_lag)
    # How much the walker is moving (0 at rest, ~1 at cruising speed): wobble scales with it.
    ds = (body_arc_m(plan, t + 0.05) - body_arc_m(plan, t - 0.05)) / 0.1
    moving = np.clip(ds / max(pr.speed_mps, 0.1), 0.0, 1.5)
    ph = plan.hand_phase
    step_hz = pr.speed_mps / float(pr.stride_length_m(pr.speed_mps))  # strides per second
    w1 = 2 * np.pi * step_hz * 2.0  # the hand bobs at the step rate (two steps per stride)
    w2 = 2 * np.pi * 0.31
    yaw = (
        heading_lag
        + plan.hand_hold_yaw_rad
        + np.radians(pr.hand_yaw_wobble_deg)
        * (0.6 * moving * np.sin(0.5 * w1 * t + ph[0]) + 0.5 * np.sin(w2 * t + ph[1]))
    )
    tilt = np.radians(pr.hand_tilt_wobble_deg)
    pitch = tilt * (0.7 * moving * np.sin(w1 * t + ph[2]) + 0.4 * np.sin(0.7 * w2 * t + ph[3]))
    roll = tilt * (0.7 * moving * np.sin(0.5 * w1 * t + ph[4]) + 0.4 * np.sin(1.3 * w2 * t + ph[5]))
    c, sn = np.cos(heading), np.sin(heading)
    fwd, lat = pr.hand_forward_m, -pr.hand_lateral_m
    x = xy[:, 0] + fwd * c - lat * sn
    y = xy[:, 1] + fwd * sn + lat * c
    z = pr.hand_height_m + pr.hand_bob_m * moving * np.sin(w1 * t + ph[2] + 0.5)
    return np.column_stack([x, y, z]), quat_zyx(yaw, pitch, roll)


def with_speed(profile: WalkerProfile, speed_mps: float) -> WalkerProfile:
    """The profile at another cruising speed."""
    return replace(profile, speed_mps=speed_mps)
