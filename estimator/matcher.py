"""Map matching (thesis 2.4.2, Fig. 13): the recent window of the walk against the reference map.

:class:`MapMatcher` is fed, sample by sample, the distance walked (from the foot IMU, m) and the
field features at that sample (the same kind and column order as
``MagneticMap.features(settings.features)``). It keeps the last ``window_m`` metres, resamples
them by distance at the map's spacing (so a DTW step is a fixed distance whatever the pace), and
every ``match_every_m`` metres runs the subsequence DTW (Eq. 19–21) of that window against the
map:

* inside a **search window** around the previous accepted match, moved on by the distance walked
  since (Fig. 13), while that match is recent (``local_for_m``); else **globally**, over the
  whole map (a walker whose start is unknown, or who left the mapped route);
* in **both directions** (the window as walked and reversed), so a route walked backwards still
  matches its map; a backward match puts the walker at the start a* of the aligned stretch.

Each match reports its mean cost per sample (channels scaled by their spread on the map, so 1 is
"as different as two random places"), a **confidence** 1 − cost/cost_outside (cost_outside: the
best alignment ending more than ``exclusion_m`` from this one, in either direction, Eq. 21 over
the rest of the window), and is **refused** with a reason when it is poor
(mean cost > ``max_mean_cost``) or ambiguous (confidence < ``min_confidence``). Refused matches
are reported (diagnostics as data) but must not be fused.

With a **prior** from the caller's filter (:meth:`MapMatcher.set_prior`: a place on the map, a
direction, a 1-sigma), the next match instead searches within it and turns the window's cost
profile D(N, b) into a likelihood (``correlation_m``), multiplies it by the prior, and returns
the prior divided out of that posterior as a Gaussian measurement (``Match.std_m``); it is
refused when it tells little more than the prior (``min_information``) or fits poorly. Under a
confident prior the device's offset from the map is learnt and removed (``offset_gain``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from estimator.dtw import (
    DtwMatch,
    banded_subsequence_dtw,
    resample_by_distance,
    subsequence_dtw,
)
from estimator.magmap import FeatureKind, MagneticMap
from estimator.types import FloatArray

Track = tuple[FloatArray, FloatArray]
"""A walker's recent track: walked distance (N,), m, increasing; position (N, 2), m."""


