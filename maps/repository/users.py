"""Users and their login tokens.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from maps import security
from maps.errors import ConflictError
from maps.models import (
    ROLES,
    AuthToken,
    User,
    WalkerCaregiver,
    utcnow,
)
from maps.repository._common import MAX_LIST, _check_choice, _flush, _get, _paged


def create_user(
    db: Session, username: str, password: str, role: str, display_name: str = ""
) -> User:
    _check_choice("role", role, ROLES)
    if db.scalar(select(User.id).where(User.username == username)) is not None:
        raise ConflictError("username", f"user {username!r} already exists")
    user = User(
        username=username,
        password_hash=security.hash_password(password),
        role=role,
        display_name=display_name,
    )
    db.add(user)
    _flush(db, "username", f"user {username!r} already exists")
    return user


def get_user(db: Session, user_id: int) -> User:
    return _get(db, User, user_id, "user_id")


def get_user_by_username(db: Session, username: str) -> User | None:
    return db.scalar(select(User).where(User.username == username))


def list_users(db: Session, limit: int = MAX_LIST, offset: int = 0) -> list[User]:
    return _paged(db, select(User).order_by(User.id), limit, offset)


def update_user(
    db: Session,
    user: User,
    *,
    display_name: str | None = None,
    role: str | None = None,
    is_active: bool | None = None,
    password: str | None = None,
) -> User:
    if role is not None:
        _check_choice("role", role, ROLES)
        if role != user.role and user.role == "caregiver":
            # A caregiver's links to walkers mean nothing for another role.
            db.execute(delete(WalkerCaregiver).where(WalkerCaregiver.user_id == user.id))
        user.role = role
    if display_name is not None:
        user.display_name = display_name
    if password is not None:
        user.password_hash = security.hash_password(password)
    if is_active is not None:
        user.is_active = is_active
    if password is not None or is_active is False or role is not None:
        revoke_user_tokens(db, user.id)  # a changed credential or role logs the user out
    db.flush()
    return user


def delete_user(db: Session, user_id: int) -> None:
    db.delete(get_user(db, user_id))
    db.flush()


def count_admins(db: Session) -> int:
    return int(
        db.scalar(
            select(func.count()).select_from(User).where(User.role == "admin", User.is_active)
        )
        or 0
    )


def authenticate_user(db: Session, username: str, password: str) -> User | None:
    """The active user with this name and password, or None (same time spent either way)."""
    user = get_user_by_username(db, username)
    if user is None or not user.is_active:
        security.verify_password(None, password)
        return None
    if not security.verify_password(user.password_hash, password):
        return None
    if security.password_needs_rehash(user.password_hash):
        user.password_hash = security.hash_password(password)
        db.flush()
    return user


def issue_user_token(
    db: Session, user: User, ttl_s: float, now: dt.datetime | None = None
) -> tuple[str, AuthToken]:
    """A new login token for ``user``: returns the token (shown once) and its stored row."""
    now = now or utcnow()
    token = security.new_token(security.USER_TOKEN_PREFIX)
    row = AuthToken(
        user_id=user.id,
        token_hash=security.token_digest(token),
        created_at=now,
        expires_at=now + dt.timedelta(seconds=ttl_s),
    )
    db.add(row)
    db.flush()
    return token, row


def user_for_token(db: Session, token: str, now: dt.datetime | None = None) -> User | None:
    """The active user a valid (unexpired, unrevoked) login token belongs to, or None."""
    now = now or utcnow()
    row = db.scalar(select(AuthToken).where(AuthToken.token_hash == security.token_digest(token)))
    if row is None or row.revoked_at is not None or row.expires_at <= now:
        return None
    user = row.user
    return user if user.is_active else None


def revoke_user_token(db: Session, token: str, now: dt.datetime | None = None) -> bool:
    row = db.scalar(select(AuthToken).where(AuthToken.token_hash == security.token_digest(token)))
    if row is None or row.revoked_at is not None:
        return False
    row.revoked_at = now or utcnow()
    db.flush()
    return True


def revoke_user_tokens(db: Session, user_id: int, now: dt.datetime | None = None) -> None:
    now = now or utcnow()
    for row in db.scalars(
        select(AuthToken).where(AuthToken.user_id == user_id, AuthToken.revoked_at.is_(None))
    ):
        row.revoked_at = now
    db.flush()
