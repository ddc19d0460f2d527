"""Position fusion (thesis 2.5.3, Table 2): a Kalman filter per axis on displacement and velocity
bias, driven by the ZUPT velocity (Eq. 13b) and corrected by accepted map matches.

Per axis i: state x = [d_i, ḋ_i^b] (displacement in m, velocity bias in m/s); control
u = ḋ_i (the ZUPT-corrected velocity, m/s); measurement z = g_i (the matched position, m);

    A = [[1, −Δt], [0, 1]],  B = [Δt, 0]ᵀ,  H = [1, 0]                       (Table 2)
    x⁻ = A x + B u,  P⁻ = A P Aᵀ + Q                                         (time update, Fig. 14)
    K = P⁻ Hᵀ (H P⁻ Hᵀ + R)⁻¹,  x = x⁻ + K (z − H x⁻),  P = (I − K H) P⁻    (measurement, Fig. 14)

The thesis filters x, y, z separately, which is what this filter does while every measurement
has the same variance on each axis (``update``). A measurement known better along one direction
than across it (a map match: well placed along the route, hardly across the corridor;
``update_general`` with a full R) couples the axes, so the covariance is kept whole: ``C``
(2·axes square, state order d_x, ḋ_x^b, d_y, ḋ_y^b[, d_z, ḋ_z^b]); ``P`` gives its per-axis
(axes, 2, 2) blocks.

Process noise Q (Table 2 / Fig. 14 leave it open). A ZUPT foot IMU's position error grows with
the distance walked, not with time: its heading error turns every stride by the same small
angle and its scale error lengthens each by the same share, and standing still (stance, the
ZUPT velocity exactly zero) it does not grow at all. So Q has, per step with the ZUPT
displacement δ = u Δt (Δs = |δ| walked) and w the displacement walked since the last
measurement update (:attr:`PositionFilter.walked_m`),

    Q_dd = (q_t Δt + q_s Δs) I + V(w + δ) − V(w),   V(w) = σ_ψ² (J w)(J w)ᵀ + σ_k² w wᵀ
    Q_bb = (q_bt Δt + q_bs Δs) I

(J: a quarter turn about z, on x, y). q_s is a random walk per metre; V is the error of a
heading error σ_ψ (rad, across the walked displacement) and a scale error σ_k (along it) held
since the last fix: it grows with the distance² (the V(w) terms telescope, so what is added
since the fix is V(w) whatever the path; walking back towards the fix shrinks it, as a
constant heading error's displacement does) and restarts at each update (the fix is taken to
absorb what the heading error had done; its own error is R's). The time terms q_t, q_bt are
floors; the defaults are the time-based filter's (the distance terms 0), which a snapshot from
before these settings restores to (FusionSettings.position says what the distance terms did).

Likewise the velocity bias is a bias of the ZUPT velocity, which is exactly zero at stance:
A's −Δt (Table 2) acts only on a step that moves (Δs > 0): a walker standing still keeps the
position (a learnt bias no longer walks it off), and with the time terms 0 its variance too.

Table 2's bias is a random walk: its variance grows without bound, and a run of consistent
innovations (the same look-alike place, a map placed off by the same amount) can teach it any
value (0.6 m/s on a cane walk, which then ran the estimate 7 m off once the matches stopped).
A ZUPT velocity's bias is small and does not persist (the drift removal of Eq. 13b restarts it
every stride). With ``bias_correlation_m`` L_b > 0 it is a first-order Gauss–Markov process in
the distance walked instead: per step that moves,

    ḋ_b ← φ ḋ_b,  φ = exp(−Δs / L_b),  Q_bb += σ_b² (1 − φ²)

(A's lower-right 1 becomes φ), so the bias's prior is N(0, σ_b²) whatever was walked
(σ_b: ``bias_std_mps``), a learnt bias decays over L_b metres once the matches stop, and its
displacement is bounded by σ_b L_b / v rather than growing with the time since the last fix.

Bounding the bias is wrong for this IMU, though: on the tuning seeds' cane walk R3-t1 the
foot IMU's own track runs 47 m off over 190 s (its heading drifts), and the learnt bias (0.35,
0.59 m/s there) is what keeps the fused estimate on the route between the matches; a bound of
0.03 m/s left it 11 m off once the matches stopped. What such a bias is, is mostly a heading
error's, ψ J v, which turns with the walk: a constant floor-frame bias is right on one leg and
wrong after the next turn. So with ``bias_relative_noise_pm`` q_br the bias is trusted the less
the larger it is: per step that moves,

    Q_bb += q_br |ḋ_b|² Δs

(a relative instability per metre walked; a walker whose IMU needs no bias gets none of it).

A map match's error is not white: consecutive matches share most of their window and the
survey's placement of the same places (their along-route errors correlate 0.76 at 0.5 m apart,
0.27 at 8 m), and a filter that takes each as independent shrinks its std with every match,
which a large Q then has to make up for between them (the std growing with time: a slow
walker's passes a turn's tolerance while its error is small). With ``match_error_std_m``
σ_e > 0 the correlated part of the match error is a state of its own (a coloured measurement
noise by state augmentation), per axis e_i, a first-order Gauss–Markov process in the distance
walked: per step, ψ = exp(−Δs / L_e) (L_e: ``match_error_correlation_m``),

    e ← ψ e,  Q_ee = σ_e² (1 − ψ²)

(its prior N(0, σ_e² I) whatever was walked; standing still keeps it: the same place matches
the same way), and a match measures z = d + e + v, H = [1 0 1]: v is the white rest of the
match's covariance R, R − σ_e² I (``white_noise``). Each match then corrects d by what it adds
to the last ones, and the std counts only that, so Q can be the IMU's own (per metre walked).
The state order is d_x, ḋ_x^b, d_y, ḋ_y^b[, d_z, ḋ_z^b], then e_x, e_y[, e_z].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.jit import jit
from estimator.types import FloatArray


@dataclass(frozen=True)
class PositionFilterSettings:
    axes: int = 2
    """2 (x, y on the floor) or 3 (with z)."""
    position_noise_m2ps: float = 0.01
    """q_t: variance added to the displacement per second, m²/s."""
    bias_noise_m2ps3: float = 1e-4
    """q_bt: variance added to the velocity bias per second, (m/s)²/s."""
    initial_position_std_m: float = 1.0
    initial_bias_std_mps: float = 0.05
    position_noise_m2pm: float = 0.0
    """q_s: variance added to the displacement per metre walked (|u| Δt), m²/m per axis."""
    heading_error_std_rad: float = 0.0
    """σ_ψ: the walked displacement's heading error, rad: a variance (σ_ψ |w|)² across the
    displacement w walked since the last update."""
    scale_error_std: float = 0.0
    """σ_k: the walked displacement's relative length error: a variance (σ_k |w|)² along w."""
    bias_noise_m2ps2pm: float = 0.0
    """q_bs: variance added to the velocity bias per metre walked, (m/s)²/m per axis."""
    bias_correlation_m: float = 0.0
    """L_b: the velocity bias is a Gauss–Markov process decaying over this much walking, m (the
    module docstring); 0: Table 2's random walk."""
    bias_std_mps: float = 0.0
    """σ_b: the Gauss–Markov bias's stationary 1-sigma, m/s (with ``bias_correlation_m``)."""
    bias_relative_noise_pm: float = 0.0
    """q_br: variance added to the velocity bias per metre walked in proportion to the bias
    learnt, q_br |ḋ_b|² Δs, 1/m: a large learnt bias is mostly a heading error's (ψ J v, which
    turns with the walk), not a constant of the IMU, so it is trusted less the larger it is."""
    match_error_std_m: float = 0.0
    """σ_e: the stationary 1-sigma per axis of the correlated part of a match's error, m, a
    state of the filter (the module docstring); 0: none (every match's error white)."""
    match_error_correlation_m: float = 0.0
    """L_e: that part decays over this much walking, m (0: a constant, ψ = 1)."""


