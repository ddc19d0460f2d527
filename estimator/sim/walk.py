"""Walks and surveys: a walker on a route of a building, seen through a sensor suite.

:func:`simulate_walk` returns the recording as :class:`~estimator.types.Samples` (foot IMU rows,
the foot magnetometer and the MTS on the rows where their samples fall, NaN elsewhere) with its
truth and metadata; :func:`simulate_survey` is a steady walk with checkpoint marks at the route's
nodes (what a surveyor records to build a magnetic map).

The estimator's output frame is the floor frame moved to the IMU's start position and turned so
that the levelled sensor x axis at warm-up points along +x; :meth:`SimulatedWalk.to_estimator_frame`
maps truth there (``meta["estimator_frame"]`` says how).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.sim.building import Building, Route, RoutePath, route_path
from estimator.sim.field import mts_positions
from estimator.sim.gait import (
    PROFILES,
    GaitPlan,
    WalkerProfile,
    foot_state,
    hand_pose,
    plan_walk,
    quat_matrix,
)
from estimator.sim.hand_imu import (
    HandImuErrors,
    draw_hand_imu_errors,
    hand_motion,
    measure_hand_imu,
)
from estimator.sim.sensors import (
    SUITES,
    HandImuProfile,
    MtsErrors,
    MtsProfile,
    SensorSuite,
    draw_mts_errors,
    measure_mts,
    measure_triad,
)
from estimator.sim.sway import rest_motion, rotate_small
from estimator.types import STANDARD_GRAVITY_MPS2, FloatArray, Samples

FIELD_TOLERANCE_UT = 0.002
"""Sources whose field is below this over a block of samples are skipped (2 nT, far under every
magnetometer's noise); see FieldModel.field_ut."""


@dataclass(frozen=True)
class WalkTruth:
    """What really happened. IMU rows: true sample instants ``t_s`` (N,), IMU position (N, 3) m
    and orientation (N, 4) sensor-to-floor in the floor frame, ``at_rest`` (N,). Footfalls: the
    foot-flat start times, positions (K, 3) and the row ``footfall_index`` chosen to compare at
    (inside each stance). MTS samples (M,): times, centre (M, 3), orientation (M, 4)
    MTS-to-floor, and the true field (M, 3) µT and gradient (M, 3, 3) µT/m at the centre, floor
    frame. ``distance_m`` is the length of the IMU's path through its footfalls."""

    t_s: FloatArray
    position_m: FloatArray
    orientation: FloatArray
    at_rest: FloatArray
    footfall_t_s: FloatArray
    footfall_xyz_m: FloatArray
    footfall_index: FloatArray
    mts_t_s: FloatArray
    mts_centre_m: FloatArray
    mts_orientation: FloatArray
    mts_field_ut: FloatArray
    mts_gradient_ut_per_m: FloatArray
    estimator_origin_m: FloatArray
    estimator_yaw_rad: float
    distance_m: float


@dataclass(frozen=True)
class SimulatedWalk:
    """A simulated recording: samples, truth, the gait plan behind it, metadata (JSON-ready),
    and checkpoint marks (node id, device time in s) for surveys."""

    samples: Samples
    truth: WalkTruth
    plan: GaitPlan
    meta: dict[str, Any]
    marks: tuple[tuple[str, float], ...] = ()
    mts_errors: MtsErrors | None = None
    """The MTS's drawn sensor errors (what a calibration of that device would find), for
    :func:`mts_calibration_recordings`; None without an MTS."""
    hand_imu_errors: HandImuErrors | None = None
    """The hand IMU's drawn errors (for :func:`~estimator.sim.hand_imu.
    hand_imu_calibration_recordings`); None without one."""

    def to_estimator_frame(self, xyz_m: FloatArray) -> FloatArray:
        """Floor-frame positions (N, 3) in the estimator's output frame (origin at the IMU's
        start, x along the levelled sensor x axis at warm-up)."""
        d = np.asarray(xyz_m, dtype=np.float64) - self.truth.estimator_origin_m
        c, s = math.cos(-self.truth.estimator_yaw_rad), math.sin(-self.truth.estimator_yaw_rad)
        return np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]])


def _resolve(
    profile: str | WalkerProfile, sensors: str | SensorSuite
) -> tuple[WalkerProfile, SensorSuite]:
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise ValueError(f"unknown walker profile {profile!r} (known: {', '.join(PROFILES)})")
        profile = PROFILES[profile]
    if isinstance(sensors, str):
        if sensors not in SUITES:
            raise ValueError(f"unknown sensor suite {sensors!r} (known: {', '.join(SUITES)})")
        sensors = SUITES[sensors]
    return profile, sensors


