"""The caregiver's view (also an admin's): the floor, and for each walker they may see the live
position with heading and uncertainty, the trail, planned route, next instruction, connection
status and alerts; follow one walker or all; switch floors; replay past sessions.

Everything is drawn into this client's own scene and GUI (``ClientHandle.scene``/``.gui``), and
only for the walkers ``maps.repository`` links to this caregiver (app/api/policy.py's rule).
"""

from __future__ import annotations

import math
import os
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from maps import repository as repo
from web.floorview import (
    FloorGeometry,
    circle_segments,
    draw_floor,
    floor_options,
    load_floor,
    polyline_segments,
    top_down,
    walker_rgb,
)
from web.pose_shown import pose_shown
from web.replay import Replay
from web.trail import TrailLine

if TYPE_CHECKING:
    from web.dashboard import Dashboard, Viewer

ALL = "All walkers"
STATUS_MARK = {"live": "● LIVE", "stale": "◌ STALE", "offline": "○ OFFLINE"}  # no emoji font needed
UNCERTAIN_RGB = (140, 140, 140)  # an uncertain pose's marker: grey and hollow (wireframe)
HEADING_STEP_RAD = math.radians(2.0)  # the heading line is turned when it moved this much
FOLLOW_SPAN_M = 20.0  # a followed walker's view: this many metres across
# Bench-only: scene parts left hidden, comma-separated (plan, edges, nodes, node_labels, markers,
# sigma, trails, labels, routes), to measure what each costs a software-WebGL frame
# (bench/dashboard.py: the server inherits its environment). Empty in use.
OMIT = frozenset(os.environ.get("LODESTONE_DASHBOARD_OMIT", "").split(",")) - {""}
FOLLOW_SLACK_M = 4.0  # … recentred once the walker is this far from its centre


def _rank(s: Any) -> tuple[bool, float, int]:
    """Which of a walker's sessions to show: a running one first, then the most recent."""
    running = s.status not in {"disconnected", "ended", "timed_out"}
    return (running, max(s.pose_wall_s, s.status_wall_s), s.session_id)


def updated(pose: dict[str, Any]) -> str:
    """When the server published the pose shown, local time to 0.1 s (" · updated 14:03:21.4"):
    a caregiver sees how fresh it is, and bench/dashboard.py reads how far the browser is behind
    the live position from it."""
    t = pose.get("published_unix_s")
    if not isinstance(t, int | float) or not math.isfinite(t):
        return ""
    tenths = round(t * 10.0)  # rounded first: never "…:60.0"
    lt = time.localtime(tenths // 10)
    return f" · updated {lt.tm_hour:02d}:{lt.tm_min:02d}:{lt.tm_sec:02d}.{tenths % 10}"


class WalkerGlyph:
    """One walker's marker, heading, uncertainty circle, trail, route and label.

    The marker, heading and circle hang under one frame at the walker's place (the heading
    under a sub-frame turned by it), so that a move is a transform update (and the label's
    place), not new line geometry, which a browser rendering WebGL on the CPU rebuilt per frame
    and walker (bench/dashboard.py). The circle is redrawn only when the 1σ changes by 5 % or
    more, the trail only when it has changed (a point every ``TRAIL_STEP_M``)."""

    def __init__(self, scene: viser.SceneApi, root: str, name: str, rgb: tuple[int, int, int],
                 label_below: bool = False, trail_points: int = 600,
                 trail_chunk_points: int = 32):  # fmt: skip
        self.rgb = rgb
        self.frame = scene.add_frame(root, show_axes=False)
        self.turn = scene.add_frame(f"{root}/turn", show_axes=False)
        self.body = scene.add_icosphere(f"{root}/body", radius=0.8, color=rgb,
                                        position=(0, 0, 0.2), cast_shadow=False)  # fmt: skip
        self.heading = scene.add_line_segments(
            f"{root}/turn/heading",
            np.array([[[0.0, 0.0, 0.3], [2.5, 0.0, 0.3]]], np.float32),
            colors=rgb,
            thickness=6.0,
            thickness_units="screen",
        )
        self.sigma_m = 1.0
        self.sigma = scene.add_line_segments(
            f"{root}/sigma",
            circle_segments(0, 0, 1.0),
            colors=rgb,
            thickness=2.0,
            thickness_units="screen",
        )
        self.trail = TrailLine(scene, f"{root}-trail", rgb, trail_points, trail_chunk_points)
        self.route = scene.add_line_segments(
            f"{root}-route",
            polyline_segments([]),
            colors=(250, 170, 0),
            thickness=5.0,
            thickness_units="screen",
            visible=False,
        )
        # (a replay's label below its marker, a live walker's above: never drawn over each other)
        # (outside the frame: viser drew no label at all once one hung under a moving frame)
        self.label = scene.add_label(
            f"{root}-label",
            name,
            position=(0, 0, 1.0),
            font_screen_scale=1.4,
            anchor="top-center" if label_below else "bottom-center",
        )
        self.label_dy = -1.0 if label_below else 1.0
        self.handles = [self.frame, self.route, self.label]
        self.heading_rad = math.nan  # as drawn

    def show(self, x: float, y: float, heading: float, std_m: float | None,
             trail: list[tuple[float, float]] | np.ndarray, label: str,
             uncertain: bool = False) -> None:  # fmt: skip
        """Draw the walker at (x, y) m; an ``uncertain`` pose grey and hollow, and without a
        1σ circle when ``std_m`` is None (not known)."""
        self.frame.position = (x, y, 0.0)
        heading = heading if math.isfinite(heading) else 0.0
        if not abs(heading - self.heading_rad) < HEADING_STEP_RAD:  # (nan: never drawn)
            self.turn.wxyz = (math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2))
            self.heading_rad = heading
        self.body.color = UNCERTAIN_RGB if uncertain else self.rgb  # (unchanged: not sent)
        self.body.wireframe = uncertain
        self.sigma.visible = std_m is not None
        r = max(std_m if std_m is not None else self.sigma_m, 0.05)  # 1σ, isotropic
        if abs(r - self.sigma_m) >= 0.05 * self.sigma_m:
            self.sigma.points = circle_segments(0, 0, r)
            self.sigma_m = r
        self.label.position = (x, y + self.label_dy, 1.0)
        self.label.text = label
        self.trail.update(trail)  # only what is new is sent (web/trail.py)
        self.trail.set_visible("trails" not in OMIT)
        self.frame.visible = True
        self.label.visible = "labels" not in OMIT
        if OMIT:
            self.body.visible = self.heading.visible = "markers" not in OMIT
            self.sigma.visible = self.sigma.visible and "sigma" not in OMIT

    def set_route(self, route_m: list[list[float]] | None) -> None:
        if route_m:
            self.route.points = polyline_segments([(p[0], p[1]) for p in route_m], z=0.03)
        self.route.visible = bool(route_m) and "routes" not in OMIT

    def hide(self) -> None:
        for h in self.handles:
            h.visible = False
        self.trail.set_visible(False)

    def remove(self) -> None:
        for h in self.handles:
            h.remove()
        self.trail.clear()


