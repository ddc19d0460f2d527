"""Every database query of Lodestone, in one place.

Functions take a SQLAlchemy ``Session`` first and never commit: the caller owns the transaction
(a REST route commits once at its end; ingest commits, then acknowledges). They ``flush`` so that
ids and constraint violations appear at the call. Failures raise ``maps.errors`` exceptions that
name the field and the reason (``NotFoundError``, ``ConflictError``, ``InvalidError``).

Access policy (who may see what) is the API's business; the queries it needs are here, such as
``caregiver_id=`` filters that restrict results to the walkers linked to one caregiver.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import Select, delete, func, select, tuple_, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer

from maps import security
from maps.arrays import ArrayFormatError, pack_arrays, unpack_arrays
from maps.errors import ConflictError, InvalidError, NotFoundError
from maps.models import (
    DOOR_KINDS,
    EVENT_SEVERITIES,
    HANDRAIL_SIDES,
    MAP_SOURCES,
    NODE_KINDS,
    ROLES,
    SESSION_KINDS,
    SESSION_STATUSES,
    AuthToken,
    Base,
    Building,
    Device,
    Event,
    Floor,
    MagneticMapVersion,
    RawChunk,
    RouteEdge,
    RouteNode,
    TrackChunk,
    User,
    Walker,
    WalkerCaregiver,
    WalkSession,
    utcnow,
)
from maps.storage import StoredPlan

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


# ---------------------------------------------------------------------------------------------
# Users and login tokens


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


# ---------------------------------------------------------------------------------------------
# Devices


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


# ---------------------------------------------------------------------------------------------
# Walkers and their caregivers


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


# ---------------------------------------------------------------------------------------------
# Buildings and floors


def create_building(
    db: Session,
    name: str,
    description: str = "",
    origin_lat_deg: float = 0.0,
    origin_lon_deg: float = 0.0,
    bearing_deg: float = 0.0,
) -> Building:
    for f, v in (("origin_lat_deg", origin_lat_deg), ("origin_lon_deg", origin_lon_deg),
                 ("bearing_deg", bearing_deg)):
        _check_finite(f, v)
    if db.scalar(select(Building.id).where(Building.name == name)) is not None:
        raise ConflictError("name", f"building {name!r} already exists")
    b = Building(
        name=name,
        description=description,
        origin_lat_deg=origin_lat_deg,
        origin_lon_deg=origin_lon_deg,
        bearing_deg=bearing_deg,
    )
    db.add(b)
    _flush(db, "name", f"building {name!r} already exists")
    return b


def get_building(db: Session, building_id: int) -> Building:
    return _get(db, Building, building_id, "building_id")


def list_buildings(db: Session, limit: int = MAX_LIST, offset: int = 0) -> list[Building]:
    return _paged(db, select(Building).order_by(Building.id), limit, offset)


def update_building(db: Session, building: Building, **fields: Any) -> Building:
    """Set any of name, description, origin_lat_deg, origin_lon_deg, bearing_deg."""
    allowed = {"name", "description", "origin_lat_deg", "origin_lon_deg", "bearing_deg"}
    for k, v in fields.items():
        if k not in allowed:
            raise InvalidError(k, "not a building field")
        if v is None:
            continue
        if isinstance(v, float):
            _check_finite(k, v)
        if k == "name" and v != building.name and db.scalar(
            select(Building.id).where(Building.name == v)
        ) is not None:
            raise ConflictError("name", f"building {v!r} already exists")
        setattr(building, k, v)
    _flush(db, "name", "building name already exists")
    return building


def delete_building(db: Session, building_id: int) -> list[str]:
    """Delete a building and all it holds; returns the floor-plan files to remove from disk."""
    b = get_building(db, building_id)
    files = [f.plan_file for f in b.floors if f.plan_file]
    db.delete(b)
    db.flush()
    _forget(db, Floor, RouteNode, RouteEdge, MagneticMapVersion)
    return files


_FLOOR_FIELDS = {
    "level",
    "name",
    "height_m",
    "metres_per_pixel",
    "origin_u_px",
    "origin_v_px",
    "rotation_rad",
}


def _set_floor_fields(db: Session, floor: Floor, fields: Mapping[str, Any]) -> None:
    for k, v in fields.items():
        if k not in _FLOOR_FIELDS:
            raise InvalidError(k, "not a floor field")
        if v is None:
            continue
        if isinstance(v, float):
            _check_finite(k, v)
        if k == "metres_per_pixel" and not v > 0:
            raise InvalidError(k, "must be positive")
        setattr(floor, k, v)


def create_floor(db: Session, building_id: int, level: int, **fields: Any) -> Floor:
    get_building(db, building_id)
    if db.scalar(
        select(Floor.id).where(Floor.building_id == building_id, Floor.level == level)
    ) is not None:
        raise ConflictError("level", f"building {building_id} already has a floor at level {level}")
    floor = Floor(building_id=building_id, level=level)
    _set_floor_fields(db, floor, fields)
    db.add(floor)
    _flush(db, "level", f"building {building_id} already has a floor at level {level}")
    return floor


def get_floor(db: Session, floor_id: int) -> Floor:
    return _get(db, Floor, floor_id, "floor_id")


def list_floors(db: Session, building_id: int) -> list[Floor]:
    get_building(db, building_id)
    return list(
        db.scalars(select(Floor).where(Floor.building_id == building_id).order_by(Floor.level))
    )


def update_floor(db: Session, floor: Floor, **fields: Any) -> Floor:
    level = fields.get("level")
    if level is not None and level != floor.level and db.scalar(
        select(Floor.id).where(Floor.building_id == floor.building_id, Floor.level == level)
    ) is not None:
        raise ConflictError("level", f"this building already has a floor at level {level}")
    _set_floor_fields(db, floor, fields)
    _flush(db, "level", "this building already has a floor at that level")
    return floor


def delete_floor(db: Session, floor_id: int) -> str | None:
    """Delete a floor with its nodes and edges; returns its floor-plan file to remove."""
    floor = get_floor(db, floor_id)
    plan = floor.plan_file
    db.delete(floor)
    db.flush()
    _forget(db, RouteNode, RouteEdge, MagneticMapVersion)
    return plan


def set_floor_plan(db: Session, floor: Floor, plan: StoredPlan | None) -> str | None:
    """Point the floor at a stored plan (or none); returns the replaced file's name."""
    old = floor.plan_file
    floor.plan_file = plan.name if plan else None
    floor.plan_content_type = plan.content_type if plan else None
    floor.plan_width_px = plan.width_px if plan else None
    floor.plan_height_px = plan.height_px if plan else None
    floor.plan_sha256 = plan.sha256 if plan else None
    db.flush()
    return old