def _sample_times(
    rate_hz: float, duration_s: float, suite: SensorSuite, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """(true instants, recorded timestamps) of a sensor's samples over the walk."""
    n = int(math.floor(duration_s * rate_hz)) + 1
    k = np.arange(n, dtype=np.float64)
    true_rate = rate_hz * (1.0 + suite.clock_ppm * 1e-6 * float(rng.normal()))
    t_true = k / true_rate
    t_rec = k / rate_hz + suite.timestamp_jitter_s * rng.normal(size=n)
    # Timestamps never run backwards (a logger stamps rows in order).
    t_rec = np.maximum.accumulate(t_rec + 1e-9 * k)
    return t_true, t_rec


def simulate_walk(
    building: Building,
    route: str | Route,
    profile: str | WalkerProfile = "typical",
    seed: int = 0,
    sensors: str | SensorSuite = "prototype",
    *,
    noiseless: bool = False,
    warmup_s: float = 2.0,
    speed_mps: float | None = None,
    pauses: bool = True,
    gravity_mps2: float = STANDARD_GRAVITY_MPS2,
    with_mts: bool = True,
    survey: bool = False,
    hand_imu: HandImuProfile | None = None,
) -> SimulatedWalk:
    """One walk along ``route`` of ``building``, deterministic for ``seed``.

    ``noiseless`` uses ideal sensors (no noise, bias, scale, misalignment, saturation,
    quantisation, jitter or dropped rows) and no standing sway: the estimator should then
    reproduce the truth (the frames-and-signs check). The gait for a seed is the same with and
    without noise. ``hand_imu`` (e.g. :data:`~estimator.sim.sensors.MPU6050`) adds an IMU on
    the MTS, read with it (``Samples.hand_imu`` on the MTS's rows); it draws from its own
    random stream, so every other reading of a seeded walk is the same with it and without.
    """
    if warmup_s < 1.5:
        raise ValueError("warmup_s must be at least 1.5 s (the estimator calibrates on it)")
    prof, suite = _resolve(profile, sensors)
    if noiseless:
        suite = suite.ideal()
    gait_rng, sensor_rng, time_rng, mark_rng, sway_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5)
    )
    rp = route_path(building, route)
    plan = plan_walk(rp.xy_m, prof, gait_rng, rp.doors_m, warmup_s=warmup_s, pauses=pauses,
                     speed_mps=speed_mps)  # fmt: skip

    # Foot IMU rows.
    t_true, t_rec = _sample_times(suite.rate_hz, plan.duration_s, suite, time_rng)
    keep = np.asarray(time_rng.uniform(size=t_true.shape[0]) >= suite.drop_probability)
    keep[: int(warmup_s * suite.rate_hz)] = True  # the warm-up is intact (it is at rest anyway)
    t_true, t_rec = t_true[keep], t_rec[keep]
    st = foot_state(plan, t_true)
    f_true = st.specific_force_mps2(gravity_mps2)
    w_true = st.gyro_radps.copy()
    if not noiseless:
        # A foot on the ground is not quite still (sway.py): a small rotation of the foot, seen
        # by the gyroscope as its rate and by the accelerometer as gravity tilting, plus tremor.
        rm = rest_motion(t_true, st.at_rest, prof.stance_motion, sway_rng)
        R_m = quat_matrix(plan.mount_q[None, :])[0]  # sensor-to-foot
        rot_s = rm.rotation_rad @ R_m  # foot frame → sensor frame (R_mᵀ δ per row)
        f_true = rotate_small(-rot_s, f_true) + rm.accel_mps2 @ R_m
        w_true = w_true + rm.rate_radps @ R_m
    accel = measure_triad(suite.accel, f_true, t_true, sensor_rng)
    gyro = measure_triad(suite.gyro, w_true, t_true, sensor_rng)
    n = t_true.shape[0]
    field = building.field

    mag = None
    if suite.mag is not None:
        tm_true, _ = _sample_times(suite.mag.rate_hz, plan.duration_s, suite, time_rng)
        sm = foot_state(plan, tm_true)
        b_floor = field.field_ut(sm.position_m, FIELD_TOLERANCE_UT)
        b_sensor = np.einsum("nji,nj->ni", quat_matrix(sm.orientation), b_floor)
        m = measure_triad(suite.mag, b_sensor, tm_true, sensor_rng)
        mag = np.full((n, 3), np.nan)
        rows = np.clip(np.searchsorted(t_true, tm_true), 0, n - 1)
        mag[rows] = m

    mts = None
    hand = None
    hand_errors: HandImuErrors | None = None
    mts_errors: MtsErrors | None = None
    mts_t = np.zeros(0)
    centre = np.zeros((0, 3))
    q_hand = np.zeros((0, 4))
    b_c = np.zeros((0, 3))
    g_c = np.zeros((0, 3, 3))
    if with_mts and suite.mts is not None:
        mts_t, _ = _sample_times(suite.mts.magnetometer.rate_hz, plan.duration_s, suite, time_rng)
        centre, q_hand = hand_pose(plan, mts_t)
        R_h = quat_matrix(q_hand)
        pos4 = mts_positions(centre, R_h, suite.mts.baseline_m)
        b4 = field.field_ut(pos4.reshape(-1, 3), FIELD_TOLERANCE_UT).reshape(-1, 4, 3)
        b4_mts = np.einsum("nji,nkj->nki", R_h, b4)  # floor → MTS frame
        mts_errors = draw_mts_errors(suite.mts, sensor_rng)
        readings = measure_mts(suite.mts, b4_mts, mts_t, sensor_rng, mts_errors)
        b_c, g_c = field.field_and_gradient(centre, FIELD_TOLERANCE_UT)
        mts = np.full((n, 4, 3), np.nan)
        rows = np.clip(np.searchsorted(t_true, mts_t), 0, n - 1)
        mts[rows] = readings
        if hand_imu is not None:
            hp = hand_imu.ideal() if noiseless else hand_imu
            hand_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(6)[5])
            motion = hand_motion(plan, mts_t, gravity_mps2)
            hand_errors = draw_hand_imu_errors(hp, hand_rng)
            hand = np.full((n, 6), np.nan)
            hand[rows] = measure_hand_imu(hp, motion, mts_t, hand_rng, hand_errors)

    # Footfalls: compare inside each stance, 60 % of the way through its flat part.
    ff_t = plan.footfall_t_s
    flat_end = np.concatenate([plan.t_move_s - plan.heel_off_s, [plan.duration_s]])
    ff_cmp = ff_t + 0.6 * (flat_end - ff_t)
    ff_cmp[0] = min(1.0, 0.5 * warmup_s)
    ff_index = np.clip(np.searchsorted(t_true, ff_cmp), 0, n - 1).astype(np.float64)
    R0 = quat_matrix(st.orientation[:1])[0]
    yaw0 = math.atan2(R0[1, 0], R0[0, 0])  # Eq. 24c: the levelled sensor x axis
    ffx = plan.footfall_xyz_m
    distance = float(np.sum(np.linalg.norm(np.diff(ffx[:, :2], axis=0), axis=1)))
    truth = WalkTruth(
        t_s=t_true, position_m=st.position_m, orientation=st.orientation, at_rest=st.at_rest,
        footfall_t_s=ff_t, footfall_xyz_m=ffx, footfall_index=ff_index, mts_t_s=mts_t,
        mts_centre_m=centre, mts_orientation=q_hand, mts_field_ut=b_c, mts_gradient_ut_per_m=g_c,
        estimator_origin_m=st.position_m[0].copy(), estimator_yaw_rad=yaw0, distance_m=distance,
    )  # fmt: skip
    samples = Samples(t_rec, accel, gyro, mag, mts, hand)

    marks: tuple[tuple[str, float], ...] = ()
    if survey:
        # The surveyor presses "mark" as the body passes each node: true time plus reaction.
        from estimator.sim.gait import body_arc_m

        tt = np.linspace(0.0, plan.duration_s, int(plan.duration_s * 100) + 1)
        ss = body_arc_m(plan, tt)
        pass_t = _node_pass_times(rp, plan, tt, ss)
        out = []
        for node, t_pass in zip(rp.node_ids, pass_t, strict=True):
            t_mark = float(t_pass)
            if not noiseless:
                t_mark += float(mark_rng.normal(0.15, 0.08))
            out.append((node, float(np.clip(t_mark, t_rec[0], t_rec[-1]))))
        marks = tuple(out)

    meta: dict[str, Any] = {
        "source": "lodestone simulator",
        "mts_baseline_m": suite.mts.baseline_m if suite.mts is not None else None,
        "closed_loop": bool(np.linalg.norm(ffx[-1, :2] - ffx[0, :2]) < 0.5),
        "simulator": {
            "building": building.name, "route": rp.name, "profile": prof.name,
            "sensors": suite.name, "seed": seed, "noiseless": noiseless, "survey": survey,
            "speed_mps": prof.speed_mps if speed_mps is None else speed_mps,
        },
        "rates_hz": {
            "imu": suite.rate_hz,
            "mag": None if suite.mag is None else suite.mag.rate_hz,
            "mts": None if suite.mts is None or not with_mts else suite.mts.magnetometer.rate_hz,
        },
        **({} if hand is None or hand_imu is None else {"hand_imu": {
            "accel": hand_imu.accel.name, "gyro": hand_imu.gyro.name,
            "frame": "MTS", "columns": "hax hay haz hgx hgy hgz"}}),
        "distance_m": round(distance, 4),
        "duration_s": round(plan.duration_s, 4),
        "route_length_m": round(rp.length_m, 4),
        "estimator_frame": {
            "origin_m": [round(float(v), 6) for v in truth.estimator_origin_m],
            "yaw_rad": round(yaw0, 9),
            "note": "estimator xy = Rz(-yaw_rad) (floor xy - origin_m)",
        },
    }  # fmt: skip
    if survey:
        meta["marks"] = [{"node": nid, "name": building.node(nid).name, "t": round(t, 4)}
                         for nid, t in marks]  # fmt: skip
    return SimulatedWalk(samples, truth, plan, meta, marks, mts_errors, hand_errors)


