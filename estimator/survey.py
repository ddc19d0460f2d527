"""Reference magnetic maps from a survey walk (issue 5, "Surveying"; thesis 2.4.2): the one
survey algorithm, for an edge map (:func:`build_edge_maps`) and for a whole route's map
(:func:`survey_map`, which the fusion suite matches against).

A surveyor walks an edge, a chain of edges or a route with the device and marks each node as
they pass it. The recording becomes maps in four steps:

1. **IMU and MTS** — the samples run through :class:`estimator.fusion.FusedEstimator` without a
   map (what a navigating walker's samples get): per MTS sample the body's walked distance d(t)
   (:func:`body_arc_m`: the foot's arc at each stance, still while the walker stands), the MTS
   orientation (the foot's stance attitudes slerped
   between stances, thesis 2.5.2, kept level with the foot's yaw offset removed), and B, G
   (Eq. 16, 30, calibrated by Eq. 31–35 when a calibration is given) in the estimator frame.
2. **Alignment to the plan** — per stretch between consecutive marks k, k+1 (a mark is pressed
   ``mark_delay_s`` after the body passes the node): the walked distance is stretched linearly
   onto the plan, c(t) = C_k + (d(t) − d_k)·(C_{k+1} − C_k)/(d_{k+1} − d_k) (C the nodes'
   arc lengths along the walked chain), and B, G and the orientation are turned about z by the
   angle between the IMU's chord and the plan's chord, stride by stride (median of
   ``yaw_strides``), else per stretch (this places the estimator frame in the floor frame and
   removes the yaw drift). The MTS is carried ``mts_ahead_m`` ahead of the body, so its arc is
   c(t) + that. Before the first mark and after the last, the nearest stretch's scale and
   rotation are used. The surveyor stands on the first node and marks it on leaving: the
   placed track takes the body there at the end of that standing (``start_mark_window_s``).
   Samples taken while the MTS's estimated yaw turns faster than
   ``max_turn_rate_radps`` are not mapped: the hand turns in its own time, not the foot's (in a
   simulated turn-around the slerped foot yaw is up to 80° off the hand's).
3. **Resampling by arc length** — for each pass, the samples whose MTS arc falls on the edge
   (or route) are averaged in a window of ``average_m`` around every grid point s = 0,
   spacing, …, L (L the edge's length, s from the edge's start node whichever way it was
   walked). Grid points the window misses are interpolated and get quality 0. A return pass
   (an edge walked there and back) is one more pass of the same edge, mapped onto the same grid
   reversed.
4. **Quality per sample** — an uncertainty σ of the mapped B (µT, per axis): the sensor-noise
   figure ``mts_noise_ut`` / 2 / √n (the four magnetometers' mean, n raw samples in the window)
   combined with the orientation the foot cannot see, |B| · ``orientation_std_deg`` / √2, and,
   where the edge was walked more than once, the repeatability spread/√P of the P passes'
   values (spread: the RMS per-axis deviation of the passes from their mean), whichever is
   larger. quality = 1 / (1 + (σ / ``quality_ref_ut``)²) ∈ (0, 1]. σ travels as ``b_std_ut``
   and the number of passes as ``passes`` (refinement weighs the survey by them).

Nothing here reads a simulator's truth: the only references are the plan and the marks. Pure
computation; ``maps.survey`` reads marks from disk and stores the maps in the database.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from estimator.fusion import FusedEstimator, FusionSettings
from estimator.magmap import MagneticMap
from estimator.mts import pack_gradient, rotate_field
from estimator.mts_calibration import MtsCalibration
from estimator.types import FloatArray, Samples

Placement = Literal["stretch", "track"]
"""How a survey's samples are placed along the plan (:attr:`SurveySettings.placement`)."""


