"""Retention (issue 9): raw samples, tracks and events older than their ages are purged; maps,
their versions, sessions, users and devices are kept.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from maps.models import (
    Event,
    RawChunk,
    TrackChunk,
    WalkSession,
)
from maps.repository._common import _forget

RETIRED_STATUSES = ("ended", "timed_out")


@dataclass(frozen=True)
class PurgeCounts:
    """Rows purged (or, in a dry run, that would be) per table."""

    raw_chunks: int = 0
    track_chunks: int = 0
    events: int = 0

    def __add__(self, other: PurgeCounts) -> PurgeCounts:
        return PurgeCounts(
            self.raw_chunks + other.raw_chunks,
            self.track_chunks + other.track_chunks,
            self.events + other.events,
        )

    @property
    def total(self) -> int:
        return self.raw_chunks + self.track_chunks + self.events


def _at_rest(cutoff: dt.datetime) -> Any:
    """Sessions whose chunks may go: ended, timed out, or silent since before ``cutoff`` (a live
    session keeps its raw chunks, which its resume replays after the snapshot)."""
    return select(WalkSession.id).where(
        WalkSession.status.in_(RETIRED_STATUSES) | (WalkSession.last_activity_at < cutoff)
    )


def _retention(
    raw_before: dt.datetime | None,
    tracks_before: dt.datetime | None,
    events_before: dt.datetime | None,
) -> tuple[tuple[Any, Any, dt.datetime | None, bool], ...]:
    """(table, the column its age is measured by, cutoff, only of sessions at rest), in the
    order of :class:`PurgeCounts`."""
    return (
        (RawChunk, RawChunk.received_at, raw_before, True),
        (TrackChunk, TrackChunk.created_at, tracks_before, True),
        (Event, Event.created_at, events_before, False))  # fmt: skip


def _expired(q: Any, model: Any, when: Any, cutoff: dt.datetime, chunk: bool) -> Any:
    """``q`` kept to the rows of ``model`` older than ``cutoff`` (chunks: of sessions at rest)."""
    q = q.where(when < cutoff)
    return q.where(model.session_id.in_(_at_rest(cutoff))) if chunk else q


def _expired_ids(db: Session, model: Any, when: Any, cutoff: dt.datetime, limit: int | None,
                 chunk: bool) -> list[int]:  # fmt: skip
    q = _expired(select(model.id), model, when, cutoff, chunk).order_by(model.id)
    if limit is not None:
        q = q.limit(limit)
    return list(db.scalars(q))


def count_expired(
    db: Session,
    *,
    raw_before: dt.datetime | None,
    tracks_before: dt.datetime | None,
    events_before: dt.datetime | None,
) -> PurgeCounts:
    """What :func:`purge_expired` would delete (``None``: that table is kept forever)."""

    def n(model: Any, when: Any, cutoff: dt.datetime | None, chunk: bool) -> int:
        if cutoff is None:
            return 0
        q = _expired(select(func.count()).select_from(model), model, when, cutoff, chunk)
        return int(db.scalar(q) or 0)

    return PurgeCounts(*(n(*spec) for spec in _retention(raw_before, tracks_before, events_before)))


def purge_expired(
    db: Session,
    *,
    raw_before: dt.datetime | None,
    tracks_before: dt.datetime | None,
    events_before: dt.datetime | None,
    limit: int | None = 1000,
) -> PurgeCounts:
    """Delete at most ``limit`` rows per table that are older than their cutoff: raw chunks
    (``received_at``) and track chunks (``created_at``) of sessions at rest, events
    (``created_at``). The caller commits; call again until it returns ``total == 0`` (short
    transactions, so ingest never waits long behind a purge)."""
    counts = [0, 0, 0]
    specs = _retention(raw_before, tracks_before, events_before)
    for i, (model, when, cutoff, chunk) in enumerate(specs):
        if cutoff is None:
            continue
        ids = _expired_ids(db, model, when, cutoff, limit, chunk)
        if ids:
            db.execute(delete(model).where(model.id.in_(ids)))
            counts[i] = len(ids)
    _forget(db, RawChunk, TrackChunk, Event)
    return PurgeCounts(*counts)