def _node_pass_times(rp: RoutePath, plan: GaitPlan, tt: FloatArray, ss: FloatArray) -> FloatArray:
    """True times (K,) at which the body passes each route node: the first on leaving it, the
    last on reaching the path's end, every other one when the body crosses the node's bisector
    (the line through the node across the mean of the two legs' directions; at a turn-back,
    across the way in), sought within 3 m of the node along the body's path. Scaling the
    node's route arc to the body's path in proportion instead (the path is shorter by each
    rounded corner) pressed a straight-on mark after two corners 0.3 m early."""
    xy_route = rp.xy_m[:, :2]
    seg = np.diff(xy_route, axis=0)
    L = np.linalg.norm(seg, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(L)])
    scale = plan.path.length_m / max(rp.length_m, 1e-9)
    body_xy, _ = plan.path.at(ss)
    out = np.empty(len(rp.node_ids))
    i_prev = 0
    for j, a in enumerate(np.asarray(rp.node_arc_m, dtype=np.float64)):
        if j == 0 or j == len(rp.node_ids) - 1:
            target = max(a * scale, 1e-3) if j == 0 else plan.path.length_m
            i = int(np.searchsorted(ss, target - 1e-6))
        else:
            k_in = int(np.clip(np.searchsorted(arc, a, side="left") - 1, 0, seg.shape[0] - 1))
            k_out = int(np.clip(np.searchsorted(arc, a, side="right") - 1, 0, seg.shape[0] - 1))
            t_in, t_out = seg[k_in] / L[k_in], seg[k_out] / L[k_out]
            v = t_in + t_out
            v = t_in if np.linalg.norm(v) < 0.5 else v / np.linalg.norm(v)
            node = np.array([np.interp(a, arc, xy_route[:, 0]), np.interp(a, arc, xy_route[:, 1])])
            near = np.flatnonzero((np.abs(ss - a * scale) <= 3.0) & (np.arange(tt.size) >= i_prev))
            if near.size == 0:
                i = int(np.searchsorted(ss, a * scale - 1e-6))
            else:
                ahead = (body_xy[near, :2] - node) @ v
                past = np.flatnonzero(ahead >= 0.0)
                i = int(near[past[0]] if past.size else near[int(np.argmax(ahead))])
        i = min(i, tt.size - 1)
        out[j], i_prev = tt[i], i
    return out