@dataclass(frozen=True)
class MatcherSettings:
    """Map matching; distances in m along the walk."""

    features: FeatureKind = "oriented"
    """Which map features the caller feeds: ``oriented`` (floor-frame B, G: needs the heading)
    or ``heading_free`` (|B_h|, B_z, G invariants)."""
    window_m: float = 4.0
    """Length of the recent walk matched (the query)."""
    min_window_m: float = 4.0
    """No match before this much has been walked."""
    match_every_m: float = 0.5
    """Walked distance between two matches."""
    search_margin_m: float = 4.0
    """Half-width added around the predicted map position in a local search."""
    local_for_m: float = 8.0
    """A local search is used while the last accepted match is at most this far behind."""
    exclusion_m: float = 2.0
    """Alignments ending within this of the best one do not count as rivals."""
    max_mean_cost: float = 0.5
    """Refuse when the mean cost per sample (channel-normalised) is above this."""
    min_confidence: float = 0.2
    """Refuse when 1 − cost/cost_outside is below this (another place fits nearly as well)."""
    both_directions: bool = True
    """Also match the window reversed (walking the route backwards)."""
    channel_weights: tuple[float, ...] | None = None
    """Extra per-channel weights (on top of the normalisation by the map's spread)."""
    band_m: float | None = None
    """None: the unconstrained subsequence DTW of Eq. 18–21; else the warping allowed about
    the distance diagonal, m (``estimator.dtw.banded_subsequence_dtw``). The query is
    resampled by the distance walked, so with a foot IMU's distance (1–2 % error) a step of it
    is a step of the map: free warping then only helps a wrong place fit (the fusion uses 0)."""
    correlation_m: float = 1.0
    """With a prior (:meth:`MapMatcher.set_prior`): the distance over which the residuals of
    the field (map error, sensor drift, the walker's sideways wander) stay correlated. The
    cost profile D(N, b) becomes the log-likelihood −(D(b) − D_min) / (2 ĉ L), ĉ = D_min / N
    the residual per sample at the best fit (measured, not assumed), L this in samples: the N
    samples of the window count as N / L independent ones."""
    offset_gain: float = 0.2
    """With a confident prior (1-sigma ≤ ``offset_prior_std_m``): share of the window's mean
    residual (query − the map where the prior and the fit put it, per channel) taken into a
    running offset that is removed from the features before matching. Two devices calibrated
    by Eq. 31–35 still differ by ~1 µT (the reference sensor's own scale on the vertical is
    invisible to the calibration), enough for every match of a survey's map to look poor;
    0 turns it off."""
    offset_prior_std_m: float = 1.5
    """The offset learns only from matches whose prior is at least this sure of the place, m."""
    min_information: float = 0.25
    """With a prior: refuse a match whose posterior variance is not at least this share smaller
    than the prior's (the window's field says too little about where along the map it is)."""
    scales: tuple[float, ...] = (1.0,)
    """Distance scales tried for the query: the walked distances of the window are multiplied
    by each (about its end, the walker's place) before resampling, and the scale whose best
    alignment costs least is used (``Match.scale``). A foot IMU's distance is a few % off,
    up to 12 % on the simulated walks; over a rigid 8 m window that is up to 1 m of misfit
    at its start, enough to refuse every match. One uniform stretch per window gives a
    look-alike place far less freedom than free warping (``band_m``). (1.0,): off."""
    corner_radius_m: float = 1.0
    """With a prior (:meth:`set_prior`): the window's walked distances are turned into map arc
    as for a walker who rounds the map's corners on a circle of this radius (a walker rounds
    a corridor corner on about 1 m, as the simulator's do), before the scales are tried
    (``_corner_warp``); 0: off (a walked metre is a metre of map)."""
    corner_max_turn_deg: float = 135.0
    """Turns sharper than this are walked to the node and back, not rounded."""
    corner_radius_from_track: bool = True
    """With a prior and the walker's track (:meth:`set_prior`'s ``track``): each corner the
    window rounds is rounded at the radius the track shows (``corner_radius_on_track``: the
    chord across the turn against the distance walked), ``corner_radius_m`` where it shows
    no clear turn. Walkers round corners at 0.3–2 m, each his own way."""
    corner_radius_max_m: float = 2.5
    """The largest radius read off a track, m."""
    corner_arm_m: float = 2.0
    """The walk on either side of a corner's bisector whose chord measures the radius, at
    most, m (the neighbouring corner and the track's ends cut it down)."""
    corner_arm_min_m: float = 0.6
    """A corner with less walk on either side of its bisector than this keeps
    ``corner_radius_m`` (a corner being walked: its way out is not on the track yet), m."""
    scale_std: float = 0.03
    """With a prior (:meth:`set_prior`) and several ``scales``: the 1-sigma of the window's
    distance scale about 1 (the caller's distance already carries its own fitted scale), a
    prior over the scales; the likelihood of each place is then summed over the scales, each
    weighted by its fit and this prior, instead of taken from the best-fitting scale alone.
    The field pins the window's middle best, so a scale k wrong by δ moves the fitted end by
    about δ · ``window_m`` / 2, and on a straight corridor the fit's pick of k (among scales
    0.03 apart) is noisier than the distance it corrects. 0: the best scale alone."""
    offset_free_matches: int = 15
    """With a prior and a rigid window (``band_m`` 0): until the device's offset has learnt
    from this many matches (``offset_gain``), each place's cost is taken with the window's own
    mean residual removed, per channel (the offset that place would imply, ``_rigid``), so
    the field's shape along the window places it, not its level. The first windows of a walk
    are matched before anything is learnt: a device ~1 µT off the map then fits best where
    the map's |B| is ~1 µT nearer its own, sliding the fit along the map's slope (on the
    tuning walks 7000+ the matches in the first 12 m of R1 sat 0.45 m behind, 0.16 m with
    this). 15 matches at ``offset_gain`` 0.2 learn 96 % of an offset (1 − 0.8¹⁵). 0, or
    ``offset_gain`` 0 (no offset learnt): off."""
    respect_segments: bool = False
    """Treat the map's segments (``MagneticMap.segment``: stretches of a survey joined end to
    end, not adjoining in space) as separate: no alignment crosses from one to the next, and a
    local search whose predicted place has left the last match's segment turns global (the
    walker went on into another segment or off the map). False: one continuous sequence."""
    rivals_by_position: bool = False
    """With ``respect_segments``: an alignment is a rival when its end lies more than
    ``exclusion_m`` from the best one's on the floor (not along the map's index), so a map
    that holds one place twice (a stretch repeated where its segments join) does not call a
    match there ambiguous. False: by index, as the module docstring says."""


@dataclass(frozen=True)
class Match:
    """One matching attempt at walked distance ``distance_m``.

    ``index`` (fractional) and ``s_m`` the matched place on the map, ``xy_m`` its position
    (floor frame); ``direction`` +1 walking along the map, −1 against it; ``mean_cost`` per
    resampled sample; ``confidence`` in [0, 1]; ``search`` "local" or "global";
    ``accepted`` False for a refused match, with ``reason`` saying why ("" when accepted)."""

    distance_m: float
    index: float
    s_m: float
    xy_m: FloatArray
    direction: int
    mean_cost: float
    confidence: float
    search: str
    accepted: bool
    reason: str
    std_m: float = math.nan
    """A match made with a prior: the 1-sigma along the map of the likelihood alone, as a
    Gaussian measurement (the prior divided out of the posterior), m; NaN otherwise."""
    scale: float = 1.0
    """The distance scale of the query that fitted best (``MatcherSettings.scales``): map
    metres per metre the caller said was walked, over the window."""


