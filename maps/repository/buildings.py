"""Buildings and their floors, with floor plans.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from maps.errors import ConflictError, InvalidError
from maps.models import (
    Building,
    Floor,
    MagneticMapVersion,
    RouteEdge,
    RouteNode,
)
from maps.repository._common import MAX_LIST, _check_finite, _flush, _forget, _get, _paged
from maps.storage import StoredPlan


def create_building(
    db: Session,
    name: str,
    description: str = "",
    origin_lat_deg: float = 0.0,
    origin_lon_deg: float = 0.0,
    bearing_deg: float = 0.0,
) -> Building:
    for f, v in (
        ("origin_lat_deg", origin_lat_deg),
        ("origin_lon_deg", origin_lon_deg),
        ("bearing_deg", bearing_deg),
    ):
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
        if (
            k == "name"
            and v != building.name
            and db.scalar(select(Building.id).where(Building.name == v)) is not None
        ):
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
    if (
        db.scalar(select(Floor.id).where(Floor.building_id == building_id, Floor.level == level))
        is not None
    ):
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
    if (
        level is not None
        and level != floor.level
        and db.scalar(
            select(Floor.id).where(Floor.building_id == floor.building_id, Floor.level == level)
        )
        is not None
    ):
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