@dataclass(frozen=True)
class SurveySettings:
    """How a survey becomes maps; distances in m, times in s, fields in µT."""

    fusion: FusionSettings = field(default_factory=FusionSettings)
    spacing_m: float = 0.1
    """Grid spacing of the map along the edge."""
    average_m: float = 0.2
    """Width of the window averaged around each grid point."""
    mark_delay_s: float = 0.15
    """A surveyor presses the mark this long after the body passes the node (reaction time)."""
    mts_ahead_m: float = 0.35
    """The hand-held MTS is carried this far ahead of the body along the walk."""
    mts_right_m: float = 0.0
    """``track``: the MTS is carried this far right of the placed track (the foot IMU's, put
    on the plan's lines), m; − left. Near a corner the plan's arc of a point off the line
    turns on its side: the simulated surveyor's hand 0.2 m right of his body, his foot IMU
    0.09 m right, 0.1 here takes the placement's std within 1 m of a corner from 0.15/0.16/
    0.15 to 0.08/0.14/0.12 m (tuning maps; suite maps 0.19/0.18/0.16 → 0.13/0.13/0.13, the
    fused error unchanged within its noise). 0: the hand is not known."""
    mts_height_m: float = 1.0
    """Height of the MTS above the floor (the map's z; informative)."""
    mts_noise_ut: float = 0.6
    """1-sigma white noise of one MTS magnetometer axis (BMC050: 0.6 µT RMS)."""
    quality_ref_ut: float = 0.5
    """σ at which a sample's quality is 1/2."""
    yaw_strides: int = 5
    """Strides in the running median of the per-stride yaw correction."""
    orientation_std_deg: float = 1.0
    """1-sigma of the MTS orientation the foot cannot see (the hand's wobble about the walking
    direction); adds |B| · this / √2 to each sample's σ."""
    rest_s: float = 1.0
    """A foot stance longer than this is the walker standing: the body's arc holds still during
    it (between shorter stances it moves on linearly, as the body passes over the foot)."""
    max_turn_rate_radps: float = 1.0
    """Samples taken while the estimated MTS yaw turns faster than this (rad/s, over
    ``turn_window_s``) are left out: a walker rounding a 1 m corner turns at ~0.9 rad/s, one
    turning back on the spot at 2–3 rad/s."""
    turn_window_s: float = 0.5
    """Time over which the yaw rate is taken."""
    placement: Placement = "track"
    """How a sample's arc along the chain is found (step 2). ``stretch``: the walked distance
    stretched linearly between the marks. ``track``: the surveyor's yaw-corrected IMU track,
    placed by a translation piecewise linear in time (knots at the marks) that puts its
    straight parts on the plan's lines and the body on each node's bisector at its mark, and
    the MTS (``mts_ahead_m`` along its yaw) projected onto the plan. A surveyor cuts a
    corridor corner on a curve; projected onto the plan's sharp corner the MTS's arc jumps
    ahead at the bisector, which stretching the distance cannot show (0.6 m behind after the
    corner, decaying along the next stretch: tests/test_survey_placement.py). Falls back to
    ``stretch`` when a stretch is no known edge."""
    corner_clear_m: float = 1.5
    """``track``: samples within this of a plan vertex that turns do not place the track
    across (the surveyor is rounding the corner there, off both lines)."""
    start_mark_window_s: float = 1.0
    """``track``: the body is on the first node at the end of a standing that ends within this
    before the first mark (the surveyor marks the start on leaving it), not at the mark."""
    corner_mark_weight: float = 0.05
    """``track``: weight of a mark at a corner (a node where the plan turns by more than 20°)
    relative to one where it goes straight on."""


@dataclass(frozen=True)
class Mark:
    """A checkpoint mark: the node passed (as the device names it), its name, device time s."""

    node: str
    name: str
    t_s: float


@dataclass(frozen=True)
class SurveyEdge:
    """An edge the survey may walk: its id, the keys marks may use for its start and end node
    (id and name), and its polyline (K, 2) in floor metres from start to end."""

    edge_id: int
    start_keys: frozenset[str]
    end_keys: frozenset[str]
    polyline_m: FloatArray

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.polyline_m, axis=0), axis=1)))


@dataclass(frozen=True, eq=False)
class EdgeSurvey:
    """One edge's map from a survey: the map, σ of B per sample (µT), the passes that made it
    and diagnostics as data."""

    edge_id: int
    map: MagneticMap
    b_std_ut: FloatArray
    passes: int
    details: dict[str, Any]

    def arrays(self) -> dict[str, NDArray[np.generic]]:
        """What ``maps.repository.add_map_version`` stores: the map's arrays plus
        ``b_std_ut`` and ``passes``, every one with one row per sample (docs/database.md)."""
        out = dict(self.map.to_arrays())
        out["spacing_m"] = np.full(len(self.map), self.map.spacing_m)
        out["b_std_ut"] = self.b_std_ut
        out["passes"] = np.full(len(self.map), float(self.passes))
        return out


@dataclass(frozen=True, eq=False)
class AlignedSurvey:
    """A survey walk placed on the walked chain (steps 1–2): per MTS sample its time (s), the
    MTS's arc length along the chain (m), B (µT), G packed (µT/m) and the MTS orientation in
    the floor frame, and whether it is mapped (not taken in a fast turn); per mark the node's
    arc along the chain (m); per stretch the IMU-to-plan scale."""

    t_s: FloatArray
    chain_m: FloatArray
    b_ut: FloatArray
    g5_ut_per_m: FloatArray
    orientation: FloatArray
    usable: NDArray[np.bool_]
    node_chain_m: FloatArray
    stretch_scale: FloatArray

    def pass_rows(self, k: int, half_m: float) -> NDArray[np.intp]:
        """The usable samples whose MTS arc lies on stretch k (± half_m)."""
        c, C = self.chain_m, self.node_chain_m
        rows: NDArray[np.intp] = np.flatnonzero(
            self.usable & (c >= C[k] - half_m) & (c <= C[k + 1] + half_m)
        )
        return rows


