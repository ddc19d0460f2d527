"""The route network of a floor: nodes, edges and their geometry.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from maps.errors import InvalidError, NotFoundError
from maps.models import (
    DOOR_KINDS,
    HANDRAIL_SIDES,
    NODE_KINDS,
    Floor,
    MagneticMapVersion,
    RouteEdge,
    RouteNode,
)
from maps.repository._common import _check_choice, _check_finite, _forget, _get
from maps.repository.buildings import get_building, get_floor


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


def list_edges(db: Session, building_id: int, floor_id: int | None = None) -> list[RouteEdge]:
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
