"""Session lifecycle and limits against a real server on loopback: a silent session times out
with one "device offline" event; ``lodestone upload`` makes a session processed as a live
stream would be (progress to 100 %, the track equal to an offline run); the per-connection
rate limits refuse with ``rate_limited`` and a retry time, store nothing refused, keep the
connection, and the reference client still gets everything stored exactly once."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from app.device_client import DeviceClient, DeviceError
from app.ingest import protocol as P  # noqa: N812
from tests.ingest_support import (
    ROOT,
    Server,
    assert_same_track,
    db_session,
    make_world,
    offline_track,
    run,
    stored,
    walk,
)

PASSWORD = "a-long-admin-password"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("ingest-sessions"), env={
        "LODESTONE_DEVICE_OFFLINE_S": "1.5", "LODESTONE_SWEEP_INTERVAL_S": "0.25",
        "LODESTONE_MAX_MESSAGES_PER_S": "20", "LODESTONE_MAX_SAMPLES_PER_S": "1000",
    })  # fmt: skip
    s.start()
    yield s
    s.stop()


def _admin_token(server: Server) -> str:
    from maps import repository as repo

    name = f"admin-{time.monotonic_ns()}"
    with db_session(server.database_url) as db:
        repo.create_user(db, name, PASSWORD, "admin")
        db.commit()
    body = json.dumps({"username": name, "password": PASSWORD}).encode()
    req = urllib.request.Request(server.http + "/api/auth/login", body,
                                 {"Content-Type": "application/json"})  # fmt: skip
    with urllib.request.urlopen(req, timeout=10) as r:
        return str(json.loads(r.read())["access_token"])


def _get(server: Server, path: str, token: str) -> Any:
    req = urllib.request.Request(server.http + path, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.loads(r.read())


# ------------------------------------------------------------------------------ timeout
def test_a_silent_session_times_out_with_one_device_offline_event(server: Server) -> None:
    world = make_world(server.database_url, ("dev",))
    samples, _ = walk(3.0)
    client = DeviceClient(server.ws, world.tokens["dev"], samples, speed=math.inf,
                          start={"floor_id": world.floor_id}, batch_samples=100,
                          end=False)  # fmt: skip
    summary = run(client.run())  # streams, then disconnects without "end"
    sid = summary["session_id"]
    token = _admin_token(server)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if _get(server, f"/api/sessions/{sid}", token)["status"] == "timed_out":
            break
        time.sleep(0.2)
    assert _get(server, f"/api/sessions/{sid}", token)["status"] == "timed_out"
    time.sleep(1.0)  # more sweeps: still exactly one event
    events = _get(server, f"/api/sessions/{sid}/events", token)
    assert [(e["kind"], e["severity"]) for e in events] == [("device_offline", "warning")]
    assert events[0]["payload"]["silent_s"] >= 1.5
    # A timed-out session is closed: resuming it is refused, and says why.
    again = DeviceClient(server.ws, world.tokens["dev"], samples, resume_session_id=sid,
                         speed=math.inf)  # fmt: skip
    with pytest.raises(DeviceError, match="session_closed"):
        run(again.run())


def test_a_session_that_keeps_pinging_does_not_time_out(server: Server) -> None:
    world = make_world(server.database_url, ("dev",))
    token = _admin_token(server)

    async def go() -> list[Any]:
        from websockets.asyncio.client import connect

        async with connect(server.ws, additional_headers={
                "Authorization": f"Bearer {world.tokens['dev']}"}) as ws:  # fmt: skip
            await ws.send(
                json.dumps(
                    {
                        "type": "hello",
                        "protocol": 1,
                        "rates_hz": {"imu": 200},
                        "session": {"start": {"floor_id": world.floor_id}},
                    }
                )
            )
            sid = int(json.loads(await ws.recv())["session_id"])
            for _ in range(12):  # 3 s, twice the offline time, held by this connection
                await ws.send(json.dumps({"type": "ping"}))
                assert (await _reply(ws))["type"] == "pong"
                await asyncio.sleep(0.25)
            # Asked while the connection still holds the session:
            status = await asyncio.to_thread(_get, server, f"/api/sessions/{sid}", token)
            events = await asyncio.to_thread(_get, server, f"/api/sessions/{sid}/events", token)
            return [status["status"], events]

    assert run(go()) == ["active", []]


# ------------------------------------------------------------------------------ upload CLI
def test_lodestone_upload_processes_the_recording_as_a_stream(
    server: Server, tmp_path: Path
) -> None:
    from maps.formats.recording import read_recording, write_recording

    world = make_world(server.database_url, ("dev",))
    samples, _ = walk(12.0, seed=3)
    rec = tmp_path / "walk.csv"
    write_recording(rec, samples, {"format": "lodestone-recording/1", "mts_baseline_m": 0.01})
    token = _admin_token(server)
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "upload", str(rec), "--url", server.http, "--token",
         token, "--floor-id", str(world.floor_id)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert first.startswith("session ") and f"{len(samples)} samples" in first, out.stdout
    assert "100.0%" in out.stdout
    sid = int(first.split()[1].rstrip(":"))
    s = _get(server, f"/api/sessions/{sid}", token)
    assert s["kind"] == "upload" and s["status"] == "ended"
    chunks, track = stored(server.database_url, sid)
    assert [c[0] for c in chunks] == list(range(len(chunks)))
    assert sum(c[1] for c in chunks) == len(samples)
    sent = read_recording(rec).samples  # what the CSV holds (its decimal rounding)
    assert_same_track(track, offline_track(sent))


def test_lodestone_upload_of_a_missing_file_fails_cleanly(server: Server, tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "upload", str(tmp_path / "nope.csv"), "--url",
         server.http, "--token", "x"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0
    assert "nope.csv" in out.stderr + out.stdout


# ------------------------------------------------------------------------------ rate limits
async def _reply(ws: Any) -> dict[str, Any]:
    """The next message that is not a pose (poses are pushed whenever the worker makes one)."""
    while True:
        m: dict[str, Any] = json.loads(await ws.recv())
        if m["type"] not in ("pose", "status"):
            return m


def test_rate_limits_refuse_store_nothing_refused_and_keep_the_connection(server: Server) -> None:
    world = make_world(server.database_url, ("dev",))
    samples, _ = walk(26.0)
    n_batches = 10

    async def go() -> tuple[int, list[dict[str, Any]]]:
        from websockets.asyncio.client import connect

        async with connect(server.ws, additional_headers={
                "Authorization": f"Bearer {world.tokens['dev']}"}) as ws:  # fmt: skip
            await ws.send(
                json.dumps(
                    {
                        "type": "hello",
                        "protocol": 1,
                        "rates_hz": {"imu": 200},
                        "session": {"start": {"floor_id": world.floor_id}},
                    }
                )
            )
            welcome = json.loads(await ws.recv())
            assert welcome["limits"]["max_samples_per_s"] == 1000
            # 10 batches of 500 samples at once: the sample bucket (burst 2000) takes 4, and
            # refills 1000 samples/s while they arrive (see the bound below).
            t0 = time.monotonic()
            for seq in range(n_batches):
                b = P.Batch(seq, samples.slice(500 * seq, 500 * (seq + 1)))
                await ws.send(P.encode_batch_binary(b, float64=True))
            replies = [await _reply(ws) for _ in range(n_batches)]
            burst_s.append(time.monotonic() - t0)
            # Then a flood: the message bucket (20/s, burst 40) refuses what is over it before
            # anything else is looked at (cheap messages, each refused for its type otherwise).
            for _ in range(60):
                await ws.send(json.dumps({"type": "flood"}))
            replies += [await _reply(ws) for _ in range(60)]
            await asyncio.sleep(2.5)  # the buckets refill; the connection is still usable
            await ws.send(json.dumps({"type": "ping"}))
            replies.append(await _reply(ws))
            return int(welcome["session_id"]), replies

    burst_s: list[float] = []
    sid, replies = run(go())
    nb = n_batches
    batch_replies, ping_replies, last = replies[:nb], replies[nb : nb + 60], replies[nb + 60]
    types = [r["type"] for r in batch_replies]
    # The burst's 4 are taken; after them the bucket has refilled at most 1000 samples/s over
    # the time from the first send to the last reply (a slow machine takes more than 0.5 s to
    # send and answer them, and may then take a fifth), so at most that many more 500-sample
    # batches; the rest are refused.
    acked = [i for i, t in enumerate(types) if t == "ack"]
    assert types[:4] == ["ack"] * 4 and set(types) <= {"ack", "error"}, types
    assert len(acked) <= 4 + math.ceil(burst_s[0] * 1000 / 500), (types, burst_s)
    assert "error" in types, (types, burst_s)
    for seq, r in enumerate(batch_replies):
        if r["type"] == "error":
            assert (r["code"], r["field"], r["seq"]) == ("rate_limited", "t_s", seq)
            assert r["retry_after_s"] > 0 and "1000 samples/s" in r["msg"]
    codes = [(r["type"], r["code"], r["field"]) for r in ping_replies]
    assert set(codes) == {("error", "unknown_type", "type"), ("error", "rate_limited", "message")}
    assert codes[0] == ("error", "unknown_type", "type")
    assert codes.count(("error", "rate_limited", "message")) >= 10
    limited = [r for r in ping_replies if r["code"] == "rate_limited"]
    assert all(r["retry_after_s"] > 0 and "20 messages/s" in r["msg"] for r in limited)
    assert last["type"] == "pong", last
    chunks, _ = stored(server.database_url, sid)
    assert [c[0] for c in chunks] == acked  # nothing refused was stored


def test_the_client_honours_rate_limits_and_stores_everything_once(
    server: Server, tmp_path: Path
) -> None:
    world = make_world(server.database_url, ("dev",))
    samples, _ = walk(6.0)  # 1200 samples at 1000 samples/s allowed: it has to wait
    client = DeviceClient(server.ws, world.tokens["dev"], samples, speed=math.inf,
                          start={"floor_id": world.floor_id}, batch_samples=100,
                          spool_dir=tmp_path / "spool")  # fmt: skip
    ended = run(client.run())
    assert ended["type"] == "ended"
    chunks, track = stored(server.database_url, ended["session_id"])
    assert [c[0] for c in chunks] == list(range(math.ceil(len(samples) / 100)))
    assert_same_track(track, offline_track(samples))