class MapMatcher:
    """Streaming matcher of a walk against one :class:`MagneticMap` (see the module docstring)."""

    def __init__(self, settings: MatcherSettings, magnetic_map: MagneticMap) -> None:
        if len(magnetic_map) < 2:
            raise ValueError("the map needs at least two samples")
        if settings.min_window_m > settings.window_m:
            raise ValueError("min_window_m must not exceed window_m")
        if not settings.scales or not all(0.5 <= k <= 2.0 for k in settings.scales):
            raise ValueError(f"scales must be non-empty, each in [0.5, 2], got {settings.scales}")
        # Walked distance kept: the window at the smallest scale tried.
        self._history_m = settings.window_m / min(min(settings.scales), 1.0)
        self.settings = settings
        self.map = magnetic_map
        ref = magnetic_map.features(settings.features)
        if not np.all(np.isfinite(ref)):
            raise ValueError(f"the map has non-finite {settings.features} features")
        spread = ref.std(axis=0)
        spread = np.where(spread > 1e-12, spread, 1.0)
        self._centre = ref.mean(axis=0)
        self._scale = 1.0 / spread
        self._ref = np.ascontiguousarray((ref - self._centre) * self._scale)
        k = ref.shape[1]
        if settings.channel_weights is not None:
            if len(settings.channel_weights) != k:
                raise ValueError(f"channel_weights needs {k} entries for {settings.features}")
            w = np.asarray(settings.channel_weights, dtype=np.float64)
        else:
            w = np.ones(k)
        self._weights = w / w.sum()  # mean cost per sample: 1 ≈ two unrelated places (×2)
        self._channels = k
        seg = np.asarray(magnetic_map.segment)
        cuts = np.flatnonzero(np.diff(seg) != 0) + 1
        self._seg_bounds = np.concatenate([[0], cuts, [len(magnetic_map)]]).astype(np.int64)
        self._corners = self._corner_vertices()
        self._warp = self._corner_warp() if settings.corner_radius_m > 0.0 else None
        self.reset()

    def reset(self) -> None:
        """Forget the walk (a new session): the next match is global."""
        self._d: deque[float] = deque()
        self._f: deque[FloatArray] = deque()
        self._next_match_m = -math.inf
        self._last: Match | None = None
        self._prior: tuple[list[tuple[float, int]], float, Track | None] | None = None
        if not hasattr(self, "_offset"):
            self._offset = np.zeros(self._channels)  # survives a reset: it is the device's
            self._offset_n = 0  # matches the offset has learnt from (``offset_free_matches``)

    @property
    def feature_offset(self) -> FloatArray:
        """The device's offset from the map learnt so far (``offset_gain``), in feature units
        (µT, µT/m), per channel."""
        out: FloatArray = self._offset / self._scale
        return out

    def due(self, distance_m: float) -> bool:
        """Whether a sample at ``distance_m`` would trigger a match (enough walked since)."""
        st = self.settings
        return (
            bool(self._d)
            and distance_m - self._d[0] >= st.min_window_m - 1e-9
            and (distance_m >= self._next_match_m)
        )

    def set_prior(
        self, index: float, direction: int, std_m: float, track: Track | None = None
    ) -> None:
        """Where the caller's filter puts the walker for the next match: map index ``index``
        (fractional), walking ``direction`` (+1 along the map, −1 against it), 1-sigma
        ``std_m`` along the map. The next match then searches within the prior and returns
        the likelihood of the window's cost profile as a Gaussian measurement (``Match.std_m``)
        instead of the best end and a confidence; used once, then cleared. ``track``: the
        walker's recent track, (walked distance (N,) increasing, in the distances
        :meth:`update` is fed, up to the next sample's; position (N, 2) in the same metres, any
        frame): how he rounds the corners (``corner_radius_from_track``)."""
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction}")
        if not std_m > 0.0:
            raise ValueError(f"std_m must be positive, got {std_m}")
        self._prior = ([(float(index), int(direction))], float(std_m), track)

    def set_priors(
        self, places: list[tuple[float, int]], std_m: float, track: Track | None = None
    ) -> None:
        """:meth:`set_prior` with several candidate places (index, direction), each the
        walker's place if he is on that place's segment (``respect_segments``: a floor map
        holds a junction's places in the chains that meet there and in the junction segments
        through it): each is matched within its own segment and the best fit is returned (an
        accepted one before a refused one, then the lower mean cost)."""
        if not places:
            raise ValueError("places must not be empty")
        for _, direction in places:
            if direction not in (1, -1):
                raise ValueError(f"direction must be +1 or -1, got {direction}")
        if not std_m > 0.0:
            raise ValueError(f"std_m must be positive, got {std_m}")
        self._prior = ([(float(i), int(r)) for i, r in places], float(std_m), track)

    def segment_bounds(self) -> NDArray[np.int64]:
        """(S + 1,) the first map index of each segment, then the map's length."""
        return self._seg_bounds

    @property
    def last_accepted(self) -> Match | None:
        return self._last

    def update(self, distance_m: float, features: FloatArray) -> Match | None:
        """Add one sample (walked distance in m, non-decreasing; features (K,)); returns a
        :class:`Match` when a match was attempted, else None. Non-finite features are skipped."""
        f = np.asarray(features, dtype=np.float64).reshape(-1)
        if f.shape[0] != self._channels:
            raise ValueError(f"features must have {self._channels} entries, got {f.shape[0]}")
        d = float(distance_m)
        if self._d and d < self._d[-1] - 1e-9:
            raise ValueError(f"distance_m went backwards ({d} < {self._d[-1]})")
        if not np.all(np.isfinite(f)):
            return None
        self._d.append(d)
        self._f.append((f - self._centre) * self._scale)
        st = self.settings
        while len(self._d) > 2 and self._d[1] <= d - self._history_m:
            self._d.popleft()
            self._f.popleft()
        if d - self._d[0] < st.min_window_m - 1e-9 or d < self._next_match_m:
            return None
        self._next_match_m = d + st.match_every_m
        prior, self._prior = self._prior, None
        if prior is not None:
            places, std, track = prior
            return self._match_priors(d, places, std, track)
        return self._match(d)

    def searching_locally(self, distance_m: float) -> bool:
        """Whether a match at ``distance_m`` would search around a recent accepted match."""
        last = self._last
        return last is not None and distance_m - last.distance_m <= self.settings.local_for_m

    def seed(self, distance_m: float, index: float, direction: int) -> None:
        """A known place (a known start): at walked distance ``distance_m`` the walker is at map
        index ``index`` going ``direction`` (+1 along the map, −1 against it); the next matches
        search locally around it, as after an accepted match."""
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction}")
        i = min(max(float(index), 0.0), len(self.map) - 1.0)
        self._last = Match(float(distance_m), i, float(self.map.s_m[int(i)]), self.map.xy_at(i),
                           direction, 0.0, 1.0, "seed", True, "")  # fmt: skip

    def _corner_vertices(self) -> list[tuple[float, float, float, float]]:
        """The map's corners a walker rounds: (map arc s_v of the vertex, signed turn θ along
        the map (rad, + left), room before and after it (m: 0.45 of the arc to the
        neighbouring vertex or the segment's end, the most the rounding may take of a leg))."""
        st = self.settings
        mp = self.map
        xy = mp.position_m[:, :2]
        out: list[tuple[float, float, float, float]] = []
        for a, b in zip(self._seg_bounds[:-1].tolist(), self._seg_bounds[1:].tolist(),
                        strict=True):  # fmt: skip
            if b - a < 3:
                continue
            step = np.diff(xy[a:b], axis=0)
            head = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
            turn = np.diff(head)  # at samples a+1 … b−2
            where = np.flatnonzero(np.abs(turn) > 1e-3)
            # Adjacent turning samples are one vertex (it lies between samples); a longer
            # run of them is a curve of the map's line, which the walker follows, not a corner.
            groups = np.split(where, np.flatnonzero(np.diff(where) > 1) + 1) if where.size else []
            verts: list[tuple[float, float]] = []
            for g in groups:
                if g.size > 2:
                    continue
                th = float(np.sum(turn[g]))
                sv = float(np.average(mp.s_m[a + 1 + g], weights=np.abs(turn[g])))
                verts.append((sv, th))
            for j, (sv, th) in enumerate(verts):
                if abs(th) < 1e-3 or abs(th) > math.radians(st.corner_max_turn_deg):
                    continue
                prev_s = verts[j - 1][0] if j > 0 else float(mp.s_m[a])
                next_s = verts[j + 1][0] if j + 1 < len(verts) else float(mp.s_m[b - 1])
                out.append((sv, th, 0.45 * (sv - prev_s), 0.45 * (next_s - sv)))
        return out

    def _corner_warp(self, radii_m: list[float] | None = None) -> tuple[FloatArray, FloatArray]:
        """(map arc s, walked distance w) at knots, both increasing: the distance a walker
        covers along the map who rounds each of its corners (``_corners``) on a circle of
        ``radii_m`` (one per corner; None: ``corner_radius_m`` for all), tangent to both legs,
        the radius cut down where a leg is short, as a walker would, against the map arc of
        his place, the nearest point of the map's line (how a survey places the field:
        ``estimator.survey``). Through a corner of turn θ the walker covers r·θ while his
        place runs 2·r·tan(θ/2) along the map, jumping ahead at the bisector: a window over a
        90° corner holds 0.43 m more map than walking (5 % of 8 m), the place found 0.2 m
        behind without this."""
        mp = self.map
        s_k: list[float] = [float(mp.s_m[0])]
        w_k: list[float] = [0.0]

        def go(s_to: float) -> None:  # straight on to map arc s_to
            if s_to > s_k[-1]:
                w_k.append(w_k[-1] + s_to - s_k[-1])
                s_k.append(s_to)

        for j, (sv, th_signed, room_in, room_out) in enumerate(self._corners):
            th = abs(th_signed)
            r_want = self.settings.corner_radius_m if radii_m is None else radii_m[j]
            tan_half = math.tan(0.5 * th)
            r = min(r_want, min(room_in, room_out) / max(tan_half, 1e-9))
            dd = r * tan_half
            if r <= 0.0 or sv - dd < s_k[-1]:
                continue
            go(sv - dd)
            w0 = w_k[-1]
            for phi in np.linspace(0.0, 0.5 * th, 9)[1:]:  # the first leg's half
                s_k.append(sv - dd + r * math.sin(phi))
                w_k.append(w0 + r * phi)
            for phi in np.linspace(0.5 * th, th, 9):  # past the bisector, the second leg
                s_k.append(sv + dd - r * math.sin(th - phi))
                w_k.append(w0 + r * phi + (1e-6 if phi == 0.5 * th else 0.0))
        go(float(mp.s_m[-1]))
        return np.array(s_k), np.array(w_k)

    def rounded_place(self, s_m: float) -> tuple[FloatArray, FloatArray] | None:
        """Where a walker rounding the map's corners on ``corner_radius_m`` (as
        ``_corner_warp`` has him) is when his place is map arc ``s_m``: the point of his
        circle whose nearest point of the map's line is at ``s_m`` (the circle's bisector for
        the arcs next to the vertex that no point of it is nearest to), and the circle's unit
        tangent there along the map; None away from every corner (or with
        ``corner_radius_m`` 0). A place on the line is up to r·(1/cos(θ/2) − 1) from him
        there: 0.41 m on a 90° corner rounded on 1 m."""
        if self._warp is None:
            return None
        mp = self.map
        sp = mp.spacing_m
        for sv, th_signed, room_in, room_out in self._corners:
            th = abs(th_signed)
            tan_half = math.tan(0.5 * th)
            r = min(self.settings.corner_radius_m, min(room_in, room_out) / max(tan_half, 1e-9))
            dd = r * tan_half
            if r <= 0.0 or not sv - dd < s_m < sv + dd:
                continue
            iv = sv / sp
            v = mp.xy_at(iv)
            a, c = mp.xy_at(iv - dd / sp), mp.xy_at(iv + dd / sp)  # the circle's tangent points
            u1 = (v - a) / max(float(np.linalg.norm(v - a)), 1e-9)
            u2 = (c - v) / max(float(np.linalg.norm(c - v)), 1e-9)
            side = 1.0 if th_signed > 0 else -1.0  # + left: the circle is left of both legs
            n1 = side * np.array([-u1[1], u1[0]])
            n2 = side * np.array([-u2[1], u2[0]])
            lim = math.sin(0.5 * th)  # the bisector
            if s_m <= sv:  # on the first leg's side: nearest point on the first leg
                phi = math.asin(min((s_m - (sv - dd)) / r, lim))
                p = a + r * math.sin(phi) * u1 + r * (1.0 - math.cos(phi)) * n1
                t = math.cos(phi) * u1 + math.sin(phi) * n1
            else:
                phi = math.asin(min(((sv + dd) - s_m) / r, lim))
                p = c - r * math.sin(phi) * u2 + r * (1.0 - math.cos(phi)) * n2
                t = math.cos(phi) * u2 - math.sin(phi) * n2
            return p, t
        return None

    def _warp_for(
        self, d: float, index: float, direction: int, track: tuple[FloatArray, FloatArray] | None
    ) -> tuple[FloatArray, FloatArray] | None:
        """The corner warp for the window ending at walked distance ``d`` at map index
        ``index`` going ``direction``: each corner the window (and the kept track) rounds at
        the walker's own radius, measured on his track (``corner_radius_from_track``), the
        others at ``corner_radius_m``."""
        if self._warp is None or track is None or not self._corners:
            return self._warp
        st = self.settings
        s_k, w_k = self._warp
        i = min(max(float(index), 0.0), len(self.map) - 1.0)
        s_end = float(np.interp(i, np.arange(len(self.map)), self.map.s_m))
        w_end = float(np.interp(s_end, s_k, w_k))
        radii = [st.corner_radius_m] * len(self._corners)
        changed = False
        for j, (sv, th, room_in, room_out) in enumerate(self._corners):
            # The corner's bisector on the track (walked distance), by the default warp.
            t_v = d + direction * (float(np.interp(sv, s_k, w_k)) - w_end)
            if not d - st.window_m - 2.0 <= t_v <= d:
                continue
            r = corner_radius_on_track(
                track, t_v, direction * th, room_in if direction > 0 else room_out,
                room_out if direction > 0 else room_in, d, st,
            )  # fmt: skip
            if r is not None:
                radii[j], changed = r, True
        return self._corner_warp(radii) if changed else self._warp

    def _map_arc_back(
        self, walked: FloatArray, index: float, direction: int,
        warp: tuple[FloatArray, FloatArray] | None = None,
    ) -> FloatArray:  # fmt: skip
        """Walked distances before the window's end (≤ 0, m) → the map arc before the end
        (≤ 0, m, in the walking direction) of a walker at map index ``index`` walking
        ``direction`` who rounds the map's corners (``warp``, by default ``_corner_warp``)."""
        warp = warp if warp is not None else self._warp
        assert warp is not None
        s_k, w_k = warp
        i = min(max(float(index), 0.0), len(self.map) - 1.0)
        s_end = float(np.interp(i, np.arange(len(self.map)), self.map.s_m))
        w_end = float(np.interp(s_end, s_k, w_k))
        s = np.interp(w_end + direction * walked, w_k, s_k)
        out: FloatArray = direction * (s - s_end)
        return out

    def _align(self, q: FloatArray, window: tuple[int, int], excl: int) -> DtwMatch:
        st = self.settings
        if st.band_m is None:
            return subsequence_dtw(q, self._ref, self._weights, window, excl)  # Eq. 19–21
        band = int(round(st.band_m / self.map.spacing_m))
        return banded_subsequence_dtw(q, self._ref, self._weights, band, window, excl)

    def _segment_of(self, index: float) -> tuple[int, int]:
        """[first, end) map indices of the segment holding ``index``."""
        b = self._seg_bounds
        k = int(np.searchsorted(b, min(max(index, 0.0), len(self.map) - 1.0), side="right")) - 1
        return int(b[k]), int(b[k + 1])

    def _align_segments(self, q: FloatArray, window: tuple[int, int], excl: int) -> DtwMatch:
        """``_align`` on each segment's part of ``window`` (``respect_segments``): the best of
        them, its rivals the other parts' and its own outside its neighbourhood; parts shorter
        than half the query are skipped (no room for an alignment)."""
        lo, hi = window
        b = self._seg_bounds
        edges = [lo, *[int(c) for c in b[(b > lo) & (b < hi)]], hi]
        n = q.shape[0]
        profile = np.full(hi - lo, math.inf)
        best: DtwMatch | None = None
        for a, e in zip(edges[:-1], edges[1:], strict=True):
            if e - a < max(2, n // 2):
                continue
            r = self._align(q, (a, e), excl)
            profile[a - lo : e - lo] = r.profile
            if best is None or r.cost < best.cost:
                best = r
        if best is None or not math.isfinite(best.cost):
            return DtwMatch(math.inf, -1, -1, math.inf, lo, hi, n, profile)
        if self.settings.rivals_by_position:
            far = self._far_from(best.end, np.arange(lo, hi))
        else:
            far = np.ones(hi - lo, dtype=bool)
            far[max(0, best.end - lo - excl) : best.end - lo + excl + 1] = False
        outside = float(profile[far].min()) if np.any(far) else math.inf
        return DtwMatch(best.cost, best.start, best.end, outside, lo, hi, n, profile)

    def _far_from(self, index: int, others: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(len(others),) bool: map samples ``others`` more than ``exclusion_m`` from sample
        ``index`` on the floor."""
        xy = self.map.position_m[:, :2]
        d = np.linalg.norm(xy[np.asarray(others, dtype=np.int64)] - xy[index], axis=1)
        out: NDArray[np.bool_] = d > self.settings.exclusion_m
        return out

    def _queries(
        self, d: float, place: tuple[float, int] | None = None,
        warp: tuple[FloatArray, FloatArray] | None = None,
    ) -> list[tuple[float, FloatArray]]:  # fmt: skip
        """The window resampled at the map's spacing, once per distance scale (``scales``,
        nearest 1 first): (scale, query (n, K)), all of the window's n samples at scale 1; a
        scale the kept walk is too short for is left out (but the first). ``place`` (map
        index, direction) of the window's end, with ``corner_radius_m``: the walked distances
        are turned into the map arcs a walker rounding the map's corners covers (``warp``, by
        default ``_warp``)."""
        st = self.settings
        sp = self.map.spacing_m
        dist = np.fromiter(self._d, float)
        f = np.array(self._f)
        n = int(round((d - max(dist[0], d - st.window_m)) / sp)) + 1
        out: list[tuple[float, FloatArray]] = []
        for k in sorted(st.scales, key=lambda v: abs(v - 1.0)):
            walked = k * (dist - d)  # stretched about the end, ≤ 0
            if place is not None and self._warp is not None:
                walked = self._map_arc_back(walked, *place, warp)
            _, q = resample_by_distance(d + walked, f, sp)
            if not out:  # every query as long as the first (a kept walk under window_m)
                n = min(n, q.shape[0])
            if not out or q.shape[0] >= n:
                out.append((k, q[-n:] if q.shape[0] > 1 else q))
        return out

    def _match_priors(
        self, d: float, places: list[tuple[float, int]], std_m: float, track: Track | None
    ) -> Match:
        """The best of :meth:`_match_prior` over the candidate places (``set_priors``); only
        the chosen one teaches the device's offset and becomes the last accepted match."""
        best: tuple[Match, FloatArray | None] | None = None
        for pred, direction in places:
            got = self._match_prior(d, pred, direction, std_m, track)
            if best is None or _rank(got[0]) > _rank(best[0]):
                best = got
        assert best is not None
        m, res = best
        if res is not None:
            self._offset = self._offset + self.settings.offset_gain * res
            self._offset_n += 1
        if m.accepted:
            self._last = m
        return m

    def _match_prior(
        self, d: float, pred: float, direction: int, std_m: float, track: Track | None = None
    ) -> tuple[Match, FloatArray | None]:
        """The likelihood of the cost profile within the prior (``set_prior``), as a Gaussian
        measurement: posterior ∝ exp(−(D(b) − D_min) / (2 ĉ L)) · N(b; pred, σ²) over the
        walker's place b, its mean μ and variance s², then the measurement z, r² that gives
        that posterior from the prior (1/r² = 1/s² − 1/σ², z/r² = μ/s² − pred/σ²). With
        ``respect_segments`` the window stays within the segment of ``pred``. Returns the match
        and the window's mean residual for the offset (None: not learnt from this one)."""
        st = self.settings
        sp = self.map.spacing_m
        use = track if st.corner_radius_from_track else None
        queries = self._queries(d, (pred, direction), self._warp_for(d, pred, direction, use))
        n = queries[0][1].shape[0]
        M = len(self.map)
        sig = std_m / sp
        half = 4.0 * sig + 2.0
        # The walker's place is the window's end walking along the map, its start against it.
        lo_p, hi_p = int(math.floor(pred - half)), int(math.ceil(pred + half)) + 1
        off = 0 if direction > 0 else n - 1
        s_lo, s_hi = self._segment_of(pred) if st.respect_segments else (0, M)
        if st.respect_segments and not s_lo <= pred - 2.0 * sig <= pred + 2.0 * sig <= s_hi - 1:
            # The walker may be past the segment's end: a fit clamped there pulls him back
            # (another segment, a junction's, holds the place if the map goes on there).
            return self._refused(d, pred, direction, "prior: off the segment's end"), None
        lo, hi = max(s_lo, lo_p + off - (n - 1)), min(s_hi, hi_p + off + 1)
        if hi - lo < n:
            return self._refused(d, pred, direction, "prior: the window runs off the map"), None
        fits = []
        # The offset not learnt yet: each place's own (``offset_free_matches``).
        own_offset = (st.band_m == 0.0 and st.offset_gain > 0.0
                      and self._offset_n < st.offset_free_matches)  # fmt: skip
        for k, qk in queries:  # the distance scale that fits best (``scales``)
            qq = (qk - self._offset) if direction > 0 else (qk - self._offset)[::-1]
            if own_offset:
                fit = self._rigid(qq, (lo, hi), demean=True)
            else:
                fit = self._align(qq, (lo, hi), int(round(st.exclusion_m / sp)))
            fits.append((fit, k, qq))
        r, scale, qq = min(fits, key=lambda t: t[0].cost)
        prof = r.profile
        place = np.arange(lo, hi, dtype=np.float64) - off  # walker's index for each end b
        ok = np.isfinite(prof) & (place >= s_lo) & (place <= s_hi - 1)
        if not np.any(ok):
            return self._refused(d, pred, direction, "prior: no alignment"), None
        dmin = float(prof[ok].min())
        c_hat = max(dmin / n, 1e-3)
        L = max(st.correlation_m / sp, 1.0)
        if st.scale_std > 0.0 and len(fits) > 1:
            loglik = self._scale_marginal([(f[0].profile[ok], f[1]) for f in fits], dmin, c_hat * L)
        else:
            loglik = -(prof[ok] - dmin) / (2.0 * c_hat * L)
        place = place[ok]
        logp = loglik - 0.5 * ((place - pred) / sig) ** 2
        w = np.exp(logp - logp.max())
        w /= w.sum()
        mu = float(np.sum(w * place))
        s2 = max(float(np.sum(w * (place - mu) ** 2)), 1e-4)
        mean_cost = dmin / n
        info = 1.0 - s2 / (sig * sig)
        reason = ""
        if mean_cost > st.max_mean_cost:
            reason = f"poor: mean cost {mean_cost:.3f} > {st.max_mean_cost}"
        elif info < st.min_information:
            reason = f"uninformative: variance {100 * (1 - info):.0f} % of the prior's"
        if reason:
            r2, z = math.inf, mu
        else:
            r2 = 1.0 / (1.0 / s2 - 1.0 / (sig * sig))
            z = r2 * (mu / s2 - pred / (sig * sig))
        z = min(max(z, float(s_lo)), s_hi - 1.0)
        res: FloatArray | None = None
        if st.offset_gain > 0.0 and std_m <= st.offset_prior_std_m and st.band_m == 0.0:
            # The device's offset from the map: the window against the map at the posterior
            # place (rigid alignment), averaged over the window.
            b = int(round(mu)) + off
            a0 = b - (n - 1)
            if a0 >= s_lo and b < s_hi:
                res = (qq - self._ref[a0 : b + 1]).mean(axis=0)
        m = Match(
            distance_m=d, index=z, s_m=float(np.interp(z, np.arange(M), self.map.s_m)),
            xy_m=self.map.xy_at(z), direction=direction, mean_cost=float(mean_cost),
            confidence=float(max(info, 0.0)), search="prior", accepted=not reason,
            reason=reason, std_m=math.sqrt(r2) * sp, scale=scale,
        )  # fmt: skip
        return m, res

    def _rigid(self, q: FloatArray, window: tuple[int, int], demean: bool) -> DtwMatch:
        """The rigid alignment (``band_m`` 0) of the query q (N, K) within ``window``: its cost
        profile D(b) = Σ_n |r_n − r̄(b)|²_w over the ends b, r_n = q_n − y_{b−N+1+n} (y the
        normalised map), r̄(b) the window's mean residual at b when ``demean``
        (``offset_free_matches``), else 0 (then D is ``_align``'s). ``cost_outside`` is not
        computed (inf): a match with a prior needs only the profile."""
        lo, hi = max(0, window[0]), min(len(self._ref), window[1])
        n = q.shape[0]
        prof = np.full(max(hi - lo, 0), math.inf)
        if hi - lo >= n:
            win = np.lib.stride_tricks.sliding_window_view(self._ref[lo:hi], n, axis=0)
            r = q.T[None, :, :] - win  # (ends, K, N)
            if demean:
                r = r - r.mean(axis=2, keepdims=True)
            prof[n - 1 :] = np.einsum("ekn,ekn,k->e", r, r, self._weights)
        if not np.any(np.isfinite(prof)):
            return DtwMatch(math.inf, -1, -1, math.inf, lo, hi, n, prof)
        end = int(np.argmin(prof))
        return DtwMatch(float(prof[end]), end - (n - 1) + lo, end + lo, math.inf, lo, hi, n,
                        prof)  # fmt: skip

    def _scale_marginal(
        self, fits: list[tuple[FloatArray, float]], dmin: float, cl: float
    ) -> FloatArray:
        """The log-likelihood of each window end summed over the distance scales tried
        (``scale_std``): per scale k its cost profile D_k(b) as the likelihood
        −(D_k(b) − D_min) / (2 ĉ L), times the prior N(k; 1, ``scale_std``²)."""
        profs = np.array([p for p, _ in fits])  # (scales, ends)
        ks = np.array([k for _, k in fits])
        logk = -0.5 * ((ks - 1.0) / self.settings.scale_std) ** 2
        ll = np.where(np.isfinite(profs), -(profs - dmin) / (2.0 * cl), -np.inf) + logk[:, None]
        top = ll.max(axis=0)
        safe = np.where(np.isfinite(top), top, 0.0)
        with np.errstate(divide="ignore"):
            out: FloatArray = safe + np.log(np.sum(np.exp(ll - safe), axis=0))
        return out

    def _refused(self, d: float, pred: float, direction: int, reason: str) -> Match:
        i = min(max(pred, 0.0), len(self.map) - 1.0)
        return Match(d, i, float(self.map.s_m[int(i)]), self.map.xy_at(i), direction,
                     math.inf, 0.0, "prior", False, reason)  # fmt: skip

    def _match(self, d: float) -> Match:
        st = self.settings
        sp = self.map.spacing_m
        queries = self._queries(d)
        M = len(self.map)
        n = queries[0][1].shape[0]
        window: tuple[int, int] = (0, M)
        search = "global"
        last = self._last
        if last is not None and d - last.distance_m <= st.local_for_m:
            pred = last.index + last.direction * (d - last.distance_m) / sp
            half = (st.window_m + st.search_margin_m) / sp
            lo, hi = int(math.floor(pred - half)), int(math.ceil(pred + half)) + 1
            lo, hi = max(0, lo), min(M, hi)
            if st.respect_segments:
                s_lo, s_hi = self._segment_of(last.index)
                if not s_lo <= pred <= s_hi - 1:
                    lo, hi = 0, 0  # left the segment: search globally
                lo, hi = max(lo, s_lo), min(hi, s_hi)
            if hi - lo >= n // 2 + int(st.search_margin_m / sp):
                window, search = (lo, hi), "local"
        excl = int(round(st.exclusion_m / sp))
        align = self._align_segments if st.respect_segments else self._align
        tries: list[tuple[int, DtwMatch, float]] = []
        for k, q in queries:  # each distance scale (``scales``), each direction
            tries.append((1, align(q, window, excl), k))
            if st.both_directions:
                tries.append((-1, align(q[::-1], window, excl), k))
        tries.sort(key=lambda t: t[1].cost)
        direction, best, scale = tries[0]
        index = float(best.end if direction > 0 else best.start)
        rival = best.cost_outside
        for dr, other, _ in tries[1:]:
            o_index = other.end if dr > 0 else other.start
            if st.rivals_by_position and st.respect_segments and o_index >= 0:
                apart = bool(self._far_from(int(index), np.array([o_index]))[0])
            else:
                apart = abs(o_index - index) > excl
            # The same place the other way round: its own rivals still count.
            rival = min(rival, other.cost) if apart else min(rival, other.cost_outside)
        mean_cost = best.cost / n
        # Confidence 1 − cost/rival; a small floor (1e-6 per sample, normalised units) makes two
        # perfect fits (both ~0) count as fully ambiguous rather than divide 0 by 0.
        eps = 1e-6 * n
        if not math.isfinite(best.cost):
            confidence = 0.0
        elif not math.isfinite(rival):
            confidence = 1.0
        else:
            confidence = max(0.0, 1.0 - (best.cost + eps) / (rival + eps))
        reason = ""
        if mean_cost > st.max_mean_cost:
            reason = f"poor: mean cost {mean_cost:.3f} > {st.max_mean_cost}"
        elif confidence < st.min_confidence:
            reason = f"ambiguous: confidence {confidence:.2f} < {st.min_confidence}"
        m = Match(
            distance_m=d, index=index, s_m=float(self.map.s_m[int(index)]),
            xy_m=self.map.xy_at(index), direction=direction, mean_cost=float(mean_cost),
            confidence=float(confidence), search=search, accepted=not reason, reason=reason,
            scale=scale,
        )  # fmt: skip
        if m.accepted:
            self._last = m
        return m


