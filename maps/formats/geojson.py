"""GeoJSON (RFC 7946) export and import of a building: floors, route nodes, route edges with
their accessibility attributes, and the edges' magnetic maps with every version and its samples.

Format ``lodestone-geojson/1``: a FeatureCollection with a foreign member ``"lodestone"``
holding the format name and the building, and one Feature per floor, node and edge. Every
feature has ``properties.level`` (the floor level; an edge between floors also has
``end_level``) and ``properties.feature_type`` (``floor``, ``node``, ``edge``).

Geometry is WGS84 longitude/latitude as RFC 7946 requires, computed from the building's anchor
(``origin_lat_deg``, ``origin_lon_deg``: where floor-frame (0, 0) is; ``bearing_deg``: compass
bearing of the floor's +y axis) on a local tangent plane, rounded to 1e-9° (0.1 mm). The exact
floor-frame coordinates travel in the properties (``x_m``/``y_m`` of nodes, ``waypoints_m`` of
edges) and are what an import uses; a file without them (drawn in a GIS) is imported from its
geometry instead.

Feature ids are positional (``floor:<level>``, ``node:<n>``, ``edge:<n>``, n from 1 in
level-then-creation order), never database ids, so export → import → export is identical.
Database-local references are not exported: the user id and the source session of a map
version (its ``author`` name and the rest of its provenance are), and floor-plan images travel
inline as base64 (``plan_image``) unless left out.
"""

from __future__ import annotations

import base64
import binascii
import datetime as dt
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from maps import repository as repo
from maps.arrays import ALLOWED_DTYPES
from maps.errors import InvalidError, MapsError
from maps.models import Building, Floor, MagneticMapVersion, RouteEdge, RouteNode
from maps.storage import FloorPlanStore

FORMAT = "lodestone-geojson/1"
EARTH_RADIUS_M = 6_378_137.0  # WGS84 semi-major axis
_DEG_DIGITS = 9

# An edge's attributes as properties; its waypoints travel apart (they are also its geometry).
_EDGE_KEYS = tuple(k for k in repo.EDGE_ATTRIBUTES if k != "waypoints_m")


# --- coordinates --------------------------------------------------------------------------------


def floor_to_lonlat(b: Building, x_m: float, y_m: float) -> list[float]:
    """Floor-frame metres to [longitude, latitude] in degrees (local tangent plane)."""
    beta = math.radians(b.bearing_deg)
    east = x_m * math.cos(beta) + y_m * math.sin(beta)
    north = -x_m * math.sin(beta) + y_m * math.cos(beta)
    lat = b.origin_lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = b.origin_lon_deg + math.degrees(
        east / (EARTH_RADIUS_M * math.cos(math.radians(b.origin_lat_deg)))
    )
    return [round(lon, _DEG_DIGITS), round(lat, _DEG_DIGITS)]


def lonlat_to_floor(b: Building, lon: float, lat: float) -> tuple[float, float]:
    """The inverse of :func:`floor_to_lonlat` (for files without floor-frame coordinates)."""
    north = math.radians(lat - b.origin_lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon - b.origin_lon_deg) * EARTH_RADIUS_M * math.cos(
        math.radians(b.origin_lat_deg)
    )
    beta = math.radians(b.bearing_deg)
    x = east * math.cos(beta) - north * math.sin(beta)
    y = east * math.sin(beta) + north * math.cos(beta)
    return x, y


def _plan_corners_m(f: Floor) -> list[tuple[float, float]] | None:
    if not f.plan_width_px or not f.plan_height_px:
        return None
    c, s = math.cos(f.rotation_rad), math.sin(f.rotation_rad)
    out = []
    for u, v in ((0, 0), (f.plan_width_px, 0), (f.plan_width_px, f.plan_height_px),
                 (0, f.plan_height_px), (0, 0)):
        # Image pixel (u right, v down) to floor metres (Floor's docstring).
        px = (u - f.origin_u_px) * f.metres_per_pixel
        py = -(v - f.origin_v_px) * f.metres_per_pixel
        out.append((c * px - s * py, s * px + c * py))
    return out