def polyline_at(xy_m: FloatArray, s_m: FloatArray) -> FloatArray:
    """Points (N, 2) at arc lengths s (clipped to the polyline) of a polyline (K, 2)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy_m, axis=0), axis=1))])
    s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, arc[-1])
    out: FloatArray = np.column_stack(
        [np.interp(s, arc, xy_m[:, 0]), np.interp(s, arc, xy_m[:, 1])]
    )
    return out


def polyline_between(xy_m: FloatArray, s0_m: float, s1_m: float) -> FloatArray:
    """The piece of a polyline (K, 2) between arc lengths s0 < s1, its vertices kept."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy_m, axis=0), axis=1))])
    inside = (arc > s0_m) & (arc < s1_m)
    ends = polyline_at(xy_m, np.array([s0_m, s1_m]))
    out: FloatArray = np.concatenate([ends[:1], xy_m[inside], ends[1:]])
    return out


def _rz(yaw: FloatArray) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((yaw.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _turn_about_z(yaw: FloatArray, q: FloatArray) -> FloatArray:
    """[cos(yaw/2), 0, 0, sin(yaw/2)] ⊗ q for (N,) yaws and (N, 4) quaternions (Eq. 5)."""
    c, s = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out: FloatArray = np.column_stack([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])
    return out


def _yaw_of(q: FloatArray) -> FloatArray:
    """Yaw (rad, unwrapped) of (N, 4) level quaternions' x axis (Eq. 24c)."""
    yaw = np.arctan2(2.0 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                     1.0 - 2.0 * (q[:, 2] ** 2 + q[:, 3] ** 2))  # fmt: skip
    out: FloatArray = np.unwrap(yaw)
    return out


def _window_mean(
    s: FloatArray, values: FloatArray, grid: FloatArray, half_m: float
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Mean (M, K) of the rows (N, K) whose s (sorted) lies within ±half_m of each grid point,
    and their count (M,); grid points with none are interpolated from their neighbours."""
    lo = np.searchsorted(s, grid - half_m, side="left")
    hi = np.searchsorted(s, grid + half_m, side="right")
    n = (hi - lo).astype(np.int64)
    c = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    mean: FloatArray = (c[hi] - c[lo]) / np.maximum(n, 1)[:, None]
    have = n > 0
    if have.any() and not have.all():
        idx = np.flatnonzero(have)
        for j in range(values.shape[1]):
            mean[~have, j] = np.interp(grid[~have], grid[idx], mean[idx, j])
    return mean, n


def _stance_runs(stance: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """First and last row of every run of stance rows."""
    run = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(np.int8), [0]])))
    return run[0::2], run[1::2] - 1


def body_arc_m(
    pose_t_s: FloatArray,
    xy_m: FloatArray,
    stance: NDArray[np.bool_],
    t_s: FloatArray,
    rest_s: float,
) -> FloatArray:
    """The walker's body arc length (m) at times t from the foot's IMU track: the foot's walked
    distance at every stance, reached by the body at the stance's middle (it passes over the
    foot), linear in between; a stance longer than ``rest_s`` is standing, when the body stays
    at the foot's arc from the stance's start to its end. (Interpolating from the middle of a
    2 s warm-up instead makes the body walk 0.4 m before the first step.)"""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy_m[:, :2], axis=0).T))])
    kt, rows = _body_knots(pose_t_s, stance, rest_s)
    if kt.shape[0] < 2:
        out: FloatArray = np.interp(t_s, pose_t_s, arc)
        return out
    out = np.interp(t_s, kt, np.maximum.accumulate(arc[rows]))
    return out


def _body_knots(
    pose_t_s: FloatArray, stance: NDArray[np.bool_], rest_s: float
) -> tuple[FloatArray, NDArray[np.intp]]:
    """(times, pose rows) at which the body is over the foot's last stance position: every
    stance's middle, or a long stance's (standing) start and end (``body_arc_m``)."""
    starts, ends = _stance_runs(stance)
    kt: list[float] = []
    rows: list[int] = []
    for i0, i1 in zip(starts, ends, strict=True):
        t0, t1 = float(pose_t_s[i0]), float(pose_t_s[i1])
        if t1 - t0 > rest_s:
            kt += [t0, t1]
            rows += [int(i1), int(i1)]
        else:
            kt.append(0.5 * (t0 + t1))
            rows.append(int(i1))
    return np.array(kt, dtype=np.float64), np.array(rows, dtype=np.intp)


def _polyline_frame(xy_m: FloatArray, s_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points (N, 2) and unit tangents (N, 2) of a polyline (K, 2) at arc lengths s."""
    seg = np.diff(xy_m, axis=0)
    L = np.linalg.norm(seg, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(L)])
    k = np.clip(np.searchsorted(arc, s_m, side="right") - 1, 0, seg.shape[0] - 1)
    tan = seg[k] / np.maximum(L[k], 1e-12)[:, None]
    return polyline_at(xy_m, s_m), tan


def _project_near(
    xy_m: FloatArray, pts: FloatArray, near_m: FloatArray, half_m: float
) -> FloatArray:
    """Arc lengths (N,) of the nearest points of a polyline (K, 2) to pts (N, 2), each sought
    within ±half_m of its own ``near_m`` (a route that passes a place twice)."""
    a, seg = xy_m[:-1], np.diff(xy_m, axis=0)
    L = np.linalg.norm(seg, axis=1)
    arc0 = np.concatenate([[0.0], np.cumsum(L)])[:-1]
    rel = pts[:, None, :] - a[None]
    f = np.clip(np.einsum("nkj,kj->nk", rel, seg) / np.maximum(L * L, 1e-12), 0.0, 1.0)
    s = arc0[None] + f * L[None]
    s = np.clip(s, (near_m - half_m)[:, None], (near_m + half_m)[:, None])
    s = np.clip(s, arc0[None], (arc0 + L)[None])  # stay on each segment
    foot = a[None] + ((s - arc0[None]) / np.maximum(L, 1e-12)[None])[..., None] * seg[None]
    d2 = np.sum((pts[:, None, :] - foot) ** 2, axis=2)
    # Ties (a route turning back: both legs at one place) go to the arc nearer near_m.
    d2 = d2 + (0.1 * (s - near_m[:, None])) ** 2
    d2 = np.where(np.abs(s - near_m[:, None]) <= half_m + 1e-9, d2, np.inf)
    k = np.argmin(d2, axis=1)
    out: FloatArray = s[np.arange(pts.shape[0]), k]
    bad = ~np.isfinite(d2[np.arange(pts.shape[0]), k])
    out[bad] = near_m[bad]
    return out


def _track_chain(
    t: FloatArray,
    c_body: FloatArray,
    body_xy: FloatArray,
    yaw: FloatArray,
    mts_yaw: FloatArray,
    tm: FloatArray,
    chain_xy: FloatArray,
    C: FloatArray,
    st: SurveySettings,
    at_node_t: FloatArray | None = None,
) -> FloatArray:
    """The MTS's arc along the chain by the placed track (``SurveySettings.placement``):
    ``c_body`` the stretched body arc (kept as the neighbourhood each projection is sought
    in), ``body_xy`` (N, 2) the body in the IMU frame, ``yaw`` the correction to the floor,
    ``mts_yaw`` the MTS's floor yaw, ``tm`` the mark times (the knots of the translation),
    ``at_node_t`` the times at which the body is taken to be on node k (default ``tm``)."""
    N, K = t.shape[0], tm.shape[0]
    c, s = np.cos(yaw[1:]), np.sin(yaw[1:])
    dxy = np.diff(body_xy, axis=0)
    inc = np.column_stack([c * dxy[:, 0] - s * dxy[:, 1], s * dxy[:, 0] + c * dxy[:, 1]])
    P = np.vstack([np.zeros(2), np.cumsum(inc, axis=0)])  # the track up to a translation
    # T(t) piecewise linear in time, knots T_k at the marks: hat-function weights W (N, K).
    k = np.clip(np.searchsorted(tm, t, side="right") - 1, 0, K - 2)
    f = np.clip((t - tm[k]) / np.maximum(tm[k + 1] - tm[k], 1e-9), 0.0, 1.0)
    W = np.zeros((N, K))
    W[np.arange(N), k] = 1.0 - f
    W[np.arange(N), k + 1] += f
    # Vertices of the plan that turn (> 20°): corners.
    seg = np.diff(chain_xy, axis=0)
    arcv = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    hd = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(hd))))
    corners = arcv[1:-1][turn > math.radians(20.0)]
    # (a) Across the line: the body on the plan where the plan is straight (every 5th sample).
    far = np.ones(N, dtype=bool)
    for cs in corners:
        far &= np.abs(c_body - cs) > st.corner_clear_m
    rows = np.flatnonzero(far)[::5]
    a_xy, a_t = _polyline_frame(chain_xy, c_body[rows])
    n = np.column_stack([-a_t[:, 1], a_t[:, 0]])
    A1 = (W[rows][:, :, None] * n[:, None, :]).reshape(rows.shape[0], 2 * K)
    b1 = np.sum(n * (a_xy - P[rows]), axis=1)
    # (b) At mark k the body is on node k's bisector: along the mean of the legs' directions.
    node_xy, _ = _polyline_frame(chain_xy, C)
    _, t_in = _polyline_frame(chain_xy, np.maximum(C - 1e-6, 0.0))
    _, t_out = _polyline_frame(chain_xy, np.minimum(C + 1e-6, arcv[-1]))
    v = t_in + t_out
    back = np.linalg.norm(v, axis=1) < 0.5  # turning back (> 150°): the way in
    v[back] = t_in[back]
    v /= np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]
    tn = tm if at_node_t is None else at_node_t
    Pm = np.column_stack([np.interp(tn, t, P[:, 0]), np.interp(tn, t, P[:, 1])])
    A2 = np.zeros((K, 2 * K))
    for j in range(K):
        A2[j, 2 * j : 2 * j + 2] = v[j]
    b2 = np.sum(v * (node_xy - Pm), axis=1)
    # A mark outweighs the samples between, but at a corner the two lines already fix the
    # track in both directions, and better than a hand's press (0.08 s σ): there it only helps.
    w2 = np.full(K, 10.0 * math.sqrt(max(rows.shape[0], 1) / K))
    w2[np.abs(np.sum(t_in * t_out, axis=1)) < math.cos(math.radians(20.0))] *= st.corner_mark_weight
    A = np.vstack([A1, w2[:, None] * A2, 1e-3 * np.eye(2 * K)])  # (tiny ridge: solvable)
    b = np.concatenate([b1, w2 * b2, np.zeros(2 * K)])
    T = np.linalg.lstsq(A, b, rcond=None)[0].reshape(K, 2)
    body = P + W @ T
    fwd = np.column_stack([np.cos(mts_yaw), np.sin(mts_yaw)])
    right = np.column_stack([fwd[:, 1], -fwd[:, 0]])
    mts = body + st.mts_ahead_m * fwd + st.mts_right_m * right
    return _project_near(chain_xy, mts, c_body + st.mts_ahead_m, 1.5)


