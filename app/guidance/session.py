"""The guidance session: fed the live pose stream, it follows the walker along a route and
says what to do next, one announcement at a time, and raises caregiver alerts.

``GuidanceSession(graph, destination, profile, settings).update(pose)`` returns the messages
that start now and the alerts that fire now; ``tick(t_s)`` (call it every second or so, on the
pose clock) notices a silent device; ``repeat()`` says the current instruction again.

How it decides (docs/guidance.md has the full list):
- Progress is the arc length ``s`` of the walker's position projected on the current leg,
  searched near the previous ``s`` (a route may pass the same place twice); the lateral
  distance ``d`` is how far the walker is from the route.
- Speech is one channel: a message starts only when the previous one has finished by the
  speech-duration model; of the messages due, the highest priority goes first; a message that
  is no longer true (a turn already passed) is dropped; a low-priority message (landmark, door,
  remaining distance) starts only if it will have finished before the next turn must be
  announced at the walker's speed.
- Off route: ``d`` above ``off_route_m`` for ``off_route_confirm_s``. Wrong way: on the route
  but ``s`` fallen ``wrong_way_m`` behind the furthest point reached. Both reroute from where
  the walker is (a U-turn costs ``uturn_penalty_m``) and say the way back.
- Uncertain (``position_std_m`` above ``uncertain_std_m`` at once; a flagged pose whose 1-sigma
  exceeds the tolerance of what is due for ``uncertain_confirm_s``, until it has been within
  0.9 of it for ``uncertain_clear_s``, or at once within it where a turn or the arrival falls
  due): "position uncertain, please stop", and no guidance until the position is good again,
  except a warning off route / the wrong way when the estimate is ``confident_sigma`` sigma
  beyond its threshold. The 1-sigma judged is the one along the route for a turn or the
  arrival and across it for off route, from the pose's covariance when it has one.
- A turn instruction falling due more than ``turn_late_m`` past the turn is not said.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.guidance.messages import (
    KIND_VIBRATION,
    Alert,
    AlertKind,
    GuidanceMessage,
    InstructionKind,
    Priority,
    capitalise,
    direction_vibration,
    say_distance,
    speech_duration_s,
    turn_direction,
    turn_words,
)
from estimator.types import Pose
from maps.routing import AccessProfile, BuildingGraph, Feature, Leg, Route, RoutingError


@dataclass(frozen=True)
class GuidanceSettings:
    """Thresholds of the guidance engine. Distances in m, times in s (pose clock), speeds m/s."""

    approach_lead_s: float = 4.0
    """A turn is announced this long before it at the walker's speed ..."""
    approach_min_m: float = 3.0
    approach_max_m: float = 7.0
    """... but never nearer than ``approach_min_m`` nor further than ``approach_max_m``."""
    approach_last_m: float = 2.5
    """A turn warning not said by the time the turn is this close is dropped: nearer, it would
    be said inside the 2 m a walker needs to act on it (the turn itself follows)."""
    turn_now_m: float = 0.5
    """The turn itself is said this far before the turn point ..."""
    turn_late_m: float = 1.0
    """... and not at all once the walker is further than this past it."""
    door_ahead_m: float = 4.0
    stairs_ahead_m: float = 6.0
    landmark_lead_m: float = 1.0
    remaining_every_m: float = 25.0
    """Remaining distance is said when it falls below each multiple of this ..."""
    remaining_min_m: float = 12.0
    """... down to this."""
    arrival_m: float = 0.5
    """The arrival is said once the position is this close to the destination ..."""
    arrival_stopped_m: float = 1.0
    arrival_stopped_s: float = 1.5
    """... or once the walker has stood (the position within 0.2 m for ``arrival_stopped_s``)
    this close to it: a walker who stops at the door is there, and a lagging estimate (the
    fusion's usual error, a few decimetres) would otherwise never get within ``arrival_m``."""
    off_route_m: float = 2.5
    off_route_confirm_s: float = 0.4
    wrong_way_m: float = 2.5
    leaving_walk_m: float = 2.0
    leaving_share: float = 0.7
    """Heading and progress together: over the last ``leaving_walk_m`` walked, the lateral
    distance grown (or the arc fallen back) by at least ``leaving_share`` of it — walking away
    from the route, or back along it; the displacement over a few metres is the IMU's, good
    even when the absolute position is not ..."""
    leaving_off_route_m: float = 1.5
    leaving_wrong_way_m: float = 1.5
    """... is off route beyond ``leaving_off_route_m`` (else ``off_route_m``) and the wrong way
    ``leaving_wrong_way_m`` behind the furthest point (else ``wrong_way_m``)."""
    reverse_angle_deg: float = 120.0
    reverse_hold_s: float = 1.5
    """The walking way reversed: the pose's direction of travel (``travel_heading_rad``, the
    foot IMU's, which a map-matched position following the map onwards after a U-turn does not
    change) more than ``reverse_angle_deg`` from the route's direction at the walker's place
    and 3 m behind it, not near a turn of the route sharper than ``reverse_angle_deg`` − 20°
    (a corner of the route reverses nothing), for ``reverse_hold_s``
    (about two strides) is the wrong way, the way back "turn around". A walker standing has no
    direction of travel (turning on the spot to orient is not walking back)."""
    travel_offset_walk_m: float = 8.0
    travel_offset_gate_deg: float = 45.0
    """The IMU's heading drifts (tens of degrees over a long slow walk, most of it at turns),
    so guidance learns its offset from the route itself: where the walker follows a straight
    stretch of it (on the route, 4 m from any turn), the direction of travel minus the
    route's direction, averaged over about ``travel_offset_walk_m`` walked; a difference more
    than ``travel_offset_gate_deg`` from the offset so far is not learnt (a walker turning
    back is not drift)."""
    travel_memory_s: float = 10.0
    """A walker standing when rerouted has no direction of travel: the last one, this recent,
    is taken as the way they face (a walker who stops to listen has not turned round)."""
    reroute_way_m: float = 2.0
    """The new route's first direction is taken over its first this many metres (a route from
    beside a junction may begin with a few centimetres the other way: turns cluster at 2 m)."""
    reroute_forward_deg: float = 30.0
    """The new route within this of the walker's direction is "walk forward"; more than
    ``reverse_angle_deg`` from it, "turn around" first; between, the turn (NavCog's way)."""
    warning_repeat_s: float = 8.0
    """An off-route or wrong-way warning is not repeated sooner than this."""
    on_route_clear_m: float = 10.0
    """Progress along the route, without warnings, that ends an off-route episode."""
    uturn_penalty_m: float = 10.0
    uncertain_std_m: float = 3.0
    """A pose whose 1-sigma exceeds this is uncertain at once, whatever is due (lost)."""
    approach_std_m: float = 1.2
    """Largest 1-sigma with which a message about a place metres ahead is said (start, a turn
    warning, doors, stairs, landmarks, "position found"): a warning said 3–7 m before a turn
    stays inside the 2–8 m bar with 1.2 m of horizontal sigma (0.85 m along the route) at
    1.2 sigma or more."""
    turn_std_m: float = 0.5
    """Largest 1-sigma (along the route, as √2 σ_along: :meth:`GuidanceSession._route_std_m`)
    with which the turn itself is said: it is said 0.5 m before the turn and
    must fall within 1 m of it. On the tuning walks (seeds 7000+, not the suite's) 0.6 and 0.7
    guide 5 and 12 more of 78 turns but give 1 and 3 more turn instructions over 1 m off."""
    arrival_std_m: float = 1.0
    """Largest 1-sigma with which the arrival or a floor change is said: the walker stops
    there, so an estimate that lags (the fusion's usual error, as the std grows in the room
    where the map ends) is said late, not wrong."""
    point_lead_s: float = 2.0
    """A point instruction this close (at the walker's speed, beyond ``turn_now_m``) asks for
    ``turn_std_m``; further on, a warning ``approach_std_m``; else only ``uncertain_std_m``."""
    uncertain_confirm_s: float = 2.0
    """The 1-sigma above what is due (or, for a pose without a std, the pose's ``uncertain``
    flag) starts an uncertain episode once it has held this long — at once when a point
    instruction falls due: silence at a turn would let the walker walk past it ..."""
    uncertain_clear_s: float = 2.0
    """... and the episode ends once the 1-sigma has stayed this long below
    ``uncertain_clear_ratio`` of what is due: a filter's std hovering at a threshold flickers,
    and "please stop", "position found" every second helps nobody."""
    uncertain_clear_ratio: float = 0.9
    point_clear_ratio: float = 1.0
    """... except where a point instruction (a turn, the arrival, a floor change) falls due
    within point_lead_s: there the episode ends at once when the 1-sigma is within this share
    of the point's tolerance (0: never). Waiting 2 s for 0.9 of it walks the walker past the
    turn; the turn instruction itself is what they hear next, and it has its own tolerance."""
    warning_std_m: float = 1.0
    """Above this 1-sigma an off-route or wrong-way warning needs the estimate
    ``confident_sigma`` sigma beyond its threshold (below it, the threshold alone)."""
    start_drift_fraction: float = 0.05
    start_trust_m: float = 15.0
    bound_from_fixes: bool = True
    """Near a known start guidance bounds the 1-sigma by the first pose's plus this fraction of
    the distance walked, over the first ``start_trust_m`` (0: off; see ``_start_std_m``); with
    ``bound_from_fixes`` likewise from each later fix that tightens the bound (a pose its
    estimator does not flag, std within turn_std_m): between matches (a room where the map
    ends, a slow walker) the filter's std grows with time, the IMU's error with the distance."""
    confident_sigma: float = 2.0
    """During an uncertain episode (std at most ``uncertain_std_m``) the walker is still told
    off route or the wrong way, when the estimate is this many sigma beyond those thresholds:
    leaving the mapped route is what makes a map-matched estimate uncertain, and the IMU alone
    still knows over a few metres that the walker went straight on or turned round."""
    uncertain_repeat_s: float = 15.0
    uncertain_alert_s: float = 30.0
    stop_radius_m: float = 0.75
    stop_alert_s: float = 60.0
    stop_far_m: float = 5.0
    offline_after_s: float = 15.0
    alert_repeat_s: float = 300.0
    """An alert of a kind is not raised again within this time (duplicates suppressed)."""
    default_speed_mps: float = 1.0
    smooth_s: float = 0.3
    """Progress is tracked on the mean position over this window."""
    speech_words_per_s: float = 2.8
    speech_pause_s: float = 0.3