# --- export -------------------------------------------------------------------------------------


def _arrays_json(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    return {
        k: {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.ravel().tolist()}
        for k, a in arrays.items()
    }


def _version_json(v: MagneticMapVersion) -> dict[str, Any]:
    return {
        "version": v.version,
        "created_at": v.created_at.isoformat(),
        "author": v.author,
        "source": v.source,
        "reason": v.reason,
        "parent_version": v.parent_version,
        "details": v.details,
        "arrays": _arrays_json(repo.map_arrays(v)),
    }


def export_building(
    db: Session,
    building_id: int,
    store: FloorPlanStore | None = None,
    include_maps: bool = True,
) -> dict[str, Any]:
    """The building as a GeoJSON FeatureCollection (a JSON-ready dict).

    With ``store``, floor-plan images are embedded (base64); without, they are left out.
    """
    b = repo.get_building(db, building_id)
    floors = repo.list_floors(db, building_id)
    level_of = {f.id: f.level for f in floors}
    nodes = repo.list_nodes(db, building_id=building_id)
    node_key = {n.id: f"node:{i}" for i, n in enumerate(nodes, 1)}
    edges = repo.list_edges(db, building_id)
    features: list[dict[str, Any]] = []

    for f in floors:
        corners = _plan_corners_m(f)
        geometry = None if corners is None else {
            "type": "Polygon",
            "coordinates": [[floor_to_lonlat(b, x, y) for x, y in corners]],
        }
        props: dict[str, Any] = {
            "feature_type": "floor",
            "level": f.level,
            "name": f.name,
            "height_m": f.height_m,
            "metres_per_pixel": f.metres_per_pixel,
            "origin_u_px": f.origin_u_px,
            "origin_v_px": f.origin_v_px,
            "rotation_rad": f.rotation_rad,
            "plan_width_px": f.plan_width_px,
            "plan_height_px": f.plan_height_px,
            "plan_sha256": f.plan_sha256,
        }
        if store is not None and f.plan_file:
            props["plan_image"] = {
                "content_type": f.plan_content_type,
                "base64": base64.b64encode(store.read(f.plan_file)).decode("ascii"),
            }
        features.append(
            {"type": "Feature", "id": f"floor:{f.level}", "geometry": geometry, "properties": props}
        )

    for n in nodes:
        features.append({
            "type": "Feature",
            "id": node_key[n.id],
            "geometry": {"type": "Point", "coordinates": floor_to_lonlat(b, n.x_m, n.y_m)},
            "properties": {
                "feature_type": "node",
                "level": level_of[n.floor_id],
                "name": n.name,
                "kind": n.kind,
                "x_m": n.x_m,
                "y_m": n.y_m,
                "attributes": n.attributes,
            },
        })

    for i, e in enumerate(edges, 1):
        props = {
            "feature_type": "edge",
            "level": level_of[e.start_node.floor_id],
            "start_node": node_key[e.start_node_id],
            "end_node": node_key[e.end_node_id],
            "waypoints_m": e.waypoints_m,
            **{k: getattr(e, k) for k in _EDGE_KEYS},
            "length_m": repo.edge_length_m(e),
        }
        end_level = level_of[e.end_node.floor_id]
        if end_level != props["level"]:
            props["end_level"] = end_level
        if include_maps:
            props["magnetic_map"] = {
                "versions": [
                    _version_json(repo.get_map_version(db, e.id, m.version))
                    for m in repo.list_map_versions(db, e.id)
                ]
            }
        features.append({
            "type": "Feature",
            "id": f"edge:{i}",
            "geometry": {
                "type": "LineString",
                "coordinates": [floor_to_lonlat(b, x, y) for x, y in repo.edge_polyline_m(e)],
            },
            "properties": props,
        })

    return {
        "type": "FeatureCollection",
        "lodestone": {
            "format": FORMAT,
            "building": {
                "name": b.name,
                "description": b.description,
                "origin_lat_deg": b.origin_lat_deg,
                "origin_lon_deg": b.origin_lon_deg,
                "bearing_deg": b.bearing_deg,
            },
        },
        "features": features,
    }


# --- import -------------------------------------------------------------------------------------

_MISSING = object()


def _get(obj: Any, key: str, path: str, types: type | tuple[type, ...], default: Any = _MISSING,
         nullable: bool = False) -> Any:
    if not isinstance(obj, dict):
        raise InvalidError(path, "must be an object")
    if key not in obj:
        if default is _MISSING:
            raise InvalidError(f"{path}.{key}" if path else key, "missing")
        return default
    v = obj[key]
    if v is None and nullable:
        return None
    bad_bool = isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,))
    if not isinstance(v, types) or bad_bool:
        ts = (types,) if isinstance(types, type) else types
        names = " or ".join(t.__name__ for t in ts)
        raise InvalidError(f"{path}.{key}" if path else key, f"must be {names}")
    if isinstance(v, float) and not math.isfinite(v):
        raise InvalidError(f"{path}.{key}" if path else key, "must be finite")
    return v


