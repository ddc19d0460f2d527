"""Live fusion end to end: a real server whose floor (the demo building's level 1) has edge maps
from a simulated survey of R1, a simulated walk of R1 with MTS streamed through the real
websocket by a device with its MTS calibration; the session runs the full FusedEstimator.

FusedEstimator is chunking-invariant (the same fused arrays for batches of 37, 50 and 4096
samples: checked when this test was written), and the stored track is compared with an offline
run fed the same batches anyway."""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
import uuid
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.device_client import DeviceClient
from estimator.sim.walk import SimulatedWalk
from maps.floor_map import FUSION_META_KEY
from tests.ingest_support import Server, db_session, make_world, run, stored, stored_samples

WALK_S = 60.0  # the first minute of R1: the vestibule and the north corridor, mapped


@cache
def r1_walk() -> SimulatedWalk:
    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    return simulate_walk(demo_building(), "R1", seed=1)


def _samples() -> Any:
    w = r1_walk()
    n = int(np.searchsorted(w.samples.t_s, w.samples.t_s[0] + WALK_S))
    return w.samples.slice(0, n)


def _rates() -> dict[str, float]:
    """The hello's sensor rates: an MTS among them (without one the IMU estimator runs)."""
    return {k: float(v) for k, v in r1_walk().meta["rates_hz"].items() if v}


def _frame() -> dict[str, Any]:
    fr = r1_walk().meta["estimator_frame"]
    return {"origin_m": fr["origin_m"], "yaw_rad": fr["yaw_rad"]}


@pytest.fixture(scope="module")
def mapped(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, dict[str, Any]]]:
    """A server (its estimators in processes, a snapshot every 7 batches) and a database with
    the demo building, R1's surveyed edge maps and a device calibrated as the walk's MTS."""
    from app.demo_survey import demo_calibration, survey_demo_floor
    from estimator.sim.building import building_geojson, demo_building
    from maps import repository as repo
    from maps.formats.geojson import import_building
    from tests.test_ops_health import redis_url_or_skip

    redis_url = redis_url_or_skip()  # the bus, so that this process can follow the matches
    prefix = f"test-{uuid.uuid4().hex[:12]}:"
    s = Server(tmp_path_factory.mktemp("live-fusion"),
               env={"LODESTONE_SNAPSHOT_EVERY": "7", "LODESTONE_REDIS_URL": redis_url,
                    "LODESTONE_REDIS_PREFIX": prefix})  # fmt: skip
    s.start()
    with db_session(s.database_url) as db:
        b = import_building(db, building_geojson(demo_building()), author="test")
        floor = repo.list_floors(db, b.id)[0]
        survey_demo_floor(db, b.id, floor.id, routes=("R1",))
        w = repo.create_walker(db, "walker")
        tokens = {}
        cal = {"mts": demo_calibration(r1_walk())}
        for name in ("fused", "restart"):
            _, tok = repo.create_device(db, f"{name}-{time.monotonic_ns()}", walker_id=w.id,
                                        calibration=cal)  # fmt: skip
            tokens[name] = tok
        db.commit()
        world = {"floor_id": floor.id, "building_id": b.id, "tokens": tokens,
                 "redis_url": redis_url, "prefix": prefix}  # fmt: skip
    try:
        yield s, world
    finally:
        s.stop()


