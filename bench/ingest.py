"""Ingest under load: N simulated devices streaming at 200 Hz over real websockets on loopback
to a server in another process (uvicorn, SQLite, the in-process live bus).

    .venv/bin/python bench/ingest.py --devices 100 [--seconds 20] [--json]
    .venv/bin/python bench/ingest.py --search 25,50,100,150 --write-docs docs/benchmarks.md
    .venv/bin/python bench/ingest.py --search 20,60,100 --floors bare,mapped

The devices walk the demo building's routes (simulated walks of R1, R2, R3 with MTS, each
device sending its walk's rates, MTS baseline and start frame as ``lodestone demo``'s walkers
do, its MTS calibration stored on its device): on the demo floor without magnetic maps
(``--floors bare``, the default), so every session runs the IMU-only ``Estimator``, or on the
same floor with the surveyed edge maps of ``lodestone demo`` (``--mapped``, i.e. ``--floors
mapped``: app/demo_survey.py), so every session runs the full fusion (``FusedEstimator``,
app/ingest/fused_session.py). Which estimator ran is checked, not assumed: the share of pose
messages carrying the fusion's ``uncertain`` flag, and the stored tracks (sessions whose track
has the fusion's ``matched`` rows, how many rows an accepted match was fused at).

Reports sustained samples/s (stored, over the streaming wall time), p50/p99 latency from a
batch's arrival at the server (``received_unix_s``) to its pose on the live bus
(``published_unix_s``, both stamped by the server's clock, carried in the pose message), the
server's CPU use (% of one core, from /proc: the server process and its estimator, row
writer and refiner processes), and lost samples (sent minus stored).
Every device is its own session; all devices run in this process, the server in another.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Run as a script, this file's folder comes first on sys.path, where a bench file could shadow
# a package of the project's: take it off before importing anything of the project's.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402

from app.device_client import DeviceClient  # noqa: E402
from app.docs_sections import write_section  # noqa: E402

BAR_P99_MS = 100.0


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _descendants(pid: int) -> list[int]:
    """``pid`` and every live process under it (the server's estimator and refiner processes)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        with contextlib.suppress(OSError):
            for task in os.listdir(f"/proc/{p}/task"):
                kids = Path(f"/proc/{p}/task/{task}/children").read_text().split()
                todo.extend(int(k) for k in kids)
    return out


def _cpu_s(pid: int, alone: bool = False) -> float:
    """User + system CPU seconds of the server process and its live descendants (a child that
    has exited and been waited for is in the parent's cutime/cstime, counted as well);
    ``alone``: of the server process only (its event loop's GIL is the bottleneck)."""
    total = 0
    for p in [pid] if alone else _descendants(pid):
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += sum(int(f) for f in fields[11:15])  # utime stime cutime cstime
    return total / os.sysconf("SC_CLK_TCK")


def _kind(pid: int) -> str:
    """What a server's process is, from its command line: "server", "compute" (an estimator
    process), "rowwriter", "refiner" (a multiprocessing child) or "other"."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "other"
    if b"app.ingest.child" in argv:
        i = argv.index(b"app.ingest.child") + 1
        return argv[i].decode() if i < len(argv) and argv[i] else "other"
    if any(a.startswith(b"--multiprocessing-fork") or b"multiprocessing" in a for a in argv):
        return "refiner"
    return "server" if b"uvicorn" in argv else "other"


def _cpu_by_process(pid: int) -> dict[int, tuple[str, float]]:
    """pid → (kind, user + system CPU seconds) of the server and each live descendant."""
    out = {}
    for p in _descendants(pid):
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            out[p] = (_kind(p), sum(int(f) for f in fields[11:13]) / os.sysconf("SC_CLK_TCK"))
    return out


def _cpu_split(before: list[dict[int, tuple[str, float]]],
               after: list[dict[int, tuple[str, float]]]) -> dict[str, list[float]]:  # fmt: skip
    """CPU seconds spent between ``before`` and ``after`` per kind of process, one entry per
    process of that kind (an estimator process started meanwhile counts from 0)."""
    out: dict[str, list[float]] = {}
    for b, a in zip(before, after, strict=True):
        for p, (kind, cpu) in sorted(a.items()):
            out.setdefault(kind, []).append(cpu - b.get(p, (kind, 0.0))[1])
    return out


def _stage_totals(port: int) -> dict[str, tuple[float, float]]:
    """(sum of seconds, count) per ingest stage, from the server's /metrics."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as r:
        text = r.read().decode()
    out: dict[str, list[float]] = {}
    for line in text.splitlines():
        for part, idx in (("_sum ", 0), ("_count ", 1)):
            for name in ("lodestone_db_write_group_seconds", "lodestone_db_write_group_items"):
                if line.startswith(name + part):
                    key = "write_group" if name.endswith("seconds") else "write_group_items"
                    out.setdefault(key, [0.0, 0.0])[idx] = float(line.rsplit(" ", 1)[1])
        for part, idx in (("_sum{", 0), ("_count{", 1)):
            head = "lodestone_ingest_stage_seconds" + part
            if line.startswith(head):
                stage = line.split('stage="', 1)[1].split('"', 1)[0]
                out.setdefault(stage, [0.0, 0.0])[idx] = float(line.rsplit(" ", 1)[1])
    return {k: (v[0], v[1]) for k, v in out.items()}


def _settle(pids: list[int], idle_percent: float = 5.0, timeout_s: float = 60.0) -> None:
    """Wait until the servers (with their helper processes) are idle: the warm-up session's
    aftermath (its map refinement at its end) is not part of the timed run."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        c0 = sum(_cpu_s(p) for p in pids)
        time.sleep(0.5)
        if 100.0 * (sum(_cpu_s(p) for p in pids) - c0) / 0.5 < idle_percent:
            return


FLOORS = ("bare", "mapped")  # the demo floor without magnetic maps, or surveyed (the fusion)
WALK_POOL = 6  # distinct simulated walks (R1, R2, R3, twice), shared by the devices in turn


@dataclass(frozen=True)
class BenchWalk:
    """One simulated walk's first seconds as a device streams it, and its device's calibration
    (``calibration["mts"]``, app.demo_survey.demo_calibration)."""

    route: str
    samples: Any
    client: dict[str, Any]  # rates_hz, mts_baseline_m, frame: DeviceClient's keywords
    calibration: dict[str, Any] | None


def bench_walks(seconds: float, seed: int = 1, count: int = WALK_POOL) -> list[BenchWalk]:
    """``count`` simulated walks of the demo routes in turn (seeds ``seed``, ``seed`` + 1, ...),
    cut to their first ``seconds``; the frame, rates and baseline as app.commands.demo's
    walkers send them, so a fused session has a known start."""
    from app.demo_survey import demo_calibration
    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    b = demo_building()
    out = []
    for k in range(count):
        route = ("R1", "R2", "R3")[k % 3]
        w = simulate_walk(b, route, seed=seed + k)
        n = int(np.searchsorted(w.samples.t_s, w.samples.t_s[0] + seconds))
        fr = w.meta["estimator_frame"]
        client = {"rates_hz": {r: float(v) for r, v in w.meta["rates_hz"].items() if v},
                  "mts_baseline_m": w.meta.get("mts_baseline_m"),
                  "frame": {"origin_m": fr["origin_m"], "yaw_rad": fr["yaw_rad"]}}  # fmt: skip
        out.append(BenchWalk(route, w.samples.slice(0, n), client, demo_calibration(w)))
    return out


BATCH_SAMPLES = 20  # samples per batch a device sends (10 batches a second at 200 Hz)


class PreEncodedClient(DeviceClient):
    """A DeviceClient whose batches were encoded before the run (``wire[seq]``: the bytes
    ``DeviceClient._encode`` makes for that batch, made by it in :func:`_encoded`); it sends
    them over its websocket as any client does."""

    def __init__(self, url: str, token: str, samples: Any, wire: list[bytes],
                 **kw: Any) -> None:  # fmt: skip
        super().__init__(url, token, samples, **kw)
        if len(wire) != len(self.bounds):
            raise ValueError(f"{len(wire)} encoded batches for {len(self.bounds)}")
        self.wire = wire

    def _encode(self, seq: int) -> bytes | str:
        return self.wire[seq]


def _encoded(w: BenchWalk) -> list[bytes]:
    """``w``'s batches as a DeviceClient streaming it sends them (binary float64)."""
    c = DeviceClient("ws://unused", "unused", w.samples, batch_samples=BATCH_SAMPLES, **w.client)
    out = [c._encode(seq) for seq in range(len(c.bounds))]
    assert all(isinstance(b, bytes) for b in out)
    return out  # type: ignore[return-value]


def _prepare(db_url: str, walks: list[BenchWalk], mapped: bool) -> tuple[int, list[str], int]:
    """The demo building, its floor surveyed when ``mapped``, a device per walk in ``walks``
    (calibrated as its walk); the floor id, the tokens and the survey's edge map versions."""
    from app.demo_survey import survey_demo_floor
    from estimator.sim.building import building_geojson, demo_building
    from maps import repository as repo
    from maps.db import make_engine, session_factory, upgrade
    from maps.formats.geojson import import_building

    engine = make_engine(db_url)
    upgrade(engine)
    with session_factory(engine)() as db:
        b = import_building(db, building_geojson(demo_building()), author="bench")
        f = repo.list_floors(db, b.id)[0]
        versions = survey_demo_floor(db, b.id, f.id)["versions"] if mapped else 0
        tokens = [repo.create_device(db, f"bench-{i}",
                                     calibration={"mts": w.calibration} if w.calibration else None
                                     )[1] for i, w in enumerate(walks)]  # fmt: skip
        db.commit()
        fid = f.id
    engine.dispose()
    return fid, tokens, versions


def _fusion_check(db_url: str, session_ids: set[int]) -> dict[str, Any]:
    """What the stored tracks of ``session_ids`` say about the estimator that made them: how
    many have the fusion's fields (``uncertain``, ``matched``: app.ingest.fused_session), how
    many had an accepted match fused, the rows so matched, and the share of their rows flagged
    uncertain (None without fused rows)."""
    from sqlalchemy import select

    from maps.arrays import unpack_arrays
    from maps.db import make_engine, session_factory
    from maps.models import TrackChunk

    fused: set[int] = set()
    matched: set[int] = set()
    rows = matched_rows = uncertain_rows = 0  # rows: of the fused tracks
    engine = make_engine(db_url)
    with session_factory(engine)() as db:
        for sid, blob in db.execute(select(TrackChunk.session_id, TrackChunk.data)):
            if sid not in session_ids:
                continue
            a = unpack_arrays(blob)
            if "matched" in a:
                fused.add(sid)
                rows += len(a["t_s"])
                k = int(np.count_nonzero(a["matched"]))
                matched_rows += k
                uncertain_rows += int(np.count_nonzero(a["uncertain"]))
                if k:
                    matched.add(sid)
    engine.dispose()
    return {"fused_sessions": len(fused), "matched_sessions": len(matched),
            "matched_rows": matched_rows,
            "uncertain_share": round(uncertain_rows / rows, 3) if rows else None}  # fmt: skip


def _stored_samples(db_url: str) -> int:
    from sqlalchemy import text

    from maps.db import make_engine

    engine = make_engine(db_url)
    with engine.connect() as c:
        total = c.execute(text("SELECT COALESCE(SUM(sample_count), 0) FROM raw_chunks")).scalar()
    engine.dispose()
    return int(total or 0)


PG_BASE_URL = os.environ.get(
    "LODESTONE_BENCH_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)
REDIS_URL = os.environ.get("LODESTONE_BENCH_REDIS_URL", "redis://127.0.0.1:6379/0")


@contextlib.contextmanager
def _database(kind: str, folder: Path) -> Iterator[str]:
    """A fresh database: a SQLite file in ``folder``, or a new PostgreSQL database (dropped)."""
    if kind == "sqlite":
        yield f"sqlite:///{folder / 'lodestone.db'}"
        return
    from sqlalchemy import text
    from sqlalchemy.engine import make_url

    from maps.db import make_engine

    name = f"lodestone_bench_{os.getpid()}_{int(time.time() * 1000) % 10**9}"
    admin = make_engine(PG_BASE_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield make_url(PG_BASE_URL).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def _start_server(port: int, env: dict[str, str], log: Any) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "app.main:app_from_env", "--host",
         "127.0.0.1", "--port", str(port), "--log-level", "warning"],
        cwd=_ROOT, env=env, stdout=log, stderr=log,
    )  # fmt: skip
    end = time.monotonic() + 90
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1):
                return proc
        except OSError:
            if time.monotonic() > end or proc.poll() is not None:
                proc.kill()
                raise RuntimeError(f"server on port {port} did not start") from None
            time.sleep(0.1)