class CaregiverView:
    def __init__(self, dashboard: Dashboard, client: viser.ClientHandle, viewer: Viewer) -> None:
        self.d, self.client, self.viewer = dashboard, client, viewer
        self.lock = threading.Lock()
        with dashboard.session_factory() as db:
            cid = None if viewer.role == "admin" else viewer.user_id
            self.walkers = {w.id: w.name for w in repo.list_walkers(db, caregiver_id=cid)}
            sessions = repo.list_sessions(db, caregiver_id=cid, kinds=["navigation"], limit=200) \
                if viewer.role != "admin" else repo.list_sessions(db, limit=200)  # fmt: skip
            sessions = [s for s in sessions if s.walker_id in self.walkers]
            floors = self._floors(db, sessions)
            self.past = [(f"#{s.id} {self.walkers[s.walker_id or 0]} "
                          f"{s.started_at:%d %b %H:%M} ({s.status})", s.id)
                         for s in sessions if s.status in {"ended", "timed_out"}]  # fmt: skip
            self.floor_choices = floors
            self.floor: FloorGeometry | None = (
                load_floor(db, floors[0][1], dashboard.plan_reader) if floors else None
            )
            alerts = repo.list_events(db, caregiver_id=cid, limit=5) if cid is not None \
                else repo.list_events(db, limit=5)  # fmt: skip
            self.stored_alerts = [f"{e.created_at:%H:%M} {self.walkers.get(e.walker_id or 0, '?')}"
                                  f": {e.kind.replace('_', ' ')}" for e in alerts]  # fmt: skip
        self.glyphs: dict[int, WalkerGlyph] = {}
        self.floor_handles: list[Any] = []
        self.versions: dict[int, int] = {}
        self.follow = ALL
        self.follow_center: tuple[float, float] | None = None  # the followed view's centre, m
        self.fitted = False
        self.last_text = ""
        self._build_gui()
        self._draw_floor()
        self.replay = Replay(self, client)

    def _floors(self, db: Any, sessions: list[Any]) -> list[tuple[str, int]]:
        """The floors of the buildings this caregiver's walkers use (or, for none, all)."""
        floor_ids = {s.floor_id for s in sessions if s.floor_id is not None}
        return floor_options(db, floor_ids or None)

    # -- GUI -------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.client.gui
        role = "caregiver" if self.viewer.role == "caregiver" else self.viewer.role
        gui.add_markdown(f"## Lodestone\nLogged in as **{self.viewer.username}** ({role}) · "
                         f"[log out](/dashboard/logout)")  # fmt: skip
        names = [ALL, *self.walkers.values()]
        self.gui_follow = gui.add_dropdown("Follow", tuple(names), initial_value=ALL)
        labels = [name for name, _ in self.floor_choices] or ["(no floor)"]
        self.gui_floor = gui.add_dropdown("Floor", tuple(labels), initial_value=labels[0])
        self.gui_where = gui.add_markdown(self.floor.label if self.floor else "")
        self.gui_walkers = gui.add_markdown(
            "### Walkers\n"
            + ("_no walkers are linked to you_" if not self.walkers else "_waiting for data…_")
        )
        self.gui_alerts = gui.add_markdown(self._alerts_md([]))

        @self.gui_follow.on_update
        def _(_: Any) -> None:
            self.follow = self.gui_follow.value
            self.follow_center = None  # centred on the next frame
            if self.follow == ALL and self.floor is not None:
                top_down(self.client, self.floor)

        @self.gui_floor.on_update
        def _(_: Any) -> None:
            fid = dict(self.floor_choices).get(self.gui_floor.value)
            if fid is None:
                return
            with self.d.session_factory() as db:
                self.floor = load_floor(db, fid, self.d.plan_reader)
            self._draw_floor()

    def _alerts_md(self, live: list[str]) -> str:
        items = live + self.stored_alerts
        body = "\n".join(f"- {a}" for a in items[:6]) if items else "_none_"
        return f"### Alerts\n{body}"

    def _draw_floor(self) -> None:
        for h in self.floor_handles:
            h.remove()
        self.floor_handles = []
        if self.floor is None:
            return
        self.gui_where.content = self.floor.label
        ppm, self.fitted = top_down(self.client, self.floor)
        self.follow_center = None  # (the camera now shows the whole floor)
        with self.client.atomic():
            self.floor_handles = draw_floor(self.client.scene, self.floor, node_labels=True,
                                            px_per_m=ppm)  # fmt: skip
            for h in self.floor_handles if OMIT else []:
                part = h.name.rsplit("/", 1)[-1]
                part = {"label": "node_labels", "plan": "plan", "edges": "edges"}.get(part, "nodes")
                if part in OMIT:
                    h.visible = False
        self.versions.clear()

    # -- per frame -------------------------------------------------------------------------
    def frame(self, now_s: float) -> None:
        if not self.fitted and self.follow == ALL and self.client.camera.update_timestamp:
            self._draw_floor()  # the canvas size is known only now: fit the floor to it
        if self.replay.playing_or_shown():
            self.replay.frame(now_s)
        mine = [s for s in self.d.snapshot() if s.walker_id in self.walkers]
        latest: dict[int, Any] = {}
        for s in mine:  # one session per walker: the newest with a pose
            cur = latest.get(s.walker_id or 0)
            if cur is None or _rank(s) > _rank(cur):
                latest[s.walker_id or 0] = s
        lines, live_alerts = [], []
        changed = False
        with self.client.atomic():
            for i, wid in enumerate(sorted(self.walkers)):
                name = self.walkers[wid]
                s = latest.get(wid)  # type: ignore[assignment]
                if s is None:
                    lines.append(f"- **{name}** — ⚫ OFFLINE — no session")
                    if wid in self.glyphs:
                        self.glyphs[wid].hide()
                    continue
                conn = s.connection(now_s)
                where, instr = "", ""
                pose = s.pose
                shown = pose_shown(pose) if pose is not None else None
                if pose is not None and shown is not None:
                    where = f"{shown.describe()}{updated(pose)}"
                if s.instruction:
                    instr = f"<br>next: “{s.instruction}”"
                lines.append(f"- **{name}** — {STATUS_MARK[conn]}{where}{instr}")
                live_alerts += [f"{name}: {a}" for a in reversed(s.alerts or [])]
                on_floor = self.floor is not None and (s.floor_id in (None, self.floor.floor_id))
                if shown is None or shown.xy_m is None or not on_floor:  # unknown: no marker
                    if wid in self.glyphs:
                        self.glyphs[wid].hide()
                    continue
                if self.versions.get(wid) == s.version and wid in self.glyphs:
                    continue
                self.versions[wid] = s.version
                changed = True
                g = self.glyphs.get(wid)
                if g is None:
                    g = self.glyphs[wid] = WalkerGlyph(self.client.scene, f"/walkers/w{wid}",
                                                       name, walker_rgb(i))  # fmt: skip
                x, y = shown.xy_m
                with self.d.lock:
                    trail = list(s.trail or [])
                tag = " · position uncertain" if shown.uncertain else ""
                g.show(x, y, shown.heading_rad, shown.std_m, trail, f"{name} · {conn}{tag}",
                       uncertain=shown.uncertain)  # fmt: skip
                g.set_route(s.route_m)
                c = self.follow_center
                if self.follow == name and self.floor is not None and (
                        c is None or math.dist(c, (x, y)) > FOLLOW_SLACK_M):  # fmt: skip
                    # recentred only when the walker has left the middle of the view: a camera
                    # move every frame was 3 messages each way and a re-laid-out page
                    top_down(self.client, self.floor, center=(x, y), span_m=FOLLOW_SPAN_M)
                    self.follow_center = (x, y)
            text = "### Walkers\n" + ("\n".join(lines) if lines else "_no walkers_")
            if text != self.last_text:
                self.gui_walkers.content = text
                self.gui_alerts.content = self._alerts_md(live_alerts)
                self.last_text = text
        del changed

    def close(self) -> None:
        self.replay.stop()
