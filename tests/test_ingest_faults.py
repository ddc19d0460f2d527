"""Faults: the server killed with SIGKILL mid-stream and restarted; connections cut at random
points by a proxy; PostgreSQL restarted mid-stream (a private cluster). No acknowledged batch
lost, none stored twice, and the track continues (equal, bit for bit, to an offline run)."""

from __future__ import annotations

import asyncio
import contextlib
import glob
import math
import os
import random
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest

from app.device_client import DeviceClient
from tests.ingest_support import (
    Server,
    assert_same_track,
    free_port,
    make_world,
    offline_track,
    stored,
    walk,
)


def test_kill9_mid_stream_then_restart(tmp_path: Path) -> None:
    server = Server(tmp_path, env={"LODESTONE_SNAPSHOT_EVERY": "7"})
    server.start()
    try:
        world = make_world(server.database_url, ("dev",))
        samples, _ = walk(20.0, seed=5)
        client = DeviceClient(server.ws, world.tokens["dev"], samples,
                              start={"floor_id": world.floor_id}, speed=8.0, batch_samples=20,
                              spool_dir=tmp_path / "spool", max_reconnect_s=0.5)  # fmt: skip
        acked_before: list[int] = []

        def killer() -> None:
            while len(client.acked) < 40:
                time.sleep(0.01)
            acked_before.extend(sorted(client.acked))
            server.kill9()
            time.sleep(0.5)
            server.start()

        t = threading.Thread(target=killer)
        t.start()
        ended = asyncio.run(client.run())
        t.join()
        assert ended["type"] == "ended" and client.stats.connects >= 2
        sid = client.session_id
        assert sid is not None
        chunks, track = stored(server.database_url, sid)
        seqs = [c[0] for c in chunks]
        assert seqs == list(range(math.ceil(len(samples) / 20)))  # once each, none lost
        assert set(acked_before) <= set(seqs)
        assert_same_track(track, offline_track(samples))
    finally:
        server.stop()


