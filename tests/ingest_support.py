"""Helpers for the ingest tests: a real uvicorn server in its own process on a free loopback
port, a small world in its database (a building, a floor, devices), and a short simulated walk."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from estimator.types import Samples

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    """``uvicorn --factory app.main:app_from_env`` in a subprocess; restartable on one port."""

    data_dir: Path
    db_url: str | None = None
    env: dict[str, str] = field(default_factory=dict)
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen[bytes] | None = None

    @property
    def http(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws/device"

    @property
    def database_url(self) -> str:
        return self.db_url or f"sqlite:///{(self.data_dir / 'lodestone.db').resolve()}"

    def start(self, timeout_s: float = 60.0) -> None:
        env = dict(os.environ)
        env.update({"LODESTONE_DATA_DIR": str(self.data_dir), **self.env})
        if self.db_url:
            env["LODESTONE_DATABASE_URL"] = self.db_url
        log = open(self.data_dir / "server.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "app.main:app_from_env", "--host",
             "127.0.0.1", "--port", str(self.port), "--ws-max-size", str(2 * 1024 * 1024),
             "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=log, stderr=log,
        )  # fmt: skip
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {(self.data_dir / 'server.log').read_text()}")
            try:
                with urllib.request.urlopen(self.http + "/healthz", timeout=1) as r:
                    if r.status == 200:
                        return
            except OSError:
                time.sleep(0.1)
        raise RuntimeError("server did not start")

    def _children(self) -> list[int]:
        """The server's helper processes (estimators, row writer, refiner), by pid."""
        assert self.proc is not None
        out = subprocess.run(["pgrep", "-P", str(self.proc.pid)], capture_output=True, text=True)
        return [int(k) for k in out.stdout.split()]

    @staticmethod
    def _wait_gone(pids: list[int], timeout_s: float = 15.0, kill: bool = True) -> None:
        """Wait for helper processes to exit after their server did (they notice its death on
        their own): a test that drops the database schema while one still holds a lock on it
        deadlocks. With ``kill``, any left after ``timeout_s`` are killed."""
        end = time.monotonic() + timeout_s
        alive = pids
        while alive and time.monotonic() < end:
            time.sleep(0.1)
            alive = [k for k in alive if _running(k)]
        for k in alive if kill else []:
            with contextlib.suppress(ProcessLookupError):
                os.kill(k, signal.SIGKILL)

    def kill9(self) -> None:
        assert self.proc is not None
        kids = self._children()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        # Not killed here: the fault tests check that the helpers exit by themselves.
        self._wait_gone(kids, kill=False)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            kids = self._children()
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
            self._wait_gone(kids)


def _running(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "zombie" not in status.lower()


@dataclass
class World:
    floor_id: int
    building_id: int
    tokens: dict[str, str]
    device_ids: dict[str, int]


def make_world(db_url: str, devices: tuple[str, ...] = ("dev-a", "dev-b")) -> World:
    from maps import repository as repo
    from maps.db import make_engine, session_factory

    engine = make_engine(db_url)
    with session_factory(engine)() as db:
        b = repo.create_building(db, f"B-{os.getpid()}-{time.monotonic_ns()}")
        f = repo.create_floor(db, b.id, 0)
        w = repo.create_walker(db, "walker")
        tokens, ids = {}, {}
        for name in devices:
            d, tok = repo.create_device(db, f"{name}-{time.monotonic_ns()}", walker_id=w.id)
            tokens[name], ids[name] = tok, d.id
        db.commit()
        world = World(f.id, b.id, tokens, ids)
    engine.dispose()
    return world


def db_session(db_url: str) -> Session:
    from maps.db import make_engine, session_factory

    return session_factory(make_engine(db_url))()


@lru_cache(maxsize=4)
def walk(seconds: float = 20.0, seed: int = 1) -> tuple[Samples, dict[str, Any]]:
    """The first ``seconds`` of a simulated walk of the demo building's route R1 (200 Hz foot
    IMU with magnetometer, MTS)."""
    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    w = simulate_walk(demo_building(), "R1", seed=seed)
    n = int(np.searchsorted(w.samples.t_s, w.samples.t_s[0] + seconds))
    return w.samples.slice(0, n), w.meta


def stored(db_url: str, session_id: int) -> tuple[list[tuple[int, int, str]], dict[str, Any]]:
    """(seq, sample_count, sha256) of every stored raw chunk, and the concatenated track."""
    from maps import repository as repo

    with db_session(db_url) as db:
        chunks = [
            (c.seq, c.sample_count, c.data_sha256)
            for c in repo.list_raw_chunks(db, session_id, with_data=False, limit=10**6)
        ]
        track = repo.load_track(db, session_id)
    return chunks, track


def stored_samples(db_url: str, session_id: int) -> Samples:
    from app.ingest.protocol import samples_from_arrays
    from maps import repository as repo
    from maps.arrays import unpack_arrays

    with db_session(db_url) as db:
        parts = [
            samples_from_arrays(unpack_arrays(c.data))
            for c in repo.list_raw_chunks(db, session_id, limit=10**6)
        ]
    return Samples.concatenate(parts)


def offline_track(samples: Samples) -> dict[str, np.ndarray]:
    from app.ingest.hub import pose_arrays
    from estimator import Estimator

    return pose_arrays(Estimator().run(samples))


def assert_same_track(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b), (set(a), set(b))
    for k in a:
        assert a[k].shape == b[k].shape, (k, a[k].shape, b[k].shape)
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def run(coro: Any) -> Any:
    return asyncio.run(coro)