def floor_plan_files(db: Session) -> set[str]:
    """Every floor-plan file the database refers to (to clean orphans from disk)."""
    return {n for n in db.scalars(select(Floor.plan_file).where(Floor.plan_file.is_not(None))) if n}


# ---------------------------------------------------------------------------------------------
# The route network


def create_node(
    db: Session,
    floor_id: int,
    x_m: float,
    y_m: float,
    kind: str = "junction",
    name: str | None = None,
    attributes: Mapping[str, Any] | None = None,
) -> RouteNode:
    get_floor(db, floor_id)
    _check_choice("kind", kind, NODE_KINDS)
    _check_finite("x_m", x_m)
    _check_finite("y_m", y_m)
    node = RouteNode(
        floor_id=floor_id, x_m=x_m, y_m=y_m, kind=kind, name=name, attributes=dict(attributes or {})
    )
    db.add(node)
    db.flush()
    return node


def get_node(db: Session, node_id: int) -> RouteNode:
    return _get(db, RouteNode, node_id, "node_id")


def list_nodes(
    db: Session, *, floor_id: int | None = None, building_id: int | None = None
) -> list[RouteNode]:
    """Nodes of one floor, or of a whole building ordered by floor level then id."""
    q = select(RouteNode).join(Floor, Floor.id == RouteNode.floor_id)
    if floor_id is not None:
        get_floor(db, floor_id)
        q = q.where(RouteNode.floor_id == floor_id)
    if building_id is not None:
        get_building(db, building_id)
        q = q.where(Floor.building_id == building_id)
    return list(db.scalars(q.order_by(Floor.level, RouteNode.id)))