_NUM = (int, float)


def _rebased(e: MapsError, prefix: str) -> MapsError:
    """The same error (NotFound, Conflict, Invalid), its field given as a path in the file."""
    return type(e)(f"{prefix}.{e.field}", e.reason)


def _arrays_from_json(obj: Any, path: str) -> dict[str, np.ndarray]:
    if not isinstance(obj, dict) or not obj:
        raise InvalidError(path, "must be a non-empty object of arrays")
    out = {}
    for name, spec in obj.items():
        p = f"{path}.{name}"
        dtype = _get(spec, "dtype", p, str)
        if dtype not in ALLOWED_DTYPES:
            raise InvalidError(f"{p}.dtype", f"{dtype!r} is not an allowed numeric dtype")
        shape = _get(spec, "shape", p, list)
        if len(shape) > 4 or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                     for n in shape):
            raise InvalidError(f"{p}.shape", "must be a list of at most 4 non-negative integers")
        data = _get(spec, "data", p, list)
        if len(data) != int(np.prod(shape, dtype=np.int64)):
            raise InvalidError(f"{p}.data", f"has {len(data)} values, shape {shape} needs "
                               f"{int(np.prod(shape))}")
        try:
            out[name] = np.asarray(data, dtype=np.dtype(dtype)).reshape(shape)
        except (ValueError, TypeError, OverflowError) as e:
            raise InvalidError(f"{p}.data", f"not {dtype} numbers: {e}") from None
    return out