@dataclass(frozen=True)
class GuidancePose:
    """What guidance needs of a pose: time ``t_s`` (s), position ``xy_m`` on the floor plan,
    optional ``heading_rad`` (yaw, counter-clockwise from +x), the 1-sigma ``position_std_m``,
    the estimator's ``uncertain`` flag, the floor ``level`` (None: unchanged) and the optional
    ``travel_heading_rad`` (the walking direction)."""

    t_s: float
    xy_m: tuple[float, float]
    heading_rad: float | None = None
    position_std_m: float = 0.0
    uncertain: bool = False
    level: int | None = None
    travel_heading_rad: float | None = None
    """Direction of travel over the last stride from the foot IMU's own track (rad, as
    ``heading_rad``; None while standing or unknown): :mod:`app.guidance.heading`."""
    position_cov_m2: tuple[float, float, float] | None = None
    """The position's horizontal covariance (P_xx, P_xy, P_yy), m², in the frame of ``xy_m``
    (None: not given; guidance then takes it isotropic, ``position_std_m``² split evenly).
    A map match places the walker better along the route than across it, so a turn (said
    0.5 m before it) is judged by the 1-sigma along the route, off route by the one across."""
    unconfirmed: bool = False
    """The ``uncertain`` flag is (also) a re-lock its estimator has not yet confirmed
    (``FusionSettings.relock_confirm_m``), not only a large std."""

    @staticmethod
    def from_pose(pose: Pose, level: int | None = None, uncertain: bool = False) -> GuidancePose:
        h = pose.diagnostics.get("heading_rad")
        return GuidancePose(
            float(pose.t_s), (float(pose.position_m[0]), float(pose.position_m[1])),
            None if h is None else float(h), float(pose.position_std_m),
            uncertain or bool(pose.diagnostics.get("uncertain", 0.0)), level,
            position_cov_m2=_cov_of(pose.diagnostics),
            unconfirmed=bool(pose.diagnostics.get("unconfirmed", 0.0)),
        )  # fmt: skip


Said = tuple[str, float | None, str | None, dict[str, Any]]
"""What a message says: (text, distance_m, direction, details)."""
Render = Callable[[], Said]


@dataclass
class _Intent:
    key: tuple[Any, ...]
    kind: InstructionKind
    priority: Priority
    render: Callable[[], tuple[str, float | None, str | None, dict[str, Any]]]
    valid: Callable[[], bool] = lambda: True
    order: int = 0
    max_std_m: float = math.inf
    """Said only while the pose's 1-sigma is at most this (else it waits, while still valid)."""


@dataclass
class _Episode:
    active: bool = False
    since_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