def update_node(db: Session, node: RouteNode, **fields: Any) -> RouteNode:
    """Set any of floor_id (same building), name, kind, x_m, y_m, attributes."""
    for k, v in fields.items():
        if k == "floor_id" and v is not None and v != node.floor_id:
            if get_floor(db, v).building_id != node.floor.building_id:
                raise InvalidError("floor_id", "a node can only move within its building")
            node.floor_id = v
        elif k == "kind" and v is not None:
            _check_choice("kind", v, NODE_KINDS)
            node.kind = v
        elif k in {"x_m", "y_m"} and v is not None:
            _check_finite(k, v)
            setattr(node, k, v)
        elif k == "name":
            node.name = v
        elif k == "attributes" and v is not None:
            node.attributes = dict(v)
        elif k not in {"floor_id", "kind", "x_m", "y_m", "attributes"}:
            raise InvalidError(k, "not a node field")
    db.flush()
    db.refresh(node)
    return node


def delete_node(db: Session, node_id: int) -> None:
    """Delete a node and the edges that end at it."""
    db.delete(get_node(db, node_id))
    db.flush()
    _forget(db, RouteEdge, MagneticMapVersion)


EDGE_ATTRIBUTES = (
    "name",
    "waypoints_m",
    "bidirectional",
    "width_m",
    "slope",
    "steps",
    "stairs",
    "elevator",
    "tactile_paving",
    "handrail",
    "door",
    "attributes",
)


def _set_edge_fields(edge: RouteEdge, fields: Mapping[str, Any], partial: bool) -> None:
    for k, v in fields.items():
        if k not in EDGE_ATTRIBUTES:
            raise InvalidError(k, "not an edge field")
        if v is None and k not in {"name", "width_m", "slope"}:
            if partial:
                continue
            raise InvalidError(k, "may not be null")
        if k == "handrail":
            _check_choice(k, v, HANDRAIL_SIDES)
        elif k == "door":
            _check_choice(k, v, DOOR_KINDS)
        elif k in {"width_m", "slope"}:
            _check_finite(k, v)
            if k == "width_m" and v is not None and v <= 0:
                raise InvalidError(k, "must be positive")
        elif k == "steps" and v < 0:
            raise InvalidError(k, "must be 0 or more")
        elif k == "waypoints_m":
            pts = []
            for i, p in enumerate(v):
                if len(p) != 2:
                    raise InvalidError(f"waypoints_m.{i}", "a waypoint is [x_m, y_m]")
                for c in p:
                    _check_finite(f"waypoints_m.{i}", float(c))
                pts.append([float(p[0]), float(p[1])])
            v = pts
        elif k == "attributes":
            v = dict(v)
        setattr(edge, k, v)


def _edge_ends(db: Session, start_node_id: int, end_node_id: int) -> tuple[RouteNode, RouteNode]:
    """The two nodes an edge is to join: both exist, and they are different."""
    start = db.get(RouteNode, start_node_id)
    if start is None:
        raise NotFoundError("start_node_id", f"no route node with id {start_node_id}")
    end = db.get(RouteNode, end_node_id)
    if end is None:
        raise NotFoundError("end_node_id", f"no route node with id {end_node_id}")
    if start.id == end.id:
        raise InvalidError("end_node_id", "an edge must join two different nodes")
    return start, end


def create_edge(db: Session, start_node_id: int, end_node_id: int, **fields: Any) -> RouteEdge:
    """A new edge between two nodes of one building (on one floor, or a vertical link)."""
    start, end = _edge_ends(db, start_node_id, end_node_id)
    if start.floor.building_id != end.floor.building_id:
        raise InvalidError("end_node_id", "both nodes must be in the same building")
    edge = RouteEdge(
        building_id=start.floor.building_id,
        start_node_id=start.id,
        end_node_id=end.id,
        waypoints_m=[],
        bidirectional=True,
        steps=0,
        stairs=False,
        elevator=False,
        tactile_paving=False,
        handrail="none",
        door="none",
        attributes={},
    )
    _set_edge_fields(edge, fields, partial=False)
    db.add(edge)
    db.flush()
    return edge


def get_edge(db: Session, edge_id: int) -> RouteEdge:
    return _get(db, RouteEdge, edge_id, "edge_id")


def list_edges(
    db: Session, building_id: int, floor_id: int | None = None
) -> list[RouteEdge]:
    """A building's edges, by id; with ``floor_id``, those with an end on that floor."""
    get_building(db, building_id)
    q = select(RouteEdge).where(RouteEdge.building_id == building_id)
    if floor_id is not None:
        on_floor = select(RouteNode.id).where(RouteNode.floor_id == floor_id)
        q = q.where(RouteEdge.start_node_id.in_(on_floor) | RouteEdge.end_node_id.in_(on_floor))
    return list(db.scalars(q.order_by(RouteEdge.id)))


