"""The device websocket, ``/ws/device`` (docs/protocol.md): authentication, hello, batches,
acknowledgements, errors, poses and guidance back.

One :class:`DeviceConnection` per websocket. Messages of one connection are handled in order:
decode and validate (pure, cheap), store (the hub's writer, group commit), acknowledge, hand to
the session's worker. Outgoing messages go through one sender task: acknowledgements and errors
in order, poses coalesced to the newest (a device that reads slowly misses poses, never acks).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from sqlalchemy.orm import Session
from starlette.websockets import WebSocketState

from app.ingest import protocol as P  # noqa: N812
from app.ingest.hub import Hub, Queued, SessionInfo, SessionWorker, raw_store_fn
from app.live import guidance_channel, status_channel
from app.ops import metrics
from maps import repository as repo
from maps.errors import MapsError
from maps.models import utcnow

log = logging.getLogger("lodestone.ingest")
router = APIRouter()

CLOSE_POLICY = 1008  # auth refused, token in the URL, too many errors
CLOSE_REPLACED = 4000  # another connection took the session over


class _Bucket:
    """A token bucket: ``rate`` per second, ``burst`` at most."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst, self.level, self.t = rate, burst, burst, time.monotonic()

    def take(self, n: float) -> float:
        """Take ``n``; 0.0 if allowed, else the seconds to wait before it would be."""
        now = time.monotonic()
        self.level = min(self.burst, self.level + (now - self.t) * self.rate)
        self.t = now
        if n <= self.level:
            self.level -= n
            return 0.0
        return (n - self.level) / self.rate


def _bearer(ws: WebSocket) -> str | None:
    h = ws.headers.get("authorization")
    if not h:
        return None
    scheme, _, token = h.partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else ""