class CuttingProxy:
    """A TCP proxy on loopback that cuts each of its first ``cuts`` connections after a random
    number of bytes (either direction; seeded), then passes the rest through untouched."""

    def __init__(self, target_port: int, cuts: int, seed: int) -> None:
        self.target_port, self.cuts_left, self.rng = target_port, cuts, random.Random(seed)
        self.cut = 0
        self.server: asyncio.Server | None = None

    async def start(self) -> int:
        self.server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        return int(self.server.sockets[0].getsockname()[1])

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    async def _handle(self, cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        sr, sw = await asyncio.open_connection("127.0.0.1", self.target_port)
        budget = [self.rng.randint(200, 40_000) if self.cuts_left > 0 else math.inf]
        if self.cuts_left > 0:
            self.cuts_left -= 1

        async def pipe(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            with contextlib.suppress(Exception):
                while data := await r.read(4096):
                    if len(data) >= budget[0]:  # cut mid-message: part of it goes through
                        w.write(data[: int(budget[0])])
                        await w.drain()
                        budget[0] = 0
                        self.cut += 1
                        break
                    budget[0] -= len(data)
                    w.write(data)
                    await w.drain()
            for x in (cw, sw):  # one side ends or is cut: both go
                x.close()

        await asyncio.gather(pipe(cr, sw), pipe(sr, cw))


def test_connections_cut_at_random_points(tmp_path: Path) -> None:
    server = Server(tmp_path)
    server.start()
    try:
        world = make_world(server.database_url, ("dev",))
        samples, _ = walk(20.0, seed=7)

        async def go() -> tuple[dict[str, object], DeviceClient, int]:
            proxy = CuttingProxy(server.port, cuts=8, seed=3)
            port = await proxy.start()
            try:
                client = DeviceClient(f"ws://127.0.0.1:{port}/ws/device", world.tokens["dev"],
                                      samples, start={"floor_id": world.floor_id}, speed=20.0,
                                      batch_samples=20, spool_dir=tmp_path / "spool",
                                      max_reconnect_s=0.3, seed=4)  # fmt: skip
                ended = await asyncio.wait_for(client.run(), 180)
                return ended, client, proxy.cut
            finally:
                await proxy.stop()

        ended, client, cut = asyncio.run(go())
        assert ended["type"] == "ended"
        assert cut >= 6 and client.stats.connects >= 7, (cut, client.stats)
        sid = client.session_id
        assert sid is not None
        chunks, track = stored(server.database_url, sid)
        seqs = [c[0] for c in chunks]
        assert seqs == list(range(math.ceil(len(samples) / 20)))  # once each, none lost
        assert client.acked <= set(seqs)
        assert_same_track(track, offline_track(samples))  # the track continued, no jump
    finally:
        server.stop()


class PrivatePostgres:
    """A PostgreSQL cluster of this test's own (initdb in a temporary folder, its own port), so
    that it can be restarted without touching the machine's shared cluster. As root, the
    cluster runs as the ``postgres`` user (initdb refuses root)."""

    def __init__(self) -> None:
        bins = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
        initdb = bins[-1] if bins else shutil.which("initdb")
        if initdb is None:
            why = ("SKIPPED: no PostgreSQL server binaries (initdb, pg_ctl) on this machine, so "
                   "the PostgreSQL-restart fault test did not run (install postgresql)")
            if os.environ.get("CI") == "true":
                pytest.fail(why)
            pytest.skip(why)
        self.bindir = Path(initdb).parent
        self.as_user: list[str] = []
        if os.geteuid() == 0:
            if shutil.which("runuser") is None:
                pytest.skip("SKIPPED: running as root without runuser: cannot start a cluster")
            self.as_user = ["runuser", "-u", "postgres", "--"]
        self.dir = Path(tempfile.mkdtemp(prefix="lodestone-pg-"))  # /tmp: postgres can enter
        self.data = self.dir / "data"
        self.port = free_port()
        if self.as_user:
            shutil.chown(self.dir, "postgres")
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "--no-sync",
                  "-E", "UTF8")  # fmt: skip
        self.start()

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/postgres"

    def _run(self, tool: str, *args: str) -> None:
        subprocess.run([*self.as_user, str(self.bindir / tool), *args], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120)  # fmt: skip

    def _ctl(self, action: str, *extra: str) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-w", "-t", "60", "-l",
                  str(self.dir / "postgres.log"), action, *extra,
                  "-o", f"-p {self.port} -k {self.dir} -c listen_addresses=127.0.0.1")  # fmt: skip

    def start(self) -> None:
        self._ctl("start")

    def restart(self) -> None:
        """As after a crash: every connection is dropped at once (immediate shutdown)."""
        self._ctl("restart", "-m", "immediate")

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._ctl("stop", "-m", "immediate")
        shutil.rmtree(self.dir, ignore_errors=True)


def test_postgresql_restart_mid_stream(tmp_path: Path) -> None:
    """PostgreSQL goes down and comes back while a device streams: the batches sent meanwhile
    are answered ``unavailable`` and resent, the worker's track writes wait and retry, and in the
    end every batch is stored once, every acknowledged one is there, and the track equals an
    offline run."""
    pg = PrivatePostgres()
    server = Server(tmp_path, db_url=pg.url, env={"LODESTONE_SNAPSHOT_EVERY": "7"})
    try:
        server.start()  # it migrates the empty database
        world = make_world(server.database_url, ("dev",))
        samples, _ = walk(20.0, seed=9)
        client = DeviceClient(server.ws, world.tokens["dev"], samples,
                              start={"floor_id": world.floor_id}, speed=6.0, batch_samples=20,
                              spool_dir=tmp_path / "spool", max_reconnect_s=0.5,
                              give_up_after_s=120.0)  # fmt: skip
        restarted: list[int] = []

        def restarter() -> None:
            while len(client.acked) < 30:
                time.sleep(0.01)
            restarted.append(len(client.acked))
            pg.restart()

        t = threading.Thread(target=restarter, daemon=True)
        t.start()
        ended = asyncio.run(asyncio.wait_for(client.run(), 240))
        t.join(5)
        assert restarted, "PostgreSQL was not restarted during the stream"
        # The outage was felt: a batch refused as unavailable (then resent), or a reconnect.
        assert client.stats.errors.get("unavailable", 0) + client.stats.connects - 1 >= 1, \
            client.stats  # fmt: skip
        assert ended["type"] == "ended"
        sid = client.session_id
        assert sid is not None
        chunks, track = stored(server.database_url, sid)
        seqs = [c[0] for c in chunks]
        assert seqs == list(range(math.ceil(len(samples) / 20)))  # once each, none lost
        assert client.acked <= set(seqs)
        assert_same_track(track, offline_track(samples))
    finally:
        server.stop()
        pg.stop()