def _standing_end(
    pose_t_s: FloatArray, stance: NDArray[np.bool_], t_mark_s: float, st: SurveySettings
) -> float:
    """When the body is on the first node: a surveyor stands on it and marks it on leaving, so
    at the end of a standing (a stance longer than ``rest_s``) that ends at most
    ``start_mark_window_s`` before the mark (or after it); else at the mark. The foot IMU's
    body (``body_arc_m``) is the foot's stance position while standing, right; in the first
    step after it (linear to the next stance's middle, where a body from standing starts
    slowly) it runs up to 0.15 m ahead, and a mark pressed then put the whole first stretch
    that far behind."""
    starts, ends = _stance_runs(stance)
    t0, t1 = pose_t_s[starts], pose_t_s[ends]
    ok = (t1 - t0 > st.rest_s) & (t1 >= t_mark_s - st.start_mark_window_s)
    ok &= t0 <= t_mark_s
    return float(t1[ok][0]) if ok.any() else t_mark_s


def _stride_yaw(
    pose_t: FloatArray,
    xy: FloatArray,
    stance: NDArray[np.bool_],
    t_log: FloatArray,
    d_log: FloatArray,
    chain_arc: Callable[[FloatArray], tuple[FloatArray, NDArray[np.intp]]],
    stretches: Sequence[FloatArray | None],
    C: FloatArray,
    st: SurveySettings,
) -> FloatArray:
    """Yaw correction (rad) per field sample, NaN where unknown: for every stride (stance to
    stance of the foot) the angle from the IMU's chord to the plan's chord between the places
    the two stances map to, median-filtered over ``yaw_strides`` strides and interpolated in
    time. A straight stretch's drift is then followed stride by stride, not only on average."""
    starts, ends = _stance_runs(stance)
    if starts.size < 3:
        return np.full(t_log.shape[0], np.nan)
    ta = 0.5 * (pose_t[starts] + pose_t[ends])
    pa = xy[ends, :2]

    def plan_xy(c: FloatArray) -> FloatArray:
        out = np.full((c.shape[0], 2), np.nan)
        for k, poly in enumerate(stretches):
            if poly is not None:
                sel = (c >= C[k]) & (c <= C[k + 1])
                out[sel] = polyline_at(poly, c[sel] - C[k])
        return out

    c_a, _ = chain_arc(np.interp(ta, t_log, d_log))
    P = plan_xy(c_a)
    imu = np.diff(pa, axis=0)
    plan = np.diff(P, axis=0)
    ok = (np.linalg.norm(imu, axis=1) > 0.3) & np.all(np.isfinite(plan), axis=1)
    ok &= np.linalg.norm(np.nan_to_num(plan), axis=1) > 0.3
    y = np.arctan2(plan[:, 1], plan[:, 0]) - np.arctan2(imu[:, 1], imu[:, 0])
    y = np.angle(np.exp(1j * y))
    tm = 0.5 * (ta[1:] + ta[:-1])
    tm, y = tm[ok], y[ok]
    if y.size == 0:
        return np.full(t_log.shape[0], np.nan)
    h = st.yaw_strides // 2
    ys = np.array([np.median(y[max(0, i - h) : i + h + 1]) for i in range(y.size)])
    return np.asarray(np.interp(t_log, tm, np.unwrap(ys)), dtype=np.float64)