class DeviceConnection:
    def __init__(self, ws: WebSocket, hub: Hub) -> None:
        self.ws = ws
        self.hub = hub
        s = hub.settings
        self.msg_bucket = _Bucket(s.max_messages_per_s, 2 * s.max_messages_per_s)
        self.sample_bucket = _Bucket(s.max_samples_per_s, 2 * s.max_samples_per_s)
        self.err_bucket = _Bucket(s.max_errors_per_min / 60.0, s.max_errors_per_min)
        self.out: deque[dict[str, Any] | str] = deque()
        self.latest_pose: dict[str, Any] | None = None
        self.wake = asyncio.Event()
        self.closed = False
        self.device_id: int | None = None
        self.worker: SessionWorker | None = None
        self.session_id: int | None = None

    # ------------------------------------------------------------------ sending
    def send(self, msg: dict[str, Any]) -> None:
        self.out.append(msg)
        self.wake.set()

    def send_text(self, text: str) -> None:
        """A message already in its JSON text (an acknowledgement), in order with the others."""
        self.out.append(text)
        self.wake.set()

    def offer_pose(self, msg: dict[str, Any]) -> None:
        self.latest_pose = msg
        self.wake.set()

    async def _sender(self) -> None:
        while not self.closed:
            await self.wake.wait()
            self.wake.clear()
            while self.out or self.latest_pose is not None:
                item: dict[str, Any] | str
                if self.out:
                    item = self.out.popleft()
                else:
                    assert self.latest_pose is not None
                    item, self.latest_pose = self.latest_pose, None
                try:
                    if isinstance(item, str):
                        await self.ws.send_text(item)
                    else:
                        await self.ws.send_json(item)
                except Exception:
                    self.closed = True
                    return

    async def _flush_out(self, timeout_s: float = 2.0) -> None:
        end = time.monotonic() + timeout_s
        while self.out and not self.closed and time.monotonic() < end:
            await asyncio.sleep(0.01)

    async def close(self, code: int, reason: str) -> None:
        await self._flush_out()
        self.closed = True
        self.wake.set()
        if self.ws.client_state == WebSocketState.CONNECTED:
            with contextlib.suppress(Exception):
                await self.ws.close(code, reason[:120])

    def error(self, e: P.ProtocolError, seq: int | None = None) -> bool:
        """Send an error; False when the device has sent too many (close it then)."""
        self.send(P.error_message(e, seq))
        metrics.refused(e.code)
        return self.err_bucket.take(1) == 0.0

    # ------------------------------------------------------------------ the connection
    async def serve(self) -> None:
        self.hub.start_helpers()
        sender = asyncio.create_task(self._sender())
        try:
            await self._serve()
        except WebSocketDisconnect:
            pass
        except Exception as e:  # never let one connection's failure escape to the server
            log.exception("device connection failed")
            self.send(
                {
                    "type": "error",
                    "code": "unavailable",
                    "field": "server",
                    "msg": f"internal error ({type(e).__name__}); reconnect and resume",
                    "retry_after_s": 1.0,
                }
            )
            await self.close(1011, "internal error")
        finally:
            self.closed = True
            self.wake.set()
            sender.cancel()
            with contextlib.suppress(BaseException):
                await sender
            await self._detach()

    async def _serve(self) -> None:
        ws = self.ws
        if any(k.lower() in {"token", "access_token", "auth", "key"} or "lsd_" in v
               for k, v in ws.query_params.multi_items()):  # fmt: skip
            self.send(P.error_message(P.ProtocolError(
                "token_in_url", "url", "a token in the URL is refused (URLs end up in logs): "
                "rotate this device's token and send it in the Authorization header or the "
                "hello")))  # fmt: skip
            await self.close(CLOSE_POLICY, "token in URL")
            return
        header_token = _bearer(ws)
        if header_token is not None and not await self._authenticate(header_token):
            return
        # The hello: the first message, within hello_timeout_s.
        try:
            first = await asyncio.wait_for(ws.receive(), self.hub.settings.hello_timeout_s)
        except TimeoutError:
            self.send(P.error_message(P.ProtocolError("hello_timeout", "hello",
                                                      "no hello in time")))  # fmt: skip
            await self.close(CLOSE_POLICY, "no hello")
            return
        if first.get("type") == "websocket.disconnect":
            return
        text = first.get("text")
        try:
            if text is None:
                raise P.ProtocolError("hello_expected", "message",
                                      "the first message is a JSON hello")  # fmt: skip
            msg = P.decode_text(text)
            if not isinstance(msg, P.Hello):
                raise P.ProtocolError("hello_expected", "type", "the first message is a hello")
        except P.ProtocolError as e:
            self.send(P.error_message(e))
            await self.close(CLOSE_POLICY, "bad hello")
            return
        if self.device_id is None:
            if msg.token is None:
                self.send(P.error_message(P.ProtocolError(
                    "unauthorized", "token", "send the device token in the Authorization: Bearer "
                    "header or in the hello's token field")))  # fmt: skip
                await self.close(CLOSE_POLICY, "unauthorized")
                return
            if not await self._authenticate(msg.token):
                return
        if not await self._open_session(msg):
            return
        await self._loop()

    async def _authenticate(self, token: str) -> bool:
        def auth(db: Session) -> int | None:
            d = repo.authenticate_device(db, token)
            if d is None:
                return None
            d.last_seen_at = utcnow()
            return d.id

        try:
            device_id = await self.hub.write(auth) if token else None
        except Exception as e:
            log.warning("device authentication failed: %s", e)
            self.send(P.error_message(P.ProtocolError(
                "unavailable", "storage", "try again shortly", retry_after_s=1.0)))  # fmt: skip
            await self.close(1013, "try again later")
            return False
        if device_id is None:
            self.send(P.error_message(P.ProtocolError(
                "unauthorized", "token", "unknown or revoked device token")))  # fmt: skip
            await self.close(CLOSE_POLICY, "unauthorized")
            return False
        self.device_id = device_id
        return True

    async def _open_session(self, hello: P.Hello) -> bool:
        device_id = self.device_id
        assert device_id is not None
        if hello.resume_session_id is not None:
            sid = hello.resume_session_id

            def check(db: Session) -> str | None:
                s = repo.find_session(db, sid)
                if s is None or s.device_id != device_id:
                    return "forbidden"
                if s.status in {"ended", "timed_out"}:
                    return s.status
                return None

            why = await self.hub.read(check)
            if why == "forbidden":
                self.send(P.error_message(P.ProtocolError(
                    "forbidden", "session.resume",
                    f"session {sid} is not this device's (or does not exist)")))  # fmt: skip
                await self.close(CLOSE_POLICY, "forbidden")
                return False
            if why is not None:
                self.send(P.error_message(P.ProtocolError(
                    "session_closed", "session.resume",
                    f"session {sid} has {why}; start a new one")))  # fmt: skip
                await self.close(1000, "session closed")
                return False
            resumed = True
        else:
            st = hello.start
            assert st is not None

            def create(db: Session) -> int:
                s = repo.create_session(
                    db, kind=st.kind, device_id=device_id, building_id=st.building_id,
                    floor_id=st.floor_id, destination_node_id=st.destination_node_id,
                    meta=hello.meta(),
                )  # fmt: skip
                return s.id

            try:
                sid = await self.hub.write(create)
            except MapsError as e:
                self.send(P.error_message(P.ProtocolError(
                    e.kind, f"session.start.{e.field}", e.reason)))  # fmt: skip
                await self.close(1000, "bad session")
                return False
            resumed = False
        async with self.hub.lock(sid):
            old = self.hub.connections.get(sid)
            if old is not None and old is not self:
                old.worker = None
                old.send(
                    {
                        "type": "error",
                        "code": "replaced",
                        "field": "session",
                        "msg": "another connection of this device took the session over",
                    }
                )
                self.hub.spawn(old.close(CLOSE_REPLACED, "replaced"))
            self.hub.connections[sid] = self
            try:
                w = await self.hub.worker_for(sid)
            except Exception:
                self.hub.connections.pop(sid, None)
                raise
            w.on_pose = self.offer_pose
            self.worker = w
            self.session_id = sid
        self.hub.spawn(self._forward_guidance(sid))
        await self.hub.bus.publish(status_channel(sid), {"type": "status", "session_id": sid,
                                                         "status": "connected"})  # fmt: skip
        s = self.hub.settings
        self.send({
            "type": "welcome", "protocol": P.PROTOCOL_VERSION, "session_id": sid,
            "resumed": resumed, "next_seq": w.next_seq,
            "last_acked_seq": w.next_seq - 1 if w.next_seq > 0 else None,
            "limits": {
                "max_message_bytes": P.MAX_MESSAGE_BYTES, "max_batch_samples": P.MAX_BATCH_SAMPLES,
                "max_messages_per_s": s.max_messages_per_s,
                "max_samples_per_s": s.max_samples_per_s,
                "device_offline_s": s.device_offline_s,
            },
        })  # fmt: skip
        return True

    async def _forward_guidance(self, sid: int) -> None:
        """Guidance published for this session on the live bus goes to the device."""
        async with self.hub.bus.subscribe(guidance_channel(sid)) as sub:
            while not self.closed and self.worker is not None:
                got = await sub.get(timeout_s=1.0)
                if got is not None and got[1].get("type") == "guidance":
                    self.send(got[1])

    async def _loop(self) -> None:
        while not self.closed:
            m = await self.ws.receive()
            if m["type"] == "websocket.disconnect":
                return
            if self.worker is None:  # replaced by a newer connection
                return
            received = time.time()
            data = m.get("bytes")
            text = m.get("text")
            size = len(data) if data is not None else len(text or "")
            try:
                wait = self.msg_bucket.take(1)
                if wait:
                    raise P.ProtocolError(
                        P.RATE_LIMITED,
                        "message",
                        f"over {self.hub.settings.max_messages_per_s:g} messages/s",
                        retry_after_s=round(wait, 3),
                    )
                if size > P.MAX_MESSAGE_BYTES:
                    raise P.ProtocolError(
                        P.TOO_LARGE, "message", f"{size} bytes; at most {P.MAX_MESSAGE_BYTES}"
                    )
                msg: P.Message = P.decode_binary(data) if data is not None \
                    else P.decode_text(text or "")  # fmt: skip
            except P.ProtocolError as e:
                if not self.error(e, _peek_seq(data, text)):
                    await self._too_many()
                    return
                continue
            if isinstance(msg, P.Batch):
                ok = await self._batch(msg, received)
            elif isinstance(msg, P.Control):
                ok = await self._control(msg)
            else:
                ok = self.error(P.ProtocolError("unexpected_hello", "type",
                                                "hello only once, first"))  # fmt: skip
            if not ok:
                await self._too_many()
                return

    async def _too_many(self) -> None:
        self.send(
            {
                "type": "error",
                "code": "too_many_errors",
                "field": "connection",
                "msg": "too many refused messages; closing",
            }
        )
        await self.close(CLOSE_POLICY, "too many errors")

    async def _batch(self, batch: P.Batch, received: float) -> bool:
        w = self.worker
        assert w is not None and self.session_id is not None
        if w.done.is_set():  # its worker failed (its estimator process died, say): the device
            # reconnects (1011 below) and the session resumes from its snapshot and batches
            raise RuntimeError(f"session {self.session_id}'s worker has stopped")
        wait = self.sample_bucket.take(len(batch.samples))
        if wait:
            return self.error(P.ProtocolError(
                P.RATE_LIMITED, "t_s", f"over {self.hub.settings.max_samples_per_s:g} samples/s",
                retry_after_s=round(wait, 3)), batch.seq)  # fmt: skip
        if batch.seq > w.next_seq:
            return self.error(P.ProtocolError(
                "seq_gap", "seq", f"expected {w.next_seq}; resend from there",
                expected_seq=w.next_seq), batch.seq)  # fmt: skip
        duplicate = batch.seq < w.next_seq
        if not duplicate:
            try:
                P.check_continuity(batch, w.last_t_s)
            except P.ProtocolError as e:
                return self.error(e, batch.seq)
            await w.wait_for_room()
        try:
            stored = await asyncio.shield(self._store(w, batch, received))
        except Exception as e:
            log.warning("session %s seq %s not stored: %s", self.session_id, batch.seq, e)
            return self.error(P.ProtocolError(
                "unavailable", "storage", "the batch could not be stored now; resend it",
                retry_after_s=1.0), batch.seq)  # fmt: skip
        self.send_text(_ack_text(batch.seq, not stored[0], stored[1]))
        metrics.batch_acked(len(batch.samples), stored[0], time.time() - received)
        return True

    def _store(self, w: SessionWorker, batch: P.Batch,
               received: float) -> asyncio.Future[tuple[bool, bool]]:  # fmt: skip
        """Store, then (if new) advance and queue: one unit, whatever becomes of the connection
        awaiting it (the advance runs in the write's done callback: no task per batch)."""
        assert self.session_id is not None
        out: asyncio.Future[tuple[bool, bool]] = asyncio.get_running_loop().create_future()

        def done(f: asyncio.Future[repo.ChunkStored]) -> None:
            if f.cancelled():
                out.cancel()
            elif f.exception() is not None:
                out.set_exception(f.exception())  # type: ignore[arg-type]
            else:
                try:
                    out.set_result(self._stored(w, batch, received, f.result()))
                except Exception as e:  # never expected; the connection must not hang on it
                    out.set_exception(e)

        self.hub.submit(raw_store_fn(self.session_id, batch)).add_done_callback(done)
        return out

    @staticmethod
    def _stored(w: SessionWorker, batch: P.Batch, received: float,
                r: repo.ChunkStored) -> tuple[bool, bool]:  # fmt: skip
        """The batch is stored (or was): advance the session and queue it for its worker."""
        stored = time.time()
        metrics.stage("stored", stored - received)
        if r.created:
            if batch.seq == w.next_seq:
                w.next_seq = batch.seq + 1
                w.last_t_s = float(batch.samples.t_s[-1])
            w.queue.put_nowait(Queued(batch, received, stored))
        elif batch.seq == w.next_seq:
            # Stored already although this connection never saw it stored: a commit whose
            # answer was lost (the database went down mid-commit, the device was told
            # "unavailable" and resent). Advance as if it were new, or every later batch is a
            # seq_gap and the device resends this one forever. The worker gets it if the bytes
            # are the same; if not, it reads the stored batch when the next one arrives.
            w.next_seq = batch.seq + 1
            w.last_t_s = float(batch.samples.t_s[-1])
            if r.identical:
                w.queue.put_nowait(Queued(batch, received, stored))
        return r.created, r.identical

    async def _control(self, c: P.Control) -> bool:
        w = self.worker
        sid = self.session_id
        assert w is not None and sid is not None
        if c.type == "ping":
            self.send({"type": "pong", "t_unix_s": time.time()})
            with contextlib.suppress(Exception):
                await self.hub.write(lambda db: repo.touch_session(db, repo.get_session(db, sid)))
            return True
        if c.type in ("pause", "resume"):
            status = "paused" if c.type == "pause" else "active"
            await self.hub.write(
                lambda db: repo.set_session_status(db, repo.get_session(db, sid), status)
            )
            await self.hub.bus.publish(
                status_channel(sid), {"type": "status", "session_id": sid, "status": status}
            )
            self.send({"type": "status", "session_id": sid, "status": status})
            return True
        if c.type == "repeat":
            guide = self.hub.guides.get(sid)
            if guide is None:
                return self.error(P.ProtocolError(
                    "no_guidance", "type", "this session has no destination"))  # fmt: skip
            await guide.repeat()
            return True
        # end: flush the estimator, store the last poses, close the session.
        loop = asyncio.get_running_loop()
        w.ended = loop.create_future()
        w.retiring = True
        w.queue.put_nowait("end")
        summary = await w.ended
        self.worker = None
        self.hub.connections.pop(sid, None)
        self.send(summary)
        await self.close(1000, "ended")
        return True

    async def _detach(self) -> None:
        sid = self.session_id
        if sid is None:
            return
        async with self.hub.lock(sid):
            if self.hub.connections.get(sid) is self:
                self.hub.connections.pop(sid, None)
                w = self.worker
                if w is not None and not w.retiring:
                    w.retiring = True
                    w.on_pose = None
                    w.queue.put_nowait("retire")
                await self.hub.bus.publish(
                    status_channel(sid),
                    {"type": "status", "session_id": sid, "status": "disconnected"},
                )
        self.worker = None


