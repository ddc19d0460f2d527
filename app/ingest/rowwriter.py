"""The row writer: live ingest's raw and track rows stored by a child process.

Every batch makes two rows (its raw samples before its acknowledgement, its poses after its
estimator step), and storing them is most of the database work: packing the arrays, building
and running the bulk statements, the commit. On a thread of the server process that work takes
turns at the server's one GIL with the event loop, and each SQLite call releases the GIL and
must wait to get it back (a convoy: a group of a hundred rows took tens of milliseconds). Here a
child process (:mod:`app.ingest.pipes`) with its own connection does it: it takes every row
waiting as one group and applies it exactly as the hub's writer does (``Writer._apply``: one
bulk statement per kind, one commit; a batch is acknowledged only after the commit that stored
it), then answers each row. The estimator snapshots come here too, each with its batch's track
row (``hub.SnapshotWrite``, a write function applied in its own savepoint, after the group's
bulk rows): with a second writer taking SQLite's write lock every few batches, each waited for
the other in SQLite's busy handler, which sleeps in steps of milliseconds. A snapshot is sent
only after the track rows before it are committed (the worker waits for them first), so the
order that matters holds. Every other write (sessions, status, events) stays on the hub's
writer thread, which commits in its own transactions.

A row whose write failed gets :class:`WriteFailedError`, transient when the database may take it
later (a restart): the raw batch is then refused as ``unavailable`` (the device resends), a
track row is retried. If the child dies, what it had not answered fails the same way and the
next row starts a new child.
"""

from __future__ import annotations

import asyncio
import os
import time
from typing import Any

from app.ingest.pipes import (
    Answer,
    ChildGoneError,
    ChildProcess,
    Request,
    relay_outcome,
    serve,
)
from app.ops import metrics

URL_VAR = "LODESTONE_ROWWRITER_URL"  # the database URL, handed to the child in its environment
MAX_GROUP = 512  # rows in one transaction (as the hub's writer)


class WriteFailedError(Exception):
    """A row not stored; ``transient``: the database may take it later (retry or resend)."""

    def __init__(self, message: str, transient: bool) -> None:
        super().__init__(message)
        self.transient = transient

    def __reduce__(self) -> tuple[Any, ...]:
        return (WriteFailedError, (str(self), self.transient))


class RowWriter:
    """The server's end: ``await write(row)`` returns what ``Writer.write`` would."""

    def __init__(self, url: str) -> None:
        self.child = ChildProcess("row writer", "rowwriter", env={URL_VAR: url},
                                  on_news=self._news)  # fmt: skip
        self._starting: asyncio.Lock | None = None

    @staticmethod
    def _news(value: Any) -> None:
        if isinstance(value, tuple) and value and value[0] == "group":
            metrics.write_group(int(value[1]), float(value[2]))

    async def _running(self) -> ChildProcess:
        if self.child.alive:
            return self.child
        if self._starting is None:
            self._starting = asyncio.Lock()
        async with self._starting:
            if not self.child.alive:  # rows sent now wait in the pipe while it loads
                await self.child.start()
        return self.child

    def ready(self) -> bool:
        """Running and past its start-up (else the hub's writer stores the rows itself); starts
        it when it is not running."""
        c = self.child
        if not c.alive:
            self.start()
            return False
        return c.ready is not None and c.ready.done() and not c.ready.cancelled() \
            and c.ready.exception() is None  # fmt: skip

    def start(self) -> None:
        """Start the child now (in the background), ahead of the first row."""
        if not self.child.alive and not (self._starting is not None and self._starting.locked()):
            task = asyncio.get_running_loop().create_task(self._running())
            task.add_done_callback(lambda t: t.cancelled() or t.exception())

    async def write(self, row: Any) -> Any:
        from app.ingest.hub import RawBatch

        try:
            child = await self._running()
            if isinstance(row, RawBatch) and row.batch.wire is not None:
                fut = child.send("wire", (row.session_id, row.batch.wire))
            elif isinstance(row, RawBatch):
                fut = child.send("raw", (row.session_id, row.batch))
            else:
                fut = child.send("row", (row,))
            return await fut
        except ChildGoneError as e:
            raise WriteFailedError(str(e), transient=True) from None

    def submit(self, row: Any) -> asyncio.Future[Any]:
        """``write(row)`` as a future, once :meth:`ready`: no task per row (two rows a batch,
        a raw batch and a track chunk); a ChildGoneError comes out as :meth:`write`'s
        WriteFailedError."""
        from app.ingest.hub import RawBatch

        out: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        try:
            if isinstance(row, RawBatch) and row.batch.wire is not None:
                fut = self.child.send("wire", (row.session_id, row.batch.wire))
            elif isinstance(row, RawBatch):
                fut = self.child.send("raw", (row.session_id, row.batch))
            else:
                fut = self.child.send("row", (row,))
        except ChildGoneError as e:
            out.set_exception(WriteFailedError(str(e), transient=True))
            return out

        def failed(e: BaseException) -> BaseException:
            return WriteFailedError(str(e), transient=True) if isinstance(e, ChildGoneError) else e

        fut.add_done_callback(lambda f: relay_outcome(f, out, failed))
        return out

    async def stop(self) -> None:
        await self.child.stop()