def align_survey(
    samples: Samples,
    mark_t_s: Sequence[float] | FloatArray,
    stretches: Sequence[FloatArray | None],
    settings: SurveySettings | None = None,
    mts_calibration: MtsCalibration | None = None,
    mark_names: Sequence[str] | None = None,
) -> AlignedSurvey:
    """Steps 1–2 of the module docstring. ``mark_t_s`` the device times of the marks (as
    pressed), ``stretches[k]`` the plan's polyline (K, 2) m from mark k's node to mark k+1's
    in walking order, or None where the two marks are not the ends of a known edge (the IMU's
    distance is used there, and a neighbour's rotation). ``mark_names`` name the marks in
    errors. Raises ValueError naming what is wrong."""
    st = settings or SurveySettings()
    tm = np.asarray(mark_t_s, dtype=np.float64) - st.mark_delay_s
    K = tm.shape[0]
    names = list(mark_names) if mark_names is not None else [str(k + 1) for k in range(K)]
    if K < 2:
        raise ValueError(f"survey: need at least two checkpoint marks, got {K}")
    if len(stretches) != K - 1:
        raise ValueError(f"survey: {K} marks need {K - 1} stretches, got {len(stretches)}")
    if np.any(np.diff(tm) <= 0.0):
        raise ValueError("survey: mark times must increase")
    if all(p is None for p in stretches):
        raise ValueError("survey: no stretch between marks is a known edge")
    if samples.mts_ut is None or not np.any(np.all(np.isfinite(samples.mts_ut), axis=(1, 2))):
        raise ValueError("survey: the recording has no MTS samples (columns b1x..b4z)")

    fe = FusedEstimator(st.fusion, None, mts_calibration)
    poses = fe.run(samples)
    if len(fe.field_log) < 2 or len(poses) < 2:
        raise ValueError("survey: the estimator produced no field samples (no steps walked?)")
    t = np.array([r[0] for r in fe.field_log])
    d = body_arc_m(poses.t_s, poses.imu_position_m, poses.stance, t, st.rest_s)
    B = np.array([r[2] for r in fe.field_log])
    G = np.array([r[3] for r in fe.field_log])
    q = np.array([r[4] for r in fe.field_log])
    tm = np.clip(tm, t[0], t[-1])
    d_mark = np.interp(tm, t, d)
    xy_imu = poses.imu_position_m
    xy_mark = np.column_stack([np.interp(tm, poses.t_s, xy_imu[:, 0]),
                               np.interp(tm, poses.t_s, xy_imu[:, 1])])  # fmt: skip

    # The walked chain: node arcs C_k and each stretch's chord rotation.
    C = np.zeros(K)
    rot = np.zeros(K - 1)
    for k, poly in enumerate(stretches):
        if poly is None:
            C[k + 1] = C[k] + max(d_mark[k + 1] - d_mark[k], 0.0)
            continue
        C[k + 1] = C[k] + float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))
        chord_map = poly[-1] - poly[0]
        chord_imu = xy_mark[k + 1] - xy_mark[k]
        rot[k] = math.atan2(chord_map[1], chord_map[0]) - math.atan2(chord_imu[1], chord_imu[0])
    known = [j for j, p in enumerate(stretches) if p is not None]
    for k, poly in enumerate(stretches):  # stretches that are no edge: a neighbour's rotation
        if poly is None:
            rot[k] = rot[min(known, key=lambda j: abs(j - k))]
    dd = np.diff(d_mark)
    if np.any(dd <= 0.05):
        k = int(np.flatnonzero(dd <= 0.05)[0])
        raise ValueError(
            f"survey: no walking between marks {k + 1} and {k + 2} ({names[k]} → {names[k + 1]})"
        )
    scale = np.diff(C) / dd

    def chain_arc(dist: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
        k = np.clip(np.searchsorted(d_mark, dist, side="right") - 1, 0, K - 2)
        return C[k] + (dist - d_mark[k]) * scale[k], k

    c_body, seg = chain_arc(d)
    yaw = _stride_yaw(poses.t_s, xy_imu, poses.stance, t, d, chain_arc, stretches, C, st)
    yaw = np.where(np.isnan(yaw), rot[seg], yaw)
    B_f, G_f = rotate_field(_rz(yaw), B, G)  # Eq. 29 with the stretch's placement
    q_f = _turn_about_z(yaw, q)
    # The MTS's yaw rate over turn_window_s (centred), from the estimated orientation.
    mts_yaw = _yaw_of(q_f)
    half_w = 0.5 * st.turn_window_s
    lo = np.interp(t - half_w, t, mts_yaw)
    hi = np.interp(t + half_w, t, mts_yaw)
    span = np.minimum(t + half_w, t[-1]) - np.maximum(t - half_w, t[0])
    rate = np.abs(hi - lo) / np.maximum(span, 1e-9)
    usable = rate <= st.max_turn_rate_radps
    chain = c_body + st.mts_ahead_m
    if st.placement == "track" and all(p is not None for p in stretches):
        kt, krows = _body_knots(poses.t_s, poses.stance, st.rest_s)
        if kt.shape[0] >= 2:
            body_xy = np.column_stack([np.interp(t, kt, xy_imu[krows, j]) for j in range(2)])
            chain_xy = np.concatenate([stretches[0], *[p[1:] for p in stretches[1:]
                                                       if p is not None]])  # fmt: skip
            tn = tm.copy()
            tn[0] = _standing_end(poses.t_s, poses.stance, tm[0], st)
            chain = _track_chain(t, c_body, body_xy, yaw, mts_yaw, tm, chain_xy, C, st, tn)
    return AlignedSurvey(t, chain, B_f, pack_gradient(G_f), q_f, usable, C,
                         scale)  # fmt: skip


# --------------------------------------------------------------------------- edge maps


def _matches(mark: Mark, keys: frozenset[str]) -> bool:
    return mark.node in keys or mark.name in keys


def _find_edge(a: Mark, b: Mark, edges: Sequence[SurveyEdge]) -> tuple[SurveyEdge, bool] | None:
    for e in edges:
        if _matches(a, e.start_keys) and _matches(b, e.end_keys):
            return e, False
        if _matches(a, e.end_keys) and _matches(b, e.start_keys):
            return e, True
    return None


@dataclass
class _Pass:
    s: FloatArray
    b: FloatArray
    g5: FloatArray
    q: FloatArray


def _pass(al: AlignedSurvey, k: int, length_m: float, reverse: bool, half_m: float) -> _Pass:
    """Stretch k's samples as a pass of an edge of ``length_m``, s from its start node."""
    rows = al.pass_rows(k, half_m)
    s = al.chain_m[rows] - al.node_chain_m[k]
    if reverse:
        s = length_m - s
    order = np.argsort(s, kind="stable")
    rows, s = rows[order], s[order]
    return _Pass(s, al.b_ut[rows], al.g5_ut_per_m[rows], al.orientation[rows])


def build_edge_maps(
    samples: Samples,
    marks: Sequence[Mark],
    edges: Sequence[SurveyEdge],
    settings: SurveySettings | None = None,
    mts_calibration: MtsCalibration | None = None,
) -> dict[int, EdgeSurvey]:
    """Edge maps from a survey recording with checkpoint marks (see the module docstring).

    ``marks`` in time order, one per node passed; consecutive marks that are the two ends of one
    of ``edges`` make a pass of that edge (other pairs are skipped); an edge walked there and
    back, or several times, gets one map from all its passes. Raises ValueError (naming what is
    wrong) when there are fewer than two marks, no MTS samples, or no edge walked.
    """
    st = settings or SurveySettings()
    if len(marks) < 2:
        raise ValueError(f"survey: need at least two checkpoint marks, got {len(marks)}")
    pairs = [_find_edge(a, b, edges) for a, b in zip(marks[:-1], marks[1:], strict=True)]
    if not any(p is not None for p in pairs):
        names = ", ".join(m.name or m.node for m in marks)
        raise ValueError(f"survey: no two consecutive marks ({names}) are the ends of a given edge")
    stretches = [None if p is None else (p[0].polyline_m[::-1] if p[1] else p[0].polyline_m)
                 for p in pairs]  # fmt: skip
    al = align_survey(samples, [m.t_s for m in marks], stretches, st, mts_calibration,
                      [m.name or m.node for m in marks])  # fmt: skip

    passes: dict[int, list[_Pass]] = {}
    geometry: dict[int, SurveyEdge] = {}
    scales: dict[int, list[float]] = {}
    half = 0.5 * st.average_m
    for k, p in enumerate(pairs):
        if p is None:
            continue
        e, rev = p
        ps = _pass(al, k, e.length_m, rev, half)
        if ps.s.shape[0] < 2:
            continue
        passes.setdefault(e.edge_id, []).append(ps)
        geometry[e.edge_id] = e
        scales.setdefault(e.edge_id, []).append(float(al.stretch_scale[k]))
    if not passes:
        raise ValueError("survey: no MTS samples fall on the edges walked")
    return {edge_id: _combine(edge_id, geometry[edge_id].polyline_m, ps, st, scales[edge_id])
            for edge_id, ps in passes.items()}  # fmt: skip


def _combine(
    edge_id: int, polyline_m: FloatArray, ps: list[_Pass], st: SurveySettings, scales: list[float]
) -> EdgeSurvey:
    """Steps 3–4: the passes resampled onto one grid along the polyline, with σ and quality."""
    L = float(np.sum(np.linalg.norm(np.diff(polyline_m, axis=0), axis=1)))
    grid: FloatArray = np.arange(0.0, L + 1e-9, st.spacing_m, dtype=np.float64)
    half = 0.5 * st.average_m
    means, counts = [], []
    for p in ps:
        m, n = _window_mean(p.s, np.column_stack([p.b, p.g5]), grid, half)
        means.append(m)
        counts.append(n)
    M = np.stack(means)  # (P, grid, 8)
    N = np.stack(counts).astype(np.float64)  # (P, grid)
    w = np.maximum(N, 1e-9)
    mean = np.sum(M * w[:, :, None], axis=0) / np.sum(w, axis=0)[:, None]
    n_total = N.sum(axis=0)
    sigma = st.mts_noise_ut / 2.0 / np.sqrt(np.maximum(n_total, 1.0))  # four sensors' mean
    b_norm = np.linalg.norm(mean[:, :3], axis=1)
    sigma = np.hypot(sigma, b_norm * math.radians(st.orientation_std_deg) / math.sqrt(2.0))
    P = len(ps)
    spread = np.zeros(grid.shape[0])
    if P > 1:
        # Repeatability: only where more than one pass really saw the grid point.
        seen = N > 0
        dev = np.where(seen[:, :, None], M[:, :, :3] - mean[None, :, :3], 0.0)
        n_seen = seen.sum(axis=0)
        spread = np.sqrt(np.sum(dev**2, axis=(0, 2)) / (3.0 * np.maximum(n_seen - 1, 1)))
        spread = np.where(n_seen > 1, spread, 0.0)
        sigma = np.maximum(sigma, spread / np.sqrt(np.maximum(n_seen, 1)))
    quality = 1.0 / (1.0 + (sigma / st.quality_ref_ut) ** 2)
    quality[n_total == 0] = 0.0
    # Orientation: that of the first pass's sample nearest each grid point.
    p0 = ps[0]
    near = np.clip(np.searchsorted(p0.s, grid), 0, p0.s.shape[0] - 1)
    pos = np.column_stack([polyline_at(polyline_m, grid), np.full(grid.shape[0], st.mts_height_m)])
    mmap = MagneticMap(grid, pos, mean[:, :3].copy(), mean[:, 3:].copy(), p0.q[near].copy(),
                       quality, np.zeros(grid.shape[0], dtype=np.int64), st.spacing_m)  # fmt: skip
    details = {
        "passes": P,
        "length_m": round(L, 4),
        "stretch_scale": [round(v, 5) for v in scales],
        "median_b_std_ut": round(float(np.median(sigma)), 4),
        "max_pass_spread_ut": round(float(spread.max()), 4) if P > 1 else None,
        "empty_samples": int(np.sum(n_total == 0)),
    }
    return EdgeSurvey(edge_id, mmap, sigma, P, details)


# --------------------------------------------------------------------------- route maps


def survey_route(
    samples: Samples,
    mark_t_s: Sequence[float] | FloatArray,
    route_xy_m: FloatArray,
    node_arc_m: Sequence[float] | FloatArray,
    settings: SurveySettings | None = None,
    mts_calibration: MtsCalibration | None = None,
) -> EdgeSurvey:
    """A whole route's map (``edge_id`` 0) from a survey walk along it: ``mark_t_s`` the device
    times at which the surveyor passed the route's nodes (in route order), ``node_arc_m`` those
    nodes' arc lengths along the route polyline ``route_xy_m`` (K, 2) m. The same alignment,
    resampling and quality as an edge map, on one grid along the route."""
    st = settings or SurveySettings()
    marks = np.asarray(mark_t_s, dtype=np.float64)
    node_s = np.asarray(node_arc_m, dtype=np.float64)
    if marks.shape != node_s.shape or marks.shape[0] < 2:
        raise ValueError("survey: need one mark per route node, at least two")
    if np.any(np.diff(node_s) <= 0.0):
        raise ValueError("survey: the route nodes' arc lengths must increase")
    stretches: list[FloatArray | None] = [
        polyline_between(route_xy_m, float(a), float(b))
        for a, b in zip(node_s[:-1], node_s[1:], strict=True)
    ]
    al = align_survey(samples, marks, stretches, st, mts_calibration)
    half = 0.5 * st.average_m
    rows = np.flatnonzero(al.usable & (al.chain_m >= -half)
                          & (al.chain_m <= al.node_chain_m[-1] + half))  # fmt: skip
    s = al.chain_m[rows] + node_s[0]  # the chain starts at the first node's arc
    order = np.argsort(s, kind="stable")
    rows, s = rows[order], s[order]
    if s.shape[0] < 2:
        raise ValueError("survey: no MTS samples fall on the route")
    ps = [_Pass(s, al.b_ut[rows], al.g5_ut_per_m[rows], al.orientation[rows])]
    return _combine(0, route_xy_m, ps, st, [float(v) for v in al.stretch_scale])


def survey_map(
    samples: Samples,
    mark_t_s: Sequence[float],
    route_xy_m: FloatArray,
    node_arc_m: Sequence[float] | FloatArray,
    settings: FusionSettings | None = None,
    mts_calibration: MtsCalibration | None = None,
    spacing_m: float = 0.1,
    with_tensor: bool = True,
    placement: Placement = "track",
) -> MagneticMap:
    """The route map of :func:`survey_route` with the default :class:`SurveySettings` but for
    the estimator's ``settings``, ``spacing_m`` and ``placement``; ``with_tensor`` False leaves
    G out (NaN), as for a map matched on B alone."""
    st = SurveySettings(fusion=settings or FusionSettings(), spacing_m=spacing_m,
                        placement=placement)  # fmt: skip
    m = survey_route(samples, mark_t_s, route_xy_m, node_arc_m, st, mts_calibration).map
    if with_tensor:
        return m
    return replace(m, g5_ut_per_m=np.full_like(m.g5_ut_per_m, np.nan))
