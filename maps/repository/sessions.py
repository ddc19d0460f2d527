"""Walk sessions: created, listed, their status, their worker's saved state.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable, Mapping
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from maps.errors import InvalidError, NotFoundError
from maps.models import (
    SESSION_KINDS,
    SESSION_STATUSES,
    Event,
    RawChunk,
    TrackChunk,
    WalkSession,
    utcnow,
)
from maps.repository._common import _check_choice, _forget, _get, _paged, _where_given
from maps.repository.buildings import get_building, get_floor
from maps.repository.devices import get_device
from maps.repository.routes import get_node
from maps.repository.users import get_user
from maps.repository.walkers import _linked_only, get_walker


def create_session(
    db: Session,
    *,
    kind: str = "navigation",
    device_id: int | None = None,
    walker_id: int | None = None,
    user_id: int | None = None,
    building_id: int | None = None,
    floor_id: int | None = None,
    destination_node_id: int | None = None,
    meta: Mapping[str, Any] | None = None,
    started_at: dt.datetime | None = None,
) -> WalkSession:
    """A new session; ``walker_id`` defaults to the device's walker."""
    _check_choice("kind", kind, SESSION_KINDS)
    if device_id is not None:
        device = get_device(db, device_id)
        if walker_id is None:
            walker_id = device.walker_id
    if walker_id is not None:
        get_walker(db, walker_id)
    if user_id is not None:
        get_user(db, user_id)
    if building_id is not None:
        get_building(db, building_id)
    if floor_id is not None:
        floor = get_floor(db, floor_id)
        if building_id is not None and floor.building_id != building_id:
            raise InvalidError("floor_id", f"floor {floor_id} is not in building {building_id}")
        building_id = floor.building_id
    if destination_node_id is not None:
        get_node(db, destination_node_id)
    now = started_at or utcnow()
    s = WalkSession(
        kind=kind,
        status="active",
        device_id=device_id,
        walker_id=walker_id,
        user_id=user_id,
        building_id=building_id,
        floor_id=floor_id,
        destination_node_id=destination_node_id,
        meta=dict(meta or {}),
        started_at=now,
        last_activity_at=now,
    )
    db.add(s)
    db.flush()
    return s


def get_session(db: Session, session_id: int) -> WalkSession:
    return _get(db, WalkSession, session_id, "session_id")


def find_session(db: Session, session_id: int) -> WalkSession | None:
    return db.get(WalkSession, session_id)


def set_session_meta(db: Session, session: WalkSession, key: str, value: Any) -> WalkSession:
    """Set one key of the session's meta (a new dict, so the JSON column sees the change)."""
    session.meta = {**(session.meta or {}), key: value}
    db.flush()
    return session


def delete_session(db: Session, session_id: int) -> None:
    """Delete a session with its raw chunks, track and events."""
    db.delete(get_session(db, session_id))
    db.flush()
    _forget(db, RawChunk, TrackChunk, Event)


def list_sessions(
    db: Session,
    *,
    caregiver_id: int | None = None,
    kinds: Iterable[str] | None = None,
    walker_id: int | None = None,
    device_id: int | None = None,
    status: str | None = None,
    limit: int = 100,
    offset: int = 0,
) -> list[WalkSession]:
    """Sessions, newest first; ``caregiver_id`` keeps only those of that caregiver's walkers."""
    q = _linked_only(select(WalkSession), WalkSession.walker_id, caregiver_id)
    if kinds is not None:
        q = q.where(WalkSession.kind.in_(list(kinds)))
    q = _where_given(
        q,
        (WalkSession.walker_id, walker_id),
        (WalkSession.device_id, device_id),
        (WalkSession.status, status),
    )
    q = q.order_by(WalkSession.started_at.desc(), WalkSession.id.desc())
    return _paged(db, q, limit, offset)


def set_session_status(
    db: Session, session: WalkSession, status: str, now: dt.datetime | None = None
) -> WalkSession:
    """Move a session to active, paused, ended or timed_out (an ended one stays ended)."""
    _check_choice("status", status, SESSION_STATUSES)
    if session.status in {"ended", "timed_out"} and status in {"active", "paused"}:
        raise InvalidError("status", f"session {session.id} has {session.status}; start a new one")
    now = now or utcnow()
    session.status = status
    session.last_activity_at = now
    if status in {"ended", "timed_out"} and session.ended_at is None:
        session.ended_at = now
    db.flush()
    return session


def touch_session(db: Session, session: WalkSession, now: dt.datetime | None = None) -> None:
    session.last_activity_at = now or utcnow()
    db.flush()


def idle_sessions(db: Session, silent_since: dt.datetime) -> list[WalkSession]:
    """Active or paused sessions with no activity since ``silent_since`` (for timeouts)."""
    return list(
        db.scalars(
            select(WalkSession)
            .where(
                WalkSession.status.in_(["active", "paused"]),
                WalkSession.last_activity_at < silent_since,
            )
            .order_by(WalkSession.id)
        )
    )


def save_worker_state(db: Session, session: WalkSession, state: bytes, seq: int) -> None:
    """Snapshot of the session's estimator worker after processing batch ``seq``."""
    session.worker_state = state
    session.worker_state_seq = seq
    db.flush()


def save_worker_state_by_id(db: Session, session_id: int, state: bytes, seq: int) -> None:
    """:func:`save_worker_state` by the session's id, in one UPDATE: live ingest stores a
    snapshot every few seconds per session, and loading the session first read back the
    previous snapshot (up to some 100 kB for a fused session) only to replace it."""
    r = db.execute(update(WalkSession).where(WalkSession.id == session_id)
                   .values(worker_state=state, worker_state_seq=seq))  # fmt: skip
    if r.rowcount == 0:  # type: ignore[attr-defined]
        raise NotFoundError("session_id", f"no session with id {session_id}")