def import_building(
    db: Session,
    doc: Mapping[str, Any],
    *,
    author: str = "import",
    created_by_id: int | None = None,
    store: FloorPlanStore | None = None,
    name: str | None = None,
) -> Building:
    """Create a new building from a GeoJSON document (``export_building``'s format, or a plain
    FeatureCollection with the same properties). Nothing is stored unless all of it is valid:
    the caller commits; any error (``InvalidError`` naming the JSON path) should roll back.

    ``author`` and ``created_by_id`` are used for map versions that carry no author.
    ``name`` overrides the building's name. Plan images are stored through ``store``.
    """
    if not isinstance(doc, Mapping) or doc.get("type") != "FeatureCollection":
        raise InvalidError("type", "must be a GeoJSON FeatureCollection")
    meta = doc.get("lodestone", {})
    binfo = _get(meta, "building", "lodestone", dict, {}) if isinstance(meta, dict) else {}
    bname = name or _get(binfo, "name", "lodestone.building", str, None)
    if not bname:
        raise InvalidError("lodestone.building.name", "missing: a building needs a name")
    features = _get(dict(doc), "features", "", list)

    try:
        b = repo.create_building(
            db,
            bname,
            description=_get(binfo, "description", "lodestone.building", str, ""),
            origin_lat_deg=float(_get(binfo, "origin_lat_deg", "lodestone.building", _NUM, 0.0)),
            origin_lon_deg=float(_get(binfo, "origin_lon_deg", "lodestone.building", _NUM, 0.0)),
            bearing_deg=float(_get(binfo, "bearing_deg", "lodestone.building", _NUM, 0.0)),
        )
    except MapsError as e:
        raise _rebased(e, "lodestone.building") from None

    by_type: dict[str, list[tuple[int, dict[str, Any]]]] = {"floor": [], "node": [], "edge": []}
    for i, f in enumerate(features):
        path = f"features.{i}"
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise InvalidError(f"{path}.type", "must be a GeoJSON Feature")
        props = _get(f, "properties", path, dict)
        ftype = _get(props, "feature_type", f"{path}.properties", str)
        if ftype not in by_type:
            raise InvalidError(f"{path}.properties.feature_type", "must be floor, node or edge")
        _get(props, "level", f"{path}.properties", int)
        by_type[ftype].append((i, f))

    floor_of_level: dict[int, Floor] = {}
    for i, f in by_type["floor"]:
        pp = f"features.{i}.properties"
        p = f["properties"]
        level = p["level"]
        try:
            floor = repo.create_floor(
                db, b.id, level,
                name=_get(p, "name", pp, str, ""),
                height_m=float(_get(p, "height_m", pp, _NUM, 0.0)),
                metres_per_pixel=float(_get(p, "metres_per_pixel", pp, _NUM, 0.05)),
                origin_u_px=float(_get(p, "origin_u_px", pp, _NUM, 0.0)),
                origin_v_px=float(_get(p, "origin_v_px", pp, _NUM, 0.0)),
                rotation_rad=float(_get(p, "rotation_rad", pp, _NUM, 0.0)),
            )
        except MapsError as e:
            raise _rebased(e, pp) from None
        image = _get(p, "plan_image", pp, dict, None, nullable=True)
        if image is not None and store is not None:
            try:
                data = base64.b64decode(_get(image, "base64", f"{pp}.plan_image", str),
                                        validate=True)
            except binascii.Error:
                raise InvalidError(f"{pp}.plan_image.base64", "not valid base64") from None
            try:
                plan = store.save(data, field=f"{pp}.plan_image")
            except MapsError as e:
                raise InvalidError(e.field, e.reason) from None
            repo.set_floor_plan(db, floor, plan)
        floor_of_level[level] = floor

    def floor_for(level: int, path: str) -> Floor:
        if level not in floor_of_level:  # nodes on a floor the file does not describe
            try:
                floor_of_level[level] = repo.create_floor(db, b.id, level)
            except MapsError as e:
                raise _rebased(e, path) from None
        return floor_of_level[level]

    node_ids: dict[str, RouteNode] = {}
    for i, f in by_type["node"]:
        pp = f"features.{i}.properties"
        p = f["properties"]
        fid = f.get("id", f"node@{i}")
        if not isinstance(fid, str | int) or isinstance(fid, bool):
            raise InvalidError(f"features.{i}.id", "must be a string or a number")
        x = _get(p, "x_m", pp, _NUM, None)
        y = _get(p, "y_m", pp, _NUM, None)
        if x is None or y is None:
            coords = _get(_get(f, "geometry", f"features.{i}", dict), "coordinates",
                          f"features.{i}.geometry", list)
            if len(coords) < 2 or not all(
                isinstance(c, _NUM) and not isinstance(c, bool) and math.isfinite(c)
                for c in coords[:2]
            ):
                raise InvalidError(f"features.{i}.geometry.coordinates", "must be [lon, lat]")
            x, y = lonlat_to_floor(b, float(coords[0]), float(coords[1]))
        try:
            node = repo.create_node(
                db, floor_for(p["level"], pp).id, float(x), float(y),
                kind=_get(p, "kind", pp, str, "junction"),
                name=_get(p, "name", pp, str, None, nullable=True),
                attributes=_get(p, "attributes", pp, dict, {}),
            )
        except MapsError as e:
            raise _rebased(e, pp) from None
        if str(fid) in node_ids:
            raise InvalidError(f"features.{i}.id", f"duplicate node id {fid!r}")
        node_ids[str(fid)] = node

    for i, f in by_type["edge"]:
        pp = f"features.{i}.properties"
        p = f["properties"]
        ends = []
        for key in ("start_node", "end_node"):
            ref = _get(p, key, pp, (str, int))
            if str(ref) not in node_ids:
                raise InvalidError(f"{pp}.{key}", f"no node feature with id {ref!r}")
            ends.append(node_ids[str(ref)])
        fields: dict[str, Any] = {}
        for key in _EDGE_KEYS:
            if key in p:
                fields[key] = p[key]
        if "waypoints_m" in p:
            fields["waypoints_m"] = _get(p, "waypoints_m", pp, list)
        elif f.get("geometry") is not None:  # from the geometry's interior vertices
            coords = _get(_get(f, "geometry", f"features.{i}", dict), "coordinates",
                          f"features.{i}.geometry", list)
            for j, c in enumerate(coords):
                if not (isinstance(c, list) and len(c) >= 2
                        and all(isinstance(v, _NUM) and not isinstance(v, bool) for v in c[:2])):
                    raise InvalidError(f"features.{i}.geometry.coordinates.{j}",
                                       "must be [lon, lat]")
            fields["waypoints_m"] = [list(lonlat_to_floor(b, float(c[0]), float(c[1])))
                                     for c in coords[1:-1]]
        try:
            _check_edge_types(fields, pp)
            edge = repo.create_edge(db, ends[0].id, ends[1].id, **fields)
        except MapsError as e:
            raise (e if e.field.startswith(pp) else _rebased(e, pp)) from None
        _import_maps(db, edge, p.get("magnetic_map"), f"{pp}.magnetic_map", author,
                     created_by_id)
    db.flush()
    return b