def update_edge(db: Session, edge: RouteEdge, **fields: Any) -> RouteEdge:
    """Set attributes (``EDGE_ATTRIBUTES``); ``start_node_id``/``end_node_id`` re-attach it."""
    start_id = fields.pop("start_node_id", None) or edge.start_node_id
    end_id = fields.pop("end_node_id", None) or edge.end_node_id
    if (start_id, end_id) != (edge.start_node_id, edge.end_node_id):
        start, end = _edge_ends(db, start_id, end_id)
        if start.floor.building_id != edge.building_id or end.floor.building_id != edge.building_id:
            raise InvalidError("end_node_id", "both nodes must be in the edge's building")
        edge.start_node_id, edge.end_node_id = start_id, end_id
    _set_edge_fields(edge, fields, partial=True)
    db.flush()
    db.refresh(edge)
    return edge


def delete_edge(db: Session, edge_id: int) -> None:
    db.delete(get_edge(db, edge_id))
    db.flush()
    _forget(db, MagneticMapVersion)


def edge_polyline_m(edge: RouteEdge) -> list[tuple[float, float]]:
    """The edge's geometry in floor metres: start node, waypoints, end node."""
    pts = [(edge.start_node.x_m, edge.start_node.y_m)]
    pts += [(float(p[0]), float(p[1])) for p in edge.waypoints_m]
    pts.append((edge.end_node.x_m, edge.end_node.y_m))
    return pts


def edge_length_m(edge: RouteEdge) -> float:
    """Horizontal length of the polyline in metres (a vertical link's floors are not counted)."""
    p = np.asarray(edge_polyline_m(edge), dtype=float)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))


# ---------------------------------------------------------------------------------------------
# Magnetic maps, versioned