def mts_calibration_recordings(
    mts: MtsProfile, errors: MtsErrors, seed: int = 0, earth_ut: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The thesis's MTS calibration recordings (3.2) of the device with ``errors``: the
    misalignment recording (600 samples of a uniform field varied in direction and size, a
    distant magnet approached from all sides) and the three still poses outdoors (500 samples
    each: P1, P2 = P1 turned 180° about z, P3 = P1 turned 180° about y), each (N, 4, 3) µT, for
    :func:`estimator.mts_calibration.calibrate_mts`. Deterministic for ``seed``."""
    rng = np.random.default_rng(seed)
    bG = np.array([10.0, 13.0, -51.0]) if earth_ut is None else np.asarray(earth_ut, float)

    def read(b: FloatArray) -> FloatArray:
        four = np.repeat(b[:, None, :], 4, axis=1)  # the same field at the four sensors
        t = np.arange(b.shape[0]) / mts.magnetometer.rate_hz
        return measure_mts(mts, four, t, rng, errors)

    d = rng.normal(size=(600, 3))
    b_cal = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(30.0, 300.0, size=(600, 1))
    poses = [bG, np.array([-bG[0], -bG[1], bG[2]]), np.array([-bG[0], bG[1], -bG[2]])]
    p1, p2, p3 = (read(np.tile(p, (500, 1))) for p in poses)
    return read(b_cal), p1, p2, p3


def simulate_survey(
    building: Building,
    route: str,
    seed: int = 0,
    sensors: str | SensorSuite = "prototype",
    *,
    speed_mps: float = 1.0,
    noiseless: bool = False,
) -> SimulatedWalk:
    """A surveyor's walk: steady pace, no pauses, MTS held steady, a mark at every route node."""
    return simulate_walk(
        building, route, "surveyor", seed, sensors, noiseless=noiseless, speed_mps=speed_mps,
        pauses=False, survey=True,
    )  # fmt: skip
