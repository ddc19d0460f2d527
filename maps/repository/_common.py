"""Helpers shared by the repository's files: lookups by id, paging, field checks, and a
flush that turns constraint violations into clear errors.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, TypeVar

from sqlalchemy import Select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from maps.errors import ConflictError, InvalidError, NotFoundError
from maps.models import (
    Base,
)

T = TypeVar("T", bound=Base)

MAX_LIST = 1000  # the most rows any list returns at once


def _get(db: Session, model: type[T], id_: int, field: str) -> T:
    obj = db.get(model, id_)
    if obj is None:
        raise NotFoundError(field, f"no {model.__tablename__[:-1].replace('_', ' ')} with id {id_}")
    return obj


def _page(limit: int, offset: int) -> tuple[int, int]:
    return max(0, min(int(limit), MAX_LIST)), max(0, int(offset))


def _paged(db: Session, q: Select[T], limit: int, offset: int) -> list[T]:
    """One page of ``q``'s rows (at most ``MAX_LIST``)."""
    limit, offset = _page(limit, offset)
    return list(db.scalars(q.limit(limit).offset(offset)))


def _where_given(q: Select[T], *tests: tuple[Any, Any]) -> Select[T]:
    """``q`` kept to ``column == value`` for each ``(column, value)`` whose value is given (a
    ``None`` value leaves that filter off)."""
    for column, value in tests:
        if value is not None:
            q = q.where(column == value)
    return q


def _check_choice(field: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise InvalidError(field, f"{value!r} is not one of {', '.join(choices)}")


def _check_finite(field: str, value: float | None) -> None:
    if value is not None and not math.isfinite(value):
        raise InvalidError(field, "must be a finite number")


def _forget(db: Session, *models: type[Base]) -> None:
    """Drop objects of ``models`` from the session after the database cascaded a delete to
    them (ON DELETE CASCADE): otherwise the session keeps stale copies, and on SQLite, which
    reuses ids, confuses them with new rows."""
    for obj in list(db.identity_map.values()):
        if isinstance(obj, models):
            db.expunge(obj)


def _flush(db: Session, field: str, reason: str) -> None:
    """Flush inside a savepoint; a unique violation becomes a ConflictError and the session stays
    usable."""
    try:
        with db.begin_nested():
            db.flush()
    except IntegrityError:
        raise ConflictError(field, reason) from None