def _validate_map_arrays(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    if "s_m" not in arrays:
        raise InvalidError("arrays.s_m", "a map needs its arc length s_m (metres along the edge)")
    out = {k: np.asarray(v) for k, v in arrays.items()}
    s = out["s_m"]
    if s.ndim != 1 or s.size == 0:
        raise InvalidError("arrays.s_m", "must be a non-empty 1-D array")
    if not np.issubdtype(s.dtype, np.floating) and not np.issubdtype(s.dtype, np.integer):
        raise InvalidError("arrays.s_m", "must be numeric")
    for k, a in out.items():
        if a.ndim == 0 or a.shape[0] != s.size:
            raise InvalidError(f"arrays.{k}", f"first dimension must be {s.size} (as s_m)")
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            raise InvalidError(f"arrays.{k}", "must be finite (no NaN or infinity)")
    if np.any(np.diff(s) < 0):
        raise InvalidError("arrays.s_m", "must be non-decreasing")
    return out


def add_map_version(
    db: Session,
    edge_id: int,
    arrays: Mapping[str, np.ndarray],
    *,
    author: str,
    source: str,
    reason: str = "",
    created_by_id: int | None = None,
    parent_version: int | None = None,
    source_session_id: int | None = None,
    details: Mapping[str, Any] | None = None,
    created_at: dt.datetime | None = None,
) -> MagneticMapVersion:
    """Store a new version of the edge's magnetic map (the next number) and return it.

    ``arrays``: per-sample arrays of one length, ``s_m`` (arc length in metres, non-decreasing)
    among them; for instance ``b_ut`` (N×3, µT) and ``g_ut_per_m`` (N×5, µT/m) and a quality
    figure. Stored compressed as one ``lodestone-arrays/1`` blob.
    """
    get_edge(db, edge_id)
    _check_choice("source", source, MAP_SOURCES)
    checked = _validate_map_arrays(arrays)
    if parent_version is not None and get_map_version_meta(db, edge_id, parent_version) is None:
        raise NotFoundError("parent_version", f"edge {edge_id} has no map version {parent_version}")
    if source_session_id is not None:
        get_session(db, source_session_id)
    try:
        blob = pack_arrays(checked)
    except ArrayFormatError as e:
        raise InvalidError("arrays", str(e)) from None
    s = checked["s_m"]
    for _attempt in range(5):  # two writers may race for the same number: retry
        latest = db.scalar(
            select(func.max(MagneticMapVersion.version)).where(
                MagneticMapVersion.edge_id == edge_id
            )
        )
        row = MagneticMapVersion(
            edge_id=edge_id,
            version=(latest or 0) + 1,
            created_at=created_at or utcnow(),
            author=author,
            created_by_id=created_by_id,
            source=source,
            reason=reason,
            parent_version=parent_version,
            source_session_id=source_session_id,
            details=dict(details or {}),
            sample_count=int(s.size),
            length_m=float(s[-1] - s[0]),
            arrays=blob,
            arrays_sha256=hashlib.sha256(blob).hexdigest(),
        )
        try:
            with db.begin_nested():
                db.add(row)
                db.flush()
            return row
        except IntegrityError:
            continue
    raise ConflictError("version", "could not allocate a version number; try again")


def list_map_versions(db: Session, edge_id: int) -> list[MagneticMapVersion]:
    """Every version of an edge's map, oldest first, without loading the sample arrays."""
    get_edge(db, edge_id)
    return list(
        db.scalars(
            select(MagneticMapVersion)
            .options(defer(MagneticMapVersion.arrays))
            .where(MagneticMapVersion.edge_id == edge_id)
            .order_by(MagneticMapVersion.version)
        )
    )


def map_version_stamps(
    db: Session, edge_ids: Iterable[int], versions: Mapping[int, int] | None = None
) -> dict[int, tuple[int, str]]:
    """Edge id → (version, arrays_sha256) of the current map of each of ``edge_ids`` that has
    one (or of the given ``versions``, edge id → version), without loading the arrays: what
    names a map's content (versions are never changed), for maps.floor_map.FloorMapCache."""
    ids = sorted(set(edge_ids) if versions is None else set(edge_ids) & set(versions))
    if not ids:
        return {}
    v = MagneticMapVersion
    if versions is None:
        newest = (
            select(v.edge_id, func.max(v.version).label("version"))
            .where(v.edge_id.in_(ids))
            .group_by(v.edge_id)
            .subquery()
        )
        q = select(v.edge_id, v.version, v.arrays_sha256).join(
            newest, (v.edge_id == newest.c.edge_id) & (v.version == newest.c.version)
        )
    else:
        q = select(v.edge_id, v.version, v.arrays_sha256).where(
            tuple_(v.edge_id, v.version).in_([(e, versions[e]) for e in ids])
        )
    return {int(e): (int(n), str(h)) for e, n, h in db.execute(q)}


def get_map_version_meta(db: Session, edge_id: int, version: int) -> MagneticMapVersion | None:
    return db.scalar(
        select(MagneticMapVersion)
        .options(defer(MagneticMapVersion.arrays))
        .where(MagneticMapVersion.edge_id == edge_id, MagneticMapVersion.version == version)
    )


def get_map_version(db: Session, edge_id: int, version: int | None = None) -> MagneticMapVersion:
    """A version of an edge's map (``None``: the current, i.e. newest, one)."""
    get_edge(db, edge_id)
    q = select(MagneticMapVersion).where(MagneticMapVersion.edge_id == edge_id)
    if version is None:
        row = db.scalar(q.order_by(MagneticMapVersion.version.desc()).limit(1))
        if row is None:
            raise NotFoundError("edge_id", f"edge {edge_id} has no magnetic map yet")
    else:
        row = db.scalar(q.where(MagneticMapVersion.version == version))
        if row is None:
            raise NotFoundError("version", f"edge {edge_id} has no map version {version}")
    return row


def map_arrays(row: MagneticMapVersion) -> dict[str, np.ndarray]:
    return unpack_arrays(row.arrays)


def restore_map_version(
    db: Session,
    edge_id: int,
    version: int,
    *,
    author: str,
    reason: str = "",
    created_by_id: int | None = None,
) -> MagneticMapVersion:
    """Make version ``version`` current again, as a new version whose parent is ``version``."""
    old = get_map_version(db, edge_id, version)
    return add_map_version(
        db,
        edge_id,
        map_arrays(old),
        author=author,
        source="restore",
        reason=reason or f"restore of version {version}",
        created_by_id=created_by_id,
        parent_version=version,
        details={"restored_from": version},
    )


def map_version_counts(db: Session, edge_ids: Iterable[int]) -> dict[int, int]:
    """How many map versions each of ``edge_ids`` has (edges without a map are left out)."""
    ids = list(edge_ids)
    if not ids:
        return {}
    rows = db.execute(
        select(MagneticMapVersion.edge_id, func.count())
        .where(MagneticMapVersion.edge_id.in_(ids))
        .group_by(MagneticMapVersion.edge_id)
    )
    return {int(e): int(n) for e, n in rows}


def map_disagreements(db: Session, edge_id: int, limit: int = MAX_LIST) -> list[Event]:
    """The ``map_disagrees`` events refinement raised for this edge (maps.refine), newest first.

    The edge is in the event's JSON payload; it is matched here rather than in SQL, so that the
    query is the same on SQLite and PostgreSQL (there are few such events)."""
    get_edge(db, edge_id)
    out = []
    for e in list_events(db, kind="map_disagrees", limit=MAX_LIST):
        if (e.payload or {}).get("edge_id") == edge_id:
            out.append(e)
            if len(out) >= limit:
                break
    return out


# ---------------------------------------------------------------------------------------------
# Sessions, raw chunks, tracks, events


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


@dataclass(frozen=True)
class StoredChunk:
    chunk: RawChunk
    created: bool  # False: a batch with this seq was already stored (drop it, ack again)
    identical: bool  # the stored batch has the same bytes as this one


def store_raw_chunk(
    db: Session,
    session_id: int,
    seq: int,
    data: bytes,
    *,
    t_start_s: float,
    t_end_s: float,
    sample_count: int,
    encoding: str = "lodestone-arrays/1",
    received_at: dt.datetime | None = None,
) -> StoredChunk:
    """Store one batch of raw samples, idempotently on (session_id, seq).

    A repeat of a stored ``seq`` changes nothing and returns ``created=False`` (with
    ``identical`` telling whether its bytes match). Safe against a concurrent writer of the same
    batch (the unique constraint decides). Commit before acknowledging.
    """
    if seq < 0:
        raise InvalidError("seq", "must be 0 or more")
    _check_finite("t_start_s", t_start_s)
    _check_finite("t_end_s", t_end_s)
    if t_end_s < t_start_s:
        raise InvalidError("t_end_s", "must not be before t_start_s")
    digest = hashlib.sha256(data).hexdigest()
    existing = db.scalar(
        select(RawChunk)
        .options(defer(RawChunk.data))
        .where(RawChunk.session_id == session_id, RawChunk.seq == seq)
    )
    if existing is not None:
        return StoredChunk(existing, False, existing.data_sha256 == digest)
    session = get_session(db, session_id)
    now = received_at or utcnow()
    chunk = RawChunk(
        session_id=session_id,
        seq=seq,
        t_start_s=t_start_s,
        t_end_s=t_end_s,
        sample_count=sample_count,
        encoding=encoding,
        data=data,
        data_sha256=digest,
        received_at=now,
    )
    try:
        with db.begin_nested():
            db.add(chunk)
            db.flush()
    except IntegrityError:
        # Another writer stored this seq between our check and our insert.
        other = db.scalar(
            select(RawChunk).where(RawChunk.session_id == session_id, RawChunk.seq == seq)
        )
        if other is None:
            raise
        return StoredChunk(other, False, other.data_sha256 == digest)
    session.last_activity_at = now
    db.flush()
    return StoredChunk(chunk, True, True)


# ------------------------------------------------------------------ bulk ingest writes
@dataclass(frozen=True)
class RawChunkRow:
    """One batch of raw samples for :func:`store_raw_chunks` (``data`` already packed)."""

    session_id: int
    seq: int
    data: bytes
    t_start_s: float
    t_end_s: float
    sample_count: int
    encoding: str = "lodestone-arrays/1"


@dataclass(frozen=True)
class TrackChunkRow:
    """The poses of one processed batch for :func:`store_track_chunks` (``data`` packed)."""

    session_id: int
    seq: int
    data: bytes
    t_start_s: float
    t_end_s: float
    pose_count: int


@dataclass(frozen=True)
class ChunkStored:
    created: bool  # False: this (session_id, seq) was stored already
    identical: bool  # the stored bytes equal these


def _insert_ignoring_duplicates(db: Session, table: Any) -> Any:
    """``INSERT ... ON CONFLICT (session_id, seq) DO NOTHING`` in the session's dialect."""
    name = db.get_bind().dialect.name
    if name == "postgresql":
        from sqlalchemy.dialects.postgresql import insert as pg_insert

        return pg_insert(table).on_conflict_do_nothing(index_elements=["session_id", "seq"])
    if name == "sqlite":
        from sqlalchemy.dialects.sqlite import insert as sqlite_insert

        return sqlite_insert(table).on_conflict_do_nothing(index_elements=["session_id", "seq"])
    raise InvalidError("database", f"bulk ingest writes need SQLite or PostgreSQL, not {name}")


def _check_rows(rows: Sequence[RawChunkRow | TrackChunkRow]) -> None:
    for i, r in enumerate(rows):
        if r.seq < 0:
            raise InvalidError(f"rows[{i}].seq", "must be 0 or more")
        _check_finite(f"rows[{i}].t_start_s", r.t_start_s)
        _check_finite(f"rows[{i}].t_end_s", r.t_end_s)
        if r.t_end_s < r.t_start_s:
            raise InvalidError(f"rows[{i}].t_end_s", "must not be before t_start_s")


def store_raw_chunks(
    db: Session,
    rows: Sequence[RawChunkRow],
    *,
    received_at: dt.datetime | None = None,
    touch: Iterable[int] | None = None,
) -> list[ChunkStored]:
    """Store many batches at once, each idempotently on (session_id, seq), as
    :func:`store_raw_chunk` does one: per row, whether it was created and, if not, whether the
    stored batch has the same bytes. Three statements for any number of rows (the insert, a
    look-up of the rows that existed, the sessions' last activity), where the one-by-one path
    costs milliseconds of ORM work per row; live ingest stores every batch through here.
    Sessions must exist (else IntegrityError, and nothing of ``rows`` is stored). ``touch``:
    the sessions whose last activity to set, of those that got a new batch (default: all).
    """
    if not rows:
        return []
    _check_rows(rows)
    now = received_at or utcnow()
    digests = [hashlib.sha256(r.data).hexdigest() for r in rows]
    params = [
        {"session_id": r.session_id, "seq": r.seq, "t_start_s": r.t_start_s,
         "t_end_s": r.t_end_s, "sample_count": r.sample_count, "encoding": r.encoding,
         "data": r.data, "data_sha256": d, "received_at": now}
        for r, d in zip(rows, digests, strict=True)
    ]  # fmt: skip
    conn = db.connection()
    table = RawChunk.__table__
    stmt = _insert_ignoring_duplicates(db, table).returning(table.c.session_id, table.c.seq)
    created = {(int(s), int(q)) for s, q in conn.execute(stmt, params)}
    keys = [(r.session_id, r.seq) for r in rows]
    # A key repeated within ``rows`` counts as created once, at its first occurrence.
    first: dict[tuple[int, int], int] = {}
    for i, k in enumerate(keys):
        first.setdefault(k, i)
    old = [k for k in first if k not in created]
    stored_digest: dict[tuple[int, int], str] = {}
    if old:
        q = select(RawChunk.session_id, RawChunk.seq, RawChunk.data_sha256).where(
            tuple_(RawChunk.session_id, RawChunk.seq).in_(old)
        )
        stored_digest = {(int(s), int(n)): str(h) for s, n, h in conn.execute(q)}
    out = []
    for i, k in enumerate(keys):
        if k in created and first[k] == i:
            out.append(ChunkStored(True, True))
        else:
            theirs = stored_digest.get(k, digests[first[k]])
            out.append(ChunkStored(False, theirs == digests[i]))
    sessions = {k[0] for k in created}
    if touch is not None:
        sessions &= set(touch)
    if sessions:
        conn.execute(
            update(WalkSession).where(WalkSession.id.in_(sorted(sessions)))
            .values(last_activity_at=now)
        )
    return out


def store_track_chunks(db: Session, rows: Sequence[TrackChunkRow]) -> list[bool]:
    """Store many batches' poses at once, idempotently on (session_id, seq) as
    :func:`store_track_chunk`: per row, whether it was created. One statement for any number."""
    if not rows:
        return []
    _check_rows(rows)
    now = utcnow()
    params = [
        {"session_id": r.session_id, "seq": r.seq, "t_start_s": r.t_start_s,
         "t_end_s": r.t_end_s, "pose_count": r.pose_count, "data": r.data, "created_at": now}
        for r in rows
    ]  # fmt: skip
    table = TrackChunk.__table__
    stmt = _insert_ignoring_duplicates(db, table).returning(table.c.session_id, table.c.seq)
    created = {(int(s), int(q)) for s, q in db.connection().execute(stmt, params)}
    seen: set[tuple[int, int]] = set()
    out = []
    for r in rows:
        k = (r.session_id, r.seq)
        out.append(k in created and k not in seen)
        seen.add(k)
    return out


def last_raw_seq(db: Session, session_id: int) -> int | None:
    """The highest stored batch number of a session (None before the first)."""
    v = db.scalar(select(func.max(RawChunk.seq)).where(RawChunk.session_id == session_id))
    return None if v is None else int(v)


def raw_seqs(db: Session, session_id: int) -> list[int]:
    return [
        int(s)
        for s in db.scalars(
            select(RawChunk.seq).where(RawChunk.session_id == session_id).order_by(RawChunk.seq)
        )
    ]


def latest_raw_chunk(db: Session, session_id: int) -> RawChunk | None:
    """The newest raw batch of a session, without its data (device time and arrival time)."""
    return db.scalar(
        select(RawChunk).options(defer(RawChunk.data))
        .where(RawChunk.session_id == session_id)
        .order_by(RawChunk.seq.desc()).limit(1)
    )  # fmt: skip


def missing_raw_seqs(db: Session, session_id: int) -> list[int]:
    """Batch numbers below the highest stored one that are absent (gaps to report)."""
    have = raw_seqs(db, session_id)
    if not have:
        return []
    present = set(have)
    return [s for s in range(have[-1] + 1) if s not in present]


def list_raw_chunks(
    db: Session, session_id: int, *, after_seq: int = -1, with_data: bool = True,
    limit: int = MAX_LIST,
) -> list[RawChunk]:
    """A session's raw batches in sequence order, those with ``seq > after_seq``."""
    q = select(RawChunk).where(RawChunk.session_id == session_id, RawChunk.seq > after_seq)
    if not with_data:
        q = q.options(defer(RawChunk.data))
    limit, _ = _page(limit, 0)
    return list(db.scalars(q.order_by(RawChunk.seq).limit(limit)))


def store_track_chunk(
    db: Session,
    session_id: int,
    seq: int,
    poses: Mapping[str, np.ndarray],
    *,
    t_start_s: float,
    t_end_s: float,
) -> tuple[TrackChunk, bool]:
    """Store the poses computed from batch ``seq`` (idempotent: returns (chunk, created))."""
    existing = db.scalar(
        select(TrackChunk).where(TrackChunk.session_id == session_id, TrackChunk.seq == seq)
    )
    if existing is not None:
        return existing, False
    get_session(db, session_id)
    try:
        blob = pack_arrays(poses)
    except ArrayFormatError as e:
        raise InvalidError("poses", str(e)) from None
    n = {int(np.asarray(a).shape[0]) if np.ndim(a) else 1 for a in poses.values()}
    if len(n) > 1:
        raise InvalidError("poses", f"pose arrays have different lengths {sorted(n)}")
    chunk = TrackChunk(
        session_id=session_id,
        seq=seq,
        t_start_s=t_start_s,
        t_end_s=t_end_s,
        pose_count=n.pop() if n else 0,
        data=blob,
    )
    try:
        with db.begin_nested():
            db.add(chunk)
            db.flush()
    except IntegrityError:
        other = db.scalar(
            select(TrackChunk).where(TrackChunk.session_id == session_id, TrackChunk.seq == seq)
        )
        if other is None:
            raise
        return other, False
    return chunk, True


def list_track_chunks(db: Session, session_id: int, after_seq: int = -1) -> list[TrackChunk]:
    return list(
        db.scalars(
            select(TrackChunk)
            .where(TrackChunk.session_id == session_id, TrackChunk.seq > after_seq)
            .order_by(TrackChunk.seq)
        )
    )


def load_track(db: Session, session_id: int, after_seq: int = -1) -> dict[str, np.ndarray]:
    """A session's poses, chunks concatenated in sequence order (empty dict if none)."""
    parts = [unpack_arrays(c.data) for c in list_track_chunks(db, session_id, after_seq)]
    if not parts:
        return {}
    keys = parts[0].keys()
    return {k: np.concatenate([p[k] for p in parts if k in p]) for k in keys}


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


def count_track_chunks(db: Session, session_id: int) -> int:
    """How many track chunks a session has (an upload's progress)."""
    return int(
        db.scalar(select(func.count()).select_from(TrackChunk)
                  .where(TrackChunk.session_id == session_id)) or 0
    )


# ---------------------------------------------------------------------------------------------
# Retention (issue 9): raw samples, tracks and events older than their ages are purged; maps,
# their versions, sessions, users and devices are kept.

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