def _offline(server: Server, sid: int, batch: int) -> dict[str, np.ndarray]:
    """The stored samples through a FusedEstimator made from the session's recorded map, the
    device's calibration and frame, fed in the session's batches."""
    from app.ingest.fused_session import fused_arrays, new_fused
    from estimator.fusion import FusedPoseBatch
    from maps import repository as repo
    from maps.floor_map import load_fusion_context

    with db_session(server.database_url) as db:
        ctx = load_fusion_context(db, repo.get_session(db, sid))
    assert ctx is not None
    samples = stored_samples(server.database_url, sid)
    fe = new_fused(ctx)
    parts = [fe.push(samples.slice(i, i + batch)) for i in range(0, len(samples), batch)]
    parts.append(fe.flush())
    o = ctx.initial_pose
    assert o is not None
    fr = _frame()
    return fused_arrays((tuple(fr["origin_m"]), fr["yaw_rad"]), FusedPoseBatch.concatenate(parts))


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b), (set(a), set(b))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _errors(track: dict[str, np.ndarray], key: str) -> np.ndarray:
    """Horizontal error vs the simulator's truth at the walk's footfalls, floor frame, m."""
    w = r1_walk()
    fr = _frame()
    c, s = math.cos(fr["yaw_rad"]), math.sin(fr["yaw_rad"])
    p = np.asarray(track[key])[:, :2]
    floor = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    floor = floor + np.asarray(fr["origin_m"][:2])
    idx = w.truth.footfall_index.astype(np.int64)
    idx = idx[idx < len(p)]
    return np.asarray(np.linalg.norm(floor[idx] - w.truth.footfall_xyz_m[: len(idx), :2], axis=1))


def test_a_walk_on_a_mapped_floor_is_fused_live(mapped: tuple[Server, dict[str, Any]]) -> None:
    server, world = mapped
    poses: list[dict[str, Any]] = []
    client = DeviceClient(server.ws, world["tokens"]["fused"], _samples(),
                          start={"floor_id": world["floor_id"]}, speed=math.inf,
                          batch_samples=50, frame=_frame(), mts_baseline_m=0.01, rates_hz=_rates(),
                          on_pose=poses.append)  # fmt: skip
    matches: list[tuple[str, dict[str, Any]]] = []

    async def go() -> dict[str, Any]:
        from app.live import RedisBus

        bus = RedisBus(world["redis_url"], world["prefix"])
        async with bus.subscribe("session:*:match") as sub:
            await asyncio.sleep(0.3)  # psubscribe is asynchronous on the Redis server

            async def follow() -> None:
                async for item in sub:
                    matches.append(item)

            task = asyncio.create_task(follow())
            ended = await client.run()
            await asyncio.sleep(0.5)
            task.cancel()
        return ended

    ended = run(go())
    assert ended["type"] == "ended"
    sid = client.session_id
    assert sid is not None
    _, track = stored(server.database_url, sid)
    # Every match attempt went out on session:<id>:match, small, the accepted ones among them.
    assert matches and all(ch == f"session:{sid}:match" for ch, _ in matches)
    assert all(m["type"] == "match" and m["session_id"] == sid for _, m in matches)
    assert sum(m["accepted"] for _, m in matches) >= 10
    assert max(len(json.dumps(m)) for _, m in matches) < 400
    for k in ("uncertain", "imu_position_m", "matched", "position_std_m", "heading_rad"):
        assert k in track, k
    # Poses carry the fusion's flag and std; matches were fused.
    assert poses and all("uncertain" in p for p in poses)
    # ... and the horizontal covariance guidance projects on a route's leg (trace = std²).
    placed = [p for p in poses if p["position_m"] is not None and p["position_std_m"] is not None]
    assert placed and all(isinstance(p["unconfirmed"], bool) for p in poses)
    for p in placed:
        xx, xy, yy = p["position_cov_m2"]
        assert xx + yy == pytest.approx(p["position_std_m"] ** 2, rel=1e-9) and xy * xy <= xx * yy
    assert int(np.sum(track["matched"])) >= 10
    # The session records the map it used (edge ids, versions) for a replay.
    from maps import repository as repo

    with db_session(server.database_url) as db:
        rec = repo.get_session(db, sid).meta[FUSION_META_KEY]
    assert rec["chains"] and all(len(e) == 3 for c in rec["chains"] for e in c)
    # Much better than IMU-only on the same walk. Measured when written (this walk, R1's survey
    # maps): fused 0.370 m mean (max 1.21), IMU-only 2.741 m (ratio 0.135); the bars leave
    # room for the estimator's own changes.
    fused, imu = _errors(track, "position_m"), _errors(track, "imu_position_m")
    assert np.all(np.isfinite(fused))
    assert float(np.mean(fused)) < 0.6
    assert float(np.mean(fused)) < 0.25 * float(np.mean(imu))
    # The stored track is an offline FusedEstimator run of the same batches, bit for bit.
    _same(track, _offline(server, sid, 50))