class GuidanceSession:
    """Turn-by-turn guidance of one walker to one destination. See the module docstring."""

    def __init__(
        self,
        building_graph: BuildingGraph,
        destination: str | Route,
        profile: AccessProfile | Mapping[str, Any] | None = None,
        settings: GuidanceSettings | None = None,
    ) -> None:
        self.graph = building_graph
        self.profile = (profile if isinstance(profile, AccessProfile)
                        else AccessProfile.from_mapping(profile))  # fmt: skip
        self.settings = settings or GuidanceSettings()
        if isinstance(destination, Route):
            self._targets: tuple[str, ...] = (destination.destination,)
            self.route: Route | None = destination
            self.destination_name = building_graph.nodes[destination.destination].name
        else:
            self._targets = building_graph.resolve(destination)
            self.route = None
        if self.route is None:
            self.destination_name = ""
        self.reroutes = 0
        self._route_version = 0
        self._leg_i = 0
        self._s = 0.0
        self._s_max = 0.0
        self._d = 0.0
        self._s_at_warning = 0.0
        self._started = False
        self._arrived = False
        self._waiting_level: int | None = None
        self._told: set[tuple[Any, ...]] = set()
        self._queue: list[_Intent] = []
        self._order = 0
        self._seq = 0
        self._busy_until = -math.inf
        self._now = 0.0
        self._level: int | None = None
        self._xy = (0.0, 0.0)
        self._hist: deque[tuple[float, float, float]] = deque()
        self._track: deque[tuple[float, float, float, float]] = deque(maxlen=200)
        """(x, y, lateral d, arc s) of the smoothed positions on the current leg."""
        self._off_since: float | None = None
        self._reversed_since: float | None = None
        self._travel_offset_sc = (1.0, 0.0)
        self._last_travel: tuple[float, float] | None = None
        """(t_s, rad) of the last direction of travel given, less the learnt offset."""
        """cos, sin of the IMU heading's learnt offset from the route (see _learn_offset)."""
        self._offset_xy: tuple[float, float] | None = None
        self._last_warning_t = -math.inf
        self._uncertain: _Episode = _Episode()
        self._last_uncertain_msg = -math.inf
        self._over_since: float | None = None
        self._ok_since: float | None = None
        self._std = 0.0
        """The 1-sigma guidance judges by: along the route (:meth:`_route_std_m`), bounded near
        a known start (:meth:`_start_std_m`)."""
        self._std_across = 0.0
        self._need = math.inf
        self._point_now = False
        self._flagged = False
        self._lost = False
        self._stop_anchor: tuple[float, float, float] | None = None
        self._stop_alerted = False
        self._last_pose_t: float | None = None
        self._offline = False
        self._alert_last: dict[str, float] = {}
        self._alert_active: set[str] = set()
        self._pending_alerts: list[tuple[AlertKind, dict[str, Any], str]] = []
        self._rem_next: float | None = None
        self._plan_offset_m = 0.0
        self._known_start: tuple[float, float, float] | None = None
        """(x, y, std) of the first pose when it was known (std within turn_std_m)."""
        self._walked_m = 0.0
        self._fix: float | None = None
        """The std of the last fix (bound_from_fixes), m, and the distance walked since."""
        self._fix_walked_m = 0.0
        self._std_stop = 0.0
        """The 1-sigma the arrival and a floor change are judged by (bounded from the last fix)."""
        self._need_stop = False
        self._prev_xy: tuple[float, float] | None = None
        self.messages: list[GuidanceMessage] = []
        """Every message given so far (the session's transcript)."""
        self.alerts: list[Alert] = []
        self.uncertain_spans: list[list[float]] = []
        """Uncertain episodes as data: [start, end] pose-clock times, s (end inf while on)."""

    # ----------------------------------------------------------------- public API

    def update(self, pose: Pose | GuidancePose) -> list[GuidanceMessage | Alert]:
        """Feed one pose; returns the messages that start now and the alerts raised now."""
        p = pose if isinstance(pose, GuidancePose) else GuidancePose.from_pose(pose)
        if not (math.isfinite(p.t_s) and all(math.isfinite(v) for v in p.xy_m)):
            raise ValueError("pose: t_s and xy_m must be finite")
        out: list[GuidanceMessage | Alert] = []
        if self._last_pose_t is not None and p.t_s < self._last_pose_t:
            return out  # out of order: ignore (the stream is in time order)
        self._now = p.t_s
        self._last_pose_t = p.t_s
        if self._offline:
            self._offline = False
            self._stop_anchor = None  # a silent device is not a walker standing still
            self._alert_active.discard("device_offline")
            out += self._alert("device_online", {"xy_m": list(p.xy_m)}, "info")
        if p.level is not None:
            if self._level is not None and p.level != self._level:
                self._hist.clear()
            self._level = p.level
        self._hist.append((p.t_s, p.xy_m[0], p.xy_m[1]))
        while self._hist and self._hist[0][0] < p.t_s - 8.0:
            self._hist.popleft()
        # Progress from the mean of the last smooth_s of positions (white noise averages out).
        recent = [(x, y) for t, x, y in self._hist if t >= p.t_s - self.settings.smooth_s]
        n = len(recent)
        self._xy = (sum(x for x, _ in recent) / n, sum(y for _, y in recent) / n)

        travel = self._travel_rad(p)
        if travel is not None:
            self._last_travel = (p.t_s, travel)
        along, across = self._route_std_m(p)
        bound, fix_bound = self._start_std_m(p)
        self._std, self._std_across = min(along, bound), min(across, bound)
        self._std_stop = min(self._std, fix_bound)
        # Lost by the estimator's own figure: no bound of guidance's (the std's growth between
        # fixes) overrides an estimator that says it no longer knows where the walker is.
        hard = not along <= self.settings.uncertain_std_m
        uncertain = self._uncertain_now(p, hard)
        out += self._watch_stop(p)
        if uncertain:
            out += self._while_uncertain(p)
            if not hard and self.route is not None and self._started and not self._arrived:
                out += self._follow(p, confident_only=True)
            return out + self._flush()
        if self._uncertain.active:
            self._uncertain.active = False
            self.uncertain_spans[-1][1] = p.t_s
            self._alert_active.discard("position_uncertain")
            self._queue = [q for q in self._queue if q.kind != "uncertain"]
            if self.route is not None and not self._arrived:
                self._s, self._d = self._project(widen=self._lost)
                self._s_max = self._s
                # At a turn (or the arrival), the turn instruction itself is what to hear (said
                # as it falls due, below); a "position found, in 1 metre ..." first would outlast
                # it. Found off the route, the off-route warning (below) is what to hear.
                nxt = self._next_action_feature()
                near = self.settings.turn_now_m + 1.5 * max(self._speed(), 0.5)
                on_route = self._d <= self.settings.off_route_m
                if on_route and (
                    nxt is None
                    or nxt[1].kind not in ("turn", "arrival")
                    or nxt[1].s_m - self._s > near
                ):
                    self._say("resume", Priority.URGENT, lambda: self._phrase_resume(),
                              key=("resume", self._order))  # fmt: skip

        if self.route is None:
            try:
                self._plan(p)
            except RoutingError as e:
                return out + [self._now_message("uncertain", Priority.URGENT,
                              f"No route to {self._dest_label()}: {e.reason}.", None, None,
                              {"error": e.field})]  # fmt: skip
        if not self._started:
            self._start(p)
        if not self._arrived:
            out += self._follow(p)
        return out + self._flush()

    def _uncertain_now(self, p: GuidancePose, hard: bool) -> bool:
        """Whether guidance treats this pose as uncertain: at once when ``hard`` (std above
        uncertain_std_m); else when the 1-sigma exceeds guidance's own tolerance for what is due
        next (:meth:`_need_std_m`; a pose without a std: its ``uncertain`` flag) for
        uncertain_confirm_s, or at once when a point instruction falls due; until it has stayed
        below uncertain_clear_ratio of that tolerance (and of approach_std_m: resuming says
        distances) for uncertain_clear_s."""
        st = self.settings
        need = self._need = self._need_std_m()
        # A pose its estimator does not flag is trusted (as far as uncertain_std_m): guidance
        # is never stricter than the estimator; a flagged one is judged by its std against
        # what is due (no std given: the flag alone decides).
        self._flagged = p.uncertain
        std = self._std_stop if self._need_stop else self._std
        over = p.uncertain and not 0.0 < std <= need
        clear = st.uncertain_clear_ratio * min(need, st.approach_std_m)
        ok = not hard and (not p.uncertain or 0.0 < std <= clear)  # lost is never good
        if over:
            self._over_since = p.t_s if self._over_since is None else self._over_since
        else:
            self._over_since = None
        if ok:
            self._ok_since = p.t_s if self._ok_since is None else self._ok_since
        else:
            self._ok_since = None
        if hard:
            self._lost = True  # the position was not tracked meanwhile: search wide on resume
            return True
        if self._uncertain.active:
            at_point = need in (st.turn_std_m, st.arrival_std_m) and need < st.uncertain_std_m
            if at_point and self._fits(st.point_clear_ratio * need, self._need_stop):
                return False
            return self._ok_since is None or p.t_s - self._ok_since < st.uncertain_clear_s
        since = self._over_since
        if since is not None and (self._point_now or p.t_s - since >= st.uncertain_confirm_s):
            self._lost = False
            return True
        return False

    def _route_std_m(self, p: GuidancePose) -> tuple[float, float]:
        """The pose's uncertainty along and across the route where the walker is, each as the
        horizontal 1-sigma of an isotropic estimate as uncertain in that direction (√2 σ_along,
        √2 σ_across, m: what the tolerances, set as horizontal 1-sigmas, are compared with).
        The covariance projected on the leg's tangent t and normal n, σ² = tᵀ P t (a turn said
        0.5 m before it is early or late by the error along the route; off route is the error
        across it); without a covariance (or before the route), both the pose's std."""
        std = p.position_std_m if math.isfinite(p.position_std_m) else math.inf
        c = p.position_cov_m2
        if (
            c is None
            or self.route is None
            or not math.isfinite(std)
            or not all(math.isfinite(v) for v in c)
        ):
            return std, std
        t = self._leg.tangent_at(min(max(self._s, 0.0), self._leg.length_m))
        tx, ty = float(t[0]), float(t[1])
        var_along = c[0] * tx * tx + 2.0 * c[1] * tx * ty + c[2] * ty * ty  # tᵀ P t
        var_across = c[0] * ty * ty - 2.0 * c[1] * tx * ty + c[2] * tx * tx  # nᵀ P n, n = Jt
        return math.sqrt(max(2.0 * var_along, 0.0)), math.sqrt(max(2.0 * var_across, 0.0))

    def _start_std_m(self, p: GuidancePose) -> tuple[float, float]:
        """Guidance's own bound on the 1-sigma near a known start (or, ``bound_from_fixes``, the
        last confirmed fix): the walker starts at a known place (the first pose's std within
        turn_std_m), and over the first start_trust_m walked the position is the IMU's
        displacement from there, whose error grows with the distance walked
        (start_drift_fraction of it), not with time as a filter's process noise does (a slow
        walker's filter std passes 0.5 m in seconds). inf when not applicable. Returns that and
        the bound from the last fix, which only the arrival and a floor change are judged by:
        the IMU also misses steps (a slow walker's), so an estimate left behind at a turn would
        say it late; at the arrival the walker stops, and late is not wrong."""
        st = self.settings
        if self._prev_xy is None:
            self._prev_xy = p.xy_m
            if 0.0 < p.position_std_m <= st.turn_std_m:
                self._known_start = (p.xy_m[0], p.xy_m[1], p.position_std_m)
        else:
            step = math.hypot(p.xy_m[0] - self._prev_xy[0], p.xy_m[1] - self._prev_xy[1])
            self._walked_m += step
            self._fix_walked_m += step
            self._prev_xy = p.xy_m
        fix, k = self._fix, st.start_drift_fraction
        if (st.bound_from_fixes and not p.uncertain and 0.0 < p.position_std_m <= st.turn_std_m
                and (fix is None or p.position_std_m < fix + k * self._fix_walked_m)):  # fmt: skip
            self._fix, self._fix_walked_m = p.position_std_m, 0.0  # a tighter fix
        if self._fix is not None and self._fix_walked_m > st.start_trust_m:
            self._fix = None
        fix_bound = (
            math.inf if self._fix is None or k <= 0.0 else self._fix + k * self._fix_walked_m
        )
        if self._known_start is None or k <= 0.0:
            return math.inf, fix_bound
        if self._walked_m > st.start_trust_m:
            self._known_start = None  # from here on the estimator's own std
            return math.inf, fix_bound
        return self._known_start[2] + k * self._walked_m, fix_bound

    def _need_std_m(self) -> float:
        """Guidance's tolerance (largest 1-sigma, m) for what is due next: ``turn_std_m`` when
        the next point (a turn not yet said, the arrival, a floor change) is within
        point_lead_s of falling due, ``approach_std_m`` near a turn warning or before the start,
        else ``uncertain_std_m``. Sets ``_point_now`` when a point instruction is due now."""
        st = self.settings
        self._point_now = self._need_stop = False
        if self.route is None or not self._started:
            return st.approach_std_m
        if self._arrived or self._waiting_level is not None:
            return st.uncertain_std_m
        v = max(self._speed(), 0.5)
        lag = v * 0.5 * st.smooth_s
        for i, f in enumerate(self._leg.features):
            if f.kind not in ("turn", "arrival", "transition"):
                continue
            ahead = f.s_m - self._s - lag
            if f.kind == "turn" and (self._rkey("turn", i) in self._told or ahead < -2.0):
                continue
            self._point_now = ahead <= st.turn_now_m
            if ahead <= st.turn_now_m + v * st.point_lead_s:
                self._need_stop = f.kind != "turn"
                return st.turn_std_m if f.kind == "turn" else st.arrival_std_m
            warned = f.kind != "turn" or self._rkey("approach", i) in self._told
            if not warned and ahead <= st.approach_max_m + v * st.point_lead_s:
                return st.approach_std_m
            break
        return st.uncertain_std_m

    def tick(self, t_s: float) -> list[GuidanceMessage | Alert]:
        """Call periodically with the pose clock's current time: raises ``device_offline``
        once when no pose arrived for ``offline_after_s``, and speaks what is queued."""
        out: list[GuidanceMessage | Alert] = []
        last = self._last_pose_t
        if last is not None and not self._offline and t_s - last >= self.settings.offline_after_s:
            self._offline = True
            out += self._alert(
                "device_offline",
                {"last_pose_t": last, "xy_m": list(self._xy), "silent_s": round(t_s - last, 1)},
                "critical",
            )
        if not self._offline:
            self._now = max(self._now, t_s)
            out += self._flush()
        return out

    def repeat(self, t_s: float | None = None) -> list[GuidanceMessage | Alert]:
        """Say the current instruction again (refreshed: distances as of now). If something is
        being said it follows when that ends (from a later update or tick)."""
        if t_s is not None:
            self._now = max(self._now, t_s)
        self._say("repeat", Priority.TURN, self._phrase_current, key=("repeat", self._order))
        return list(self._flush())

    def diagnostics(self) -> dict[str, float]:
        """The tracker's state, as data: leg, arc along it, lateral distance, speed, remaining,
        guidance's tolerance for what is due (``need_std_m``, m), the 1-sigma it judges by
        (``std_m``: the pose's, or guidance's own bound near a known start) and whether it is
        stopped."""
        return {"leg": float(self._leg_i), "s_m": self._s, "s_max_m": self._s_max,
                "lateral_m": self._d, "speed_mps": self._speed(),
                "remaining_m": self._remaining(), "reroutes": float(self.reroutes),
                "arrived": float(self._arrived), "need_std_m": self._need,
                "std_m": self._std_stop if self._need_stop else self._std,
                "across_std_m": self._std_across,
                "uncertain": float(self._uncertain.active)}  # fmt: skip

    # ----------------------------------------------------------------- planning

    def _dest_label(self) -> str:
        if self.destination_name:
            return self.destination_name
        names = {self.graph.nodes[t].name for t in self._targets}
        return names.pop() if len(names) == 1 else "your destination"

    def _plan(self, p: GuidancePose, heading: float | None = None) -> Route:
        loc = self._locate(p.xy_m)
        self.route = self.graph.route(
            loc,
            self._targets,
            self.profile,
            heading_rad=heading,
            uturn_penalty_m=self.settings.uturn_penalty_m,
        )
        self._new_route()
        self._plan_offset_m = loc.distance_m
        return self.route

    def _locate(self, xy: tuple[float, float]) -> Any:
        levels = ([self._level] if self._level is not None
                  else sorted({n.level for n in self.graph.nodes.values()}))  # fmt: skip
        best = None
        for lv in levels:
            try:
                loc = self.graph.locate(lv, xy)
            except RoutingError:
                continue
            if best is None or loc.distance_m < best.distance_m:
                best = loc
        if best is None:
            raise RoutingError("level", "no walkable edges on this floor")
        if self._level is None:
            self._level = best.level
        return best

    def _new_route(self) -> None:
        assert self.route is not None
        self._route_version += 1
        self._leg_i = 0
        self._s = self._s_max = self._s_at_warning = 0.0
        self._waiting_level = None
        self._rem_next = None
        self._track.clear()
        self._queue = [q for q in self._queue if q.key[0] != "route"]
        self.destination_name = self.graph.nodes[self.route.destination].name

    @property
    def _leg(self) -> Leg:
        assert self.route is not None
        return self.route.legs[self._leg_i]

    def _rkey(self, *parts: Any) -> tuple[Any, ...]:
        return ("route", self._route_version, self._leg_i, *parts)

    # ----------------------------------------------------------------- tracking

    def _project(self, widen: bool = False) -> tuple[float, float]:
        if widen:
            return self._leg.project(self._xy)
        return self._leg.project(self._xy, self._s - 8.0, self._s + 15.0)

    def _speed(self) -> float:
        h = self._hist
        if len(h) < 2:
            return self.settings.default_speed_mps
        t1, x1, y1 = h[-1]
        for t0, x0, y0 in h:
            if t0 >= t1 - 3.0:
                dt = t1 - t0
                if dt < 1.0:
                    return self.settings.default_speed_mps
                return math.hypot(x1 - x0, y1 - y0) / dt
        return self.settings.default_speed_mps

    def _standing(self, hold_s: float) -> bool:
        """Whether every position of the last ``hold_s`` is within 0.2 m of the newest (and
        there are that many seconds of them)."""
        h = self._hist
        if not h or h[-1][0] - h[0][0] < hold_s:
            return False
        t1, x1, y1 = h[-1]
        return all(math.hypot(x - x1, y - y1) <= 0.2 for t, x, y in h if t >= t1 - hold_s)

    def _motion_heading(self) -> float | None:
        """Direction of travel over the last metre and a half walked (None if standing)."""
        if not self._hist:
            return None
        t1, x1, y1 = self._hist[-1]
        for t0, x0, y0 in reversed(self._hist):
            if math.hypot(x1 - x0, y1 - y0) >= 1.5 and t1 - t0 <= 6.0:
                return math.atan2(y1 - y0, x1 - x0)
        return None

    def _approach_m(self) -> float:
        s = self.settings
        v = max(self._speed(), 0.5)
        return min(max(v * s.approach_lead_s, s.approach_min_m), s.approach_max_m)

    def _remaining(self) -> float:
        if self.route is None:
            return math.inf
        rest = sum(leg.length_m for leg in self.route.legs[self._leg_i + 1 :])
        return max(0.0, self._leg.length_m - self._s) + rest

    def _follow(
        self, p: GuidancePose, confident_only: bool = False
    ) -> list[GuidanceMessage | Alert]:
        """Track progress and warn off route / the wrong way; then the features due. With
        ``confident_only`` (an uncertain episode) only warnings beyond ``confident_sigma``
        sigma of the thresholds, and no features."""
        out: list[GuidanceMessage | Alert] = []
        st = self.settings
        assert self.route is not None
        if self._waiting_level is not None:
            if self._level == self._waiting_level:
                self._leg_i += 1
                self._waiting_level = None
                self._s, self._d = self._project(widen=True)
                self._s_max = self._s_at_warning = self._s
                lv = self._leg.level
                self._say(
                    "level",
                    Priority.GUIDE,
                    lambda: (
                        f"Level {lv}. " + capitalise(self._phrase_walk()),
                        None,
                        "forward",
                        {"level": lv},
                    ),
                    key=self._rkey("level"),
                )
            return out
        # Off route is judged by the error across the route, the wrong way by the one along it.
        wide = confident_only or not self._fits(st.warning_std_m)
        margin = st.confident_sigma * self._std if wide else 0.0
        margin_off = st.confident_sigma * self._std_across if wide else 0.0
        s, d = self._project()
        self._s, self._d = s, d
        away, back = self._leaving(s, d)
        self._learn_offset(p)
        if self._reversed(p) and p.t_s - self._last_warning_t >= st.warning_repeat_s:
            out += self._warn("wrong_way", p, self._travel_rad(p))
            return out
        off_m = st.leaving_off_route_m if away else st.off_route_m
        back_m = st.leaving_wrong_way_m if back else st.wrong_way_m
        if s > self._s_max:
            self._s_max = s
        if s - self._s_at_warning >= st.on_route_clear_m:
            self._alert_active.discard("off_route")
            self._alert_active.discard("wrong_way")
        # Off route (sustained) or the wrong way (on the route, going backwards).
        if d > off_m + margin_off:
            if self._off_since is None:
                self._off_since = p.t_s
            if (
                p.t_s - self._off_since >= st.off_route_confirm_s
                and p.t_s - self._last_warning_t >= st.warning_repeat_s
            ):
                out += self._warn("off_route", p)
                return out
        else:
            self._off_since = None
            if (
                self._s_max - s >= back_m + margin
                and p.t_s - self._last_warning_t >= st.warning_repeat_s
                and not self._travel_onwards(p)
            ):
                out += self._warn("wrong_way", p)
                return out
        if d <= st.off_route_m and not confident_only:
            self._trigger_features()
        return out

    def _travel_rad(self, p: GuidancePose) -> float | None:
        """The pose's direction of travel less the IMU's learnt offset (None: none given)."""
        h = p.travel_heading_rad
        if h is None or not math.isfinite(h):
            return None
        c, sn = self._travel_offset_sc
        return math.remainder(h - math.atan2(sn, c), math.tau)

    def _learn_offset(self, p: GuidancePose) -> None:
        """Update the IMU heading's offset from the route (GuidanceSettings.
        travel_offset_walk_m): on a straight stretch of the route, weighted by the metres
        walked since the last pose."""
        st = self.settings
        xy, prev = self._xy, self._offset_xy
        self._offset_xy = xy
        h = p.travel_heading_rad
        if prev is None or h is None or not math.isfinite(h) or self._d > 1.0:
            return
        leg = self._leg
        if any(f.kind == "turn" and abs(f.s_m - self._s) < 4.0 for f in leg.features):
            return
        if not 4.0 <= self._s <= leg.length_m - 1.0:
            return
        t = leg.tangent_at(self._s)
        diff = h - math.atan2(t[1], t[0])
        c, sn = self._travel_offset_sc
        if abs(math.remainder(diff - math.atan2(sn, c), math.tau)) > math.radians(
            st.travel_offset_gate_deg
        ):
            return
        w = min(1.0, math.hypot(xy[0] - prev[0], xy[1] - prev[1]) / st.travel_offset_walk_m)
        c, sn = (1 - w) * c + w * math.cos(diff), (1 - w) * sn + w * math.sin(diff)
        n = math.hypot(c, sn)
        if n > 1e-9:
            self._travel_offset_sc = (c / n, sn / n)

    def _travel_onwards(self, p: GuidancePose) -> bool:
        """Whether the pose's direction of travel (the foot IMU's, less the learnt offset) is
        within 90° of the route's onwards direction at the furthest point reached: then an arc
        fallen back is the position estimate going back (a map match slipping back along the
        corridor behind), not the walker, who still walks the route onwards."""
        h = self._travel_rad(p)
        if h is None:
            return False
        leg = self._leg
        t = leg.tangent_at(min(max(self._s_max, 0.0), leg.length_m))
        return math.cos(h) * float(t[0]) + math.sin(h) * float(t[1]) > 0.0

    def _reversed(self, p: GuidancePose) -> bool:
        """Whether the pose's direction of travel has been against the route at the walker's
        place (and 3 m behind it) for reverse_hold_s (GuidanceSettings.reverse_angle_deg)."""
        st = self.settings
        h = self._travel_rad(p)
        if h is None:
            self._reversed_since = None
            return False
        leg = self._leg
        limit = math.cos(math.radians(st.reverse_angle_deg))
        # Against the route here and 3 m behind (an estimate that has run past a corner); not
        # near a sharp turn of the route (an estimate lagging a walker who has taken it).
        sharp = math.radians(st.reverse_angle_deg - 20.0)
        near_sharp = any(f.kind == "turn" and abs(f.angle_rad) >= sharp
                         and -3.0 <= f.s_m - self._s <= 5.0 for f in leg.features)  # fmt: skip
        for s in (self._s - 3.0, self._s):
            t = leg.tangent_at(min(max(s, 0.0), leg.length_m))
            if near_sharp or math.cos(h) * t[0] + math.sin(h) * t[1] > limit:
                self._reversed_since = None
                return False
        if self._reversed_since is None:
            self._reversed_since = p.t_s
        return p.t_s - self._reversed_since >= st.reverse_hold_s

    def _leaving(self, s: float, d: float) -> tuple[bool, bool]:
        """(walking away from the route, walking back along it) over the last leaving_walk_m
        walked: the lateral distance grown, or the arc fallen, by leaving_share of that."""
        st = self.settings
        x, y = self._xy
        self._track.append((x, y, d, s))
        walked = 0.0
        for j in range(len(self._track) - 2, -1, -1):
            x1, y1 = self._track[j + 1][:2]
            x0, y0, d0, s0 = self._track[j]
            walked += math.hypot(x1 - x0, y1 - y0)
            if walked >= st.leaving_walk_m:
                need = st.leaving_share * walked
                return d - d0 >= need, s0 - s >= need
        return False, False

    def _walker_heading(self, p: GuidancePose) -> float | None:
        """Which way the walker goes (or, standing, faces), rad: the pose's direction of travel
        less the learnt offset (the IMU's: it sees a U-turn that a map-matched position following
        the map onwards does not), else the position's own over the last 1.5 m, else the last
        direction of travel within travel_memory_s; None if none is known."""
        h = self._travel_rad(p)
        if h is not None:
            return h
        h = self._motion_heading()
        if h is not None:
            return h
        last = self._last_travel
        if last is not None and p.t_s - last[0] <= self.settings.travel_memory_s:
            return last[1]
        return None

    def _route_way(self, heading: float | None) -> str:
        """The way to the new route from the walker's ``heading``: its first reroute_way_m
        against the heading; "back" beyond reverse_angle_deg (in a corridor the way back is
        behind, whatever the few degrees of the heading's drift), "forward" within
        reroute_forward_deg, else the turn's direction."""
        if heading is None:
            return "forward"
        st = self.settings
        leg = self._leg
        a = np.asarray(leg.point_at(0.0))
        v = np.asarray(leg.point_at(min(st.reroute_way_m, leg.length_m))) - a
        if float(np.hypot(v[0], v[1])) < 0.1:
            v = leg.tangent_at(0.0)
        c, sn = math.cos(heading), math.sin(heading)
        rel = math.atan2(c * v[1] - sn * v[0], c * v[0] + sn * v[1])
        if abs(rel) > math.radians(st.reverse_angle_deg):
            return "back"
        if abs(rel) < math.radians(st.reroute_forward_deg):
            return "forward"
        return turn_direction(rel)

    def _warn(
        self, kind: str, p: GuidancePose, travel_rad: float | None = None
    ) -> list[GuidanceMessage | Alert]:
        """Reroute from here, say the way back, alert the caregiver. ``travel_rad``: the
        walking direction seen reversed (:meth:`_reversed`); else the walker's heading is
        :meth:`_walker_heading`. The new route is routed from that heading (a U-turn costs
        uturn_penalty_m) and its first instruction said from it (:meth:`_route_way`): a walker
        walking back is told "turn around" first, never "walk forward"."""
        self._last_warning_t = p.t_s
        self._reversed_since = None
        heading = self._walker_heading(p) if travel_rad is None else travel_rad
        before = self.route
        try:
            self._plan(p, heading)
        except RoutingError:
            self.route = before
            return []
        self.reroutes += 1
        self._s_at_warning = 0.0
        self._off_since = None
        assert self.route is not None
        way = self._route_way(heading)
        offset = getattr(self, "_plan_offset_m", 0.0)
        payload = {
            "xy_m": [round(v, 2) for v in p.xy_m],
            "level": self._level,
            "lateral_m": round(self._d, 2),
            "new_route_m": round(self.route.length_m, 1),
        }

        def first_steps() -> str:
            walk = self._phrase_walk()
            if way == "forward":
                return capitalise(walk)
            return capitalise(turn_words(way)) + ", then " + walk

        if kind == "off_route" or way == "back":
            k: InstructionKind = "off_route" if kind == "off_route" else "wrong_way"
            lead = ("You may be off the route." if k == "off_route"
                    else "You may be walking the wrong way.")  # fmt: skip

            def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
                back = ""
                if offset > 1.5:
                    back = f" The route is {say_distance(offset)} away."
                text = f"{lead}{back} {first_steps()}."
                return text, offset, way, {"rerouted": True, "route_m": self.route_length()}

            self._say(k, Priority.URGENT, render, key=self._rkey("warn"))
        else:
            self._say("rerouted", Priority.URGENT,
                      lambda: ("New route. " + first_steps() + ".", None, way,
                               {"rerouted": True, "route_m": self.route_length()}),
                      key=self._rkey("warn"))  # fmt: skip
        self._told.add(self._rkey("start"))
        return self._alert("off_route" if kind == "off_route" else "wrong_way", payload)

    def route_length(self) -> float:
        return 0.0 if self.route is None else round(self.route.length_m, 1)

    # ----------------------------------------------------------------- features → intents

    def _start(self, p: GuidancePose) -> None:
        self._started = True
        s, d = self._leg.project(self._xy, -math.inf, 10.0)  # near the start: routes loop
        self._s = self._s_max = max(s, 0.0)
        self._d = d
        rel = None
        if p.heading_rad is not None:
            t = self._leg.tangent_at(self._s)
            h = p.heading_rad
            rel = math.atan2(
                math.cos(h) * t[1] - math.sin(h) * t[0], math.cos(h) * t[0] + math.sin(h) * t[1]
            )
        way = "forward" if rel is None or abs(rel) < math.radians(30) else turn_direction(rel)

        def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
            lead = capitalise(turn_words(way)) + ", then " if way != "forward" else ""
            walk = self._phrase_walk()
            text = (lead + walk if lead else capitalise(walk)) + "."
            dist, _ = self._next_action()
            nxt = self._next_action_feature()
            return (
                text,
                dist,
                way,
                {
                    "destination": self.destination_name,
                    "route_m": self.route_length(),
                    "next_turn_index": _turn_index(nxt),
                },
            )

        self._say("start", Priority.GUIDE, render, key=self._rkey("start"))
        nxt = self._next_action_feature()
        if nxt is not None and nxt[1].s_m - self._s <= self.settings.approach_max_m + 1.0:
            self._told.add(self._rkey("approach", nxt[0]))
        every = self.settings.remaining_every_m
        self._rem_next = math.floor((self._remaining() - 0.5 * every) / every) * every
        self._say(
            "remaining",
            Priority.LOW,
            lambda: (
                f"{self.destination_name}, {say_distance(self._remaining(), *self._u())} in all.",
                self._remaining(),
                None,
                {"destination": self.destination_name},
            ),
            key=self._rkey("remaining", "start"),
            valid=self._still(self._s + 8.0),
        )

    def _u(self) -> tuple[bool, float]:
        return self.profile.speak_steps, self.profile.step_length_m

    def _still(self, s_limit: float) -> Callable[[], bool]:
        version, leg = self._route_version, self._leg_i
        return lambda: (
            self._route_version == version
            and self._leg_i == leg
            and self._s <= s_limit
            and not self._arrived
        )

    def _next_action_feature(self, after_m: float | None = None) -> tuple[int, Feature] | None:
        s = self._s if after_m is None else after_m
        for i, f in enumerate(self._leg.features):
            if f.kind in ("turn", "transition", "arrival") and f.s_m > s + 0.05:
                if f.kind == "turn" and self._rkey("turn", i) in self._told and after_m is None:
                    continue
                return i, f
        return None

    def _next_action(self, after_m: float | None = None) -> tuple[float, Feature | None]:
        nxt = self._next_action_feature(after_m)
        s = self._s if after_m is None else after_m
        if nxt is None:
            return max(0.0, self._leg.length_m - s), None
        return nxt[1].s_m - s, nxt[1]

    def _action_words(self, f: Feature | None) -> str:
        if f is None or f.kind == "arrival":
            return f" to {self.destination_name}" if self.destination_name else ""
        if f.kind == "transition":
            return f", to the {f.detail}"
        door = any(g.kind == "door" and abs(g.s_m - f.s_m) < 0.5 for g in self._leg.features)
        return (
            ", then "
            + turn_words(turn_direction(f.angle_rad))
            + (", through the door" if door else "")
        )

    def _phrase_walk(self, after_m: float | None = None, mention_next: bool = True) -> str:
        dist, f = self._next_action(after_m)
        said = f"walk forward {say_distance(dist, *self._u())}"
        if not mention_next and f is not None and f.kind == "turn":
            return said
        return said + self._action_words(f)

    def _phrase_current(self) -> tuple[str, float | None, str | None, dict[str, Any]]:
        if self._uncertain.active:
            return "Position uncertain, please stop.", None, None, {}
        if self._arrived:
            return f"You have arrived at {self.destination_name}.", 0.0, None, {}
        if self.route is None:
            return "Waiting for your position.", None, None, {}
        if self._waiting_level is not None:
            return f"Go to level {self._waiting_level}.", None, None, {}
        dist, f = self._next_action()
        if f is not None and f.kind == "turn" and dist <= self._approach_m():
            d = turn_direction(f.angle_rad)
            text = f"In {say_distance(dist, *self._u())}, {turn_words(d)}."
            return (
                text,
                dist,
                d,
                {
                    "remaining_m": round(self._remaining(), 1),
                    "next_turn_index": _turn_index(self._next_action_feature()),
                },
            )
        return (
            capitalise(self._phrase_walk()) + ".",
            dist,
            "forward",
            {
                "remaining_m": round(self._remaining(), 1),
                "next_turn_index": _turn_index(self._next_action_feature()),
            },
        )

    def _phrase_resume(self) -> tuple[str, float | None, str | None, dict[str, Any]]:
        text, dist, d, det = self._phrase_current()
        return "Position found. " + text, dist, d, det

    def _trigger_features(self) -> None:
        st = self.settings
        s = self._s
        v = max(self._speed(), 0.5)
        approach = self._approach_m()
        leg = self._leg
        lag = v * 0.5 * st.smooth_s  # the mean position trails the walker by half the window
        for i, f in enumerate(leg.features):
            ahead = f.s_m - s - lag
            if ahead > st.approach_max_m + 2.0:
                break
            if f.kind == "turn":
                k_now, k_app = self._rkey("turn", i), self._rkey("approach", i)
                if k_now not in self._told and -2.0 < ahead <= st.turn_now_m:
                    self._told.add(k_app)
                    self._say(
                        "turn",
                        Priority.TURN,
                        self._render_turn(i, f),
                        key=k_now,
                        # Said late it is wrong: past the turn point by more than this, the
                        # walker has turned or gone on (and off-route will say the way back).
                        valid=self._still(f.s_m + st.turn_late_m),
                    )
                    continue
                if k_app in self._told:
                    continue
                last = st.approach_last_m
                # Early enough that the warning ends before the turn is due.
                said = self._render_approach(f)()[0]
                dur = speech_duration_s(said, st.speech_words_per_s, st.speech_pause_s)
                lead = min(max(approach, st.turn_now_m + v * (dur + 0.5)), st.approach_max_m)
                if st.turn_now_m + 1.5 * v < ahead <= lead:
                    self._say(
                        "approach",
                        Priority.GUIDE,
                        self._render_approach(f),
                        key=k_app,
                        valid=self._still(f.s_m - max(st.turn_now_m + 1.2 * v, last)),
                    )
            elif f.kind == "door" and 0.5 < ahead <= st.door_ahead_m:
                if not any(g.kind == "turn" and abs(g.s_m - f.s_m) < 0.5 for g in leg.features):
                    self._say(
                        "door",
                        Priority.INFO,
                        self._render_door(f),
                        key=self._rkey("door", i),
                        valid=self._still(f.s_m - 0.3),
                    )
            elif f.kind == "stairs" and 0.5 < ahead <= st.stairs_ahead_m:
                self._say(
                    "stairs",
                    Priority.INFO,
                    self._render_stairs(f),
                    key=self._rkey("stairs", i),
                    valid=self._still(f.s_m),
                )
            elif f.kind == "landmark" and -2.0 < ahead <= st.landmark_lead_m:
                self._say(
                    "landmark",
                    Priority.INFO,
                    self._render_landmark(f),
                    key=self._rkey("landmark", i),
                    valid=self._still(f.s_m + 3.0),
                )
            elif f.kind == "transition":
                if ahead <= st.arrival_m and self._fits(st.arrival_std_m, stop=True):
                    self._waiting_level = f.to_level
                    self._say(
                        "transition",
                        Priority.URGENT,
                        self._render_transition(f),
                        key=self._rkey("transition"),
                    )
                elif ahead <= approach and st.turn_now_m + 1.5 * v < ahead:
                    self._say(
                        "approach",
                        Priority.GUIDE,
                        self._render_transition_ahead(f),
                        key=self._rkey("approach", i),
                        valid=self._still(f.s_m - 1.0),
                    )
            elif (
                f.kind == "arrival"
                and (ahead + lag <= st.arrival_m
                     or (ahead <= st.arrival_stopped_m and self._standing(st.arrival_stopped_s)))
                and self._fits(st.arrival_std_m, stop=True)
            ):  # fmt: skip
                self._arrived = True
                self._queue = [q for q in self._queue if q.kind in ("uncertain",)]
                name = self.destination_name
                self._say(
                    "arrival", Priority.URGENT, self._render_arrival(f), key=self._rkey("arrival")
                )
                self._pending_alerts.append(
                    ("arrival", {"destination": name, "node": f.node_id}, "info")
                )
        # Remaining distance at intervals: each time it falls below a multiple of the interval.
        rem = self._remaining()
        every = st.remaining_every_m
        if self._rem_next is None:
            self._rem_next = math.floor(rem / every) * every
        if rem < self._rem_next:
            while rem < self._rem_next:
                self._rem_next -= every
            if rem >= st.remaining_min_m:
                self._say(
                    "remaining",
                    Priority.LOW,
                    lambda: (
                        f"{say_distance(self._remaining(), *self._u())} to "
                        f"{self.destination_name}.",
                        self._remaining(),
                        None,
                        {"destination": self.destination_name},
                    ),
                    key=self._rkey("remaining", self._rem_next),
                    valid=self._still(s + 10.0),
                )

    def _render_turn(
        self, i: int, f: Feature
    ) -> Callable[[], tuple[str, float | None, str | None, dict[str, Any]]]:
        def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
            d = turn_direction(f.angle_rad)
            door = any(g.kind == "door" and abs(g.s_m - f.s_m) < 0.5 for g in self._leg.features)
            text = capitalise(turn_words(d)) + (", through the door" if door else "")
            dist2, g = self._next_action(after_m=f.s_m)
            next_turn = None
            if g is not None and g.kind == "turn" and dist2 <= self._approach_m() + 2.0:
                j = self._leg.features.index(g)
                next_turn = j
                self._told.add(self._rkey("approach", j))
                d2 = turn_direction(g.angle_rad)
                text += f", then in {say_distance(dist2, *self._u())}, {turn_words(d2)}."
            elif g is not None and g.kind == "arrival" and dist2 <= self._approach_m() + 2.0:
                text += "."  # arrival is said a few steps later
            else:
                text += ", then " + self._phrase_walk(after_m=f.s_m, mention_next=False) + "."
            return (
                text,
                max(0.0, f.s_m - self._s),
                d,
                {
                    "angle_deg": round(math.degrees(f.angle_rad)),
                    "turn_index": i,
                    "door": door,
                    "next_m": round(dist2, 1),
                    "next_turn_index": next_turn,
                },
            )

        return render

    def _render_approach(
        self, f: Feature
    ) -> Callable[[], tuple[str, float | None, str | None, dict[str, Any]]]:
        def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
            d = turn_direction(f.angle_rad)
            dist = f.s_m - self._s
            door = any(g.kind == "door" and abs(g.s_m - f.s_m) < 0.5 for g in self._leg.features)
            text = f"In {say_distance(dist, *self._u())}, {turn_words(d)}" + (
                ", through a door." if door else "."
            )
            return (
                text,
                dist,
                d,
                {
                    "angle_deg": round(math.degrees(f.angle_rad)),
                    "turn_index": self._leg.features.index(f),
                    "door": door,
                },
            )

        return render

    def _render_door(self, f: Feature) -> Render:
        def render() -> Said:
            d = f.s_m - self._s
            return f"Door ahead, {say_distance(d)}.", d, "forward", {"door": f.detail}

        return render

    def _render_landmark(self, f: Feature) -> Render:
        def render() -> Said:
            return (
                f"{f.name} on your {f.side}.",
                max(0.0, f.s_m - self._s),
                f.side,
                {"name": f.name, "node": f.node_id},
            )

        return render

    def _render_transition_ahead(self, f: Feature) -> Render:
        def render() -> Said:
            d = f.s_m - self._s
            return (
                f"In {say_distance(d, *self._u())}, the {f.detail}.",
                d,
                "forward",
                {"transition": f.detail, "to_level": f.to_level},
            )

        return render

    def _render_arrival(self, f: Feature) -> Render:
        name = self.destination_name

        def render() -> Said:
            return (
                f"You have arrived at {name}.",
                0.0,
                None,
                {"destination": name, "node": f.node_id},
            )

        return render

    def _render_stairs(
        self, f: Feature
    ) -> Callable[[], tuple[str, float | None, str | None, dict[str, Any]]]:
        def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
            dist = f.s_m - self._s
            way = f" {f.detail}" if f.detail else ""
            text = f"Steps ahead, {say_distance(dist)}: {f.steps} steps{way}."
            return text, dist, f.detail or "forward", {"steps": f.steps}

        return render

    def _render_transition(
        self, f: Feature
    ) -> Callable[[], tuple[str, float | None, str | None, dict[str, Any]]]:
        def render() -> tuple[str, float | None, str | None, dict[str, Any]]:
            if f.detail == "elevator":
                text = f"Take the elevator {f.side} to level {f.to_level}."
            else:
                steps = f", {f.steps} steps" if f.steps else ""
                text = f"Take the {f.detail} {f.side} to level {f.to_level}{steps}."
            return (
                text,
                0.0,
                f.side,
                {"transition": f.detail, "to_level": f.to_level, "steps": f.steps},
            )

        return render

    # ----------------------------------------------------------------- uncertain, stops

    def _while_uncertain(self, p: GuidancePose) -> list[GuidanceMessage | Alert]:
        st = self.settings
        out: list[GuidanceMessage | Alert] = []
        if not self._uncertain.active:
            self._uncertain = _Episode(True, p.t_s)
            self.uncertain_spans.append([p.t_s, math.inf])
            self._queue = [q for q in self._queue if q.kind in ("arrival",)]
            self._last_uncertain_msg = -math.inf
        if p.t_s - self._last_uncertain_msg >= st.uncertain_repeat_s:
            self._last_uncertain_msg = p.t_s
            self._say(
                "uncertain",
                Priority.URGENT,
                lambda: (
                    "Position uncertain, please stop.",
                    None,
                    None,
                    {"position_std_m": round(p.position_std_m, 2)},
                ),
                key=("uncertain", self._order),
            )
        if p.t_s - self._uncertain.since_s >= st.uncertain_alert_s:
            out += self._alert(
                "position_uncertain",
                {
                    "since_t": self._uncertain.since_s,
                    "xy_m": list(p.xy_m),
                    "position_std_m": round(p.position_std_m, 2),
                },
            )
        return out

    def _watch_stop(self, p: GuidancePose) -> list[GuidanceMessage | Alert]:
        st = self.settings
        a = self._stop_anchor
        if a is None or math.hypot(p.xy_m[0] - a[1], p.xy_m[1] - a[2]) > st.stop_radius_m:
            self._stop_anchor = (p.t_s, p.xy_m[0], p.xy_m[1])
            if self._stop_alerted:
                self._alert_active.discard("stopped")
            self._stop_alerted = False
            return []
        if self._stop_alerted or self._arrived or p.t_s - a[0] < st.stop_alert_s:
            return []
        far = math.inf
        for t in (self.route.destination,) if self.route is not None else self._targets:
            n = self.graph.nodes[t]
            far = min(far, math.hypot(p.xy_m[0] - n.xy_m[0], p.xy_m[1] - n.xy_m[1]))
        if far <= st.stop_far_m:
            return []
        self._stop_alerted = True
        return self._alert(
            "stopped",
            {
                "since_t": a[0],
                "stopped_s": round(p.t_s - a[0], 1),
                "xy_m": list(p.xy_m),
                "to_destination_m": round(far, 1),
            },
        )

    # ----------------------------------------------------------------- speech channel, alerts

    def _say(
        self,
        kind: InstructionKind,
        priority: Priority,
        render: Callable[[], tuple[str, float | None, str | None, dict[str, Any]]],
        key: tuple[Any, ...],
        valid: Callable[[], bool] | None = None,
    ) -> None:
        if key in self._told or any(q.key == key for q in self._queue):
            return
        self._order += 1
        self._queue.append(_Intent(key, kind, priority, render, valid or (lambda: True),
                                   self._order, self._tolerance_m(kind)))  # fmt: skip

    def _fits(self, tolerance_m: float, stop: bool = False) -> bool:
        """Whether the current pose is good enough for something of this tolerance: not
        flagged by its estimator, or flagged with a std within ``tolerance_m`` (``stop``: the
        arrival's or a floor change's, bounded from the last fix)."""
        return not self._flagged or 0.0 < (self._std_stop if stop else self._std) <= tolerance_m

    def _tolerance_m(self, kind: InstructionKind) -> float:
        """The largest 1-sigma with which a message of ``kind`` is said: a point instruction
        turn_std_m, the remaining distance uncertain_std_m, warnings and "position uncertain"
        any (they have their own margins), the rest approach_std_m."""
        st = self.settings
        if kind == "turn":
            return st.turn_std_m
        if kind in ("arrival", "transition"):
            return st.arrival_std_m
        if kind in ("uncertain", "off_route", "wrong_way", "rerouted"):
            return math.inf
        if kind == "remaining":
            return st.uncertain_std_m
        return st.approach_std_m

    def _room_m(self) -> float:
        """How far the walker can go before the next turn, floor change or arrival must be
        announced (what a low-priority message must fit into)."""
        if self.route is None or self._waiting_level is not None:
            return math.inf
        st = self.settings
        approach = self._approach_m()
        room = math.inf
        for i, f in enumerate(self._leg.features):
            ahead = f.s_m - self._s
            if f.kind == "turn":
                if self._rkey("approach", i) not in self._told and ahead > approach:
                    room = min(room, ahead - approach)
                elif self._rkey("turn", i) not in self._told:
                    room = min(room, ahead - st.turn_now_m)
            elif f.kind in ("arrival", "transition"):
                room = min(room, ahead - st.arrival_m)
        return room

    def _flush(self) -> list[GuidanceMessage | Alert]:
        out: list[GuidanceMessage | Alert] = []
        for kind, payload, sev in self._pending_alerts:
            out += self._alert(kind, payload, sev)
        self._pending_alerts.clear()
        if self._now < self._busy_until:
            return out
        self._queue = [q for q in self._queue if q.valid() and q.key not in self._told]
        v = max(self._speed(), 0.5)
        for q in sorted(self._queue, key=lambda q: (-q.priority, q.order)):
            if not self._fits(q.max_std_m, q.kind in ("arrival", "transition")):
                continue  # not while the position is this uncertain; it waits while valid
            text, dist, direction, details = q.render()
            dur = speech_duration_s(
                text, self.settings.speech_words_per_s, self.settings.speech_pause_s
            )
            if q.priority < Priority.GUIDE and v * dur + 0.5 > self._room_m():
                continue
            self._queue.remove(q)
            self._told.add(q.key)
            out.append(self._now_message(q.kind, q.priority, text, dist, direction, details,
                                         dur))  # fmt: skip
            break
        return out

    def _now_message(
        self,
        kind: InstructionKind,
        priority: Priority,
        text: str,
        dist: float | None,
        direction: str | None,
        details: dict[str, Any],
        duration: float | None = None,
    ) -> GuidanceMessage:
        dur = (
            duration
            if duration is not None
            else speech_duration_s(
                text, self.settings.speech_words_per_s, self.settings.speech_pause_s
            )
        )
        vib = KIND_VIBRATION[kind]
        if vib == "(direction)":
            vib = direction_vibration(direction)
        det = dict(details)
        if dist is not None:
            det.setdefault("said_m", _said(dist))
            if self.profile.speak_steps:
                det.setdefault("steps", round(dist / max(self.profile.step_length_m, 0.1)))
        m = GuidanceMessage(self._now, kind, text, vib, priority, dur, dist, direction, det,
                            self._seq)  # fmt: skip
        self._seq += 1
        self._busy_until = self._now + dur
        self.messages.append(m)
        return m

    def _alert(
        self, kind: AlertKind, payload: dict[str, Any], severity: str = "warning"
    ) -> list[GuidanceMessage | Alert]:
        """Raise ``kind`` unless it is already active or was raised within alert_repeat_s."""
        if kind in self._alert_active:
            return []
        last = self._alert_last.get(kind)
        if last is not None and self._now - last < self.settings.alert_repeat_s:
            return []
        self._alert_last[kind] = self._now
        if kind not in ("arrival", "device_online"):
            self._alert_active.add(kind)
        a = Alert(self._now, kind, payload, severity)  # type: ignore[arg-type]
        self.alerts.append(a)
        return [a]


