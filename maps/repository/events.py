"""Events: alerts and notes raised in sessions, and their acknowledgement.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from maps.models import (
    EVENT_SEVERITIES,
    Event,
    utcnow,
)
from maps.repository._common import _check_choice, _check_finite, _get, _paged, _where_given
from maps.repository.sessions import get_session
from maps.repository.walkers import _linked_only, get_walker


def add_event(
    db: Session,
    kind: str,
    *,
    session_id: int | None = None,
    walker_id: int | None = None,
    severity: str = "info",
    t_s: float | None = None,
    payload: Mapping[str, Any] | None = None,
    created_at: dt.datetime | None = None,
) -> Event:
    """Record an event; ``walker_id`` defaults to the session's walker."""
    _check_choice("severity", severity, EVENT_SEVERITIES)
    _check_finite("t_s", t_s)
    if session_id is not None:
        s = get_session(db, session_id)
        if walker_id is None:
            walker_id = s.walker_id
    if walker_id is not None:
        get_walker(db, walker_id)
    e = Event(
        kind=kind,
        session_id=session_id,
        walker_id=walker_id,
        severity=severity,
        t_s=t_s,
        payload=dict(payload or {}),
        created_at=created_at or utcnow(),
    )
    db.add(e)
    db.flush()
    return e


def get_event(db: Session, event_id: int) -> Event:
    return _get(db, Event, event_id, "event_id")


def find_event(db: Session, event_id: int) -> Event | None:
    return db.get(Event, event_id)


def list_events(
    db: Session,
    *,
    caregiver_id: int | None = None,
    session_id: int | None = None,
    walker_id: int | None = None,
    kind: str | None = None,
    severity: str | None = None,
    since: dt.datetime | None = None,
    unacknowledged: bool = False,
    limit: int = 100,
    offset: int = 0,
) -> list[Event]:
    """Events, newest first; ``caregiver_id`` keeps only those of that caregiver's walkers."""
    q = _where_given(
        _linked_only(select(Event), Event.walker_id, caregiver_id),
        (Event.session_id, session_id),
        (Event.walker_id, walker_id),
        (Event.kind, kind),
        (Event.severity, severity),
    )
    if since is not None:
        q = q.where(Event.created_at >= since)
    if unacknowledged:
        q = q.where(Event.acknowledged_at.is_(None))
    q = q.order_by(Event.created_at.desc(), Event.id.desc())
    return _paged(db, q, limit, offset)


def acknowledge_event(
    db: Session, event: Event, user_id: int, now: dt.datetime | None = None
) -> Event:
    if event.acknowledged_at is None:
        event.acknowledged_at = now or utcnow()
        event.acknowledged_by_id = user_id
        db.flush()
    return event