def _check_edge_types(fields: dict[str, Any], pp: str) -> None:
    types: dict[str, tuple[type, ...]] = {
        "name": (str, type(None)), "bidirectional": (bool,), "width_m": (int, float, type(None)),
        "slope": (int, float, type(None)), "steps": (int,), "stairs": (bool,),
        "elevator": (bool,), "tactile_paving": (bool,), "handrail": (str,), "door": (str,),
        "attributes": (dict,), "waypoints_m": (list,),
    }
    for k, v in fields.items():
        ok = isinstance(v, types[k]) and not (isinstance(v, bool) and bool not in types[k])
        if not ok:
            raise InvalidError(f"{pp}.{k}", "has the wrong type")
        if k == "waypoints_m":
            for j, w in enumerate(v):
                if not (isinstance(w, list) and len(w) == 2
                        and all(isinstance(c, _NUM) and not isinstance(c, bool) for c in w)):
                    raise InvalidError(f"{pp}.waypoints_m.{j}", "a waypoint is [x_m, y_m]")


def _import_maps(db: Session, edge: RouteEdge, mm: Any, path: str, author: str,
                 created_by_id: int | None) -> None:
    if mm is None:
        return
    versions = _get(mm, "versions", path, list)
    for j, v in enumerate(versions):
        vp = f"{path}.versions.{j}"
        number = _get(v, "version", vp, int)
        if number != j + 1:
            raise InvalidError(f"{vp}.version", f"versions must be numbered 1, 2, ...: "
                               f"expected {j + 1}")
        created = _get(v, "created_at", vp, str, None, nullable=True)
        try:
            created_at = dt.datetime.fromisoformat(created) if created else None
        except ValueError:
            raise InvalidError(f"{vp}.created_at", "not an ISO 8601 time") from None
        if created_at is not None and created_at.tzinfo is None:
            created_at = created_at.replace(tzinfo=dt.UTC)
        try:
            repo.add_map_version(
                db, edge.id, _arrays_from_json(_get(v, "arrays", vp, dict), f"{vp}.arrays"),
                author=_get(v, "author", vp, str, author),
                source=_get(v, "source", vp, str, "import"),
                reason=_get(v, "reason", vp, str, ""),
                parent_version=_get(v, "parent_version", vp, int, None, nullable=True),
                details=_get(v, "details", vp, dict, {}),
                created_by_id=created_by_id if "author" not in v else None,
                created_at=created_at,
            )
        except MapsError as e:
            raise (e if e.field.startswith(vp) else _rebased(e, vp)) from None
