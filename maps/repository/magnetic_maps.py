"""Magnetic maps, versioned per edge.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from sqlalchemy import func, select, tuple_
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer

from maps.arrays import ArrayFormatError, pack_arrays, unpack_arrays
from maps.errors import ConflictError, InvalidError, NotFoundError
from maps.models import (
    MAP_SOURCES,
    Event,
    MagneticMapVersion,
    utcnow,
)
from maps.repository._common import MAX_LIST, _check_choice
from maps.repository.events import list_events
from maps.repository.routes import get_edge
from maps.repository.sessions import get_session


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
