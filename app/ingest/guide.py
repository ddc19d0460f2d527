"""Guidance wired into ingest: a session started with a destination gets a
:class:`app.guidance.GuidanceSession`, fed the session's floor-frame poses as the worker makes
them. Its messages go to the live bus (``session:<id>:guidance``; the connection holding the
session forwards them to the device); its alerts are stored as events (``repo.add_event``) and
published on ``session:<id>:event``.

One :class:`SessionGuide` per session and server process, kept by the hub across reconnects
(a device that reconnects is not told its route from the start again). After a server restart
guidance begins afresh from the walker's current position: the start instruction is said again
and message ``seq`` counts from 0 again (the guidance state is not snapshotted).
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import TYPE_CHECKING, Any

from sqlalchemy.orm import Session

from app.guidance import Alert, GuidanceMessage, GuidancePose, GuidanceSession
from app.live import event_channel, guidance_channel
from maps import repository as repo
from maps.routing import BuildingGraph

if TYPE_CHECKING:
    from app.ingest.hub import Hub

log = logging.getLogger("lodestone.guidance")

SEVERITY = {"info": "info", "warning": "warning", "critical": "alert"}
"""Guidance alert severity → stored event severity (``maps.models.EVENT_SEVERITIES``)."""


def load_guidance(db: Session, session_id: int) -> tuple[GuidanceSession, int | None] | None:
    """The guidance of a session (None without a destination or for a survey/upload), and the
    level of the session's floor."""
    s = repo.get_session(db, session_id)
    if s.destination_node_id is None or s.kind != "navigation" or s.floor_id is None:
        return None
    floor = repo.get_floor(db, s.floor_id)
    building_id = s.building_id if s.building_id is not None else floor.building_id
    levels = {f.id: f.level for f in repo.list_floors(db, building_id)}
    graph = BuildingGraph.from_records(
        levels,
        repo.list_nodes(db, building_id=building_id),
        repo.list_edges(db, building_id),
    )
    profile: dict[str, Any] = {}
    if s.walker_id is not None:
        profile = dict(repo.get_walker(db, s.walker_id).profile or {})
    return GuidanceSession(graph, str(s.destination_node_id), profile), floor.level


class SessionGuide:
    """One session's guidance: fed poses in order, serialised with repeat requests."""

    def __init__(self, hub: Hub, session_id: int, session: GuidanceSession,
                 level: int | None) -> None:  # fmt: skip
        self.hub = hub
        self.session_id = session_id
        self.session = session
        self.level = level
        self.lock = asyncio.Lock()
        self.last_t_s: float | None = None
        self.sent = 0
        self.events = 0

    async def on_pose(self, msg: dict[str, Any]) -> None:
        """A floor-frame pose message (the worker's ``pose``) into guidance."""
        if msg.get("position_m") is None:
            return  # a fused session not placed yet (an unknown start): nowhere to guide from
        x, y = float(msg["position_m"][0]), float(msg["position_m"][1])
        t = float(msg["t_s"])
        raw = msg.get("position_std_m")
        # No figure (JSON null: a non-finite std) is no confidence, not perfect confidence.
        std = float(raw) if raw is not None else math.inf
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(t)):
            return
        # The estimator's own uncertain flag, when the pose carries one (the fused estimator's),
        # and the walking direction from the IMU's own track (a fused session's; null standing).
        h = msg.get("travel_heading_rad")
        travel = float(h) if h is not None and math.isfinite(float(h)) else None
        pose = GuidancePose(t, (x, y), None, std if math.isfinite(std) else math.inf,
                            bool(msg.get("uncertain", False)), self.level,
                            travel_heading_rad=travel, position_cov_m2=_cov(msg),
                            unconfirmed=bool(msg.get("unconfirmed", False)))  # fmt: skip
        async with self.lock:
            if self.last_t_s is not None and t <= self.last_t_s:
                return
            self.last_t_s = t
            items = await self.hub.compute(self.session.update, pose)
            await self._emit(items)

    async def repeat(self) -> int:
        """The device asked to hear the current instruction again; the messages sent."""
        async with self.lock:
            items = await self.hub.compute(self.session.repeat, self.last_t_s)
            await self._emit(items)
        return sum(1 for m in items if isinstance(m, GuidanceMessage))

    async def _emit(self, items: list[GuidanceMessage | Alert]) -> None:
        sid = self.session_id
        for m in items:
            if isinstance(m, GuidanceMessage):
                out = {**m.to_json(), "session_id": sid}
                await self.hub.bus.publish(guidance_channel(sid), out)
                self.sent += 1
                continue
            payload = _jsonable(m.payload)
            severity = SEVERITY.get(m.severity, "warning")
            kind, t_s = str(m.kind), float(m.t_s)

            def store(db: Session, kind: str = kind, severity: str = severity,
                      t_s: float = t_s, payload: dict[str, Any] = payload) -> int:  # fmt: skip
                return repo.add_event(db, kind, session_id=sid, severity=severity, t_s=t_s,
                                      payload=payload).id  # fmt: skip

            try:
                eid = await self.hub.write_retrying(store)
            except Exception:  # an event must never stop the session's worker
                log.exception("session %s: alert %s not stored", sid, kind)
                continue
            self.events += 1
            await self.hub.bus.publish(event_channel(sid), {
                "type": "event", "kind": kind, "session_id": sid, "event_id": eid,
                "severity": severity, "t_s": t_s, "payload": payload,
            })  # fmt: skip


def _jsonable(v: Any) -> Any:
    """Plain JSON types (numpy scalars become floats and ints; non-finite floats None)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, int):
        return int(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if math.isfinite(f) else None


def _cov(msg: dict[str, Any]) -> tuple[float, float, float] | None:
    """A pose message's ``position_cov_m2`` [P_xx, P_xy, P_yy] m² (the fused estimator's), or
    None where it has none or it is not a finite, positive semi-definite covariance."""
    c = msg.get("position_cov_m2")
    if not isinstance(c, (list, tuple)) or len(c) != 3:
        return None
    try:
        xx, xy, yy = (float(v) for v in c)
    except (TypeError, ValueError):
        return None
    ok = all(math.isfinite(v) for v in (xx, xy, yy)) and xx >= 0 and yy >= 0 and xy * xy <= xx * yy
    return (xx, xy, yy) if ok else None
