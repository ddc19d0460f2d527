"""Per-session estimator workers, the group-committing database writer, and the hub that owns
them (one per server process, made in the app's lifespan).

The estimators run in estimator processes (:mod:`app.ingest.compute`; ``processes``, default
one per CPU), each session pinned to one, so that the server process's one GIL is left to the
websockets, the decoding and the database; with ``processes`` = 0 they run on a thread pool
here (``cpu_threads``) instead. A session submits one step at a time and waits for it, so a
session with a long backlog takes its turn with the others and cannot starve them. Each
session's queue is bounded (``queue_batches``): when it is full, that device's connection waits
before storing its next batch, which slows that device (TCP back-pressure) and nobody else.

All writes go through one writer task (:class:`Writer`): whatever is pending is applied in one
transaction (the raw and track rows in one bulk statement each, every other write in its own
savepoint) and committed once (group commit): a batch is acknowledged only after the commit
that stored it. Track writes commit while the session's next batches compute; refinement at a
session's end runs in a child process (:mod:`app.ingest.refiner`).
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import concurrent.futures.process
import contextlib
import datetime as dt
import logging
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar, overload

from sqlalchemy import text
from sqlalchemy.orm import Session, sessionmaker

from app.ingest import refiner
from app.ingest.checkpoint import Checkpointer
from app.ingest.compute import (
    ProcessCompute,
    ThreadCompute,
    TrackData,
    track_data,
)
from app.ingest.compute import SessionInfo as SessionInfo  # re-exported
from app.ingest.compute import pose_arrays as pose_arrays  # re-exported (tests use it here)
from app.ingest.guide import SessionGuide, load_guidance
from app.ingest.pipes import relay_outcome
from app.ingest.protocol import Batch, batch_arrays, samples_from_arrays
from app.ingest.rowwriter import RowWriter
from app.ingest.settings import IngestSettings
from app.live import LiveBus, event_channel, match_channel, pose_channel, status_channel
from app.ops import metrics
from estimator import PoseBatch, Samples
from maps import repository as repo
from maps.arrays import pack_arrays, unpack_arrays
from maps.floor_map import FUSION_META_KEY, FloorMapCache, FusionContext, load_fusion_context
from maps.models import utcnow

log = logging.getLogger("lodestone.ingest")
T = TypeVar("T")

WRITE_BATCH_MAX = 512  # items in one transaction
TOUCH_EVERY_S = 1.0  # how often a streaming session's last_activity_at is updated


@dataclass(frozen=True)
class RawBatch:
    """A raw batch for the writer. It is packed (zlib) on the writer's thread, which releases
    the GIL while compressing, rather than on the event loop."""

    session_id: int
    batch: Batch

    def row(self, zlib_level: int = 6) -> repo.RawChunkRow:
        s = self.batch.samples
        return repo.RawChunkRow(self.session_id, self.batch.seq,
                                pack_arrays(batch_arrays(s), zlib_level),
                                float(s.t_s[0]), float(s.t_s[-1]), len(s))  # fmt: skip


@dataclass(frozen=True)
class SnapshotWrite:
    """A batch's track row and the session's estimator snapshot after it, in one savepoint: a
    snapshot at seq k says "tracks up to k are stored". A picklable write function, so that the
    row writer process stores it with the rows (app.ingest.rowwriter): the hub's writer thread
    and the row writer each taking SQLite's write lock in turn made each wait in SQLite's busy
    handler, which sleeps in steps of milliseconds."""

    session_id: int
    seq: int
    track: repo.TrackChunkRow
    state: bytes

    def __call__(self, db: Session) -> None:
        repo.store_track_chunks(db, [self.track])
        repo.save_worker_state_by_id(db, self.session_id, self.state, self.seq)


# What the writer takes: a function of a session, or a raw or track row (stored in bulk).
WriteItem = Callable[[Session], Any] | RawBatch | repo.RawChunkRow | repo.TrackChunkRow
# What goes to the row writer process when there is one.
ROW_ITEMS = (RawBatch, repo.RawChunkRow, repo.TrackChunkRow, SnapshotWrite)


# ------------------------------------------------------------------------------------ writer
class Writer:
    """One writer: pending write functions are applied together in one transaction."""

    def __init__(self, factory: sessionmaker[Session], raw_zlib_level: int = 6) -> None:
        self.factory = factory
        self.raw_zlib_level = raw_zlib_level  # IngestSettings.raw_zlib_level
        self._pending: list[tuple[WriteItem, asyncio.Future[Any]]] = []
        self._wake = asyncio.Event()
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="db-writer")
        self._task: asyncio.Task[None] | None = None
        self._touched: dict[int, float] = {}  # session id → when its last activity was set
        self.commits = 0
        # Raw and track rows go to the row writer process when there is one (app.ingest.rowwriter).
        self.rows: RowWriter | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(BaseException):
                await self._task
        self._pool.shutdown(wait=True)
        if self.rows is not None:
            await self.rows.stop()

    @overload
    async def write(self, fn: RawBatch | repo.RawChunkRow) -> repo.ChunkStored: ...
    @overload
    async def write(self, fn: repo.TrackChunkRow) -> bool: ...
    @overload
    async def write(self, fn: Callable[[Session], T]) -> T: ...
    async def write(self, fn: WriteItem) -> Any:
        # Rows go to the row writer once it is ready; until then (its first seconds, while it
        # imports) they are written here as before, so no acknowledgement waits for it.
        if self.rows is not None and isinstance(fn, ROW_ITEMS) and self.rows.ready():
            return await self.rows.write(fn)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending.append((fn, fut))
        self._wake.set()
        return await fut

    def submit(self, fn: WriteItem) -> asyncio.Future[Any]:
        """:meth:`write` as a future rather than a coroutine (no task needed to run it while the
        caller goes on): the same answer, or the same failure."""
        if self.rows is not None and isinstance(fn, ROW_ITEMS) and self.rows.ready():
            return self.rows.submit(fn)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending.append((fn, fut))
        self._wake.set()
        return fut

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._pending:
                items = self._pending[:WRITE_BATCH_MAX]
                del self._pending[:WRITE_BATCH_MAX]
                try:
                    t0 = time.perf_counter()
                    results = await loop.run_in_executor(self._pool, self._apply, items)
                    metrics.write_group(len(items), time.perf_counter() - t0)
                except Exception as e:  # the commit failed: nothing of this group is stored
                    for _, fut in items:
                        if not fut.done():
                            fut.set_exception(e)
                    continue
                for (_, fut), (ok, value) in zip(items, results, strict=True):
                    if fut.done():
                        continue
                    if ok:
                        fut.set_result(value)
                    else:
                        fut.set_exception(value)

    def _apply(self, items: list[tuple[WriteItem, Any]]) -> list[tuple[bool, Any]]:
        """One transaction: the raw and track rows in one bulk statement each, then the other
        writes in order, each in its own savepoint; committed once.

        The bulk statements run first and without savepoints (each SQL statement costs some
        0.3 ms of SQLAlchemy here, so a group is kept to a handful); if one fails, the
        transaction (nothing else is in it yet) is rolled back and the rows are written one by
        one in savepoints, so that a bad row fails alone."""
        out: list[tuple[bool, Any] | None] = [None] * len(items)
        lvl = self.raw_zlib_level
        raws = [(i, w.row(lvl) if isinstance(w, RawBatch) else w) for i, (w, _) in enumerate(items)
                if isinstance(w, RawBatch | repo.RawChunkRow)]  # fmt: skip
        tracks = [(i, w) for i, (w, _) in enumerate(items) if isinstance(w, repo.TrackChunkRow)]
        with self.factory() as db:
            try:
                if raws or tracks:
                    try:
                        self._bulk(db, raws, tracks, out)
                    except Exception:
                        log.warning("bulk write of %d rows failed; writing them one by one",
                                    len(raws) + len(tracks), exc_info=True)  # fmt: skip
                        db.rollback()
                        self._one_by_one(db, raws, repo.store_raw_chunks, out)
                        self._one_by_one(db, tracks, repo.store_track_chunks, out)
                for i, (w, _) in enumerate(items):
                    if out[i] is not None:
                        continue
                    try:
                        with db.begin_nested():
                            out[i] = (True, w(db))  # type: ignore[operator]
                    except Exception as e:  # this item only; the others go on
                        out[i] = (False, e)
                db.commit()
                self.commits += 1
            except BaseException:
                db.rollback()
                raise
        return [r if r is not None else (False, RuntimeError("not applied")) for r in out]

    def _bulk(self, db: Session, raws: list[tuple[int, repo.RawChunkRow]],
              tracks: list[tuple[int, repo.TrackChunkRow]],
              out: list[tuple[bool, Any] | None]) -> None:  # fmt: skip
        now = time.monotonic()
        # A session's last activity (for the offline sweep, which waits a minute) is worth
        # one UPDATE a second, not one per batch.
        touch = {sid for _, r in raws
                 if now - self._touched.get(sid := r.session_id, -1e9) >= TOUCH_EVERY_S}
        stored = repo.store_raw_chunks(db, [r for _, r in raws], touch=touch) if raws else []
        made = repo.store_track_chunks(db, [r for _, r in tracks]) if tracks else []
        for (i, _), v in zip(raws, stored, strict=True):
            out[i] = (True, v)
        for (i, _), v2 in zip(tracks, made, strict=True):
            out[i] = (True, v2)
        for sid in touch:
            self._touched[sid] = now
        if len(self._touched) > 4096:  # forget sessions long gone
            self._touched = {k: v for k, v in self._touched.items() if now - v < 60.0}

    @staticmethod
    def _one_by_one(db: Session, rows: list[tuple[int, Any]],
                    many: Callable[[Session, Any], list[Any]],
                    out: list[tuple[bool, Any] | None]) -> None:  # fmt: skip
        for i, r in rows:
            try:
                with db.begin_nested():
                    out[i] = (True, many(db, [r])[0])
            except Exception as e:
                out[i] = (False, e)


# ------------------------------------------------------------------------------------ worker
@dataclass
class Queued:
    batch: Batch
    received_unix_s: float
    stored_unix_s: float = 0.0  # when its raw batch was committed (0: not timed)


END = "end"
RETIRE = "retire"


@dataclass
class SessionWorker:
    """The estimator of one session, fed in sequence order from a bounded queue."""

    hub: Hub
    info: SessionInfo
    processed_seq: int  # the last raw seq pushed into the estimator (-1: none)
    next_seq: int  # the next raw seq the device must send
    last_t_s: float | None
    queue: asyncio.Queue[Queued | str] = field(default_factory=lambda: asyncio.Queue())
    on_pose: Callable[[dict[str, Any]], None] | None = None
    guide: SessionGuide | None = None
    retiring: bool = False
    done: asyncio.Event = field(default_factory=asyncio.Event)
    ended: asyncio.Future[dict[str, Any]] | None = None
    since_snapshot: int = 0
    snapshot_t_s: float | None = None  # sensor time of the last snapshot (or of the first batch)
    # Track writes in flight, oldest first: the next batch is computed while they commit.
    writes: collections.deque[asyncio.Future[Any]] = field(default_factory=collections.deque)
    samples_processed: int = 0
    samples_seen: int = 0  # by the estimator, snapshot included (told at the end)
    task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self.task = asyncio.create_task(self._run())

    async def wait_for_room(self) -> None:
        while self.queue.qsize() >= self.hub.settings.queue_batches:
            await asyncio.sleep(0.005)

    async def _run(self) -> None:
        try:
            while True:
                item = await self.queue.get()
                if isinstance(item, Queued):
                    await self._process(item)
                elif item == END:
                    summary = await self._end()
                    if self.ended is not None and not self.ended.done():
                        self.ended.set_result(summary)
                    return
                else:  # RETIRE
                    await self._snapshot(force=True)
                    return
        except Exception as e:
            log.exception("session %s worker failed", self.info.id)
            metrics.worker_failed()
            if self.ended is not None and not self.ended.done():
                self.ended.set_exception(e)
        finally:
            # The estimator's state is dropped before the session can be taken up again (which
            # waits for ``done``): a new worker's "open" never races this "close".
            with contextlib.suppress(Exception):
                await self.hub.estimators.call("close", self.info.id)
            self.hub.workers.pop(self.info.id, None)
            self.done.set()

    async def _process(self, item: Queued) -> None:
        seq = item.batch.seq
        if seq <= self.processed_seq:
            return
        if seq != self.processed_seq + 1:  # never expected; recover from the stored batches
            log.warning("session %s: worker at %s got %s; replaying", self.info.id,
                        self.processed_seq, seq)  # fmt: skip
            missing = await self.hub.read(
                lambda db: [(c.seq, unpack_arrays(c.data)) for c in repo.list_raw_chunks(
                    db, self.info.id, after_seq=self.processed_seq)
                    if c.seq < seq])  # fmt: skip
            for mseq, arrays in missing:
                await self._push_store(mseq, samples_from_arrays(arrays), None)
        await self._push_store(seq, item.batch.samples, item.received_unix_s, item.stored_unix_s,
                               item.batch.wire)  # fmt: skip

    async def _push_store(self, seq: int, samples: Samples, received: float | None,
                          stored: float = 0.0, wire: bytes | None = None) -> None:  # fmt: skip
        started = time.time()
        if stored:
            metrics.stage("queued", started - stored)
        # The snapshot, when one is due, comes with the step (one round trip, not two).
        t_s = float(samples.t_s[-1]) if len(samples) else None
        if self.snapshot_t_s is None:
            self.snapshot_t_s = t_s
        cfg = self.hub.settings
        want_snapshot = snapshot_due(self.since_snapshot + 1, cfg.snapshot_every, t_s,
                                     self.snapshot_t_s, cfg.snapshot_min_s)  # fmt: skip
        pose, track, snap, matches = await self.hub.estimators.call(
            "step", self.info.id, wire if wire is not None
            and self.hub.estimators.wants_wire(self.info.id) else samples, seq,
            want_snapshot)  # fmt: skip
        for m in matches:  # a fused session's match attempts (app.ingest.fused_session)
            await self.hub.bus.publish(match_channel(self.info.id), m)
        computed = time.time()
        if received is not None:
            metrics.stage("computed", computed - started)
        self.processed_seq = seq
        self.samples_processed += len(samples)
        if pose is not None:
            self._stamp(pose, received)
            if self.on_pose is not None:
                self.on_pose(pose)
            await self.hub.bus.publish(pose_channel(self.info.id), pose)
            if received is not None:
                metrics.stage("published", time.time() - computed)
            if self.guide is not None and received is not None:  # live poses, not replays
                try:
                    await self.guide.on_pose(pose)
                except Exception:  # guidance must never stop the track
                    log.exception("session %s: guidance failed", self.info.id)
        self.since_snapshot += 1
        row = track_row_of(self.info.id, seq, track)
        write: Any
        if snap is None:
            write = self.hub.submit_retrying(row)
        else:
            self.since_snapshot = 0
            self.snapshot_t_s = t_s
            # A snapshot at seq k says "tracks up to k are stored": it is written once the
            # track writes before it have committed, while this session's next batches go on.
            write = self._after(list(self.writes), SnapshotWrite(self.info.id, seq, row, snap))
        self.writes.append(write if isinstance(write, asyncio.Future) else
                           asyncio.ensure_future(write))  # fmt: skip
        while self.writes and (self.writes[0].done()
                               or len(self.writes) > self.hub.settings.track_writes_in_flight):
            await self.writes.popleft()  # re-raises a write's failure here, in order

    async def drain_writes(self) -> None:
        """Wait until every track write issued so far is committed."""
        while self.writes:
            await self.writes.popleft()

    async def _after(self, earlier: list[asyncio.Future[Any]], item: SnapshotWrite) -> None:
        """``item`` written once every write in ``earlier`` has committed (a failure of one
        of them is raised here instead, and ``item`` is not written)."""
        for w in earlier:
            await w
        await self.hub.write_retrying(item)

    async def _snapshot(self, force: bool = False) -> None:
        await self.drain_writes()
        if self.processed_seq < 0 or (not force and self.since_snapshot == 0):
            return
        snap = await self.hub.estimators.call("snapshot", self.info.id)
        seq, sid = self.processed_seq, self.info.id
        await self.hub.write_retrying(lambda db: repo.save_worker_state_by_id(db, sid, snap, seq))
        self.since_snapshot = 0

    async def _end(self) -> dict[str, Any]:
        await self.drain_writes()
        seq = self.processed_seq + 1  # the flush's poses: one past the last raw batch
        pose, track, snap, self.samples_seen = await self.hub.estimators.call(
            "flush", self.info.id, seq)  # fmt: skip
        row = track_row_of(self.info.id, seq, track)
        sid = self.info.id

        def fn(db: Session) -> None:
            repo.store_track_chunks(db, [row])
            s = repo.get_session(db, sid)
            repo.save_worker_state(db, s, snap, seq)
            repo.set_session_status(db, s, "ended")

        await self.hub.write_retrying(fn)
        self.hub.guides.pop(sid, None)
        if pose is not None:
            await self.hub.bus.publish(pose_channel(sid), self._stamp(pose, None))
        await self.hub.bus.publish(status_channel(sid), {"type": "status", "session_id": sid,
                                                         "status": "ended"})  # fmt: skip
        if self.hub.settings.refine_at_end and self.info.kind != "survey":
            self.hub.spawn(self.hub.refine(sid))
        return {"type": "ended", "session_id": sid, "last_seq": self.processed_seq,
                "samples": self.samples_seen}  # fmt: skip

    @staticmethod
    def _stamp(pose: dict[str, Any], received: float | None) -> dict[str, Any]:
        """The server's time stamps on a pose message (app.ingest.compute.pose_message), set
        here as it goes out: its publication and, for a live batch, the batch's arrival."""
        pose["published_unix_s"] = time.time()
        if received is not None:
            pose["received_unix_s"] = received
        return pose