# Where a server runs its estimators and stores its rows: in its helper processes (its default,
# app.ingest.compute and app.ingest.rowwriter) or all on its own threads (the anchor).
MODES = {"helpers": {}, "threads": {"LODESTONE_INGEST_PROCESSES": "0",
                                    "LODESTONE_ROW_WRITER": "0"}}  # fmt: skip


def run_bench(devices: int, seconds: float, seed: int = 1, show_log: bool = False,
              instances: int = 1, database: str = "sqlite", mode: str = "helpers",
              profile: Path | None = None, floor: str = "bare",
              walks: list[BenchWalk] | None = None) -> dict[str, Any]:  # fmt: skip
    """One run: ``instances`` server processes (sharing the database and, for PostgreSQL,
    Redis as the live bus), devices spread over them round robin, as a load balancer would;
    ``mode`` one of :data:`MODES`; ``floor`` one of :data:`FLOORS`; ``walks`` (by default
    :func:`bench_walks`) streamed by the devices in turn; ``profile``: the first server's event
    loop profiled (app.ingest.profiling) into that file."""
    if instances > 1 and database != "postgresql":
        raise SystemExit("--instances above 1 needs --database postgresql (and Redis)")
    if floor not in FLOORS:
        raise ValueError(f"floor: {floor!r} is not one of {', '.join(FLOORS)}")
    walks = walks or bench_walks(seconds, seed)
    # Warm-up devices first (walk 0 each), then device i walks walks[i % len(walks)].
    mine = [walks[0]] * instances + [walks[i % len(walks)] for i in range(devices)]
    with tempfile.TemporaryDirectory(prefix="lodestone-bench-") as d, \
            _database(database, Path(d)) as db_url:  # fmt: skip
        data = Path(d)
        floor_id, tokens, versions = _prepare(db_url, mine, floor == "mapped")
        warm_tokens, tokens = tokens[:instances], tokens[instances:]
        mine = mine[instances:]
        ports = [_free_port() for _ in range(instances)]
        env = {**os.environ, "LODESTONE_DATA_DIR": str(data), "LODESTONE_DATABASE_URL": db_url,
               **MODES[mode]}  # fmt: skip
        env.pop("LODESTONE_REDIS_URL", None)
        env.pop("LODESTONE_PROFILE_OUT", None)
        if database == "postgresql":  # the scale-out topology: PostgreSQL and Redis shared
            env["LODESTONE_REDIS_URL"] = REDIS_URL
            env["LODESTONE_REDIS_PREFIX"] = f"bench-{os.getpid()}-{ports[0]}:"
        log = open(data / "server.log", "ab")  # noqa: SIM115
        procs: list[subprocess.Popen[bytes]] = []
        try:
            for i, port in enumerate(ports):
                extra = {"LODESTONE_PROFILE_OUT": str(profile)} if profile and i == 0 else {}
                procs.append(_start_server(port, {**env, **extra}, log))
            # Warm-up (numba compilation in each server, first connections), not timed.
            w0 = walks[0]
            for port, tok in zip(ports, warm_tokens, strict=True):
                asyncio.run(DeviceClient(f"ws://127.0.0.1:{port}/ws/device", tok,
                                         w0.samples.slice(0, min(len(w0.samples), 1000)),
                                         start={"floor_id": floor_id}, speed=float("inf"),
                                         batch_samples=20, **w0.client).run())  # fmt: skip
            _settle([p.pid for p in procs])
            warm = _stored_samples(db_url)
            latencies: list[float] = []
            poses = {"all": 0, "fused": 0}

            def on_pose(m: dict[str, Any]) -> None:
                poses["all"] += 1
                poses["fused"] += "uncertain" in m  # only the fusion's pose messages carry it
                if "received_unix_s" in m:
                    latencies.append(1000.0 * (m["published_unix_s"] - m["received_unix_s"]))

            # Each walk's batches encoded once, here (the bytes DeviceClient would make): the
            # devices share this process and the machine's two cores with the server, so their
            # CPU is the sending and receiving, not re-encoding the same six walks per device.
            wires = {id(w): _encoded(w) for w in mine}
            clients = [
                PreEncodedClient(f"ws://127.0.0.1:{ports[i % instances]}/ws/device", tok,
                                 w.samples, wires[id(w)], start={"floor_id": floor_id},
                                 speed=1.0, batch_samples=BATCH_SAMPLES, on_pose=on_pose,
                                 seed=i, give_up_after_s=60.0, **w.client)
                for i, (tok, w) in enumerate(zip(tokens, mine, strict=True))
            ]  # fmt: skip

            async def go() -> list[Any]:
                async def one(i: int, c: DeviceClient) -> Any:
                    await asyncio.sleep(0.1 * i / max(1, devices) * 10)  # staggered over 1 s
                    return await c.run()

                return await asyncio.gather(*(one(i, c) for i, c in enumerate(clients)),
                                            return_exceptions=True)  # fmt: skip

            stages0 = _sum_stages(_stage_totals(p) for p in ports)
            load0 = os.getloadavg()[0]
            print("streaming: server pid " + ",".join(str(p.pid) for p in procs),
                  file=sys.stderr, flush=True)  # fmt: skip
            split0 = [_cpu_by_process(p.pid) for p in procs]
            cpu0 = sum(_cpu_s(p.pid) for p in procs)
            main0 = sum(_cpu_s(p.pid, alone=True) for p in procs)
            t0, ccpu0 = time.monotonic(), time.process_time()
            results = asyncio.run(go())
            wall = time.monotonic() - t0
            cpu = sum(_cpu_s(p.pid) for p in procs) - cpu0
            main_cpu = sum(_cpu_s(p.pid, alone=True) for p in procs) - main0
            client_cpu = time.process_time() - ccpu0
            split = _cpu_split(split0, [_cpu_by_process(p.pid) for p in procs])
            stages1 = _sum_stages(_stage_totals(p) for p in ports)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(60)
                except subprocess.TimeoutExpired:  # a server too loaded to stop: the run
                    p.kill()  # was measured already; its helpers go with it (app.ingest.child)
                    p.wait(30)
            if show_log:
                print((data / "server.log").read_text()[-3000:], file=sys.stderr)
        stored = _stored_samples(db_url) - warm
        check = _fusion_check(db_url, {c.session_id for c in clients if c.session_id})
    failed = sum(1 for r in results if isinstance(r, BaseException))
    sent = sum(len(w.samples) for w in mine)
    lat = np.asarray(latencies) if latencies else np.asarray([np.nan])
    return {
        "devices": devices,
        "instances": instances,
        "database": database,
        "mode": mode,
        "floor": floor,
        "edge_map_versions": versions,
        "samples_per_s": round(stored / wall, 1),
        "p50_latency_ms": round(float(np.percentile(lat, 50)), 2),
        "p99_latency_ms": round(float(np.percentile(lat, 99)), 2),
        "cpu_percent": round(100.0 * cpu / wall, 1),
        "server_process_cpu_percent": round(100.0 * main_cpu / wall, 1),
        "helpers_cpu_percent": round(100.0 * (cpu - main_cpu) / wall, 1),
        "lost_samples": sent - stored,
        "seconds": seconds,
        "wall_s": round(wall, 1),
        "poses_timed": len(latencies),
        "failed_devices": failed,
        "client_cpu_percent": round(100.0 * client_cpu / wall, 1),
        "load_1min": round(os.getloadavg()[0], 1),
        "load_1min_start": round(load0, 1),
        "fused_pose_share": round(poses["fused"] / poses["all"], 3) if poses["all"] else None,
        **check,
        "server_cpu_ms_per_batch": round(1000.0 * cpu / max(1.0, stored / 20), 3),
        "server_process_us_per_batch": round(1e6 * main_cpu / max(1.0, stored / 20), 1),
        # CPU µs per stored 20-sample batch, per process (kind: one figure per process);
        # "clients": this process, the simulated devices.
        "cpu_us_per_batch": {
            **{k: [round(1e6 * v / max(1.0, stored / 20), 1) for v in vs]
               for k, vs in sorted(split.items())},
            "clients": round(1e6 * client_cpu / max(1.0, stored / 20), 1)},
        "stage_mean_ms": {
            k: round(1000.0 * (v[0] - stages0.get(k, (0.0, 0.0))[0])
                     / max(1.0, v[1] - stages0.get(k, (0.0, 0.0))[1]), 2)
            for k, v in stages1.items()
        },
    }  # fmt: skip


