"""Helper processes of the server, spoken to over a pair of pipes: the estimator processes
(:mod:`app.ingest.compute`) and the row writer (:mod:`app.ingest.rowwriter`).

The server process is held to one core by its GIL; work that needs no part of its state runs in
a child instead (``python -m app.ingest.child KIND``), which leaves the event loop (and its GIL)
to the websockets.

Wire: each message is a u32 little-endian length then a pickle; both ends are this module and
the pipes are private to the two processes. Requests are ``(rid, op, args)``; answers are
``(rid, ok, value)``, an exception as the value when not ok; rid 0 is the child's own news
("ready" once it has loaded what it needs; figures it reports). A child takes whatever requests
are waiting (up to ``max_group``) as one group and answers them together: one wake-up of the
server for several. It exits when its input closes (the server stopped, or was killed).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import pickle
import select
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("lodestone.ingest")
_HEAD = struct.Struct("<I")
_ROOT = Path(__file__).resolve().parents[2]  # the folder that holds the ``app`` package

Request = tuple[int, str, tuple[Any, ...]]
Answer = tuple[int, bool, Any]


def relay_outcome(src: asyncio.Future[Any], dst: asyncio.Future[Any],
                  error: Callable[[BaseException], BaseException] | None = None) -> None:
    """Settle ``dst`` as ``src`` ended: its result, its exception (through ``error`` when
    given) or its cancellation; nothing when ``dst`` is settled already (a done callback on
    ``src`` that keeps the caller's future apart from the one the work runs on)."""
    if dst.done():
        return
    if src.cancelled():
        dst.cancel()
        return
    e = src.exception()
    if e is None:
        dst.set_result(src.result())
    else:
        dst.set_exception(e if error is None else error(e))


class ChildGoneError(RuntimeError):
    """The helper process exited (or could not start): what it held is gone with it."""

    transient = True  # a write that failed so can be retried once a new child runs


class _Reader(asyncio.Protocol):
    def __init__(self, child: ChildProcess) -> None:
        self.child = child
        self.buf = bytearray()

    def data_received(self, data: bytes) -> None:
        buf = self.buf
        buf += data
        pos = 0
        while len(buf) - pos >= 4:
            (n,) = _HEAD.unpack_from(buf, pos)
            if len(buf) - pos - 4 < n:
                break
            rid, ok, value = pickle.loads(memoryview(buf)[pos + 4 : pos + 4 + n])
            pos += 4 + n
            self.child.answer(rid, ok, value)
        if pos:
            del buf[:pos]

    def connection_lost(self, exc: Exception | None) -> None:
        self.child.lost()


class ChildProcess:
    """The server's end of one helper process."""

    def __init__(self, name: str, kind: str, env: dict[str, str] | None = None,
                 on_news: Callable[[Any], None] | None = None) -> None:  # fmt: skip
        self.name = name
        self.kind = kind  # what app.ingest.child runs: "compute" or "rowwriter"
        self.env = env or {}  # for the child only (never in its argv, which ps shows)
        self.on_news = on_news
        self.proc: subprocess.Popen[bytes] | None = None
        self.out: asyncio.WriteTransport | None = None
        self.pending: dict[int, asyncio.Future[Any]] = {}
        self.ready: asyncio.Future[None] | None = None
        self.alive = False
        self._rid = 0
        self._outbox = bytearray()
        self._stopping = False

    async def start(self) -> None:
        """Start the process; ``ready`` is done once it has loaded what it needs."""
        loop = asyncio.get_running_loop()
        env = {**os.environ, **self.env, "LODESTONE_HELPER_PARENT": str(os.getpid()),
               "PYTHONPATH": os.pathsep.join(
                   p for p in (str(_ROOT), os.environ.get("PYTHONPATH", "")) if p)}  # fmt: skip
        proc = subprocess.Popen([sys.executable, "-m", "app.ingest.child", self.kind],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)  # fmt: skip
        assert proc.stdin is not None and proc.stdout is not None
        self.proc, self.alive, self._stopping = proc, True, False
        self.ready = loop.create_future()
        self.out, _ = await loop.connect_write_pipe(asyncio.BaseProtocol, proc.stdin)
        await loop.connect_read_pipe(lambda: _Reader(self), proc.stdout)

    def answer(self, rid: int, ok: bool, value: Any) -> None:
        if rid == 0:
            if value == "ready":
                if self.ready is not None and not self.ready.done():
                    self.ready.set_result(None)
            elif self.on_news is not None:
                self.on_news(value)
            return
        fut = self.pending.pop(rid, None)
        if fut is None or fut.done():
            return
        if ok:
            fut.set_result(value)
        else:
            fut.set_exception(value if isinstance(value, BaseException) else
                              ChildGoneError(str(value)))  # fmt: skip

    def lost(self) -> None:
        if not self.alive:
            return
        self.alive = False
        self._outbox = bytearray()  # requests not yet written: failed below, never resent
        code = self.proc.poll() if self.proc is not None else None
        if not self._stopping:
            log.warning("%s process exited (%s)", self.name, code)
        err = ChildGoneError(f"the {self.name} process exited")
        for fut in self.pending.values():
            if not fut.done():
                fut.set_exception(err)
        self.pending.clear()
        if self.ready is not None and not self.ready.done():
            self.ready.set_exception(err)

    def send(self, op: str, args: tuple[Any, ...]) -> asyncio.Future[Any]:
        if not self.alive or self.out is None or self.out.is_closing():
            raise ChildGoneError(f"the {self.name} process is not running")
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[Any] = loop.create_future()
        self._rid += 1
        body = pickle.dumps((self._rid, op, args), protocol=5)
        self.pending[self._rid] = fut
        # Requests made in one turn of the event loop go out in one write (one system call,
        # one wake-up of the child) at the end of the turn.
        if not self._outbox:
            loop.call_soon(self._flush)
        self._outbox += _HEAD.pack(len(body))
        self._outbox += body
        return fut

    def _flush(self) -> None:
        data, self._outbox = bytes(self._outbox), bytearray()
        if self.out is not None and not self.out.is_closing():
            self.out.write(data)

    async def stop(self, timeout_s: float = 5.0) -> None:
        self._stopping = True
        if self.out is not None:
            self.out.close()  # the child sees its input end and exits
        proc = self.proc
        if proc is None:
            return
        end = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < end:
            await asyncio.sleep(0.02)
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        self.alive = False


# ------------------------------------------------------------------------------ the child's end
class _Input:
    """The request pipe (fd 0), read in large pieces; knows whether more is waiting."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()

    def _fill(self) -> bool:
        data = os.read(self.fd, 1 << 16)
        self.buf += data
        return bool(data)

    def message(self, block: bool) -> Request | None:
        """The next request; None at the end of input or (not ``block``) when none is whole."""
        while True:
            if len(self.buf) >= 4:
                (n,) = _HEAD.unpack_from(self.buf)
                if len(self.buf) >= 4 + n:
                    req: Request = pickle.loads(memoryview(self.buf)[4 : 4 + n])
                    del self.buf[: 4 + n]
                    return req
            if not block and not select.select([self.fd], [], [], 0)[0]:
                return None
            if not self._fill():
                raise EOFError


def serve(handle: Callable[[list[Request]], list[Answer]], max_group: int,
          prepare: Callable[[], None] | None = None) -> int:  # fmt: skip
    """The child's loop: groups of waiting requests to ``handle``, its answers back."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed goes to stderr, never into the answers
    inp = _Input(0)
    if prepare is not None:
        try:
            prepare()
        except Exception:  # a request will show the real error; the process still serves
            log.exception("helper process: preparation failed")

    def write(msg: Answer) -> None:
        try:
            body = pickle.dumps(msg, protocol=5)
        except Exception as e:  # an unpicklable value or exception: its text instead
            body = pickle.dumps((msg[0], False, RuntimeError(f"{type(e).__name__}: {msg[2]!r}")))
        out.write(_HEAD.pack(len(body)) + body)

    with contextlib.suppress(EOFError, BrokenPipeError, KeyboardInterrupt):
        write((0, True, "ready"))
        out.flush()
        while True:
            first = inp.message(block=True)
            assert first is not None
            group = [first]
            while len(group) < max_group:
                nxt = inp.message(block=False)
                if nxt is None:
                    break
                group.append(nxt)
            for answer in handle(group):
                write(answer)
            out.flush()
    with contextlib.suppress(OSError):
        out.close()
    return 0