# ------------------------------------------------------------------------------------ hub
class Hub:
    """Everything ingest keeps per server process."""

    def __init__(self, factory: sessionmaker[Session], bus: LiveBus,
                 settings: IngestSettings) -> None:  # fmt: skip
        self.factory = factory
        self.bus = bus
        self.settings = settings
        self.writer = Writer(factory, settings.raw_zlib_level)
        n = settings.cpu_threads or os.cpu_count() or 2
        # Guidance steps, and the estimators too when they run in this process.
        self.cpu = concurrent.futures.ThreadPoolExecutor(n, thread_name_prefix="estimator")
        procs = settings.processes if settings.processes >= 0 else (os.cpu_count() or 2)
        here = ThreadCompute(self.cpu, settings.track_zlib_level)
        self.estimators: ThreadCompute | ProcessCompute = (
            ProcessCompute(procs, here) if procs > 0 else here
        )
        self.io = concurrent.futures.ThreadPoolExecutor(4, thread_name_prefix="db-read")
        self.workers: dict[int, SessionWorker] = {}
        self.connections: dict[int, Any] = {}  # session id → the DeviceConnection holding it
        self._locks: dict[int, asyncio.Lock] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self.uploads: dict[int, dict[str, Any]] = {}
        self.guides: dict[int, SessionGuide] = {}  # session id → its guidance (app.ingest.guide)
        # The floor maps the fused sessions' contexts are made of: one per floor (and edge map
        # versions), not one per session opened (maps.floor_map.FloorMapCache).
        self.floor_maps = FloorMapCache()
        self._refiner: concurrent.futures.ProcessPoolExecutor | None = None
        self._checkpointer: Checkpointer | None = None  # SQLite files: WAL checkpoints

    async def start(self) -> None:
        if self.settings.gil_switch_interval_s > 0:
            # The writer and estimator threads release the GIL around every SQLite call and
            # numba kernel; getting it back waits up to the switch interval (5 ms by default)
            # while the event loop runs Python. A commit of a few statements then took tens of
            # milliseconds: a shorter interval bounds each hand-over.
            sys.setswitchinterval(self.settings.gil_switch_interval_s)
        url = self.factory.kw["bind"].url
        if self.settings.row_writer and not (
            url.get_backend_name() == "sqlite" and url.database in (None, "", ":memory:")
        ):  # a child cannot open an in-memory database
            self.writer.rows = RowWriter(url.render_as_string(hide_password=False))
        # The batch checks' kernels loaded now on a thread (app.ingest.protocol.warm_up), not at
        # the first batch on the event loop; not awaited: a stale numba cache (a compile) must
        # not hold the start-up either.
        self.cpu.submit(_warm_checks)
        self.writer.start()
        self.spawn(self._sweep())
        if self.factory.kw["bind"].dialect.name == "sqlite":
            # WAL: readers (the REST API) never wait for the writer; commits stay durable.
            def wal(db: Session) -> None:
                db.execute(text("PRAGMA journal_mode=WAL"))

            with contextlib.suppress(Exception):
                await self.read(wal)
            if url.database not in (None, "", ":memory:"):
                self._checkpointer = Checkpointer(self.factory.kw["bind"])
                self._checkpointer.start()

    async def stop(self) -> None:
        for w in list(self.workers.values()):
            w.queue.put_nowait(RETIRE)
        waits = [w.done.wait() for w in list(self.workers.values())]
        if waits:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.gather(*waits), 10.0)
        for t in list(self._tasks):
            t.cancel()
        await self.writer.stop()
        await self.estimators.close()
        if self._checkpointer is not None:
            self._checkpointer.stop()
        self.cpu.shutdown(wait=False, cancel_futures=True)
        self.io.shutdown(wait=False, cancel_futures=True)
        if self._refiner is not None:
            self._refiner.shutdown(wait=False, cancel_futures=True)

    def spawn(self, coro: Any) -> asyncio.Task[Any]:
        t = asyncio.create_task(coro)
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)
        return t

    async def compute(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.cpu, fn, *args)

    async def read(self, fn: Callable[[Session], T]) -> T:
        def run() -> T:
            with self.factory() as db:
                return fn(db)

        return await asyncio.get_running_loop().run_in_executor(self.io, run)

    @overload
    async def write(self, fn: RawBatch | repo.RawChunkRow) -> repo.ChunkStored: ...
    @overload
    async def write(self, fn: repo.TrackChunkRow) -> bool: ...
    @overload
    async def write(self, fn: Callable[[Session], T]) -> T: ...
    async def write(self, fn: WriteItem) -> Any:
        return await self.writer.write(fn)

    def submit_retrying(self, fn: WriteItem) -> asyncio.Future[Any]:
        """:meth:`write_retrying` as a future: the first attempt without a task (a session's
        track row, every batch, costs a future, not a task and its steps); only after a
        transient failure does a task take over the retries."""
        out: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

        def first(f: asyncio.Future[Any]) -> None:
            e = None if out.done() or f.cancelled() else f.exception()
            if isinstance(e, Exception) and _transient(e):
                log.warning("write failed (%s); retrying in %.1f s", e, 0.1)
                retry = self.spawn(self._retry_after(0.1, fn))
                retry.add_done_callback(lambda t: relay_outcome(t, out))
            else:
                relay_outcome(f, out)

        self.writer.submit(fn).add_done_callback(first)
        return out

    async def _retry_after(self, delay_s: float, fn: WriteItem) -> Any:
        await asyncio.sleep(delay_s)
        return await self.write_retrying(fn)

    def submit(self, fn: WriteItem) -> asyncio.Future[Any]:
        """:meth:`write` as a future (Writer.submit)."""
        return self.writer.submit(fn)

    async def write_retrying(self, fn: WriteItem) -> Any:
        """For the worker's own writes (track, snapshot): the raw batch is stored already, so
        these are retried until the database takes them (a restart of it, say)."""
        delay = 0.1
        while True:
            try:
                return await self.writer.write(fn)
            except Exception as e:
                if not _transient(e):
                    raise
                log.warning("write failed (%s); retrying in %.1f s", e, delay)
                await asyncio.sleep(delay)
                delay = min(delay * 2, 2.0)

    def lock(self, session_id: int) -> asyncio.Lock:
        return self._locks.setdefault(session_id, asyncio.Lock())

    def start_helpers(self) -> None:
        """Start the helper processes (estimators, row writer) in the background, if not yet:
        at a device's first connection, so they load while it authenticates."""
        self.estimators.start()
        if self.writer.rows is not None:
            self.writer.rows.start()

    async def worker_for(self, session_id: int) -> SessionWorker:
        """The session's worker: the one in memory, or one restored from the session's
        snapshot plus the stored batches after it (so the track continues without a jump)."""
        w = self.workers.get(session_id)
        if w is not None and not w.retiring:
            return w
        if w is not None:
            await w.done.wait()
        w = await self._restore(session_id)
        w.guide = await self.guide_for(session_id)
        self.workers[session_id] = w
        w.start()
        return w

    async def guide_for(self, session_id: int) -> SessionGuide | None:
        """The session's guidance (made once per process; None without a destination)."""
        g = self.guides.get(session_id)
        if g is not None:
            return g
        try:
            made = await self.read(lambda db: load_guidance(db, session_id))
        except Exception:  # a broken route network must not refuse the stream
            log.exception("session %s: guidance not started", session_id)
            return None
        if made is None:
            return None
        g = self.guides.setdefault(session_id, SessionGuide(self, session_id, *made))
        return g

    async def fusion_context(self, session_id: int) -> FusionContext | None:
        """The session's fusion context (maps.floor_map), None for the IMU estimator alone;
        the first time, the map it is made of is recorded in the session's meta (a restart or
        a replay rebuilds that exact map). A broken map never refuses the stream: logged, and
        the session runs the IMU estimator."""
        try:
            ctx = await self.read(
                lambda db: load_fusion_context(db, repo.get_session(db, session_id),
                                               cache=self.floor_maps))  # fmt: skip
        except Exception:
            log.exception("session %s: no fusion (its map could not be loaded)", session_id)
            return None
        if ctx is not None:
            rec = ctx.floor_map.record()

            def record(db: Session) -> None:
                s = repo.get_session(db, session_id)
                if FUSION_META_KEY not in (s.meta or {}):
                    repo.set_session_meta(db, s, FUSION_META_KEY, rec)

            await self.write_retrying(record)
        return ctx

    async def _restore(self, session_id: int) -> SessionWorker:
        def load(db: Session) -> tuple[SessionInfo, bytes | None, int, list[tuple[int, Any]],
                                       int | None, float | None]:  # fmt: skip
            s = repo.get_session(db, session_id)
            snap_seq = s.worker_state_seq if s.worker_state is not None else -1
            chunks = [(c.seq, unpack_arrays(c.data)) for c in repo.list_raw_chunks(
                db, session_id, after_seq=snap_seq if snap_seq is not None else -1,
                limit=10**9)]  # fmt: skip
            last = repo.last_raw_seq(db, session_id)
            last_t = None
            if last is not None:
                meta = repo.list_raw_chunks(db, session_id, after_seq=last - 1, with_data=False,
                                            limit=1)  # fmt: skip
                last_t = float(meta[0].t_end_s) if meta else None
            return (SessionInfo.of(s), s.worker_state, snap_seq if snap_seq is not None else -1,
                    chunks, last, last_t)  # fmt: skip

        info, snap, snap_seq, chunks, last, last_t = await self.read(load)
        ctx = await self.fusion_context(session_id)
        opened = await self.estimators.open(session_id, info, snap, ctx)
        opened.add_done_callback(_log_open_failure)
        w = SessionWorker(
            self,
            info,
            processed_seq=snap_seq,
            next_seq=(last + 1) if last is not None else 0,
            last_t_s=last_t,
        )
        for seq, arrays in chunks:  # replay what was stored after the snapshot
            await w._push_store(seq, samples_from_arrays(arrays), None)
        return w

    async def refine(self, session_id: int) -> None:
        """Refine the maps a finished session walked (app.ingest.refiner), after the session's
        own writes, in the refiner process (at a lower priority: it costs as much CPU as the
        session's live processing); with an in-memory database, which a child cannot open, on
        a read thread. Never raises: a failure is logged (the session and its track are stored
        already; ``lodestone map refine --session`` can rerun it)."""
        loop = asyncio.get_running_loop()
        try:
            pool = self._refiner_pool()
            if pool is not None:
                made, failure = await loop.run_in_executor(pool, refiner.job, session_id)
                if failure is not None:
                    log.warning("session %s: refinement at its end failed: %s", session_id,
                                failure)  # fmt: skip
                    return
            else:
                made = await self.read(lambda db: refiner.refine_and_record(db, session_id))
        except concurrent.futures.process.BrokenProcessPool:
            log.warning("session %s: the refiner process died; a new one takes the next",
                        session_id)  # fmt: skip
            self._refiner = None
            return
        except Exception:
            log.exception("session %s: refinement at its end failed", session_id)
            return
        for edge_id, version in made:
            log.info("session %s refined edge %s: version %s", session_id, edge_id, version)

    def _refiner_pool(self) -> concurrent.futures.ProcessPoolExecutor | None:
        if self._refiner is None:
            url = self.factory.kw["bind"].url
            if url.get_backend_name() == "sqlite" and url.database in (None, "", ":memory:"):
                return None
            ctx = multiprocessing.get_context("spawn")  # no fork of a threaded process
            self._refiner = concurrent.futures.ProcessPoolExecutor(
                1, mp_context=ctx, initializer=refiner.init,
                initargs=(url.render_as_string(hide_password=False),
                          self.settings.refiner_nice, os.getpid()))  # fmt: skip
        return self._refiner

    async def _sweep(self) -> None:
        """Sessions silent for ``device_offline_s`` and held by no connection here: an event
        "device_offline" and status timed_out, both also on the live bus."""
        while True:
            await asyncio.sleep(self.settings.sweep_interval_s)
            try:
                await self._sweep_once()
            except Exception as e:  # the database may be restarting; try again next time
                log.warning("offline sweep failed: %s", e)

    async def _sweep_once(self) -> None:
        since = utcnow() - dt.timedelta(seconds=self.settings.device_offline_s)
        held = set(self.connections) | set(self.workers)

        def sweep(db: Session) -> list[tuple[int, int]]:
            out = []
            for s in repo.idle_sessions(db, since):
                if s.id in held or s.kind == "upload":
                    continue
                silent = (utcnow() - _aware(s.last_activity_at)).total_seconds()
                e = repo.add_event(db, "device_offline", session_id=s.id, severity="warning",
                                   payload={"silent_s": round(silent, 1)})  # fmt: skip
                repo.set_session_status(db, s, "timed_out")
                out.append((s.id, e.id))
            return out

        for sid, eid in await self.write(sweep):
            await self.bus.publish(
                event_channel(sid),
                {"type": "event", "kind": "device_offline", "session_id": sid, "event_id": eid},
            )
            await self.bus.publish(status_channel(sid), {"type": "status", "session_id": sid,
                                                         "status": "timed_out"})  # fmt: skip