def _sum_stages(parts: Iterable[dict[str, tuple[float, float]]]) \
        -> dict[str, tuple[float, float]]:  # fmt: skip
    out: dict[str, tuple[float, float]] = {}
    for part in parts:
        for k, (total, count) in part.items():
            a, b = out.get(k, (0.0, 0.0))
            out[k] = (a + total, b + count)
    return out


def _ok(r: dict[str, Any]) -> bool:
    return bool(r["p99_latency_ms"] < BAR_P99_MS and r["lost_samples"] == 0
                and not r["failed_devices"])  # fmt: skip


def write_docs(path: Path, rows: list[dict[str, Any]], cmd: str) -> None:
    scale_out = any(r["instances"] > 1 for r in rows)
    passing = [
        r["devices"]
        for r in rows
        if _ok(r) and r["instances"] == 1 and r.get("mode", "helpers") == "helpers"
    ]
    lines = [
        "## Ingest: N devices at 200 Hz over real websockets"
        + (": one server process against several" if scale_out else ""),
        "",
        f"Written by `.venv/bin/python bench/ingest.py {cmd}`.",
        "",
        "```",
        " devices  instances  database    mode     samples/s  p50 ms  p99 ms  server CPU %  lost  "
        "load  bar (p99 < 100 ms, 0 lost)",
    ]
    for r in rows:
        lines.append(f"{r['devices']:>8} {r['instances']:>10}  {r['database']:<10} "
                     f"{r.get('mode', 'helpers'):<8}{r['samples_per_s']:>10,.0f} "
                     f"{r['p50_latency_ms']:>7.1f} "
                     f"{r['p99_latency_ms']:>7.1f} {r['cpu_percent']:>13.1f} "
                     f"{r['lost_samples']:>5} {r.get('load_1min', float('nan')):>5.1f}  "
                     f"{'holds' if _ok(r) else 'FAILS'}")  # fmt: skip
    lines += [
        "",
        f"largest N tried that holds the bar with one instance (its default, helpers): "
        f"{max(passing) if passing else 'none'}",
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs; Python {platform.python_version()}",
        "```",
        "",
        "Each device streams the first seconds of one of six simulated walks of the demo "
        "routes (R1, R2, R3 in turn; 200 Hz foot IMU, magnetometer and MTS, its start frame "
        "sent) in real time, 20-sample batches (10 a second), binary float64, "
        "each its own session on the demo floor without magnetic maps (so each runs the IMU-only "
        "estimator; the MTS rows are stored, not used); the clients run in the benchmark's "
        "process, the servers (uvicorn; "
        "SQLite WAL with the in-process live bus, or PostgreSQL with Redis as the live bus, "
        "devices spread over the instances round robin) in others. Latency is from the batch's "
        "arrival at the server to its pose's publication on the live bus (server clock); CPU is "
        "the user + system time of the server processes and their helper processes (estimator "
        "processes, row writer, refiner) over the streaming wall time (100 % = one core; the "
        "machine has 2 and the clients take their share of them); load is the machine's 1-minute "
        "load average at the end of the run (other work on it included). Lost = sent − stored, "
        "after every device has finished; samples/s below 200 × devices means the server "
        "fell behind real time and slowed the devices (back-pressure), which the bar counts as "
        "a failure through its latency. The machine is "
        "shared with other work: rerun rather than trust one figure.",
    ]
    write_section(path, "bench/ingest.py" + (" --instances" if scale_out else ""), lines,
                  title="# Benchmarks")  # fmt: skip


