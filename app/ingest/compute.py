"""Where the sessions' estimators run: in estimator processes (the default), or on threads of the
server process (``LODESTONE_INGEST_PROCESSES=0``).

The server process is held to one core by the GIL, and its event loop has the websockets, the
decoding and the database to do; each estimator step (the push, the pose message, the track chunk
packed for storage, the periodic snapshot) is Python work around the numba kernels that would
otherwise take its turn at the same GIL. So each session's estimator lives in one of
``processes`` child processes (``python -m app.ingest.compute``), pinned to it from ``open`` to
``close``: its state never crosses a process boundary except as the snapshot it is restored from
(and as which it is stored). The server process sends one request per batch down a pipe and gets
back the pose message (without its time stamps: those are the server's, set when it publishes),
the packed track chunk and, when asked, the snapshot. A session sends its next request only after
the answer to the last, so a session with a long backlog takes its turn with the others.

The same operations (:class:`Sessions`) run on a thread pool when ``processes`` is 0: the
results are identical (tests/test_ingest_e2e.py compares the stored track with an offline run).

The pipes and their wire are :mod:`app.ingest.pipes`'s; a request's args start with the session
id.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.ingest.fused_session import LiveFusion, fused_track_data, is_fused_snapshot
from app.ingest.pipes import Answer, ChildGoneError, ChildProcess, Request, serve
from app.ingest.protocol import decode_binary
from estimator import Estimator, PoseBatch, Samples
from estimator.quaternion import qabout_z, qmul
from maps.arrays import pack_arrays
from maps.floor_map import FloorMap, FusionContext

log = logging.getLogger("lodestone.ingest")


@dataclass
class SessionInfo:
    id: int
    kind: str
    device_id: int | None
    walker_id: int | None
    building_id: int | None
    floor_id: int | None
    frame_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_yaw_rad: float = 0.0

    @classmethod
    def of(cls, s: Any) -> SessionInfo:
        frame = (s.meta or {}).get("frame") or {}
        o = frame.get("origin_m") or [0.0, 0.0, 0.0]
        return cls(s.id, s.kind, s.device_id, s.walker_id, s.building_id, s.floor_id,
                   (float(o[0]), float(o[1]), float(o[2]) if len(o) > 2 else 0.0),
                   float(frame.get("yaw_rad") or 0.0))  # fmt: skip


def pose_arrays(p: PoseBatch) -> dict[str, np.ndarray]:
    """A PoseBatch as the arrays of a track chunk (every field, exactly)."""
    return {
        "t_s": p.t_s, "position_m": p.position_m, "velocity_mps": p.velocity_mps,
        "orientation": p.orientation, "position_std_m": p.position_std_m, "stance": p.stance,
        "heading_rad": p.heading_rad, "mag_used": p.mag_used,
        "stance_statistic": p.stance_statistic,
    }  # fmt: skip


# A batch's track chunk as stored: (packed arrays, first t_s, last t_s, pose count).
TrackData = tuple[bytes, float, float, int]


def track_data(poses: PoseBatch, zlib_level: int = 6) -> TrackData:
    t0 = float(poses.t_s[0]) if len(poses) else 0.0
    t1 = float(poses.t_s[-1]) if len(poses) else 0.0
    return pack_arrays(pose_arrays(poses), zlib_level), t0, t1, len(poses)


def pose_message(info: SessionInfo, est: Estimator, poses: PoseBatch,
                 seq: int) -> dict[str, Any] | None:  # fmt: skip
    """The newest pose as a floor-frame message (final if the batch made one, else the
    provisional pose inside the current swing); the caller stamps ``published_unix_s``."""
    if len(poses):
        p = poses[len(poses) - 1]
        heading = float(poses.heading_rad[-1])
    else:
        prov = est.provisional()
        if prov is None:
            return None
        p = prov
        heading = float("nan")
    yaw = info.frame_yaw_rad
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = (float(v) for v in p.position_m)
    o = info.frame_origin_m
    q = qmul(qabout_z(yaw), np.asarray(p.orientation, dtype=np.float64))
    if not math.isfinite(heading):
        w, qx, qy, qz = (float(v) for v in q)
        heading = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    else:
        heading = math.remainder(heading + yaw, math.tau)
    return {
        "type": "pose", "session_id": info.id, "walker_id": info.walker_id,
        "device_id": info.device_id, "building_id": info.building_id,
        "floor_id": info.floor_id, "seq": seq, "t_s": p.t_s,
        "position_m": [c * x - s * y + o[0], s * x + c * y + o[1], z + o[2]],
        "heading_rad": heading, "orientation": [float(v) for v in q],
        "position_std_m": float(p.position_std_m), "stance": bool(p.stance),
        "final": bool(p.final),
    }  # fmt: skip


# A step's answer: the pose message (or None), the track chunk, the snapshot (or None), the
# match messages of a fused session (app.ingest.fused_session; [] for the IMU estimator).
StepResult = tuple[dict[str, Any] | None, TrackData, bytes | None, list[dict[str, Any]]]
# The end's answer: the flush's pose message, its track chunk, the final snapshot, samples seen.
FlushResult = tuple[dict[str, Any] | None, TrackData, bytes, int]


MAPS_PER_PROCESS = 4  # floor maps an estimator process keeps for the next sessions opened there


@dataclass(frozen=True)
class ContextByRef:
    """A fusion context as an ``open`` sends it to an estimator process: its floor map (some
    0.8 MB pickled for the demo floor) only the first time that process gets it, else only
    ``ref``, the map the process holds already (ProcessCompute: the server keeps every map a
    process holds alive, so a ``ref``, the map object's id, is never another map's meanwhile);
    ``evict``: the refs the process drops first (the server's choice, so both ends agree)."""

    ref: int
    floor_map: FloorMap | None  # None: the process holds ``ref`` already
    evict: tuple[int, ...]
    mts_calibration: Any
    initial_pose: tuple[float, float, float] | None
    mts_baseline_m: float | None


class ComputeError(RuntimeError):
    """The estimator process of a session is gone (its state with it): the session resumes from
    its stored snapshot and batches on its next connection."""


class Sessions:
    """The estimators of the sessions pinned here, and the operations on them: the IMU
    :class:`Estimator`, or the full fusion (:class:`~app.ingest.fused_session.LiveFusion`) for
    a session opened with a fusion context (its floor has a map). A session whose stored
    snapshot is the IMU estimator's (it began before its floor had a map) stays on it."""

    def __init__(self, track_zlib_level: int = 6) -> None:
        self.live: dict[int, tuple[SessionInfo, Estimator | LiveFusion]] = {}
        self.level = track_zlib_level  # the track chunks' (IngestSettings.track_zlib_level)
        self.maps: dict[int, FloorMap] = {}  # ContextByRef.ref → the floor map held here

    def context(self, c: ContextByRef) -> FusionContext:
        """The fusion context an ``open`` sent by reference, with the map held here."""
        for ref in c.evict:
            self.maps.pop(ref, None)
        if c.floor_map is not None:
            self.maps[c.ref] = c.floor_map
        fm = self.maps.get(c.ref)
        if fm is None:  # never expected: the server sends a map before naming it
            raise ComputeError(f"floor map {c.ref} is not held by this estimator process")
        return FusionContext(fm, c.mts_calibration, c.initial_pose, c.mts_baseline_m)

    def run(self, op: str, sid: int, args: tuple[Any, ...]) -> Any:
        if op == "open":
            info, snap, ctx = args if len(args) == 3 else (*args, None)
            if isinstance(ctx, ContextByRef):
                ctx = self.context(ctx)
            est: Estimator | LiveFusion
            if ctx is not None and (snap is None or is_fused_snapshot(snap)):
                est = LiveFusion(ctx, snap)
            elif snap is not None and is_fused_snapshot(snap):
                raise ComputeError(f"session {sid} was fused but its map could not be loaded "
                                   "(its edge map versions are gone?): not resumed")  # fmt: skip
            else:
                est = Estimator.restore(snap) if snap is not None else Estimator()
            self.live[sid] = (info, est)
            return None
        if op == "close":
            self.live.pop(sid, None)
            return None
        got = self.live.get(sid)
        if got is None:
            raise ComputeError(f"session {sid} has no estimator here (open it first)")
        info, est = got
        if isinstance(est, LiveFusion):
            return _run_fused(op, info, est, args, self.level)
        if op == "step":
            samples, seq, want_snapshot = args
            if isinstance(samples, bytes):  # a binary batch the server has validated already
                samples = decode_binary(samples).samples
            poses = est.push(samples)
            snap = est.snapshot() if want_snapshot else None
            return pose_message(info, est, poses, seq), track_data(poses, self.level), snap, []
        if op == "flush":
            (seq,) = args
            poses = est.flush()
            return pose_message(info, est, poses, seq), track_data(poses, self.level), \
                est.snapshot(), est.samples_seen  # fmt: skip
        if op == "snapshot":
            return est.snapshot()
        raise ValueError(f"unknown estimator operation {op!r}")


def _run_fused(op: str, info: SessionInfo, est: LiveFusion, args: tuple[Any, ...],
               level: int) -> Any:  # fmt: skip
    """``Sessions.run``'s step, flush and snapshot for a fused session (the same answers)."""
    frame = (info.frame_origin_m, info.frame_yaw_rad)
    if op == "step":
        samples, seq, want_snapshot = args
        if isinstance(samples, bytes):
            samples = decode_binary(samples).samples
        poses = est.push(samples)
        matches = est.take_matches(info.id)
        snap = est.snapshot() if want_snapshot else None
        return est.pose_message(info, poses, seq), fused_track_data(frame, poses, level), snap, \
            matches  # fmt: skip
    if op == "flush":
        (seq,) = args
        poses = est.flush()
        est.take_matches(info.id)  # the last ones are not published: the session is over
        return est.pose_message(info, poses, seq), fused_track_data(frame, poses, level), \
            est.snapshot(), est.samples_seen  # fmt: skip
    if op == "snapshot":
        return est.snapshot()
    raise ValueError(f"unknown estimator operation {op!r}")


# ------------------------------------------------------------------------------ the backends
class ThreadCompute:
    """The operations on a thread pool of the server process (``processes`` = 0)."""

    def wants_wire(self, sid: int) -> bool:
        return False  # steps take the decoded samples

    def __init__(self, pool: concurrent.futures.ThreadPoolExecutor,
                 track_zlib_level: int = 6) -> None:  # fmt: skip
        self.pool = pool
        self.sessions = Sessions(track_zlib_level)

    async def call(self, op: str, sid: int, *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(
            self.pool, self.sessions.run, op, sid, args)  # fmt: skip

    def start(self) -> None:
        pass

    async def open(self, sid: int, info: SessionInfo, snap: bytes | None,
                   ctx: FusionContext | None = None) -> asyncio.Future[Any]:  # fmt: skip
        """Restore the session's estimator (awaited: the pool's threads could otherwise run the
        session's first step before it); a done future, as ProcessCompute's."""
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        fut.set_result(await self.call("open", sid, info, snap, ctx))
        return fut

    async def close(self) -> None:
        self.sessions.live.clear()


class _Child(ChildProcess):
    def __init__(self, index: int) -> None:
        super().__init__(f"estimator {index}", "compute")
        self.sessions = 0  # pinned here now
        # The floor maps this process holds (ContextByRef), least recently sent first; kept
        # alive here so that no other map gets one's id while the process holds it.
        self.maps: collections.OrderedDict[int, FloorMap] = collections.OrderedDict()

    def by_ref(self, ctx: FusionContext) -> ContextByRef:
        """``ctx`` as this process's ``open`` takes it: its map sent only if not held there."""
        fm = ctx.floor_map
        ref = id(fm)
        held = self.maps.get(ref) is fm
        self.maps[ref] = fm
        self.maps.move_to_end(ref)
        evict = []
        while len(self.maps) > MAPS_PER_PROCESS:
            evict.append(self.maps.popitem(last=False)[0])
        return ContextByRef(ref, None if held else fm, tuple(evict), ctx.mts_calibration,
                            ctx.initial_pose, ctx.mts_baseline_m)  # fmt: skip


class ProcessCompute:
    """The operations in ``n`` estimator processes, each session pinned to one from ``open`` to
    ``close`` (the least loaded at its ``open``).

    The processes start at the first ``open`` (or :meth:`start`), one after the other: each
    loads the compiled kernels before it reads a request, and the first compiles them if numba's
    cache is stale, which the next then loads. A session's requests wait in its process's pipe
    meanwhile, so ``open`` answers at once: nobody waits for a process to be ready except a step.
    One that died is started again at the next ``open``.

    A session opened while no process is ready yet (the first seconds after the server starts:
    the processes load numba and the kernels) runs on ``local``, the server's threads, for its
    whole life instead: its first poses do not wait for a process to load."""

    def __init__(self, n: int, local: ThreadCompute) -> None:
        self.children = [_Child(i) for i in range(max(1, n))]
        self.pinned: dict[int, _Child] = {}
        self.local = local
        self.here: set[int] = set()  # sessions on ``local``
        self._starting: asyncio.Task[None] | None = None

    def wants_wire(self, sid: int) -> bool:
        """Whether a step may take a binary batch's bytes (decoded in the child)."""
        return sid not in self.here

    def start(self) -> None:
        """Start whichever processes are not running (in the background)."""
        idle = self._starting is None or self._starting.done()
        if idle and not all(c.alive for c in self.children):
            self._starting = asyncio.get_running_loop().create_task(self._start_all())

    async def _start_all(self) -> None:
        for c in self.children:
            if c.alive:
                continue
            c.sessions = 0
            c.maps.clear()  # a new process holds nothing yet
            try:
                await c.start()
                assert c.ready is not None
                await c.ready
            except Exception:
                log.exception("estimator process %s did not start", c.name)

    async def open(self, sid: int, info: SessionInfo, snap: bytes | None,
                   ctx: FusionContext | None = None) -> asyncio.Future[Any]:  # fmt: skip
        """Pin the session to a process and send its estimator (restored from ``snap``; a
        fusion context goes as a :class:`ContextByRef`, its floor map only if that process
        does not hold it yet); the answer's future is returned, not awaited (the session's next
        requests queue behind it)."""
        old = self.pinned.pop(sid, None)
        if old is not None:
            old.sessions -= 1
        self.here.discard(sid)
        self.start()
        alive = [c for c in self.children if c.alive and _is_ready(c)]
        if not alive:
            self.here.add(sid)
            return await self.local.open(sid, info, snap, ctx)
        child = min(alive, key=lambda c: c.sessions)
        child.sessions += 1
        self.pinned[sid] = child
        return child.send("open", (sid, info, snap, None if ctx is None else child.by_ref(ctx)))

    async def call(self, op: str, sid: int, *args: Any) -> Any:
        if sid in self.here:
            if op == "close":
                self.here.discard(sid)
            return await self.local.call(op, sid, *args)
        got = self.pinned.get(sid)
        if got is None:
            if op == "close":
                return None
            raise ComputeError(f"session {sid} has no estimator (open it first)")
        child = got
        if op == "close":
            del self.pinned[sid]
            child.sessions -= 1
            if not child.alive:
                return None
        try:
            return await child.send(op, (sid, *args))
        except ChildGoneError as e:
            raise ComputeError(str(e)) from None

    async def close(self) -> None:
        if self._starting is not None:
            self._starting.cancel()
            with contextlib.suppress(BaseException):
                await self._starting
        await asyncio.gather(*(c.stop() for c in self.children), return_exceptions=True)
        await self.local.close()


def _is_ready(c: ChildProcess) -> bool:
    r = c.ready
    return r is not None and r.done() and not r.cancelled() and r.exception() is None


# ------------------------------------------------------------------------------ the child
def _warm_up() -> None:
    """Load every compiled kernel a session uses (numba's cache), before the first request."""
    rng = np.random.default_rng(0)
    n = 1200  # 6 s at 200 Hz: past the warm-up, through a few stance phases
    t = np.arange(n) / 200.0
    acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(0.0, 0.05, (n, 3))
    acc[::100] += 8.0  # a few bumps, so that the swing code runs too
    gyr = rng.normal(0.0, 0.01, (n, 3))
    mag = np.tile([20.0, 0.0, -40.0], (n, 1))
    est = Estimator()
    for i in range(0, n, 20):
        s = Samples(t[i : i + 20], acc[i : i + 20], gyr[i : i + 20], mag[i : i + 20], None)
        est.push(s)
        est.provisional()
    Estimator.restore(est.snapshot()).flush()
    # A fused session's map matching (estimator.dtw) and position filter kernels too.
    from estimator.dtw import banded_subsequence_dtw, subsequence_dtw
    from estimator.position import PositionFilter, PositionFilterSettings

    q, ref = rng.normal(size=(40, 2)), rng.normal(size=(200, 2))
    subsequence_dtw(q, ref, np.ones(2), (0, 200), 5)
    banded_subsequence_dtw(q, ref, np.ones(2), 0, (0, 200), 5)
    pf = PositionFilter(PositionFilterSettings(), np.zeros(2))
    pf.predict(np.ones(2), 0.005)
    pf.update_general(np.zeros(2), np.eye(2))


def _handle(sessions: Sessions, group: list[Request]) -> list[Answer]:
    out: list[Answer] = []
    for rid, op, args in group:
        try:
            out.append((rid, True, sessions.run(op, args[0], args[1:])))
        except Exception as e:
            out.append((rid, False, e))
    return out


def child_main() -> int:
    from app.ingest.settings import IngestSettings

    sessions = Sessions(IngestSettings.from_env().track_zlib_level)
    # At most 8 answers held back for the group: each step is a fraction of a millisecond.
    return serve(lambda group: _handle(sessions, group), max_group=8, prepare=_warm_up)