def snapshot_due(batches: int, every: int, t_s: float | None, last_t_s: float | None,
                 min_s: float) -> bool:  # fmt: skip
    """Whether a session's snapshot goes with this step: ``batches`` since the last one reach
    ``every`` and (``min_s`` > 0) the sensor time ``t_s`` of this batch's end is ``min_s`` past
    ``last_t_s``, whichever comes later. The raw batches are stored, so a restart replays what
    came after the snapshot: the interval only trades that replay against the snapshots'
    cost (~0.4 ms and ~60-110 kB each for a fused session, ~0.13 ms and ~5 kB for the IMU's),
    and sensor time keeps a device that sends small batches from snapshotting more often."""
    if batches < every:
        return False
    if min_s <= 0.0:
        return True
    return t_s is not None and last_t_s is not None and t_s - last_t_s >= min_s


def _warm_checks() -> None:
    from app.ingest.protocol import warm_up

    try:
        warm_up()
    except Exception:  # the first batch loads them instead
        log.exception("the batch checks' kernels were not loaded at start-up")


def _log_open_failure(fut: asyncio.Future[Any]) -> None:
    """A session's estimator that could not be restored (its steps fail after it, naming it)."""
    if not fut.cancelled() and fut.exception() is not None:
        log.error("estimator not restored: %s", fut.exception())


def _aware(t: dt.datetime) -> dt.datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=dt.UTC)


def _transient(e: Exception) -> bool:
    from sqlalchemy.exc import DBAPIError, OperationalError

    return isinstance(e, OperationalError) or bool(getattr(e, "transient", False)) or (
        isinstance(e, DBAPIError) and e.connection_invalidated
    )


def raw_store_fn(session_id: int, batch: Batch) -> RawBatch:
    """The raw batch as the writer's bulk item."""
    return RawBatch(session_id, batch)


def track_row(session_id: int, seq: int, poses: PoseBatch) -> repo.TrackChunkRow:
    """A batch's poses as the writer's bulk row (every field, exactly)."""
    return track_row_of(session_id, seq, track_data(poses))


def track_row_of(session_id: int, seq: int, track: TrackData) -> repo.TrackChunkRow:
    """A track chunk packed by the estimator (app.ingest.compute.track_data) as a bulk row."""
    data, t0, t1, n = track
    return repo.TrackChunkRow(session_id, seq, data, t0, t1, n)