class PositionFilter:
    """Table 2's filter for each axis; see the module docstring for the equations."""

    def __init__(
        self, settings: PositionFilterSettings | None = None, position_m: FloatArray | None = None
    ) -> None:
        self.settings = settings or PositionFilterSettings()
        n = self.settings.axes
        if n not in (2, 3):
            raise ValueError(f"axes must be 2 or 3, got {n}")
        self.x = np.zeros((n, 2))
        if position_m is not None:
            self.x[:, 0] = np.asarray(position_m, dtype=np.float64)[:n]
        p0 = np.diag(
            [self.settings.initial_position_std_m**2, self.settings.initial_bias_std_mps**2]
        )
        ne = n if self.settings.match_error_std_m > 0.0 else 0
        self.C = np.zeros((2 * n + ne, 2 * n + ne))
        self.C[: 2 * n, : 2 * n] = np.kron(np.eye(n), p0)
        self.C[2 * n :, 2 * n :] = self.settings.match_error_std_m**2 * np.eye(ne)
        self.e = np.zeros(ne)
        """e: the correlated part of the map match's error (``match_error_std_m``; empty
        without it), m."""
        self.walked_m = np.zeros(n)
        """w: the ZUPT displacement (Σ u Δt) since the last measurement update, m (the heading
        and scale error terms of Q grow with it)."""

    @property
    def P(self) -> FloatArray:  # noqa: N802 (the Kalman filter's P)
        """(axes, 2, 2): the per-axis blocks of the covariance C."""
        n = self.settings.axes
        out: FloatArray = np.array([self.C[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] for i in range(n)])
        return out

    @P.setter
    def P(self, blocks: FloatArray) -> None:  # noqa: N802
        """Set the covariance to per-axis blocks (no coupling between the axes, nor with the
        match error's state, which keeps its own block)."""
        b = np.asarray(blocks, dtype=np.float64)
        n = self.settings.axes
        C = np.zeros_like(self.C)
        C[2 * n :, 2 * n :] = self.C[2 * n :, 2 * n :]
        for i in range(n):
            C[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = b[i]
        self.C = C

    @property
    def position_m(self) -> FloatArray:
        out: FloatArray = self.x[:, 0].copy()
        return out

    @property
    def expected_match_m(self) -> FloatArray:
        """H x⁻: where the filter expects a match to place the walker, d + e (d without the
        match error's state), m."""
        out: FloatArray = self.x[:, 0].copy()
        if self.e.size:
            out += self.e
        return out

    def rotate_velocity_bias(self, angle_rad: float) -> None:
        """Turn the horizontal velocity bias (and its covariance) by ``angle_rad`` about z: a
        bias that is mostly a heading error's, ψ J v, turns with the walking direction v."""
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        bx, by = float(self.x[0, 1]), float(self.x[1, 1])
        self.x[0, 1], self.x[1, 1] = c * bx - s * by, s * bx + c * by
        T = np.eye(self.C.shape[0])
        T[1, 1], T[1, 3], T[3, 1], T[3, 3] = c, -s, s, c  # C's order: d_x, b_x, d_y, b_y, …
        self.C = T @ self.C @ T.T

    @property
    def velocity_bias_mps(self) -> FloatArray:
        out: FloatArray = self.x[:, 1].copy()
        return out

    @property
    def covariance(self) -> FloatArray:
        """(axes, 2, 2): per axis, the covariance of [d, ḋ_b]."""
        out: FloatArray = self.P.copy()
        return out

    @property
    def position_std_m(self) -> float:
        """1-sigma horizontal position uncertainty, √(P_xx + P_yy), m."""
        return float(np.sqrt(self.P[0, 0, 0] + self.P[1, 0, 0]))

    def predict(self, velocity_mps: FloatArray, dt_s: float) -> None:
        """Time update with the ZUPT velocity u (axes,) m/s over Δt s (Table 2, Fig. 14; Q as in
        the module docstring)."""
        if dt_s < 0.0:
            raise ValueError(f"dt_s must not be negative, got {dt_s}")
        st = self.settings
        u = np.asarray(velocity_mps, dtype=np.float64)[: st.axes]
        step = dt_s * u  # B u: the ZUPT displacement of this step
        ds = float(np.sqrt(np.sum(step * step)))  # distance walked in it, m
        dt_b = dt_s if ds > 0.0 else 0.0  # the bias acts while the foot moves (u = 0 at stance)
        phi, q_gm = _gauss_markov(st.bias_correlation_m, st.bias_std_mps, ds)
        q_gm += st.bias_relative_noise_pm * float(np.sum(self.x[:, 1] ** 2)) * ds
        A = np.array([[1.0, -dt_b], [0.0, phi]])  # Table 2: A (φ: the Gauss–Markov bias)
        psi, q_e = _gauss_markov(st.match_error_correlation_m, st.match_error_std_m, ds)
        self.x[:, 0] = self.x[:, 0] - dt_b * self.x[:, 1] + step  # x⁻ = A x + B u
        self.x[:, 1] = phi * self.x[:, 1]
        q_d = st.position_noise_m2ps * dt_s + st.position_noise_m2pm * ds
        q_b = st.bias_noise_m2ps3 * dt_s + st.bias_noise_m2ps2pm * ds + q_gm
        n = st.axes
        w1 = self.walked_m + step
        Q = np.kron(np.eye(n), np.diag([q_d, q_b]))
        idx = 2 * np.arange(n)
        Q[np.ix_(idx, idx)] += self._walked_covariance(w1) - self._walked_covariance(self.walked_m)
        self.walked_m = w1
        ne = self.e.size
        self.e = psi * self.e  # the match error's Gauss–Markov state
        F = np.eye(2 * n + ne)
        F[: 2 * n, : 2 * n] = np.kron(np.eye(n), A)
        F[2 * n :, 2 * n :] *= psi
        Qf = np.zeros_like(F)
        Qf[: 2 * n, : 2 * n] = Q
        Qf[2 * n :, 2 * n :] = q_e * np.eye(ne)
        self.C = F @ self.C @ F.T + Qf  # P⁻ = A P Aᵀ + Q

    def _walked_covariance(self, w: FloatArray) -> FloatArray:
        """V(w) = σ_ψ² (J w)(J w)ᵀ + σ_k² w wᵀ (axes, axes), m²: the heading and scale errors'
        displacement error after walking w since the last update."""
        st = self.settings
        lat = np.zeros_like(w)
        lat[0], lat[1] = -w[1], w[0]  # J w: a quarter turn about z
        out: FloatArray = st.heading_error_std_rad**2 * np.outer(lat, lat) + (
            st.scale_error_std**2 * np.outer(w, w)
        )
        return out

    def predict_track(
        self, t_s: FloatArray, track_m: FloatArray, t0_s: float, track0_m: FloatArray,
        rotation: FloatArray, cov_out: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray, int]:  # fmt: skip
        """The time updates (:meth:`predict`) along a track, one per row, in one call: row j's
        u = rotation (track_j − track_prev) / Δt (the ZUPT displacement per Δt, Eq. 13b), Δt =
        t_j − t_prev, from (``t0_s``, ``track0_m``) for the first row; a row with Δt ≤ 0 is held
        (no update, it does not become the previous row). Returns the position (n, axes) and
        :attr:`position_std_m` (n,) after each row, and the index of the last row used (−1:
        none); ``cov_out`` (n, 3), when given, gets each row's horizontal covariance
        [P_xx, P_xy, P_yy] in m² (its trace is the std²: what guidance projects on a route's
        leg, the along- and across-route 1-sigma). The same equations as :meth:`predict`
        written out per element (the covariance stays whole, axes coupled by earlier updates):
        equal to it up to rounding (the matrix products there may use fused multiply-adds)."""
        n = self.settings.axes
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        tr = np.ascontiguousarray(track_m, dtype=np.float64)
        tr0 = np.ascontiguousarray(track0_m, dtype=np.float64)
        rot = np.ascontiguousarray(rotation, dtype=np.float64)
        if tr.shape != (t.shape[0], n) or tr0.shape != (n,) or rot.shape != (n, n):
            raise ValueError(f"track_m must be (N, {n}), track0_m ({n},), rotation ({n}, {n}); "
                             f"got {tr.shape}, {tr0.shape}, {rot.shape}")  # fmt: skip
        pos = np.empty((t.shape[0], n))
        std = np.empty(t.shape[0])
        if not (self.x.flags.c_contiguous and self.C.flags.c_contiguous):
            self.x, self.C = np.ascontiguousarray(self.x), np.ascontiguousarray(self.C)
        if not self.walked_m.flags.c_contiguous or self.walked_m.dtype != np.float64:
            self.walked_m = np.ascontiguousarray(self.walked_m, dtype=np.float64)
        if not self.e.flags.c_contiguous or self.e.dtype != np.float64:
            self.e = np.ascontiguousarray(self.e, dtype=np.float64)
        st = self.settings
        noise = np.array([st.position_noise_m2ps, st.position_noise_m2pm, st.bias_noise_m2ps3,
                          st.bias_noise_m2ps2pm, st.heading_error_std_rad**2,
                          st.scale_error_std**2, st.bias_correlation_m,
                          st.bias_std_mps, st.bias_relative_noise_pm,
                          st.match_error_correlation_m, st.match_error_std_m])  # fmt: skip
        cov = np.empty((t.shape[0], 3)) if cov_out is None else cov_out
        if cov.shape != (t.shape[0], 3) or cov.dtype != np.float64 or not cov.flags.c_contiguous:
            raise ValueError(f"cov_out must be a C-contiguous float64 ({t.shape[0]}, 3) array")
        last = _predict_track(self.x, self.e, self.C, self.walked_m, t, tr, float(t0_s), tr0, rot,
                              noise, pos, std, cov)  # fmt: skip
        return pos, std, last

    def update(self, position_m: FloatArray, std_m: float) -> FloatArray:
        """Measurement update with a matched position z (axes,) m of 1-sigma ``std_m`` per axis
        (Table 2, H = [1 0]); returns the innovation z − H x⁻ (axes,)."""
        if not std_m > 0.0:
            raise ValueError(f"std_m must be positive, got {std_m}")
        n = self.settings.axes
        return self.update_general(position_m, std_m * std_m * np.eye(n))

    def _h(self) -> FloatArray:
        """H (axes, state): Table 2's [1 0] per axis, and 1 on the match error's state."""
        n = self.settings.axes
        H = np.zeros((n, self.C.shape[0]))
        H[np.arange(n), 2 * np.arange(n)] = 1.0
        if self.e.size:
            H[np.arange(n), 2 * n + np.arange(n)] = 1.0
        return H

    def white_noise(self, R: FloatArray) -> FloatArray:
        """The white part v of a match of whole error covariance R (axes, axes), m²: R itself
        without the match error's state, else R − σ_e² I, each eigenvalue kept at least a
        tenth of R's (a match better than σ_e along a direction is still a measurement)."""
        Rm = np.asarray(R, dtype=np.float64)
        if not self.e.size:
            return Rm
        lam, V = np.linalg.eigh(0.5 * (Rm + Rm.T))
        lam_w = np.maximum(lam - self.settings.match_error_std_m**2, 0.1 * lam)
        out: FloatArray = (V * lam_w) @ V.T
        return out

    def innovation_covariance(self, R: FloatArray) -> FloatArray:
        """S = H P⁻ Hᵀ + R_v (axes, axes) for a match of whole error covariance R (R_v: its
        white part, :meth:`white_noise`); the innovation is z − :attr:`expected_match_m`."""
        H = self._h()
        out: FloatArray = H @ self.C @ H.T + self.white_noise(R)
        return out

    def update_general(self, position_m: FloatArray, R: FloatArray) -> FloatArray:
        """Measurement update with a matched position z (axes,) m of covariance R (axes, axes)
        m² (Table 2's H = [1 0] on each axis; with the match error's state H = [1 0 1] and R
        its white part, :meth:`white_noise`); returns the innovation z − H x⁻ (axes,)."""
        n = self.settings.axes
        Rm = np.asarray(R, dtype=np.float64)
        if Rm.shape != (n, n) or not np.all(np.isfinite(Rm)):
            raise ValueError(f"R must be a finite ({n}, {n}) matrix")
        if np.any(np.linalg.eigvalsh(0.5 * (Rm + Rm.T)) <= 0.0):
            raise ValueError("R must be positive definite")
        z = np.asarray(position_m, dtype=np.float64)[:n]
        y = z - self.expected_match_m  # innovation z − H x⁻
        Rm = self.white_noise(Rm)
        H = self._h()
        S = H @ self.C @ H.T + Rm  # H P⁻ Hᵀ + R
        K = np.linalg.solve(S, H @ self.C).T  # K = P⁻ Hᵀ S⁻¹, (state, axes)
        dx = K @ y
        self.x += dx[: 2 * n].reshape(n, 2)  # x = x⁻ + K y
        self.e = self.e + dx[2 * n :]
        IKH = np.eye(self.C.shape[0]) - K @ H
        self.C = IKH @ self.C @ IKH.T + K @ Rm @ K.T  # P = (I − K H) P⁻ (Joseph form)
        self.C = 0.5 * (self.C + self.C.T)  # keep it symmetric to rounding
        self.walked_m = np.zeros(n)  # Q's heading and scale terms restart at the fix
        out: FloatArray = y
        return out


@jit
def _gauss_markov(length_m: float, std_mps: float, ds_m: float) -> tuple[float, float]:
    """φ = exp(−Δs / L_b) and the variance σ_b² (1 − φ²) the bias gains over a step of Δs m
    (the module docstring); (1, 0) with L_b = 0 (Table 2's random walk)."""
    if not length_m > 0.0 or ds_m <= 0.0:
        return 1.0, 0.0
    phi = math.exp(-ds_m / length_m)
    return phi, std_mps * std_mps * (1.0 - phi * phi)


@jit
def _predict_track(
    x: FloatArray,
    e: FloatArray,
    C: FloatArray,
    walked: FloatArray,
    t_s: FloatArray,
    track: FloatArray,
    t_prev: float,
    track0: FloatArray,
    rot: FloatArray,
    noise: FloatArray,
    pos_out: FloatArray,
    std_out: FloatArray,
    cov_out: FloatArray,
) -> int:
    """:meth:`PositionFilter.predict_track`'s loop; x (axes, 2), e (0 or axes,), C (2 axes +
    e's)² and walked (axes,) in place. ``noise``: q_t, q_s, q_bt, q_bs, σ_ψ², σ_k², L_b, σ_b,
    q_br, L_e, σ_e (the module docstring's Q)."""
    n = x.shape[0]
    q_t, q_s, q_bt, q_bs, v_psi, v_k = noise[0], noise[1], noise[2], noise[3], noise[4], noise[5]
    l_b, s_b, q_br, l_e, s_e = noise[6], noise[7], noise[8], noise[9], noise[10]
    ne = e.shape[0]
    m = C.shape[0]
    prev = track0.copy()
    d = np.empty(n)
    step = np.empty(n)
    w1 = np.empty(n)
    last = -1
    for j in range(t_s.shape[0]):
        dt = t_s[j] - t_prev
        if dt > 0.0:
            for a in range(n):
                d[a] = track[j, a] - prev[a]
            ss = 0.0
            for a in range(n):
                r = rot[a, 0] * d[0]
                for b in range(1, n):
                    r += rot[a, b] * d[b]
                u = r / dt  # Eq. 13b: the ZUPT displacement per Δt
                step[a] = dt * u  # B u
                ss += step[a] * step[a]
            ds = math.sqrt(ss)  # distance walked in the step, m
            dt_b = dt if ds > 0.0 else 0.0  # the bias acts while the foot moves
            phi, q_gm = _gauss_markov(l_b, s_b, ds)
            psi, q_e = _gauss_markov(l_e, s_e, ds)
            bb = 0.0
            for a in range(n):
                bb += x[a, 1] * x[a, 1]
            q_gm += q_br * bb * ds
            for a in range(n):
                x[a, 0] = x[a, 0] - dt_b * x[a, 1] + step[a]  # x⁻ = A x + B u (Table 2)
                x[a, 1] = phi * x[a, 1]
            for a in range(ne):
                e[a] = psi * e[a]  # the match error's Gauss–Markov state
            # P⁻ = A P Aᵀ + Q per 2×2 block: A = [[1, −Δt], [0, φ]] on the rows, then the columns
            # (and ψ on the match error's rows and columns).
            for i in range(0, 2 * n, 2):
                for k in range(m):
                    C[i, k] = C[i, k] - dt_b * C[i + 1, k]
                    C[i + 1, k] = phi * C[i + 1, k]
            for i in range(2 * n, m):
                for k in range(m):
                    C[i, k] = psi * C[i, k]
            for k in range(0, 2 * n, 2):
                for i in range(m):
                    C[i, k] = C[i, k] - dt_b * C[i, k + 1]
                    C[i, k + 1] = phi * C[i, k + 1]
            for k in range(2 * n, m):
                for i in range(m):
                    C[i, k] = psi * C[i, k]
            q_d = q_t * dt + q_s * ds
            q_b = q_bt * dt + q_bs * ds + q_gm
            for a in range(n):
                w1[a] = walked[a] + step[a]
            # Q's walked term V(w + δ) − V(w), V(w) = σ_ψ² (J w)(J w)ᵀ + σ_k² w wᵀ, as predict()
            # forms it (each V whole, then the difference), so both round alike.
            for a in range(n):
                la1 = -w1[1] if a == 0 else (w1[0] if a == 1 else 0.0)
                la0 = -walked[1] if a == 0 else (walked[0] if a == 1 else 0.0)
                for b in range(n):
                    lb1 = -w1[1] if b == 0 else (w1[0] if b == 1 else 0.0)
                    lb0 = -walked[1] if b == 0 else (walked[0] if b == 1 else 0.0)
                    v1 = v_psi * (la1 * lb1) + v_k * (w1[a] * w1[b])
                    v0 = v_psi * (la0 * lb0) + v_k * (walked[a] * walked[b])
                    q = v1 - v0
                    if a == b:
                        q = q_d + q
                    C[2 * a, 2 * b] += q
            for a in range(n):
                C[2 * a + 1, 2 * a + 1] += q_b
                walked[a] = w1[a]
            for a in range(ne):
                C[2 * n + a, 2 * n + a] += q_e
            t_prev = t_s[j]
            for a in range(n):
                prev[a] = track[j, a]
            last = j
        for a in range(n):
            pos_out[j, a] = x[a, 0]
        std_out[j] = math.sqrt(C[0, 0] + C[2, 2])
        cov_out[j, 0] = C[0, 0]
        cov_out[j, 1] = C[0, 2]
        cov_out[j, 2] = C[2, 2]
    return last