def corner_radius_on_track(
    track: Track, t_v: float, turn_rad: float, room_in_m: float, room_out_m: float,
    d_end: float, settings: MatcherSettings,
) -> float | None:  # fmt: skip
    """The radius a walker rounded a corner on, read off his track: walked distance ``t_v`` of
    the corner's bisector on the track, the map's turn there ``turn_rad`` in the walking sense
    (+ left), the map's room before and after it (``MapMatcher._corner_vertices``), the
    window's end ``d_end``. The track's positions an arm A walked before and after the
    bisector are a chord C apart; a walker on legs at turn θ rounding on radius r has
    C = 2 (A − r·θ/2 + r·tan(θ/2)) cos(θ/2) while A ≥ r·θ/2, else C = 2 r sin(A/r) (both on
    the arc), rising with r: r is read off that curve. With A equal on both sides an error e
    in the bisector's place moves C by O(e²). None (no clear turn): the arm is short, or the
    track turns the other way or far less or more than the map."""
    dist, xy = track
    if dist.shape[0] < 2:
        return None
    st = settings
    arm = min(st.corner_arm_m, 1.6 * room_in_m, 1.6 * room_out_m, t_v - float(dist[0]),
              min(d_end, float(dist[-1])) - t_v)  # fmt: skip
    if arm < st.corner_arm_min_m:
        return None
    at = np.array([t_v - arm, t_v, t_v + arm])
    p = np.column_stack([np.interp(at, dist, xy[:, 0]), np.interp(at, dist, xy[:, 1])])
    u_in, u_out = p[1] - p[0], p[2] - p[1]
    seen = math.atan2(u_in[0] * u_out[1] - u_in[1] * u_out[0], float(u_in @ u_out))
    th = abs(turn_rad)
    if seen * turn_rad <= 0.0 or not 0.2 * th <= abs(seen) <= 1.5 * th:
        return None
    chord = float(np.linalg.norm(p[2] - p[0]))
    r = np.linspace(0.0, st.corner_radius_max_m, 126)
    on_legs = arm >= 0.5 * r * th
    c_legs = 2.0 * (arm - 0.5 * r * th + r * math.tan(0.5 * th)) * math.cos(0.5 * th)
    c_arc = 2.0 * r * np.sin(arm / np.maximum(r, 1e-9))
    c = np.where(on_legs, c_legs, c_arc)
    return float(np.interp(chord, c, r))


def _rank(m: Match) -> tuple[bool, float]:
    """A prior match's rank among candidates: accepted first, then the lower mean cost."""
    return m.accepted, -m.mean_cost