def test_the_refiner_process_does_not_outlive_a_killed_server(tmp_path: Path) -> None:
    """A session's end starts the refiner child process; SIGKILL of the server must not leave
    it (or its helper) running, nor the estimator processes and the row writer."""
    import signal

    server = Server(tmp_path)
    server.start()
    try:
        world = make_world(server.database_url, ("dev",))
        samples, _ = walk(5.0, seed=1)
        asyncio.run(DeviceClient(server.ws, world.tokens["dev"], samples,
                                 start={"floor_id": world.floor_id}, speed=math.inf).run())
        assert server.proc is not None
        kids: list[str] = []
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not any(
            "multiprocessing" in _cmdline(k) for k in kids
        ):
            kids = subprocess.run(["pgrep", "-P", str(server.proc.pid)], capture_output=True,
                                  text=True).stdout.split()  # fmt: skip
            time.sleep(0.2)
        assert any("multiprocessing" in _cmdline(k) for k in kids), \
            "no refiner process was started at the session's end"  # fmt: skip
        assert any("app.ingest.child" in _cmdline(k) for k in kids), "no helper processes"
        server.kill9()
        deadline = time.monotonic() + 10.0
        alive = kids
        while time.monotonic() < deadline and alive:
            time.sleep(0.2)
            alive = [k for k in kids if Path(f"/proc/{k}").exists()
                     and "zombie" not in Path(f"/proc/{k}/status").read_text().lower()]
        for k in alive:  # do not leave them behind even when the test fails
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(k), signal.SIGKILL)
        assert not alive, f"refiner processes outlived the server: {alive}"
    finally:
        server.stop()


def _cmdline(pid: str) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def test_a_batch_stored_by_a_commit_whose_answer_was_lost_is_not_resent_forever(
    tmp_path: Path,
) -> None:
    """The database took a batch but the connection never learnt it (the answer to the commit
    was lost, the device was told "unavailable"): when the device resends it, it is a duplicate
    at the expected sequence number, and the stream must go on past it, not ask for it again
    and again. Here the batch is put into the database directly just before the device sends
    it."""
    from app.ingest.protocol import batch_arrays
    from maps import repository as repo
    from maps.arrays import pack_arrays
    from tests.ingest_support import db_session

    server = Server(tmp_path)
    server.start()
    try:
        world = make_world(server.database_url, ("dev",))
        samples, _ = walk(6.0, seed=8)
        k = 15
        part = samples.slice(20 * k, 20 * (k + 1))
        planted: list[bool] = []
        client: DeviceClient

        def progress(acked: int, total: int) -> None:
            if acked == k - 5 and not planted and client.session_id is not None:
                with db_session(server.database_url) as db:
                    repo.store_raw_chunk(db, client.session_id, k,
                                         pack_arrays(batch_arrays(part)),
                                         t_start_s=float(part.t_s[0]),
                                         t_end_s=float(part.t_s[-1]), sample_count=len(part))
                    db.commit()  # fmt: skip
                planted.append(True)

        client = DeviceClient(server.ws, world.tokens["dev"], samples, batch_samples=20,
                              start={"floor_id": world.floor_id}, speed=1.0,
                              on_progress=progress)  # fmt: skip
        ended = asyncio.run(asyncio.wait_for(client.run(), 60))
        assert planted and ended["type"] == "ended"
        assert client.stats.duplicates >= 1, client.stats
        sid = client.session_id
        assert sid is not None
        chunks, track = stored(server.database_url, sid)
        assert [c[0] for c in chunks] == list(range(math.ceil(len(samples) / 20)))
        assert_same_track(track, offline_track(samples))
    finally:
        server.stop()
