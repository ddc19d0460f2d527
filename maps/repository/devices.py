"""Devices: the sensors a walker wears, and their tokens.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from maps import security
from maps.errors import ConflictError
from maps.models import (
    Device,
    utcnow,
)
from maps.repository._common import MAX_LIST, _flush, _get, _paged
from maps.repository.walkers import get_walker


def create_device(
    db: Session,
    name: str,
    walker_id: int | None = None,
    calibration: Mapping[str, Any] | None = None,
) -> tuple[Device, str]:
    """A new device and its token. The token is returned once and stored only as a digest."""
    if walker_id is not None:
        get_walker(db, walker_id)
    if db.scalar(select(Device.id).where(Device.name == name)) is not None:
        raise ConflictError("name", f"device {name!r} already exists")
    token = security.new_token(security.DEVICE_TOKEN_PREFIX)
    device = Device(
        name=name,
        token_hash=security.token_digest(token),
        walker_id=walker_id,
        calibration=dict(calibration or {}),
    )
    db.add(device)
    _flush(db, "name", f"device {name!r} already exists")
    return device, token


def get_device(db: Session, device_id: int) -> Device:
    return _get(db, Device, device_id, "device_id")


def list_devices(db: Session, limit: int = MAX_LIST, offset: int = 0) -> list[Device]:
    return _paged(db, select(Device).order_by(Device.id), limit, offset)


def update_device(
    db: Session,
    device: Device,
    *,
    name: str | None = None,
    walker_id: int | None = None,
    clear_walker: bool = False,
    calibration: Mapping[str, Any] | None = None,
) -> Device:
    if name is not None and name != device.name:
        if db.scalar(select(Device.id).where(Device.name == name)) is not None:
            raise ConflictError("name", f"device {name!r} already exists")
        device.name = name
    if clear_walker:
        device.walker_id = None
    elif walker_id is not None:
        get_walker(db, walker_id)
        device.walker_id = walker_id
    if calibration is not None:
        device.calibration = dict(calibration)
    _flush(db, "name", "device name already exists")
    return device


def rotate_device_token(db: Session, device: Device) -> str:
    """A new token for ``device`` (the old one stops working); un-revokes the device."""
    token = security.new_token(security.DEVICE_TOKEN_PREFIX)
    device.token_hash = security.token_digest(token)
    device.revoked_at = None
    db.flush()
    return token


def revoke_device(db: Session, device: Device, now: dt.datetime | None = None) -> None:
    device.revoked_at = now or utcnow()
    db.flush()


def delete_device(db: Session, device_id: int) -> None:
    db.delete(get_device(db, device_id))
    db.flush()


def authenticate_device(db: Session, token: str, now: dt.datetime | None = None) -> Device | None:
    """The device a token belongs to, unless revoked; records when it was last seen."""
    device = db.scalar(select(Device).where(Device.token_hash == security.token_digest(token)))
    if device is None or device.revoked_at is not None:
        return None
    device.last_seen_at = now or utcnow()
    db.flush()
    return device