def write_fused_docs(path: Path, rows: list[dict[str, Any]], cmd: str) -> None:
    """The section of the runs with ``--floors`` naming ``mapped``: the full fusion's load
    beside the IMU-only one, with the check of which estimator ran."""
    lines = [
        "## Ingest with the full fusion: the devices on a floor with magnetic maps",
        "",
        f"Written by `.venv/bin/python bench/ingest.py {cmd}`.",
        "",
        "```",
        " devices  floor   mode     samples/s  p50 ms  p99 ms  server CPU %  own %  helpers %  "
        "lost  fused poses  fused/matched sessions  load start-end  bar (p99 < 100 ms, 0 lost)",
    ]
    for r in rows:
        fp = r.get("fused_pose_share")
        lines.append(f"{r['devices']:>8}  {r['floor']:<7} {r['mode']:<8}"
                     f"{r['samples_per_s']:>10,.0f} {r['p50_latency_ms']:>7.1f} "
                     f"{r['p99_latency_ms']:>7.1f} {r['cpu_percent']:>13.1f} "
                     f"{r['server_process_cpu_percent']:>6.1f} {r['helpers_cpu_percent']:>10.1f} "
                     f"{r['lost_samples']:>5} {'-' if fp is None else f'{100 * fp:.0f} %':>12} "
                     f"{r['fused_sessions']:>11}/{r['matched_sessions']:<11} "
                     f"{r['load_1min_start']:>7.1f}-{r['load_1min']:<6.1f}  "
                     f"{'holds' if _ok(r) else 'FAILS'}")  # fmt: skip
    for floor in FLOORS:
        passing = [r["devices"] for r in rows if _ok(r) and r["floor"] == floor
                   and r["instances"] == 1 and r["mode"] == "helpers"]  # fmt: skip
        if any(r["floor"] == floor for r in rows):
            lines.append(f"largest N tried that holds the bar, {floor} floor (one instance, "
                         f"helpers): {max(passing) if passing else 'none'}")  # fmt: skip
    lines += [
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs; Python {platform.python_version()}",
        "```",
        "",
        "As the section above, but every device walks one of six simulated walks of the demo "
        "routes (R1, R2, R3 in turn; 200 Hz foot IMU, magnetometer and MTS, its first seconds) "
        "and sends its walk's rates, MTS baseline and start frame as `lodestone demo`'s walkers "
        "do, its device calibrated as its walk; the floor is the demo floor, bare (no magnetic "
        "maps: every session runs the IMU-only `Estimator`) or mapped (the surveyed edge maps "
        "of `lodestone demo`, app/demo_survey.py: every session runs the full fusion, "
        "`FusedEstimator`), in the same run, alternated. Which estimator ran is checked: "
        '"fused poses" is the share of the pose messages the devices got that carry the '
        'fusion\'s `uncertain` flag, "fused/matched sessions" the sessions whose stored track '
        "has the fusion's rows and those with at least one accepted map match fused. Own % is "
        "the server process alone (its event loop), helpers % its estimator, row writer and "
        "refiner processes (at the end of each session the refiner runs the fusion over it "
        "again, at a lower priority, which can fall partly inside the timed window). Load is "
        "the machine's 1-minute load average when the streaming began and when it ended "
        "(other work included).",
    ]
    write_section(path, "bench/ingest.py --mapped", lines, title="# Benchmarks")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=20.0, help="device seconds streamed")
    ap.add_argument("--search", default="", help="comma-separated N to try, e.g. 25,50,100")
    ap.add_argument(
        "--instances",
        default="1",
        help="server processes sharing PostgreSQL and Redis; comma-separated to "
        "compare side by side, e.g. 1,2 (above 1 needs --database postgresql)",
    )
    ap.add_argument(
        "--database",
        choices=("sqlite", "postgresql"),
        default=None,
        help="default sqlite; postgresql (with Redis) when --instances goes above 1",
    )
    ap.add_argument(
        "--modes",
        default="helpers",
        help="comma-separated: helpers (the server's default: estimator processes "
        "and a row writer process) and/or threads (all in the server process, "
        "the anchor), run side by side, e.g. helpers,threads",
    )
    ap.add_argument(
        "--floors",
        default="bare",
        help="comma-separated: bare (the demo floor without magnetic maps: IMU-only "
        "sessions) and/or mapped (surveyed: the full fusion), run alternated, "
        "e.g. bare,mapped",
    )
    ap.add_argument("--mapped", action="store_true", help="the same as --floors mapped")
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--show-server-log",
        action="store_true",
        help="print the end of the server's log (stderr) after each run",
    )
    ap.add_argument("--write-docs", type=Path, default=None)
    ap.add_argument("--profile", type=Path, default=None,
                    help="profile the (first) server's event loop thread (cProfile, "
                         "app.ingest.profiling) into FILE, one per run: FILE's name gets "
                         "-N-MODE before its suffix")  # fmt: skip
    args = ap.parse_args(argv)
    ns = [int(x) for x in args.search.split(",") if x] or [args.devices]
    ks = [int(x) for x in args.instances.split(",") if x]
    database = args.database or ("postgresql" if max(ks) > 1 else "sqlite")
    modes = [m for m in args.modes.split(",") if m]
    for m in modes:
        if m not in MODES:
            raise SystemExit(f"--modes: {m!r} is not one of {', '.join(MODES)}")
    floors = ["mapped"] if args.mapped else [f for f in args.floors.split(",") if f]
    for f in floors:
        if f not in FLOORS:
            raise SystemExit(f"--floors: {f!r} is not one of {', '.join(FLOORS)}")
    walks = bench_walks(args.seconds)  # the same samples in every run
    rows = []
    for n in ns:
        for k, mode, floor in ((k, m, f) for k in ks for m in modes for f in floors):
            tag = f"{n}-{mode}" + (f"-{floor}" if floors != ["bare"] else "")
            prof = None if args.profile is None else args.profile.with_name(
                f"{args.profile.stem}-{tag}{args.profile.suffix}")  # fmt: skip
            r = run_bench(n, args.seconds, show_log=args.show_server_log, instances=k,
                          database=database, mode=mode, profile=prof, floor=floor,
                          walks=walks)  # fmt: skip
            rows.append(r)
            if args.json:
                keys = ["devices", "samples_per_s", "p50_latency_ms", "p99_latency_ms",
                        "cpu_percent", "lost_samples", "cpu_us_per_batch"]  # fmt: skip
                if len(ks) > 1 or k > 1:
                    keys += ["instances", "database"]
                if len(modes) > 1:
                    keys += ["mode"]
                if floors != ["bare"]:
                    keys += ["floor", "fused_pose_share", "fused_sessions", "matched_sessions"]
                print(json.dumps({key: r[key] for key in keys}), flush=True)
            else:
                fused = (f"; fused poses {r['fused_pose_share']}, sessions fused "
                         f"{r['fused_sessions']}, with an accepted match {r['matched_sessions']} "
                         f"({r['matched_rows']} rows matched), uncertain share "
                         f"{r['uncertain_share']}")  # fmt: skip
                print(f"{n} devices, {k} instance{'s' if k > 1 else ''} ({database}, {mode}, "
                      f"{floor} floor): "
                      f"{r['samples_per_s']:,.0f} samples/s, p50 {r['p50_latency_ms']} ms, p99 "
                      f"{r['p99_latency_ms']} ms, server CPU {r['cpu_percent']} % (its own "
                      f"process {r['server_process_cpu_percent']} %, "
                      f"{r['server_process_us_per_batch']} µs per batch; helpers "
                      f"{r['helpers_cpu_percent']} %), lost "
                      f"{r['lost_samples']} ({'holds' if _ok(r) else 'FAILS'} the bar); clients' "
                      f"CPU {r['client_cpu_percent']} %; machine load {r['load_1min_start']} at "
                      f"the start, {r['load_1min']} at the end; server CPU "
                      f"{r['server_cpu_ms_per_batch']} ms per 20-sample batch; mean ms per "
                      f"stage {r['stage_mean_ms']}; CPU µs per batch by process "
                      f"{r['cpu_us_per_batch']}{fused}", flush=True)  # fmt: skip
        if len(ks) > 1 and not args.json:
            base = next(r for r in rows if r["devices"] == n and r["instances"] == ks[0]
                        and r["mode"] == modes[0] and r["floor"] == floors[0])  # fmt: skip
            for r in rows:
                if r["devices"] == n and r["instances"] != ks[0] and r["mode"] == modes[0] \
                        and r["floor"] == floors[0]:  # fmt: skip
                    print(f"  {r['instances']} against {ks[0]} instance(s), same run: samples/s "
                          f"x{r['samples_per_s'] / max(1.0, base['samples_per_s']):.2f}, p99 "
                          f"x{r['p99_latency_ms'] / max(1e-9, base['p99_latency_ms']):.2f}",
                          flush=True)  # fmt: skip
        if len(modes) > 1 and not args.json:
            same = [r for r in rows if r["devices"] == n and r["instances"] == ks[0]
                    and r["floor"] == floors[0]]  # fmt: skip
            base = next(r for r in same if r["mode"] == modes[-1])
            for r in same:
                if r is not base:
                    print(f"  {r['mode']} against {base['mode']}, same run: samples/s "
                          f"x{r['samples_per_s'] / max(1.0, base['samples_per_s']):.2f}, p99 "
                          f"x{r['p99_latency_ms'] / max(1e-9, base['p99_latency_ms']):.2f}, "
                          f"server CPU per batch {r['server_cpu_ms_per_batch']} against "
                          f"{base['server_cpu_ms_per_batch']} ms", flush=True)  # fmt: skip
        if len(floors) > 1 and not args.json:
            same = [r for r in rows if r["devices"] == n and r["instances"] == ks[0]
                    and r["mode"] == modes[0]]  # fmt: skip
            base = next(r for r in same if r["floor"] == floors[0])
            for r in same:
                if r is not base:
                    print(f"  {r['floor']} against {base['floor']} floor, same run: samples/s "
                          f"x{r['samples_per_s'] / max(1.0, base['samples_per_s']):.2f}, p99 "
                          f"x{r['p99_latency_ms'] / max(1e-9, base['p99_latency_ms']):.2f}, "
                          f"server CPU per batch {r['server_cpu_ms_per_batch']} against "
                          f"{base['server_cpu_ms_per_batch']} ms (own process "
                          f"{r['server_process_us_per_batch']} against "
                          f"{base['server_process_us_per_batch']} µs)", flush=True)  # fmt: skip
    if args.write_docs is not None:
        cmd = " ".join(a for a in (argv if argv is not None else sys.argv[1:]))
        if "mapped" in floors:
            write_fused_docs(args.write_docs, rows, cmd)
        else:
            write_docs(args.write_docs, rows, cmd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