def _cov_of(diagnostics: Mapping[str, float]) -> tuple[float, float, float] | None:
    """(P_xx, P_xy, P_yy) m² from a pose's diagnostics keys ``position_var_xx_m2``,
    ``position_cov_xy_m2``, ``position_var_yy_m2`` (None unless all three are there)."""
    keys = ("position_var_xx_m2", "position_cov_xy_m2", "position_var_yy_m2")
    if not all(k in diagnostics for k in keys):
        return None
    xx, xy, yy = (float(diagnostics[k]) for k in keys)
    return xx, xy, yy


def _turn_index(nxt: tuple[int, Feature] | None) -> int | None:
    return nxt[0] if nxt is not None and nxt[1].kind == "turn" else None


def _said(d: float) -> int:
    from app.guidance.messages import round_spoken_m

    return round_spoken_m(d)


def walk_poses(
    t_s: Sequence[float] | np.ndarray,
    xy_m: Sequence[Sequence[float]] | np.ndarray,
    level: int | None = None,
) -> list[GuidancePose]:
    """Poses from times and positions (a track, or a simulator's truth), for replay and tests."""
    xy = np.asarray(xy_m, dtype=np.float64)
    return [GuidancePose(float(t), (float(xy[i, 0]), float(xy[i, 1])), level=level)
            for i, t in enumerate(np.asarray(t_s, dtype=np.float64))]  # fmt: skip
