"""Full fusion (thesis 2.5.1–2.5.3, DESIGN stages 5–8): the foot IMU, the hand-held MTS and the map.

:class:`FusedEstimator` streams like :class:`~estimator.pipeline.Estimator` (``push`` → the poses
that became final, ``flush``, ``run``, ``snapshot``/``restore``) and runs one inside, as a black
box. For every MTS sample it

1. **orients the MTS** (2.5.2). The thesis assumes the MTS has the foot's orientation at stance
   and interpolates between stances. Here the foot's attitude at each stance (the last row of the
   stance, the most gravity-corrected) is slerped between consecutive stances; with
   ``mts_attitude="foot"`` that quaternion *is* the MTS's (the thesis, literally); with the
   default ``"walking"`` only its yaw is kept, minus the foot's own yaw offset from the walking
   direction (toe-out, strap-on yaw: the circular mean of foot yaw − stride direction, learnt
   stride by stride), and the MTS is taken as level (a hand-held sensor held flat; the foot's
   strap-on tilt is not the hand's). The hand's yaw relative to the walking direction is
   **assumed** ``hand_yaw_offset_rad`` (0: held pointing ahead) and then **estimated** from the
   map (step 4) when ``map_heading`` is on;
2. computes B and G at the MTS centre (Eq. 16, 30; calibrated by Eq. 31–35 when a
   :class:`~estimator.mts_calibration.MtsCalibration` is given), averaged over a short centred
   window (the BMC050 noise is ~85 µT/m per sample in G at w = 1 cm), and rotates them into the
   floor (map) frame (Eq. 28–29);
3. feeds the :class:`~estimator.matcher.MapMatcher` with the distance walked (the foot's
   stance-to-stance arc length, interpolated in time so it grows smoothly like the hand's) and
   the features. While the position filter of Table 2 (driven by the ZUPT displacement) is
   confident (``prior_max_std_m``), each match is made within its prior
   (``MapMatcher.set_prior``): the likelihood of the DTW cost profile times the prior, the prior
   divided out again, is a Gaussian measurement of the MTS's place along the map; the body is
   ``mts_ahead_m`` behind it and the foot at the IMU's foot-to-body offset; it is fused with that
   standard deviation along the route and ``cross_track_std_m`` across it. Without a confident
   prior the best fit of a local or global search is fused with a standard deviation from its
   confidence. A match whose innovation is beyond ``innovation_gate_sigma`` (Mahalanobis) is
   refused too (a confident match far from a confident estimate is more likely a look-alike
   place). The matches of the last ``track_heading_m`` also fit the IMU track's yaw and
   distance scale (``track_scale``);
4. (``map_heading``) after an accepted match, compares the measured horizontal field with the
   map's over the matched window where the gradient indicator S (Eq. 27) is below
   ``heading_gate_ut_per_m`` (where the field is smooth, a small position error hardly changes
   its direction) and moves the MTS yaw correction towards the difference (the map as the yaw
   reference of 2.5.1; it absorbs the hand's offset and the IMU's slow yaw drift).

Frames: the map's frame is the floor frame. The inner estimator's frame (origin at the start,
yaw 0 along the levelled sensor x at warm-up) is placed in it by ``initial_pose`` (x, y,
heading: floor position of the start and the floor yaw of the estimator frame's x axis). Without
it (unknown start) the matcher searches globally on features free of the heading (oriented
features are replaced by heading-free ones) and the first accepted matches fix the placement
(a rotation and translation fitted between the IMU track and the matched places); until then
every pose is ``uncertain`` and its position NaN.

Output (:class:`FusedPoseBatch`), one row per IMU sample, as the inner estimator's: the fused
position (floor frame), a 1-sigma uncertainty from the filter (grows without matches, shrinks
with them) and ``uncertain`` when it exceeds ``uncertain_std_m`` or a re-lock awaits its
confirmation a window later (``relock_confirm_m``; guidance says "position uncertain, please
stop"). Diagnostics as data: every match attempt (:attr:`matches`) and the
counters of :meth:`diagnostics`.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from estimator.fusion.batches import FusedPoseBatch, _Anchor, _Emitted, _MtsBatch
from estimator.fusion.rotations import _about_z, _qmul, _wrap, _yaw, slerp
from estimator.fusion.settings import FusionSettings
from estimator.fusion.snapshot import (
    _map_fingerprint,
    _settings_to_dict,
    restore_state,
    snapshot_state,
)
from estimator.magmap import MagneticMap
from estimator.matcher import MapMatcher, Match
from estimator.mts import (
    gradient_indicator,
    heading_free_features,
    oriented_features,
    rotation_free_features,
    tensor_from_mts,
    to_floor,
)
from estimator.mts_attitude import HandAhrs, HandImuCalibration
from estimator.mts_calibration import MtsCalibration
from estimator.pipeline import Estimator
from estimator.position import PositionFilter
from estimator.types import FloatArray, PoseBatch, Samples


class FusedEstimator:
    """IMU + MTS + map, streaming; see the module docstring."""

    def __init__(
        self,
        settings: FusionSettings | None = None,
        magnetic_map: MagneticMap | None = None,
        mts_calibration: MtsCalibration | None = None,
        initial_pose: tuple[float, float, float] | None = None,
        hand_imu_calibration: HandImuCalibration | None = None,
    ) -> None:
        st = settings or FusionSettings()
        if initial_pose is None and magnetic_map is not None and st.matcher.features == "oriented":
            # An unknown start has no heading: match on heading-free features, globally.
            st = replace(st, matcher=replace(st.matcher, features="heading_free"))
        self.settings = st
        self.map = magnetic_map
        self._static: tuple[dict[str, Any], str | None] | None = None  # ``_static_meta``
        if magnetic_map is None and initial_pose is None:
            initial_pose = (0.0, 0.0, 0.0)  # a survey: stay in the estimator frame
        self.calibration = mts_calibration or MtsCalibration.identity()
        self.imu = Estimator(st.estimator)
        self.matcher = None if magnetic_map is None else MapMatcher(st.matcher, magnetic_map)
        self._map_has_tensor = magnetic_map is not None and magnetic_map.has_tensor
        self.field_log: list[tuple[float, float, FloatArray, FloatArray, FloatArray]] = []
        """Without a map (a survey): per MTS sample (t, distance, B, G, q_mts) in the floor
        frame as placed (the estimator frame without ``initial_pose``)."""
        self.filter: PositionFilter | None = None
        self.matches: list[Match] = []
        self._known_start = initial_pose is not None
        self._xy0 = np.zeros(2)
        self._yaw0 = 0.0
        if initial_pose is not None:
            self._place(np.asarray(initial_pose[:2], dtype=np.float64), float(initial_pose[2]))
        self._mts_t: deque[float] = deque()  # pending MTS samples (device time, reading)
        self._mts_v: deque[FloatArray] = deque()
        self._mts_h: deque[FloatArray] = deque()  # the hand IMU's sample on each (NaN: none)
        self.hand_ahrs = HandAhrs(st.hand_ahrs, hand_imu_calibration)
        self.attitude_log: list[tuple[float, FloatArray]] | None = None
        """Set to a list to record (t, the MTS-to-floor quaternion) per MTS sample (a
        diagnostic for comparing the ``mts_attitude`` modes; not kept in the snapshot)."""
        self._mts_hist: deque[tuple[float, FloatArray]] = deque()  # for the centred average
        self._rows: list[PoseBatch] = []  # final IMU poses not yet emitted
        self._row_start = 0  # rows of self._rows[0] already emitted
        self._anchors: list[_Anchor] = []
        self._anchor_t: list[float] = []
        self._anchor_arcs: list[float] = []  # arc_m of each anchor (``_imu_xy_at``'s look-up)
        self._emitted: list[_Emitted] = []  # rows emitted in this ``_advance``
        self._due_t = -math.inf  # … up to this time (the MTS sample being processed)
        self._run: tuple[float, FloatArray, FloatArray] | None = None  # open stance run
        self._arc = 0.0
        self._last_xy: FloatArray | None = None
        self._foot_offset_sc = np.zeros(2)  # Σ (cos, sin) of foot yaw − stride direction
        self._yaw_corr = st.hand_yaw_offset_rad
        self._f_t = math.nan  # filter time and IMU position (estimator frame) at it
        self._f_xy = np.zeros(2)
        self._recent: deque[tuple[float, FloatArray, float]] = deque()  # (d, B_floor, S)
        self._acquire: list[tuple[FloatArray, FloatArray, float]] = []  # (imu xy, map xy, d)
        self._track_yaw = 0.0  # the IMU track's yaw error as the matches show it, rad
        self._bias_heading = math.nan  # the walk's direction the velocity bias was last turned to
        self._scale = 1.0  # the IMU's distance scale as the matches show it
        self._dm = 0.0  # distance fed to the matcher (the IMU's arc times the scale), m
        self._dm_d = math.nan  # IMU arc at the last MTS sample, m
        self._track: deque[tuple[FloatArray, FloatArray, float]] = deque()  # (imu, map, d)
        self._yaw_fits: deque[tuple[float, float]] = deque()  # track yaw fits: (d_c, yaw rad)
        self._matched_pending = False
        self._relock: deque[tuple[float, float, float]] = deque()  # (d, s_m, direction)
        self._gated: deque[tuple[float, float, float]] = deque()  # gated run: (d, x, y)
        self._relock_at_m = math.nan  # matcher distance of an unconfirmed re-lock, m
        self._fused_at_m = math.nan  # matcher distance of the last fused match, m
        self._counts = {"mts_samples": 0, "matches": 0, "accepted": 0, "fused": 0,
                        "gated": 0, "heading_updates": 0, "track_heading_updates": 0}  # fmt: skip

    # ----------------------------------------------------------------- public API
    def push(self, samples: Samples) -> FusedPoseBatch:
        """Feed samples; returns the fused poses that became final (oldest first)."""
        if len(samples) == 0:
            return FusedPoseBatch.empty()
        if samples.mts_ut is not None:
            have = np.flatnonzero(np.all(np.isfinite(samples.mts_ut), axis=(1, 2)))
            for i in have:
                self._mts_t.append(float(samples.t_s[i]))
                self._mts_v.append(samples.mts_ut[i].copy())
                h = samples.hand_imu
                self._mts_h.append(np.full(6, np.nan) if h is None else h[i].copy())
        self._take(self.imu.push(samples))
        return self._advance(final=False)

    def flush(self) -> FusedPoseBatch:
        """End of stream: the rest of the poses (the last stance closes the last anchor)."""
        self._take(self.imu.flush())
        if self._run is not None:
            self._close_run()
        return self._advance(final=True)

    def run(self, samples: Samples, chunk: int = 4096) -> FusedPoseBatch:
        parts = [self.push(samples.slice(i, i + chunk)) for i in range(0, len(samples), chunk)]
        parts.append(self.flush())
        return FusedPoseBatch.concatenate(parts)

    def snapshot(self, with_map: bool = True) -> bytes:
        """The whole state as named numeric arrays (format :data:`SNAPSHOT_FORMAT`) in the
        uncompressed container of :mod:`estimator.snapshot_io`: the scalars and settings as
        JSON in the array ``meta``, the inner estimator's own snapshot as bytes in ``imu``.
        Nothing in it is executable (numeric dtypes only; ``restore`` also reads the ``.npz``
        archives written before, with ``allow_pickle=False``). ``with_map=False`` leaves the map
        out (the service keeps it in its database): ``restore`` must then be given it, and
        checks it against the fingerprint kept here."""
        return snapshot_state(self, with_map)

    def _static_meta(self) -> tuple[dict[str, Any], str | None]:
        """The settings as a dict and the map's fingerprint: fixed for the estimator's life,
        computed once (≈0.2 ms a snapshot otherwise)."""
        if self._static is None:
            fp = None if self.map is None else _map_fingerprint(self.map)
            self._static = (_settings_to_dict(self.settings), fp)
        return self._static

    @classmethod
    def restore(cls, data: bytes, magnetic_map: MagneticMap | None = None) -> FusedEstimator:
        """The estimator a :meth:`snapshot` captured, in exactly its state. ``magnetic_map`` is
        needed when the snapshot was taken ``with_map=False`` (and must be the same map)."""
        return restore_state(cls, data, magnetic_map)

    @property
    def placed(self) -> bool:
        """Whether the estimator frame is placed in the floor frame (start known or found)."""
        return self.filter is not None

    @property
    def mts_yaw_correction_rad(self) -> float:
        """The MTS's yaw relative to the walking direction as currently estimated, rad."""
        return self._yaw_corr

    def diagnostics(self) -> dict[str, float]:
        d = {k: float(v) for k, v in self._counts.items()}
        d["mts_yaw_correction_rad"] = self._yaw_corr
        d["foot_yaw_offset_rad"] = self._foot_offset()
        d["placed"] = float(self.placed)
        if self.filter is not None:
            d["position_std_m"] = self.filter.position_std_m
        return d

    # ----------------------------------------------------------------- internals
    def _place(self, xy0: FloatArray, yaw0: float) -> None:
        self._xy0 = np.asarray(xy0, dtype=np.float64).copy()
        self._yaw0 = float(yaw0)
        self.filter = PositionFilter(self.settings.position, self._xy0.copy())

    def _to_floor_xy(self, xy: FloatArray) -> FloatArray:
        c, s = math.cos(self._yaw0), math.sin(self._yaw0)
        out: FloatArray = (
            np.column_stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]]) + self._xy0
        )
        return out

    def _foot_offset(self) -> float:
        sc = self._foot_offset_sc
        return math.atan2(sc[1], sc[0]) if np.hypot(*sc) > 0 else 0.0

    def _take(self, poses: PoseBatch) -> None:
        """Final IMU poses: keep them for emission and find the stance anchors in them."""
        if len(poses) == 0:
            return
        self._rows.append(poses)
        n = len(poses)
        P = poses.position_m[:, :2]
        # The arc walked after each row: the steps' lengths summed in row order (as one row at a
        # time did), so only the stance runs' ends need a Python loop.
        if self._last_xy is None:
            steps = np.hypot(P[1:, 0] - P[:-1, 0], P[1:, 1] - P[:-1, 1])
            arc = np.cumsum(np.concatenate([[self._arc], steps]))  # the first row adds none
        else:
            prev = np.concatenate([self._last_xy[None], P[:-1]])
            steps = np.hypot(P[:, 0] - prev[:, 0], P[:, 1] - prev[:, 1])
            arc = np.cumsum(np.concatenate([[self._arc], steps]))[1:]
        self._last_xy = P[-1].copy()
        stance = poses.stance
        # Rows where the stance flag changes, and the batch's ends: runs of equal flags between.
        cuts = [0, *(np.flatnonzero(stance[1:] != stance[:-1]) + 1).tolist(), n]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if stance[a]:  # rows a … b−1 stand: open (or extend) the run, to its last row
                t_a, t_b = float(poses.t_s[a]), float(poses.t_s[b - 1])
                t0 = t_a if self._run is None else self._run[0]
                self._run = (t0, poses.orientation[b - 1].copy(), P[b - 1].copy())
                self._run_t_end = t_b
            elif self._run is not None:  # row a swings: the run closes there
                self._arc = float(arc[a])
                self._close_run()
        self._arc = float(arc[-1])
        self._prune_anchors()

    def _close_run(self) -> None:
        assert self._run is not None
        t0, q, xy = self._run
        if self._anchors:
            prev = self._anchors[-1]
            step = xy - prev.xy_m
            if float(np.hypot(*step)) >= self.settings.foot_offset_min_stride_m:
                direction = math.atan2(step[1], step[0])
                yaw = 0.5 * (float(_yaw(prev.q)) + float(_yaw(q)))
                diff = _wrap(yaw - direction)
                self._foot_offset_sc += (math.cos(diff), math.sin(diff))
        self._anchor_t.append(0.5 * (t0 + self._run_t_end))
        self._anchors.append(
            _Anchor(0.5 * (t0 + self._run_t_end), q, self._arc, xy, self._foot_offset())
        )
        self._run = None

    def _prune_anchors(self) -> None:
        """Drop the stance anchors no look-up can reach again (``anchor_keep_m``).
        ``_interp`` is asked for times from the oldest pending MTS sample on (the samples still
        to come are later; with none pending, later than the last anchor), which needs the
        anchor before that time; ``_imu_xy_at`` for the foot's arc from there back by at most
        ``anchor_keep_m``, which needs the anchor before that arc. Two are always kept (the
        last stride's direction, ``_seed_from_filter``)."""
        an = self._anchors
        if len(an) <= 2:
            return
        arcs = self._sync_arcs()
        t_min = self._mts_t[0] if self._mts_t else an[-1].t_s
        kt = max(bisect.bisect_left(self._anchor_t, t_min) - 1, 0)
        ka = bisect.bisect_left(arcs, arcs[kt] - self.settings.anchor_keep_m) - 1
        cut = min(ka, kt, len(an) - 2)
        if cut > 0:
            del an[:cut], self._anchor_t[:cut], arcs[:cut]

    def _advance(self, final: bool) -> FusedPoseBatch:
        """Process the MTS samples whose bracketing stances are known, emit the poses so far."""
        st = self.settings
        half = 0.5 * st.field_window_s
        out: list[_Emitted] = []
        self._emitted = out
        last_anchor_t = self._anchors[-1].t_s if self._anchors else -math.inf
        ready = 0
        for t in self._mts_t:
            if not final and (t > last_anchor_t or (self._mts_t[-1] < t + half)):
                break
            ready += 1
        batch = self._mts_batch(ready) if ready else None
        for i in range(ready):
            assert batch is not None
            t = self._mts_t.popleft()
            v = self._mts_v.popleft()
            h = self._mts_h.popleft()
            self._due_t = t  # the rows up to t are emitted when the sample reads the filter
            self._mts_sample(batch, i, v, h)
        self._sync()
        if final or not self._mts_t and not self._anchors:
            pass
        # Poses with no MTS sample after them yet are emitted once a stance ends beyond them.
        if final:
            out.extend(self._emit_until(math.inf))
        elif not self._mts_t and self._anchors:
            out.extend(self._emit_until(min(last_anchor_t, self._pending_t())))
        return self._assemble(out)

    def _sync(self) -> None:
        """Emit the rows up to the current MTS sample (the filter predicted to its time); called
        before the filter is read or changed (``_due_t``), as one emission of the rows since the
        last call: the time update runs row by row either way, so this equals emitting before
        every sample."""
        self._emitted.extend(self._emit_until(self._due_t))

    def _pending_t(self) -> float:
        return self._mts_t[0] if self._mts_t else math.inf

    def _interp(self, t: float) -> tuple[FloatArray, float, float]:
        """The foot's stance attitude (estimator frame) slerped to t, the arc length walked
        and the foot's yaw offset (as of the stance after t, so chunking cannot change it)."""
        an = self._anchors
        if not an:
            return np.array([1.0, 0.0, 0.0, 0.0]), 0.0, 0.0
        k = bisect.bisect_left(self._anchor_t, t)  # O(log n)
        if k == 0:
            return an[0].q, an[0].arc_m, an[0].offset_rad
        if k >= len(an):
            return an[-1].q, an[-1].arc_m, an[-1].offset_rad
        a, b = an[k - 1], an[k]
        f = (t - a.t_s) / max(b.t_s - a.t_s, 1e-9)
        return slerp(a.q, b.q, f), a.arc_m + f * (b.arc_m - a.arc_m), b.offset_rad

    def _mts_batch(self, k: int) -> _MtsBatch:
        """The next k pending MTS samples' fields in the MTS frame, each the centred average of
        its window (calibrated by Eq. 31–35, B and G by Eq. 16, 30), and the foot's slerped
        stance attitude, arc and yaw offset at each (``_interp``): all of it depends on the
        readings and the stance anchors only, which stay put while they are processed."""
        st = self.settings
        half = 0.5 * st.field_window_s
        seq_t = [t for t, _ in self._mts_hist] + list(self._mts_t)
        seq_v = [v for _, v in self._mts_hist] + list(self._mts_v)
        h0 = len(self._mts_hist)
        # The window of each as the one-at-a-time loop kept it: the history pruned from its
        # front (older than t − half), then the pending samples up to t + half.
        lo, blocks = 0, []
        for i in range(k):
            t = seq_t[h0 + i]
            while lo < h0 + i and seq_t[lo] < t - half - 1e-9:
                lo += 1
            hi = h0 + i + 1
            while hi < len(seq_t) and not seq_t[hi] > t + half + 1e-9:
                hi += 1
            blocks.append((lo, hi))
        first, end = blocks[0][0], max(e for _, e in blocks)
        cal = self.calibration.apply(np.asarray(seq_v[first:end]))
        B_all, G_all = tensor_from_mts(cal, st.mts_baseline_m)  # Eq. 16, 30
        # Each window's mean at once: its rows gathered, zero-padded at the end, summed in order
        # and divided by its length (as ndarray.mean sums them; trailing zeros add nothing).
        w0 = np.array([a for a, _ in blocks]) - first
        wn = np.array([e - a for a, e in blocks])
        idx = w0[:, None] + np.arange(int(wn.max()))[None, :]
        pad = idx >= (w0 + wn)[:, None]
        idx[pad] = 0
        Bw, Gw = B_all[idx], G_all[idx]
        Bw[pad], Gw[pad] = 0.0, 0.0
        B_s = np.add.reduce(Bw, axis=1) / wn[:, None].astype(np.float64)
        G_s = np.add.reduce(Gw, axis=1) / wn[:, None, None].astype(np.float64)
        q_foot, d, off = np.empty((k, 4)), np.empty(k), np.empty(k)
        for i in range(k):
            q_foot[i], d[i], off[i] = self._interp(seq_t[h0 + i])
        return _MtsBatch(np.array(seq_t[h0 : h0 + k]), B_s, G_s, q_foot, d, off)

    def _floor_fields(self, batch: _MtsBatch, i: int) -> None:
        """B, G in the floor frame (Eq. 28–29), S (Eq. 27) and the matcher's features of batch
        samples i on, with the attitude as of now; kept until the yaw corrections change."""
        st = self.settings
        key = (self._yaw0, self._track_yaw, self._yaw_corr)
        if batch.floor is not None and batch.key == key and st.mts_attitude != "imu":
            return
        j = batch.t_s.shape[0] if st.mts_attitude != "imu" else i + 1
        base = self._yaw0 + self._track_yaw + self._yaw_corr
        if st.mts_attitude == "imu" and self.hand_ahrs.ready:
            q = _qmul(_about_z(np.array(base)), self.hand_ahrs.q)[None]
        elif st.mts_attitude == "foot":
            q = _qmul(_about_z(np.full(j - i, base)), batch.q_foot[i:j])  # thesis 2.5.2
        else:
            yaw = _yaw(batch.q_foot[i:j]) - batch.offset_rad[i:j] + self._yaw0
            q = _about_z(yaw + self._track_yaw + self._yaw_corr)
        B_f, G_f = to_floor(q, batch.B_s[i:j], batch.G_s[i:j])  # Eq. 28–29 (the map's frame)
        S = gradient_indicator(G_f)  # Eq. 27
        use_g = self._map_has_tensor
        if st.matcher.features == "oriented":
            feat = oriented_features(B_f, G_f if use_g else None)
        elif st.matcher.features == "rotation_free":
            feat = rotation_free_features(B_f, G_f if use_g else None)
        else:
            feat = heading_free_features(B_f, G_f if use_g else None)
        batch.floor = (i, q, B_f, G_f, S, feat)
        batch.key = key

    def _mts_sample(
        self, batch: _MtsBatch, i: int, reading: FloatArray, hand: FloatArray | None = None
    ) -> None:
        st = self.settings
        t = float(batch.t_s[i])
        self._counts["mts_samples"] += 1
        # The window's history (its centred average is in the batch, from the same samples).
        half = 0.5 * st.field_window_s
        self._mts_hist.append((t, reading))
        while self._mts_hist and self._mts_hist[0][0] < t - half - 1e-9:
            self._mts_hist.popleft()
        q_foot, d, foot_offset = batch.q_foot[i], float(batch.d[i]), float(batch.offset_rad[i])
        if st.mts_attitude == "imu" and hand is not None:
            # The hand IMU's attitude, its yaw anchored to the walking yaw (estimator frame).
            self.hand_ahrs.update(t, hand, float(_yaw(q_foot)) - foot_offset)
        self._floor_fields(batch, i)
        assert batch.floor is not None
        i0, qs, B_fs, G_fs, Ss, feats = batch.floor
        q = qs[i - i0]
        B_f, G_f = B_fs[i - i0 : i - i0 + 1], G_fs[i - i0 : i - i0 + 1]
        if self.attitude_log is not None:
            self.attitude_log.append((t, np.asarray(q, dtype=np.float64).reshape(4).copy()))
        if self.matcher is None:
            self.field_log.append((t, d, B_f[0], G_f[0], q))
            return
        S = float(Ss[i - i0])  # Eq. 27
        feat = feats[i - i0]
        # The matcher's distance: the IMU's arc corrected by the fitted scale (map metres).
        if math.isfinite(self._dm_d):
            self._dm += self._scale * max(d - self._dm_d, 0.0)
        else:
            self._dm = d
        self._dm_d = d
        dm = self._dm
        if self.filter is not None:
            self._turn_velocity_bias()
        if self.filter is not None and not self.matcher.searching_locally(dm):
            self._sync()
            if 3.0 * self.filter.position_std_m <= st.matcher.search_margin_m:
                self._seed_from_filter(dm)
        if st.map_heading and st.matcher.features == "oriented":  # its only reader's condition
            self._recent.append((dm, B_f[0].copy(), S))  # the window for _heading_from_map
            while self._recent and self._recent[0][0] < dm - st.matcher.window_m - 1e-9:
                self._recent.popleft()
        if st.prior_match and self.filter is not None and self.matcher.due(dm):
            self._sync()
            self._set_prior(d, dm)
        m = self.matcher.update(dm, feat)
        if m is None:
            return
        self._sync()  # a match is fused into the filter at t, or places the start
        self._counts["matches"] += 1
        self.matches.append(m)
        if not m.accepted:
            return
        self._counts["accepted"] += 1
        if self.filter is None:
            self._try_acquire(m, d)
            return
        self._fuse_match(m, d)

    def _match_std(self, m: Match) -> float:
        """1-sigma along the map of an accepted match, m: the matcher's own figure (a prior
        match's likelihood width, else ``match_std_m`` over its confidence) combined with
        what the matcher cannot see, the map's placement error (``map_std_m``) and the misfit
        (``cost_std_m`` per unit of mean cost: a place whose field no longer fits its map, such
        as a moved cabinet, still has a sharp cost minimum, just in the wrong place)."""
        st = self.settings
        if m.search == "prior":
            own = max(m.std_m, st.min_match_std_m)
        elif st.confidence_std:
            own = st.match_std_m / max(m.confidence, 0.05)
        else:
            own = st.match_std_m
        return math.hypot(own, st.map_std_m + st.cost_std_m * max(m.mean_cost, 0.0))

    def _relocked(self, m: Match) -> bool:
        """After an uncertain spell (the filter's std above ``uncertain_std_m``), whether the
        last ``relock_matches`` accepted matches agree with each other: each pair of
        consecutive ones walking the same way along the map, their places apart by the
        distance walked between them (within ``relock_tolerance_m`` plus 5 % of it). One
        match alone is not trusted there: a look-alike place fits one window as well as the
        true one, but not the next ones too."""
        st = self.settings

        def agree(a: _RunItem, b: _RunItem) -> bool:
            walked = b[0] - a[0]
            return not (a[2] != b[2]
                        or abs(a[2] * (b[1] - a[1]) - walked) > st.relock_tolerance_m
                        + 0.05 * walked)  # fmt: skip

        item = (m.distance_m, m.s_m, float(m.direction))
        return _consistent_run(self._relock, item, st.relock_span_m, st.relock_matches, agree)

    def _fuse_match(self, m: Match, d: float) -> None:
        """Fuse an accepted match made at IMU arc d into the position filter (Table 2's
        measurement update), unless it is gated out or an uncertain filter waits for it to be
        confirmed (``relock_matches``)."""
        st = self.settings
        assert self.filter is not None
        if st.relock_matches > 1 and self.filter.position_std_m > st.uncertain_std_m:
            if not self._relocked(m):
                self._counts["held"] = self._counts.get("held", 0) + 1
                return
        else:
            self._relock.clear()
        std = self._match_std(m)
        z = self._foot_from_match(m, d)
        # Along the map the match places the walker to ``std``; across it only to the corridor
        # (the foot walks beside the body, the body wanders about the route's line).
        tan = self._map_tangent(m.index)
        nrm = np.array([-tan[1], tan[0]])
        cross = max(std, st.cross_track_std_m)
        R = std * std * np.outer(tan, tan) + cross * cross * np.outer(nrm, nrm)
        if not np.any(tan):
            R = cross * cross * np.eye(2)
        innov = z - self.filter.expected_match_m
        S_in = self.filter.innovation_covariance(R)
        if float(innov @ np.linalg.solve(S_in, innov)) > st.innovation_gate_sigma**2:
            if not self._gate_overruled(m):
                self._counts["gated"] += 1
                return
        else:
            self._gated.clear()
        relock = self.filter.position_std_m > st.uncertain_std_m
        first = not math.isfinite(self._fused_at_m) and self._known_start
        # Gated above on the match's own R (its error's marginal); fused as its new part only.
        self.filter.update_general(z, R / self._overlap_share(m))  # Table 2 measurement update
        self._counts["fused"] += 1
        if st.relock_confirm_m > 0.0:
            # A re-lock is confirmed by a match on a window disjoint from its own.
            if relock and not (first and not st.relock_confirm_first):
                self._relock_at_m = m.distance_m
            elif m.distance_m >= self._relock_at_m + st.relock_confirm_m:
                self._relock_at_m = math.nan
        self._fused_at_m = m.distance_m
        self._matched_pending = True
        if st.track_heading:
            self._fit_track_heading(m, d)
        if st.map_heading and st.matcher.features == "oriented":
            self._heading_from_map(m)

    def _overlap_share(self, m: Match) -> float:
        """The share of an independent measurement that match ``m`` adds to the last fused one,
        f = min(1, Δ / L) (Δ: the walking between them, L: ``match_correlation_m``).

        A match's error is mostly what its window's field gets wrong (the map's placement and
        misfit over the window, the walker's wander): a sum over the window's W metres. Two
        matches Δ apart share W − Δ of it, so their errors correlate by ρ(Δ) = max(0, 1 − Δ/W)
        (a moving average's triangle). A run of matches every Δ then carries, per metre walked,
        the information of Σ_k ρ(kΔ) = W/Δ fewer independent ones (the effective sample size
        n_eff = n / Σ ρ): fusing each with R/f, f = Δ/W, gives a filter that gains 1/R per
        window walked, whatever the match rate, instead of (W/Δ)/R (16× at an 8 m window every
        0.5 m: the std 4× too small). The first match after a gap of W or more is independent
        (f = 1). L = W is the window's overlap alone; the survey's placement error is shared
        over longer stretches still, which a larger L accounts for."""
        L = self.settings.match_correlation_m
        if not L > 0.0 or not math.isfinite(self._fused_at_m):
            return 1.0
        return min(1.0, max(m.distance_m - self._fused_at_m, 1e-3) / L)

    def _gate_overruled(self, m: Match) -> bool:
        """Whether a gated match ends a run of ``gate_relock_matches`` gated ones that agree
        with each other on the floor while the filter is uncertain (see the setting)."""
        st = self.settings
        assert self.filter is not None
        if st.gate_relock_matches <= 0 or self.filter.position_std_m <= st.uncertain_std_m:
            self._gated.clear()
            return False

        def agree(a: _RunItem, b: _RunItem) -> bool:
            walked = b[0] - a[0]
            apart = math.hypot(b[1] - a[1], b[2] - a[2])
            return not abs(apart - walked) > st.relock_tolerance_m + 0.1 * walked

        item = (m.distance_m, float(m.xy_m[0]), float(m.xy_m[1]))
        if not _consistent_run(self._gated, item, st.relock_span_m, st.gate_relock_matches, agree):
            return False
        self._gated.clear()
        self._counts["gate_overruled"] = self._counts.get("gate_overruled", 0) + 1
        return True

    def _track_rotation(self) -> FloatArray:
        """Estimator-frame displacements → floor frame (placement, track yaw and scale)."""
        a = self._yaw0 + self._track_yaw
        c, sn = math.cos(a), math.sin(a)
        return self._scale * np.array([[c, -sn], [sn, c]])

    def _foot_minus_body(self, d: float) -> FloatArray:
        """Floor-frame offset of the foot (the filter's state, at the filter's time) from the
        body (at walked distance d, the stance anchors interpolated by arc), from the IMU."""
        if not math.isfinite(self._f_t) or len(self._anchors) < 2:
            return np.zeros(2)
        out: FloatArray = self._track_rotation() @ (self._f_xy - self._imu_xy_at(d))
        return out

    def _map_tangent(self, index: float) -> FloatArray:
        assert self.map is not None
        mp = self.map.position_m[:, :2]
        lo, hi = 0, len(mp)
        if self.matcher is not None and self.settings.matcher.respect_segments:
            b = self.matcher.segment_bounds()  # a segment's neighbour is elsewhere on the floor
            j = int(np.searchsorted(b, min(max(index, 0.0), len(mp) - 1.0), side="right")) - 1
            lo, hi = int(b[j]), int(b[j + 1])
        k = int(min(max(round(index), lo), hi - 1))
        t = mp[min(k + 3, hi - 1)] - mp[max(k - 3, lo)]
        n = float(np.linalg.norm(t))
        return t / n if n > 0 else np.zeros(2)

    def _body_from_match(self, m: Match, d: float) -> FloatArray:
        """The body's place implied by a match of the MTS's made at IMU arc d: ``mts_ahead_m``
        behind it (on the matcher's rounded corner there, ``corner_place``)."""
        return self._body_and_tangent(m, d)[0]

    def _body_and_tangent(self, m: Match, d: float) -> tuple[FloatArray, FloatArray]:
        """:meth:`_body_from_match`'s place and the unit tangent (along the map) there: the
        rounded corner's (:meth:`_rounded_body`), else the map's at the match."""
        rounded = self._rounded_body(m, d)
        if rounded is not None:
            return rounded
        t = self._map_tangent(m.index)
        body: FloatArray = m.xy_m - self.settings.mts_ahead_m * m.direction * t
        return body, t

    def _rounded_body(self, m: Match, d: float) -> tuple[FloatArray, FloatArray] | None:
        """The body's point and unit tangent (along the map) on the corner the matcher rounds
        at the body's place, ``mts_ahead_m`` behind the match's (``corner_place``), if the
        walker's last stride to IMU arc d runs within 45° of that tangent (he is turning with
        the corner, not walking on past it); None away from a corner or otherwise."""
        if not self.settings.corner_place or self.matcher is None:
            return None
        got = self.matcher.rounded_place(m.s_m - m.direction * self.settings.mts_ahead_m)
        if got is None:
            return None
        v = self._track_rotation() @ (self._imu_xy_at(d) - self._imu_xy_at(d - 1.2))
        if not float(v @ got[1]) * m.direction >= math.cos(math.pi / 4) * float(np.hypot(*v)) > 0:
            return None
        return got

    def _foot_from_match(self, m: Match, d: float) -> FloatArray:
        """The foot's position implied by a match made at IMU arc d: the body's place, then the
        foot at the IMU's offset from the body (its progress since d, and ``foot_lateral_m`` to
        the right of the walking direction)."""
        body, tangent = self._body_and_tangent(m, d)  # the corner test once a match
        t = tangent * m.direction
        right = np.array([t[1], -t[0]])
        out: FloatArray = (body + self._foot_minus_body(d)
                           + self.settings.foot_lateral_m * right)  # fmt: skip
        return out

    def _set_prior(self, d: float, dm: float) -> None:
        """Give the matcher the filter's prior for its next match (``prior_match``): the map
        index of the MTS (the body on the map, ``mts_ahead_m`` on), the walking direction
        against the map's tangent, and the filter's 1-sigma per axis."""
        assert self.filter is not None and self.map is not None and self.matcher is not None
        st = self.settings
        sig = float(np.sqrt(np.max(self.filter.P[:, 0, 0])))
        if sig > st.prior_max_std_m or len(self._anchors) < 2:
            return
        if st.matcher.respect_segments:
            self._set_priors(d, dm, sig)
            return
        body = self.filter.position_m - self._foot_minus_body(d)
        mp = self.map.position_m[:, :2]
        sp = self.map.spacing_m
        last = self.matcher.last_accepted
        lo, hi = 0, len(mp)
        if last is not None and dm - last.distance_m <= st.prior_continuity_m:
            # Near the place last matched, moved on by the distance walked: a route that
            # passes a place twice (a loop, a corridor walked back) has two nearest samples.
            pred = last.index + last.direction * (dm - last.distance_m) / sp
            half = (3.0 * sig + 2.0 + 0.1 * (dm - last.distance_m)) / sp
            lo, hi = max(0, int(pred - half)), min(len(mp), int(pred + half) + 1)
            if hi <= lo:
                lo, hi = 0, len(mp)
        d2 = np.sum((mp[lo:hi] - body) ** 2, axis=1)
        k = lo + int(np.argmin(d2))
        if d2[k - lo] > (3.0 * sig + 1.0) ** 2:
            return  # off the mapped route
        # The walk's direction over the last stride at d (the anchors may run ahead of d).
        v = self._track_rotation() @ (self._imu_xy_at(d) - self._imu_xy_at(d - 1.2))
        tangent = self._map_tangent(k)
        dot = float(v @ tangent)
        if abs(dot) >= 0.5 * float(np.linalg.norm(v)):
            direction = 1 if dot > 0 else -1
        elif last is not None:
            direction = last.direction  # turning or standing: keep the direction matched
        else:
            return
        pred = k + direction * st.mts_ahead_m / self.map.spacing_m
        self.matcher.set_prior(pred, direction, max(sig, st.min_match_std_m))

    def _set_priors(self, d: float, dm: float, sig: float) -> None:
        """``_set_prior`` on a map of segments (``respect_segments``, a floor map with its
        junction segments): the prior is sought by floor position, not by map index, in every
        segment with a sample within 3 sigma + 1 m of the body (its nearest one; in the last
        match's segment, near that match moved on by the distance walked, while it is recent
        and still inside), each with the walking direction against that segment's tangent;
        the matcher keeps the best fit (``MapMatcher.set_priors``). An index moved on past a
        chain's end would otherwise land in an unrelated chain."""
        assert self.filter is not None and self.map is not None and self.matcher is not None
        st = self.settings
        body = self.filter.position_m - self._foot_minus_body(d)
        mp = self.map.position_m[:, :2]
        sp = self.map.spacing_m
        last = self.matcher.last_accepted
        v = self._track_rotation() @ (self._imu_xy_at(d) - self._imu_xy_at(d - 1.2))
        bounds = self.matcher.segment_bounds()
        d2_all = np.sum((mp - body) ** 2, axis=1)
        near = d2_all <= (3.0 * sig + 1.0) ** 2
        places: list[tuple[float, int]] = []
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            if not near[a:b].any():
                continue
            lo, hi = a, b
            own = last is not None and a <= last.index < b
            if own and last is not None and dm - last.distance_m <= st.prior_continuity_m:
                pred = last.index + last.direction * (dm - last.distance_m) / sp
                half = (3.0 * sig + 2.0 + 0.1 * (dm - last.distance_m)) / sp
                lo, hi = max(a, int(pred - half)), min(b, int(pred + half) + 1)
                if hi <= lo or not near[lo:hi].any():
                    lo, hi = a, b
            k = lo + int(np.argmin(d2_all[lo:hi]))
            tangent = self._map_tangent(k)
            dot = float(v @ tangent)
            if abs(dot) >= 0.5 * float(np.linalg.norm(v)):
                direction = 1 if dot > 0 else -1
            elif own and last is not None:
                direction = last.direction  # turning or standing: keep the direction matched
            else:
                continue
            pred = min(max(k + direction * st.mts_ahead_m / sp, float(a)), b - 1.0)
            places.append((pred, direction))
        if places:
            self.matcher.set_priors(places, max(sig, st.min_match_std_m))

    def _seed_from_filter(self, d: float) -> None:
        """Tell the matcher where the filter puts the walker on the map (a known start, or a
        confident filter after a gap; called while its 3-sigma fits in the matcher's search
        margin): the nearest map sample within that margin of the filter's position, the
        direction from the last stride against the map's tangent."""
        assert self.filter is not None and self.map is not None and self.matcher is not None
        if len(self._anchors) < 2:
            return
        xy = self.filter.position_m
        mp = self.map.position_m[:, :2]
        d2 = np.sum((mp - xy) ** 2, axis=1)
        k = int(np.argmin(d2))
        if d2[k] > self.settings.matcher.search_margin_m**2:
            return
        a, b = self._anchors[-2], self._anchors[-1]
        step = self._to_floor_xy(np.array([b.xy_m, a.xy_m]))
        v = step[0] - step[1]
        tangent = mp[min(k + 1, len(mp) - 1)] - mp[max(k - 1, 0)]
        dot = float(v @ tangent)
        if abs(dot) < 0.5 * float(np.linalg.norm(v) * np.linalg.norm(tangent)):
            return  # turning or standing: the direction along the map is not clear
        self.matcher.seed(d, float(k), 1 if dot > 0 else -1)

    def _fit_track_heading(self, m: Match, d: float) -> None:
        """The IMU track's yaw error from the fused matches of the last ``track_heading_m``:
        the rotation that best takes the IMU's displacements between them onto the matched
        places' (least squares about the centroids, as ``fit_rotation_z``). The foot IMU's yaw
        drifts (its heading filter sees the building's field); the matched places do not."""
        st = self.settings
        self._track.append((self._imu_xy_at(d), self._body_from_match(m, d), d))
        while self._track and self._track[0][2] < d - st.track_heading_m:
            self._track.popleft()
        if self._track[-1][2] - self._track[0][2] < 0.5 * st.track_heading_m:
            return
        a = self._to_floor_xy(np.array([p[0] for p in self._track]))
        b = np.array([p[1] for p in self._track])
        a -= a.mean(axis=0)
        b -= b.mean(axis=0)
        if float(np.sqrt(np.mean(np.sum(a * a, axis=1)))) < 0.25 * st.track_heading_m:
            return  # the matches are too close together to fix a direction
        ang = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                         float(np.sum(a * b)))  # fmt: skip
        c, sn = math.cos(ang), math.sin(ang)
        ra = np.column_stack([c * a[:, 0] - sn * a[:, 1], sn * a[:, 0] + c * a[:, 1]])
        k = 1.0
        if st.track_scale:
            # Least-squares scale of the rotated IMU displacements onto the matched ones.
            k = float(np.sum(b * ra) / max(float(np.sum(ra * ra)), 1e-9))
            k = min(max(k, 1.0 - st.max_scale_error), 1.0 + st.max_scale_error)
            ra = ra * k
        res = b - ra
        if float(np.sqrt(np.mean(np.sum(res * res, axis=1)))) > st.acquire_max_residual_m:
            return  # the matches disagree with any rotation of the track: leave it
        self._scale = k
        self._track_yaw = ang
        if st.track_yaw_rate_m > 0.0:
            self._track_yaw = self._yaw_ahead(ang, float(np.mean([p[2] for p in self._track])), d)
        self._counts["track_heading_updates"] += 1

    def _yaw_ahead(self, yaw: float, d_c: float, d: float) -> float:
        """The track yaw at IMU arc d from the window's fit ``yaw`` (the mean over the window's
        matches, so the yaw at their mean arc d_c): the foot IMU's yaw drifts steadily (0.2-0.9
        °/m on the tuning walks, one sign per walk), which a fit over ``track_heading_m`` lags
        by its rate times d − d_c (~10 m: 3-10°). The rate ω is the least-squares slope of the
        fits of the last ``track_yaw_rate_m`` against their d_c (kept within
        ``max_track_yaw_rate_rad_pm``), and the yaw is carried on to d:

            ψ(d) = ψ_fit + ω (d − d_c)           (ours, not in the thesis: a drift-rate model)
        """
        st = self.settings
        fits = self._yaw_fits
        if fits:  # unwrapped against the last fit
            yaw = fits[-1][1] + _wrap(yaw - fits[-1][1])
        fits.append((d_c, yaw))
        while fits and fits[0][0] < d_c - st.track_yaw_rate_m:
            fits.popleft()
        if fits[-1][0] - fits[0][0] < 0.5 * st.track_yaw_rate_m or len(fits) < 3:
            return yaw
        x = np.array([f[0] for f in fits])
        y = np.array([f[1] for f in fits])
        x -= x.mean()
        rate = float(np.sum(x * (y - y.mean())) / max(float(np.sum(x * x)), 1e-9))
        lim = st.max_track_yaw_rate_rad_pm
        rate = min(max(rate, -lim), lim)
        return yaw + rate * (d - d_c)

    def _heading_from_map(self, m: Match) -> None:
        """Yaw of the measured horizontal field against the map's over the window (S-gated)."""
        st = self.settings
        mp = self.map
        assert mp is not None
        sp = mp.spacing_m
        cross = dot = 0.0
        for d, b, S in self._recent:
            if st.heading_gate_ut_per_m < S:  # Eq. 27 gate
                continue
            idx = m.index - m.direction * (m.distance_m - d) / sp
            if idx < 0 or idx > len(mp) - 1:
                continue
            lo = int(idx)
            f = idx - lo
            hi = min(lo + 1, len(mp) - 1)
            ref = (1 - f) * mp.b_ut[lo] + f * mp.b_ut[hi]
            cross += b[0] * ref[1] - b[1] * ref[0]
            dot += b[0] * ref[0] + b[1] * ref[1]
        if dot <= 0.0:
            return
        delta = math.atan2(cross, dot)  # rotation taking the measured B_h onto the map's
        self._yaw_corr = _wrap(self._yaw_corr + st.heading_gain * delta)
        self._counts["heading_updates"] += 1

    def _try_acquire(self, m: Match, d: float) -> None:
        """Unknown start: fit the placement once accepted matches span enough walking (d: the
        IMU's arc at the match)."""
        st = self.settings
        imu_xy = self._imu_xy_at(d)
        self._acquire.append((imu_xy, m.xy_m.copy(), d))
        # Only these are ever read again (d only grows): the older ones are dropped.
        self._acquire = pts = [p for p in self._acquire if p[2] >= d - 4 * st.acquire_min_m]
        if pts[-1][2] - pts[0][2] < st.acquire_min_m or len(pts) < 3:
            return
        from estimator.evaluate import apply_rotation_z, fit_rotation_z

        a = np.array([p[0] for p in pts])
        b = np.array([p[1] for p in pts])
        if float(np.linalg.norm(a[-1] - a[0])) < 0.5 * st.acquire_min_m:
            return  # walked in a circle: the rotation is not determined
        ang, tr = fit_rotation_z(a, b)
        res = float(np.sqrt(np.mean(np.sum((apply_rotation_z(a, ang, tr) - b) ** 2, axis=1))))
        if res > st.acquire_max_residual_m:
            return
        # fit_rotation_z's rotation: out = R(ang) xy + tr (apply_rotation_z's convention).
        self._yaw0 = ang
        self._xy0 = tr
        # Found, but only as well as the fit: uncertain until matches shrink the std.
        found = replace(self.settings.position, initial_position_std_m=2.0 * st.uncertain_std_m)
        self.filter = PositionFilter(found, b[-1].copy())
        here = self._f_xy if math.isfinite(self._f_t) else imu_xy
        self.filter.x[:, 0] = self._to_floor_xy(here[None])[0] + (b[-1] - self._to_floor_xy(
            imu_xy[None])[0])  # fmt: skip
        self._acquire.clear()

    def _sync_arcs(self) -> list[float]:
        """``_anchor_arcs`` brought up to the anchors: it lags by the anchors appended since the
        last look-up (a restored estimator starts with none); a prune drops both lists' fronts
        together."""
        an = self._anchors
        arcs = self._anchor_arcs
        if len(arcs) != len(an):
            del arcs[min(len(arcs), len(an)) :]
            arcs.extend(a.arc_m for a in an[len(arcs) :])
        return arcs

    def _imu_xy_at(self, d: float) -> FloatArray:
        an = self._anchors
        arcs = self._sync_arcs()
        k = min(max(bisect.bisect_left(arcs, d), 1), max(len(an) - 1, 1))
        if len(an) < 2:
            return an[0].xy_m.copy() if an else np.zeros(2)
        a, b = an[k - 1], an[k]
        f = float(np.clip((d - a.arc_m) / max(b.arc_m - a.arc_m, 1e-9), 0.0, 1.0))
        out: FloatArray = a.xy_m + f * (b.xy_m - a.xy_m)
        return out

    def _turn_velocity_bias(self) -> None:
        """Turn the filter's floor-frame velocity bias with the walk (``turn_velocity_bias``),
        at an MTS sample: by the change of the IMU track's direction over its last 1.2 m (at
        the sample's arc) since the bias was last turned, once that exceeds 1° (the rows up to
        the sample predicted with the bias as it was); held while that stride is under 0.5 m."""
        assert self.filter is not None
        d = self._dm_d
        if not self.settings.turn_velocity_bias or not math.isfinite(d) or len(self._anchors) < 2:
            return
        v = self._imu_xy_at(d) - self._imu_xy_at(d - 1.2)
        if float(np.hypot(*v)) < 0.5:
            return
        heading = math.atan2(float(v[1]), float(v[0]))
        if math.isfinite(self._bias_heading):
            turn = _wrap(heading - self._bias_heading)
            if abs(turn) < math.radians(1.0):
                return
            self._sync()
            self.filter.rotate_velocity_bias(turn)
        self._bias_heading = heading

    def _emit_until(self, t_end: float) -> list[_Emitted]:
        """The buffered IMU rows with t ≤ t_end, the filter predicted to each (assembled into
        poses by :meth:`_assemble`, once per push)."""
        parts: list[_Emitted] = []
        while self._rows:
            pb = self._rows[0]
            i0 = self._row_start
            n = int(np.searchsorted(pb.t_s, t_end, side="right"))
            if n <= i0:
                break
            parts.append(self._fuse_rows(pb, i0, n))
            if n >= len(pb):
                self._rows.pop(0)
                self._row_start = 0
            else:
                self._row_start = n
                break
        return parts

    def _fuse_rows(self, pb: PoseBatch, i0: int, i1: int) -> _Emitted:
        """The filter's part of rows i0:i1 of ``pb``: it must run in step with the MTS samples
        (the matches update it between rows); the rest of a pose is assembled later."""
        f = self.filter
        if f is None:
            return _Emitted(pb, i0, i1, None, None, False, self._yaw0, self._xy0)
        t = pb.t_s[i0:i1]
        xy = pb.position_m[i0:i1, :2]
        if not math.isfinite(self._f_t):
            self._f_t, self._f_xy = float(t[0]), xy[0].copy()
        # Table 2 time update, row by row in closed form: x⁻ = A x + B u with u the ZUPT
        # displacement per Δt (Eq. 13b), P⁻ = A P Aᵀ + Q.
        ct, st_ = math.cos(self._yaw0 + self._track_yaw), math.sin(self._yaw0 + self._track_yaw)
        R = self._scale * np.array([[ct, -st_], [st_, ct]])  # with the fitted scale
        cov = np.empty((t.shape[0], 3))
        pos, std, k = f.predict_track(t, xy, self._f_t, self._f_xy, R, cov)
        if k >= 0:
            self._f_t, self._f_xy = float(t[k]), xy[k].copy()
        matched, self._matched_pending = self._matched_pending, False
        unconfirmed = math.isfinite(self._relock_at_m)
        return _Emitted(pb, i0, i1, pos, std, matched, self._yaw0, self._xy0, unconfirmed, cov)

    def _assemble(self, parts: list[_Emitted]) -> FusedPoseBatch:
        """Fused poses of emitted rows; elementwise, so runs of rows placed alike (the same
        ``yaw0``, ``xy0``) are computed together."""
        out: list[FusedPoseBatch] = []
        i = 0
        while i < len(parts):
            j = i + 1
            while j < len(parts) and parts[j].yaw0 == parts[i].yaw0 and np.array_equal(
                    parts[j].xy0, parts[i].xy0):  # fmt: skip
                j += 1
            out.append(self._assemble_placed(parts[i:j]))
            i = j
        return FusedPoseBatch.concatenate(out)

    def _assemble_placed(self, parts: list[_Emitted]) -> FusedPoseBatch:
        st = self.settings
        yaw0, xy0 = parts[0].yaw0, parts[0].xy0

        def cat(name: str) -> FloatArray:
            got = [getattr(e.pb, name)[e.i0 : e.i1] for e in parts]
            out: FloatArray = got[0].copy() if len(got) == 1 else np.concatenate(got)
            return out

        t, p_imu, v, o = cat("t_s"), cat("position_m"), cat("velocity_mps"), cat("orientation")
        n = t.shape[0]
        c, s = math.cos(yaw0), math.sin(yaw0)
        xy = p_imu[:, :2]
        imu_floor = np.column_stack([c * xy[:, 0] - s * xy[:, 1] + xy0[0],
                                     s * xy[:, 0] + c * xy[:, 1] + xy0[1],
                                     p_imu[:, 2]])  # fmt: skip
        q = _qmul(_about_z(np.full(n, yaw0)), o)
        vel = np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])
        pos = np.full((n, 3), np.nan)
        std = np.full(n, math.inf)
        matched = np.zeros(n, dtype=np.bool_)
        placed = np.zeros(n, dtype=np.bool_)
        unconfirmed = np.zeros(n, dtype=np.bool_)
        cov = np.full((n, 3), np.nan)
        k = 0
        for e in parts:
            m = e.i1 - e.i0
            if e.position_m is not None and e.std_m is not None:
                pos[k : k + m, :2] = e.position_m
                pos[k : k + m, 2] = p_imu[k : k + m, 2]
                std[k : k + m] = e.std_m
                matched[k] = e.matched
                placed[k : k + m] = True
                unconfirmed[k : k + m] = e.unconfirmed
                if e.cov_m2 is not None:
                    cov[k : k + m] = e.cov_m2
            k += m
        if st.snap_to_map_m > 0.0 and placed.any():
            pos[placed, :2] = self._snap(pos[placed, :2], std[placed])
        uncertain = ~(std <= st.uncertain_std_m) | unconfirmed
        stance = np.concatenate([e.pb.stance[e.i0 : e.i1] for e in parts])
        return FusedPoseBatch(t, pos, std, uncertain, imu_floor, vel, q, stance, matched, cov,
                              unconfirmed)  # fmt: skip

    def _snap(self, xy: FloatArray, std: FloatArray) -> FloatArray:
        assert self.map is not None
        mp = self.map.position_m[:, :2]
        d2 = ((xy[:, None, :] - mp[None, :, :]) ** 2).sum(axis=2)
        k = np.argmin(d2, axis=1)
        near = np.sqrt(d2[np.arange(xy.shape[0]), k]) <= self.settings.snap_to_map_m
        near &= std <= self.settings.uncertain_std_m
        out = xy.copy()
        out[near] = mp[k[near]]
        return out


_RunItem = tuple[float, float, float]  # (distance walked m, place a, place b)


def _consistent_run(run: deque[_RunItem], item: _RunItem, span_m: float, n: int,
                    agree: Callable[[_RunItem, _RunItem], bool]) -> bool:  # fmt: skip
    """Append ``item`` to ``run`` (the last ``n`` items within ``span_m`` walked are kept) and
    say whether it now holds ``n`` items, each consecutive pair of which ``agree``."""
    run.append(item)
    while run and run[0][0] < item[0] - span_m:
        run.popleft()
    while len(run) > n:
        run.popleft()
    if len(run) < n:
        return False
    items = list(run)
    return all(agree(a, b) for a, b in zip(items[:-1], items[1:], strict=True))