def _resurvey(server: Server, sid: int | None) -> None:
    """A new version (B moved by 5 µT) of the first edge the session's map uses."""
    from maps import repository as repo

    assert sid is not None
    with db_session(server.database_url) as db:
        edge_id = repo.get_session(db, sid).meta[FUSION_META_KEY]["chains"][0][0][0]
        arrays = repo.map_arrays(repo.get_map_version(db, edge_id))
        arrays["b_ut"] = arrays["b_ut"] + 5.0
        repo.add_map_version(db, edge_id, arrays, author="test", source="survey")
        db.commit()


def test_a_server_killed_mid_stream_continues_the_fused_track(
    mapped: tuple[Server, dict[str, Any]], tmp_path: Path
) -> None:
    server, world = mapped
    samples = _samples()
    client = DeviceClient(server.ws, world["tokens"]["restart"], samples,
                          start={"floor_id": world["floor_id"]}, speed=20.0, batch_samples=20,
                          frame=_frame(), mts_baseline_m=0.01, rates_hz=_rates(),
                          spool_dir=tmp_path / "spool", max_reconnect_s=0.5)  # fmt: skip

    def killer() -> None:
        while len(client.acked) < 150:
            time.sleep(0.01)
        server.kill9()
        _resurvey(server, client.session_id)  # a surveyor's new map while the server is down
        time.sleep(0.5)
        server.start()

    t = threading.Thread(target=killer)
    t.start()
    ended = asyncio.run(client.run())
    t.join()
    assert ended["type"] == "ended" and client.stats.connects >= 2
    sid = client.session_id
    assert sid is not None
    _, track = stored(server.database_url, sid)
    assert len(track["t_s"]) == len(samples)
    # Restored from its snapshot (without the map: the session's recorded map is given back,
    # not the edge's new current version) and the stored batches after it, the track is the
    # uninterrupted offline run's.
    _same(track, _offline(server, sid, 20))


def test_a_floor_without_maps_runs_the_imu_estimator(
    mapped: tuple[Server, dict[str, Any]],
) -> None:
    from tests.ingest_support import offline_track

    server, _ = mapped
    world = make_world(server.database_url, ("dev",))
    samples = _samples().slice(0, 4000)
    client = DeviceClient(server.ws, world.tokens["dev"], samples,
                          start={"floor_id": world.floor_id}, speed=math.inf, batch_samples=50,
                          frame=_frame())  # fmt: skip
    run(client.run())
    assert client.session_id is not None
    _, track = stored(server.database_url, client.session_id)
    assert "uncertain" not in track
    _same(track, offline_track(samples))


def test_without_a_frame_the_start_is_unknown_and_every_pose_says_so(
    mapped: tuple[Server, dict[str, Any]],
) -> None:
    """No frame in the hello: the fusion searches the floor map; until it has placed the walk
    every pose says so (no position, uncertain) and the stored positions are NaN."""
    server, world = mapped
    poses: list[dict[str, Any]] = []
    client = DeviceClient(server.ws, world["tokens"]["fused"], _samples().slice(0, 6000),
                          start={"floor_id": world["floor_id"]}, speed=math.inf,
                          batch_samples=50, mts_baseline_m=0.01, rates_hz=_rates(),
                          on_pose=poses.append)  # fmt: skip
    assert run(client.run())["type"] == "ended"
    assert client.session_id is not None
    _, track = stored(server.database_url, client.session_id)
    unplaced = ~np.all(np.isfinite(track["position_m"]), axis=1)
    assert unplaced[0] and np.all(track["uncertain"][unplaced])
    assert np.all(np.isinf(track["position_std_m"][unplaced]))
    early = [p for p in poses if p["position_m"] is None]
    assert early and all(p["uncertain"] and p["position_std_m"] is None for p in early)
