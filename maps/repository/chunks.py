"""Raw-sample and track chunks: stored once per sequence number (one at a time or in bulk
from ingest), and read back.

Part of :mod:`maps.repository` (its docstring holds the rules every query follows).
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import func, select, tuple_, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, defer

from maps.arrays import ArrayFormatError, pack_arrays, unpack_arrays
from maps.errors import InvalidError
from maps.models import (
    RawChunk,
    TrackChunk,
    WalkSession,
    utcnow,
)
from maps.repository._common import MAX_LIST, _check_finite, _page
from maps.repository.sessions import get_session

C = TypeVar("C", RawChunk, TrackChunk)


def _insert_once(db: Session, chunk: C, model: type[C], session_id: int, seq: int) -> C | None:
    """Insert ``chunk``; if another writer stored this (session, seq) between the caller's check
    and this insert, return that stored row instead (the unique constraint decides)."""
    try:
        with db.begin_nested():
            db.add(chunk)
            db.flush()
    except IntegrityError:
        other = db.scalar(select(model).where(model.session_id == session_id, model.seq == seq))
        if other is None:
            raise
        return other
    return None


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
    other = _insert_once(db, chunk, RawChunk, session_id, seq)
    if other is not None:
        return StoredChunk(other, False, other.data_sha256 == digest)
    session.last_activity_at = now
    db.flush()
    return StoredChunk(chunk, True, True)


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
            update(WalkSession)
            .where(WalkSession.id.in_(sorted(sessions)))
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
    db: Session,
    session_id: int,
    *,
    after_seq: int = -1,
    with_data: bool = True,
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
    other = _insert_once(db, chunk, TrackChunk, session_id, seq)
    return (other, False) if other is not None else (chunk, True)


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


def count_track_chunks(db: Session, session_id: int) -> int:
    """How many track chunks a session has (an upload's progress)."""
    return int(
        db.scalar(
            select(func.count()).select_from(TrackChunk).where(TrackChunk.session_id == session_id)
        )
        or 0
    )