# ------------------------------------------------------------------------------ the child
class _Failed:
    """A request that could not be read: applied as a write that raises (it fails alone)."""

    def __init__(self, e: Exception) -> None:
        self.e = e

    def __call__(self, _db: Any) -> Any:
        raise self.e


def _engine_factory() -> Any:
    from sqlalchemy import event

    from maps.db import make_engine, session_factory

    url = os.environ[URL_VAR]
    engine = make_engine(url)
    if engine.dialect.name == "sqlite":
        # Two writers share the file (this one and the hub's writer thread): a transaction that
        # took its snapshot before the other's commit could not then write (SQLITE_BUSY_SNAPSHOT,
        # which no busy timeout waits out), so each one takes the write lock as it begins.
        @event.listens_for(engine, "connect")
        def _no_implicit_begin(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.isolation_level = None
            # Checkpoints are the server's checkpointer's (app.ingest.checkpoint), never a
            # commit's here: one in a commit holds every row of its group for 50-150 ms.
            dbapi_connection.execute("PRAGMA wal_autocheckpoint=0")

        @event.listens_for(engine, "begin")
        def _begin_immediate(conn: Any) -> None:
            conn.exec_driver_sql("BEGIN IMMEDIATE")

    return session_factory(engine)


def child_main() -> int:
    from app.ingest.hub import RawBatch, Writer, _transient
    from app.ingest.protocol import decode_binary
    from app.ingest.settings import IngestSettings

    writer = Writer(_engine_factory(), IngestSettings.from_env().raw_zlib_level)

    def item(op: str, args: tuple[Any, ...]) -> Any:
        if op == "wire":  # a binary batch the server has validated already
            return RawBatch(args[0], decode_binary(args[1]))
        return RawBatch(args[0], args[1]) if op == "raw" else args[0]

    def handle(group: list[Request]) -> list[Answer]:
        items: list[tuple[Any, None]] = []
        for _, op, args in group:
            try:
                items.append((item(op, args), None))
            except Exception as e:  # never expected: the server decoded these bytes already
                items.append((_Failed(e), None))
        t0 = time.perf_counter()
        try:
            results = writer._apply(items)
        except Exception as e:  # the commit failed: nothing of this group is stored
            err = WriteFailedError(f"{type(e).__name__}: {e}"[:500], _transient(e))
            return [(rid, False, err) for rid, _, _ in group]
        out: list[Answer] = []
        for (rid, _, _), (ok, value) in zip(group, results, strict=True):
            if ok:
                out.append((rid, True, value))
            else:
                out.append((rid, False, WriteFailedError(
                    f"{type(value).__name__}: {value}"[:500],
                    _transient(value) if isinstance(value, Exception) else False)))  # fmt: skip
        out.append((0, True, ("group", len(items), time.perf_counter() - t0)))
        return out

    return serve(handle, max_group=MAX_GROUP)