def _ack_text(seq: int, duplicate: bool, identical: bool) -> str:
    """An acknowledgement's JSON, ``{"type": "ack", "seq", "duplicate", "identical"?}`` (the
    last only when false: a repeat with other bytes, the stored batch stands), written directly:
    one per batch, and ``json.dumps`` of the dict cost as much as the rest of the ack."""
    return (f'{{"type":"ack","seq":{int(seq)},"duplicate":{"true" if duplicate else "false"}'
            + ("}" if identical else ',"identical":false}'))  # fmt: skip


def _peek_seq(data: bytes | None, text: str | None) -> int | None:
    """The seq of a refused batch, where it can be read (so the device knows which one)."""
    if data is not None and len(data) >= P.BINARY_HEADER.size and data[:4] == P.BINARY_MAGIC:
        return int(P.BINARY_HEADER.unpack_from(data)[4])
    if text is not None and len(text) < P.MAX_MESSAGE_BYTES:
        import json

        try:
            obj = json.loads(text)
        except (ValueError, RecursionError):
            return None
        if isinstance(obj, dict) and type(obj.get("seq")) is int and 0 <= obj["seq"] <= P.MAX_SEQ:
            return int(obj["seq"])
    return None


@router.websocket("/ws/device")
async def device_socket(ws: WebSocket) -> None:
    hub: Hub = ws.app.state.ingest
    await ws.accept()
    await DeviceConnection(ws, hub).serve()


__all__ = ["router", "DeviceConnection", "SessionInfo"]
