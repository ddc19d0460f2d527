"""Walkers and the caregivers linked to them.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import Select, delete, select
from sqlalchemy.orm import Session

from maps.errors import InvalidError
from maps.models import (
    Device,
    User,
    Walker,
    WalkerCaregiver,
)
from maps.repository._common import MAX_LIST, T, _get, _paged
from maps.repository.users import get_user


def create_walker(db: Session, name: str, profile: Mapping[str, Any] | None = None) -> Walker:
    walker = Walker(name=name, profile=dict(profile or {}))
    db.add(walker)
    db.flush()
    return walker


def get_walker(db: Session, walker_id: int) -> Walker:
    return _get(db, Walker, walker_id, "walker_id")


def _linked(caregiver_id: int) -> Any:
    return select(WalkerCaregiver.walker_id).where(WalkerCaregiver.user_id == caregiver_id)


def _linked_only(q: Select[T], walker_id: Any, caregiver_id: int | None) -> Select[T]:
    """``q`` kept to the rows whose ``walker_id`` column is a walker of ``caregiver_id`` (all
    rows when it is ``None``)."""
    return q if caregiver_id is None else q.where(walker_id.in_(_linked(caregiver_id)))


def list_walkers(
    db: Session, caregiver_id: int | None = None, limit: int = MAX_LIST, offset: int = 0
) -> list[Walker]:
    """All walkers, or only those linked to ``caregiver_id``."""
    q = _linked_only(select(Walker), Walker.id, caregiver_id)
    return _paged(db, q.order_by(Walker.id), limit, offset)


def update_walker(
    db: Session,
    walker: Walker,
    *,
    name: str | None = None,
    profile: Mapping[str, Any] | None = None,
) -> Walker:
    if name is not None:
        walker.name = name
    if profile is not None:
        walker.profile = dict(profile)
    db.flush()
    return walker


def delete_walker(db: Session, walker_id: int) -> None:
    db.delete(get_walker(db, walker_id))
    db.flush()


def is_caregiver_of(db: Session, caregiver_id: int, walker_id: int | None) -> bool:
    if walker_id is None:
        return False
    return (
        db.scalar(
            select(WalkerCaregiver.walker_id).where(
                WalkerCaregiver.user_id == caregiver_id, WalkerCaregiver.walker_id == walker_id
            )
        )
        is not None
    )


def link_caregiver(db: Session, walker_id: int, user_id: int) -> None:
    """Let caregiver ``user_id`` see walker ``walker_id`` (idempotent)."""
    get_walker(db, walker_id)
    user = get_user(db, user_id)
    if user.role != "caregiver":
        raise InvalidError("user_id", f"user {user.username!r} is a {user.role}, not a caregiver")
    if not is_caregiver_of(db, user_id, walker_id):
        db.add(WalkerCaregiver(walker_id=walker_id, user_id=user_id))
        db.flush()


def unlink_caregiver(db: Session, walker_id: int, user_id: int) -> None:
    get_walker(db, walker_id)
    db.execute(
        delete(WalkerCaregiver).where(
            WalkerCaregiver.walker_id == walker_id, WalkerCaregiver.user_id == user_id
        )
    )
    db.flush()


def caregivers_of(db: Session, walker_id: int) -> list[User]:
    return list(
        db.scalars(
            select(User)
            .join(WalkerCaregiver, WalkerCaregiver.user_id == User.id)
            .where(WalkerCaregiver.walker_id == walker_id)
            .order_by(User.id)
        )
    )


def devices_of(db: Session, walker_id: int) -> list[Device]:
    return list(db.scalars(select(Device).where(Device.walker_id == walker_id).order_by(Device.id)))
