"""The dashboard under load (issue 7, bar 4): N walkers' devices streaming at real time and K
logged-in caregiver browsers, each following one of its walkers, against one server process.

    .venv/bin/python bench/dashboard.py [--walkers 20] [--browsers 5] [--seconds 40] [--json]
    .venv/bin/python bench/dashboard.py --write-docs docs/benchmarks.md
    .venv/bin/python bench/dashboard.py --readers-only   # the server's share: no browsers
    .venv/bin/python bench/dashboard.py --trace /tmp/dash-trace   # DevTools traces
    .venv/bin/python bench/dashboard.py --software-fps 0,4   # software WebGL uncapped, then at 4/s
    .venv/bin/python bench/dashboard.py --software-fps 4,4 --software-dpr 0,0.5   # canvas px/CSS px

The server (uvicorn, SQLite, the in-process live bus, the dashboard) runs in another process;
the devices (``app.device_client.DeviceClient``, as bench/ingest.py streams them: 200 Hz,
20-sample batches, real time, each its own session) in a thread of this one; each browser is its
own headless Debian chromium (SwiftShader WebGL) driven by playwright, logged in as its own
caregiver, linked to N/K walkers, following the first.

Ingest, as bench/ingest.py measures it: p50/p99 from a batch's arrival at the server to its pose
on the live bus (server clock) and lost samples (sent − stored). Browser lag: once a second the
page's own text is read (``Date.now()`` and ``document.body.innerText`` in one call): each
walker line says when the server published the pose it shows (``· updated HH:MM:SS.s``, see
web/caregiver.py), matched to that walker's poses as the device received them (their
``published_unix_s``); lag = (newest pose published by then) − (the pose shown), per walker line
on the page, so 0 when the page shows the newest. Lines without a pose yet, after the first
``--settle`` seconds, count as *missing*. CPU: the server process's and the whole machine's
busy time, and each browser's (its chromium processes summed; its GPU process, where
SwiftShader renders and composites, and its renderer apart), from /proc, over the streaming
wall time (100 % = one core; on a starved machine a browser uses what it is given, so also its
WebGL frames drawn per second and its GPU process's CPU ms per frame). The panel's text is
applied ahead of WebGL frames (web/page_scripts.py), so how long scene messages (the marker)
waited in viser's page queue for a frame is reported apart (p50/p95/max). A protocol-level reader
(no browser) of the first caregiver's view gives the server's and relay's share of the lag.

``--readers-only``: the K caregivers are protocol-level readers instead of browsers (each picks
its first walker in Follow, as the browsers do, and decodes every window; no rendering), so the
ingest figures are the server's own under K caregivers, without K software renderers on the
same cores. ``--trace DIR``: each browser's DevTools trace of the streaming time (DIR/browser<k>
.json, for chrome://tracing or Perfetto) and, per browser, its longest main-thread task: its
length against the thread's own CPU time in it (far less = the thread was waiting: on a starved
machine, for a core), what it ran (trace events by self time) and where (V8 samples).
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import datetime as dt
import json
import os
import platform
import re
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Mapping
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402

from app.device_client import DeviceClient  # noqa: E402
from app.docs_sections import write_section  # noqa: E402
from bench.ingest import BAR_P99_MS, _cpu_s, _free_port, _start_server, _stored_samples  # noqa: E402

BAR_LAG_S = 1.0
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader",
                 "--use-angle=swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
PASSWORD = "bench-dashboard-pw"
# Counts the tasks in which a page drew with WebGL (a three.js render is one: the animation
# frame's callbacks), added before the page's own scripts; and the draw calls, so that a frame
# that renders the scene more than once shows (several render loops at once: web/page_scripts.py).
COUNT_FRAMES = """(() => {
  window.__frames = 0;
  window.__draws = 0;
  var marked = false;
  function mark() {
    window.__draws += 1;
    if (marked) return;
    marked = true; window.__frames += 1;
    setTimeout(function () { marked = false; }, 0);
  }
  [window.WebGLRenderingContext, window.WebGL2RenderingContext].forEach(function (C) {
    if (!C) return;
    ['drawArrays', 'drawElements', 'drawArraysInstanced', 'drawElementsInstanced']
      .forEach(function (n) {
        var f = C.prototype[n];
        if (!f) return;
        C.prototype[n] = function () { mark(); return f.apply(this, arguments); };
      });
  });
})();"""
# How long each scene message waited in viser's page queue (arrival to the frame that applied
# it, ms): the browser's share of the marker's lag, which the panel's text no longer shows
# (web/page_scripts.py applies GUI messages ahead of the frame). Stamped on arrival, read on
# viser's drain (a splice of the queue's head); GUI messages are left out.
COUNT_SCENE_WAITS = """(() => {
  window.__sceneWaits = [];
  var t = setInterval(function () {
    var m = window.__viserMutable;
    if (!m || !m.messageQueue) return;
    clearInterval(t);
    var q = m.messageQueue, push = q.push, splice = q.splice;
    q.push = function () {
      var now = performance.now();
      for (var i = 0; i < arguments.length; i++)
        if (arguments[i].__queuedMs === undefined) arguments[i].__queuedMs = now;
      return push.apply(this, arguments);
    };
    q.splice = function () {
      var out = splice.apply(this, arguments), now = performance.now();
      for (var i = 0; i < out.length; i++)
        if (out[i].__queuedMs !== undefined && !/^Gui/.test(out[i].type))
          window.__sceneWaits.push(now - out[i].__queuedMs);
      return out;
    };
  }, 20);
})();"""
# The page's main-thread tasks of 50 ms or more (the Long Tasks API), their start and length in
# ms: while one runs, no message is applied and the panel's text cannot change.
COUNT_LONG_TASKS = """(() => {
  window.__longTasks = [];
  try {
    new PerformanceObserver(function (list) {
      list.getEntries().forEach(function (e) {
        window.__longTasks.push([e.startTime, e.duration]);
      });
    }).observe({type: 'longtask', buffered: true});
  } catch (e) {}
})();"""
UPDATED = re.compile(r"\*?\*?(Walker \d+)\*?\*? — .*?· updated (\d\d):(\d\d):(\d\d)\.(\d)")


def _prepare(db_url: str, data_dir: Path, walkers: int, browsers: int) -> dict[str, Any]:
    """The demo building with its drawn plan; ``browsers`` caregivers, ``walkers`` walkers each
    with a device, walker i linked to caregiver i mod K; one more device for the warm-up."""
    from estimator.sim.building import building_geojson, demo_building
    from maps import repository as repo
    from maps.db import make_engine, session_factory, upgrade
    from maps.formats.geojson import import_building
    from maps.storage import FloorPlanStore
    from web.plans import render_plan

    engine = make_engine(db_url)
    upgrade(engine)
    b = demo_building()
    with session_factory(engine)() as db:
        building = import_building(db, building_geojson(b), author="bench")
        floor = repo.list_floors(db, building.id)[0]
        png, georef = render_plan(b.floors[0].walls_m, 0.05, title=b.floors[0].name)
        repo.set_floor_plan(db, floor, FloorPlanStore(data_dir / "floorplans").save(png))
        repo.update_floor(db, floor, **georef)
        carers = [repo.create_user(db, f"carer{k}", PASSWORD, "caregiver") for k in range(browsers)]
        names, tokens = [], []
        for i in range(walkers):
            w = repo.create_walker(db, f"Walker {i:02d}")
            repo.link_caregiver(db, w.id, carers[i % browsers].id)
            tokens.append(repo.create_device(db, f"foot-{i:02d}", walker_id=w.id)[1])
            names.append(w.name)
        warm = repo.create_device(db, "warm-up")[1]
        db.commit()
        out = {"floor_id": floor.id, "names": names, "tokens": tokens, "warm": warm,
               "carers": [c.username for c in carers]}  # fmt: skip
    engine.dispose()
    return out


def _chromium_procs() -> dict[int, tuple[int, str, float]]:
    """Each chromium process started (through playwright) by this one: pid -> (its browser's
    main process, its kind, user + system CPU s of that process alone). The kind is its
    ``--type`` (renderer, gpu-process, utility, zygote) or "browser" for the main process."""
    me = os.getpid()
    procs: dict[int, tuple[int, str, float]] = {}
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        pid = int(d.name)
        try:
            if "chrom" not in (d / "comm").read_text() or not _descends_from(pid, me):
                continue
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            # (a child process rewrites its argv as one space-separated string)
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").split()
        except OSError:
            continue
        kind = next((a.decode().split("=", 1)[1] for a in cmd if a.startswith(b"--type=")),
                    "browser")  # fmt: skip
        parent[pid] = int(stat[1])
        procs[pid] = (pid, kind, sum(int(f) for f in stat[11:13]) / os.sysconf("SC_CLK_TCK"))
    for pid, (_, kind, cpu) in list(procs.items()):
        top = pid
        while parent.get(top) in procs:  # up to the chromium whose parent is not one
            top = parent[top]
        procs[pid] = (top, kind, cpu)
    return procs


def _browser_cpu(before: dict[int, tuple[int, str, float]],
                 after: dict[int, tuple[int, str, float]],
                 mains: list[int]) -> list[dict[str, float]]:  # fmt: skip
    """CPU s each browser (by its main process, in ``mains``' order) used between two
    :func:`_chromium_procs` readings, in total and by process kind (a process that started
    in between counts from 0; one that ended in between is not counted)."""
    out: list[dict[str, float]] = [{"total": 0.0} for _ in mains]
    index = {m: k for k, m in enumerate(mains)}
    for pid, (top, kind, cpu) in after.items():
        k = index.get(top)
        if k is None:
            continue
        used = cpu - (before[pid][2] if pid in before else 0.0)
        out[k]["total"] += used
        out[k][kind] = out[k].get(kind, 0.0) + used
    return out


def _machine_busy_s() -> float:
    """CPU seconds the whole machine has been busy (all cores, from /proc/stat)."""
    v = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(v[:8]) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")


def _share_priority(pids: Any) -> None:
    """Give the browsers this process's scheduling priority. Chromium starts its processes in
    sessions of their own (so autogroups of their own, at the default weight) and lowers its
    renderers' nice; run under /tmp/prof/prio.sh, the server would then get priority over the
    browsers and other work on the machine over both. Best effort (needs the right)."""
    mine = Path("/proc/self/autogroup").read_text().split("nice")[-1].strip()
    for pid in pids:
        with contextlib.suppress(OSError, ValueError):
            Path(f"/proc/{pid}/autogroup").write_text(mine)
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, pid, os.getpriority(os.PRIO_PROCESS, 0))


def _descends_from(pid: int, ancestor: int) -> bool:
    for _ in range(64):
        if pid == ancestor:
            return True
        if pid <= 1:
            return False
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        pid = int(stat[1])
    return False


def _login(page: Any, base: str, username: str, follow: str) -> None:
    page.goto(base + "/dashboard/")
    page.wait_for_url("**/dashboard/login")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    page.click("#submit")
    page.wait_for_url("**/dashboard/")
    page.get_by_text(f"Logged in as {username}").wait_for(timeout=120_000)
    box = page.get_by_label("Follow", exact=True)
    for _ in range(5):  # a loaded machine: the dropdown may not open or settle at once
        try:
            box.click(timeout=30_000)
            page.get_by_role("option", name=follow).first.click(timeout=30_000)
        except Exception:  # noqa: BLE001 (retried; the last failure is raised below)
            page.keyboard.press("Escape")
        if box.input_value() == follow:
            return
    raise RuntimeError(f"{username}: could not choose {follow!r} in Follow")


def _shown_unix_s(h: str, m: str, s: str, tenth: str, near_unix_s: float) -> float:
    """The local clock time a page shows, as unix time (the day of ``near_unix_s``, ±1 day)."""
    day = dt.datetime.fromtimestamp(near_unix_s).replace(hour=int(h), minute=int(m),
                                                         second=int(s), microsecond=0)  # fmt: skip
    t = day.timestamp() + int(tenth) / 10.0
    return min((t + k * 86400.0 for k in (-1, 0, 1)), key=lambda v: abs(v - near_unix_s))


def _token(base: str, username: str) -> str:
    req = urllib.request.Request(base + "/api/auth/login", method="POST",
                                 data=json.dumps({"username": username,
                                                  "password": PASSWORD}).encode(),
                                 headers={"Content-Type": "application/json"})  # fmt: skip
    with urllib.request.urlopen(req, timeout=30) as r:
        return str(json.loads(r.read())["access_token"])


RAW_UPDATED = re.compile(rb"(Walker \d+)\*\* \xe2\x80\x94 [^\n]*?\xc2\xb7 updated "
                         rb"(\d\d):(\d\d):(\d\d)\.(\d)")  # fmt: skip


def _follow_update(inner: bytes, follow: str) -> bytes | None:
    """The GuiUpdateMessage choosing ``follow`` in the page's Follow dropdown (as a browser's
    click sends it), once a window has created the dropdown; else None."""
    import msgspec

    try:
        msgs = msgspec.msgpack.decode(inner)
    except msgspec.DecodeError:
        return None
    todo = [msgs]
    while todo:
        m = todo.pop()
        if isinstance(m, list):
            todo += m
        elif isinstance(m, dict):
            props = m.get("props")
            if isinstance(props, dict) and props.get("label") == "Follow" and "uuid" in m:
                return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": m["uuid"],
                                               "updates": {"value": follow}})  # fmt: skip
            todo += list(m.values())
    return None


def _raw_reader(url: str, cookie: str, stop: threading.Event,
                out: list[tuple[float, str, float]],
                follow: str | None = None) -> None:  # fmt: skip
    """A protocol-level client of the dashboard (no browser): every message window viser
    sends through the relay is decoded (zstd msgpack, viser's wire format) and each walker
    line's ``updated`` stamp recorded with the wall time it arrived, to tell the server's and
    relay's share of the lag from the browser's. With ``follow``, it chooses that walker in the
    Follow dropdown once the page's GUI has arrived, as a caregiver's browser does."""
    import msgspec
    import zstandard
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    dz = zstandard.ZstdDecompressor()
    with connect(url, subprotocols=["viser-v1.1.1"],  # type: ignore[list-item]
                 additional_headers={"Cookie": f"lodestone_session={cookie}"},
                 max_size=None, open_timeout=60) as ws:  # fmt: skip
        # viser counts a client as connected at its first camera message (as a page sends it).
        ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
            "position": [0.0, 0.0, 60.0], "fov": 1.3, "near": 0.01, "far": 1000.0,
            "image_height": 900, "image_width": 1600, "look_at": [0.0, 0.0, 0.0],
            "up_direction": [0.0, 1.0, 0.0]}))  # fmt: skip
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                if stop.is_set():  # (the server stopping at the end)
                    return
                raise
            got = time.time()
            if not isinstance(msg, bytes) or len(msg) < 16:
                continue
            n_in = int.from_bytes(msg[0:8], "little")
            n_c = int.from_bytes(msg[8:16], "little")
            inner = dz.decompress(msg[16 : 16 + n_c], max_output_size=n_in)
            if follow is not None:
                choose = _follow_update(inner, follow)
                if choose is not None:
                    ws.send(choose)
                    print(f"reader: {follow} chosen in Follow", file=sys.stderr, flush=True)
                    follow = None
            for m in RAW_UPDATED.finditer(inner):
                name = m.group(1).decode()
                h, mi, sec, tenth = (g.decode() for g in m.groups()[1:])
                out.append((got, name, _shown_unix_s(h, mi, sec, tenth, got)))


TRACE_CATEGORIES = ["devtools.timeline", "disabled-by-default-devtools.timeline", "toplevel",
                    "v8", "v8.execute", "disabled-by-default-v8.cpu_profiler", "gpu", "blink",
                    "blink.user_timing", "disabled-by-default-v8.gc"]  # fmt: skip


def trace_summary(trace: dict[str, Any], top: int = 12) -> dict[str, Any]:
    """The longest main-thread task of the page in a DevTools trace (``--trace``): its length,
    the trace events inside it by self time (ms: what the thread did, e.g. a WebGL call waiting
    on the GPU process, a GC, a layout) and the JavaScript functions the V8 sampler caught it in
    (self samples by function, and by function anywhere on the stack), each in ms."""
    ev = trace.get("traceEvents", trace if isinstance(trace, list) else [])
    mains = {(e["pid"], e["tid"]) for e in ev if e.get("ph") == "M"
             and e.get("name") == "thread_name"
             and e["args"].get("name") == "CrRendererMain"}  # fmt: skip
    tasks = [e for e in ev if e.get("ph") == "X" and (e.get("pid"), e.get("tid")) in mains
             and e.get("name") in ("RunTask", "ThreadControllerImpl::RunTask")]  # fmt: skip
    # (not the task in which tracing started V8's sampler: that is the trace's own cost)
    starts = [e["ts"] for e in ev if e.get("name") == "CpuProfiler::StartProfiling"]
    tasks = [e for e in tasks
             if not any(e["ts"] <= s <= e["ts"] + e.get("dur", 0) for s in starts)]  # fmt: skip
    if not tasks:
        return {"longest_task_ms": None}
    t = max(tasks, key=lambda e: e.get("dur", 0))
    pid, tid, t0, t1 = t["pid"], t["tid"], t["ts"], t["ts"] + t.get("dur", 0)
    inside = sorted((e for e in ev if e.get("ph") == "X" and e.get("pid") == pid
                     and e.get("tid") == tid and t0 <= e["ts"] and e["ts"] + e.get("dur", 0) <= t1),
                    key=lambda e: (e["ts"], -e.get("dur", 0)))  # fmt: skip
    self_us: dict[str, float] = {}
    stack: list[tuple[str, float]] = []  # (name, end)
    for e in inside:
        while stack and stack[-1][1] <= e["ts"]:
            stack.pop()
        name, dur = e["name"], float(e.get("dur", 0))
        if stack:
            self_us[stack[-1][0]] = self_us.get(stack[-1][0], 0.0) - dur
        self_us[name] = self_us.get(name, 0.0) + dur
        stack.append((name, e["ts"] + dur))
    # the V8 sampler's samples within the task (Profile/ProfileChunk events of its thread)
    nodes: dict[int, tuple[str, int | None]] = {}
    leaf: dict[str, int] = {}
    anywhere: dict[str, int] = {}
    n_samples, ts = 0, None
    # (the main thread's profile, not a worker's)
    profiles = {e.get("id") for e in ev if e.get("name") == "Profile" and e.get("pid") == pid
                and e.get("tid") == tid}  # fmt: skip
    for e in ev:
        if e.get("name") not in ("Profile", "ProfileChunk") or e.get("id") not in profiles:
            continue
        d = e.get("args", {}).get("data", {})
        if e["name"] == "Profile":
            ts = d.get("startTime", ts)
            continue
        prof = d.get("cpuProfile", {})
        for nd in prof.get("nodes", []):
            cf = nd.get("callFrame", {})
            fn = cf.get("functionName") or "(anonymous)"
            where = f"{fn} {cf.get('url', '').rsplit('/', 1)[-1]}:{cf.get('lineNumber', -1)}" \
                f":{cf.get('columnNumber', -1)}" if cf.get("url") else fn  # fmt: skip
            nodes[nd["id"]] = (where, nd.get("parent"))
        if ts is None:
            continue
        for sid, dt_us in zip(prof.get("samples", []), d.get("timeDeltas", []), strict=False):
            ts += dt_us
            if not t0 <= ts <= t1 or sid not in nodes:
                continue
            n_samples += 1
            leaf[nodes[sid][0]] = leaf.get(nodes[sid][0], 0) + 1
            seen: set[str] = set()
            cur = sid
            while cur is not None and cur in nodes and len(seen) < 200:
                seen.add(nodes[cur][0])
                cur = nodes[cur][1]
            for s in seen:
                anywhere[s] = anywhere.get(s, 0) + 1
    ms = (t1 - t0) / 1000.0
    per = ms / n_samples if n_samples else 0.0

    def topn(d: Mapping[str, float], scale: float) -> list[list[Any]]:
        return [[k, round(v * scale, 1)] for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:top]]

    n_long = sum(1 for e in tasks if e.get("dur", 0) >= 50_000)
    return {"longest_task_ms": round(ms, 1),
            # the thread's CPU time in it: much less than its length = the thread waited (for
            # the CPU on a starved machine, or in a blocking call)
            "longest_task_thread_ms": round(t["tdur"] / 1000.0, 1) if "tdur" in t else None,
            "tasks_over_50_ms": n_long,
            "events_self_ms": topn(self_us, 1e-3), "js_samples": n_samples,
            "js_self_ms": topn(leaf, per), "js_on_stack_ms": topn(anywhere, per)}  # fmt: skip


def _raw_reads(raw: list[tuple[float, str, float]], ticks: list[float],
               names: list[str]) -> list[tuple[float, str, float | None]]:  # fmt: skip
    """A protocol-level reader's windows sampled at ``ticks``: the last that had arrived by
    then, per walker in ``names``."""
    out = []
    for t in ticks:
        for name in names:
            arrived = [v for g, n, v in raw if n == name and g <= t]
            out.append((t, name, arrived[-1] if arrived else None))
    return out


def run_bench(walkers: int, browsers: int, seconds: float, settle_s: float = 8.0, seed: int = 1,
              server_env: dict[str, str] | None = None, readers_only: bool = False,
              trace_dir: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """With ``readers_only``, the ``browsers`` caregivers are protocol-level readers
    (:func:`_raw_reader`, each following its first walker), no browser: what the server and
    relay do under that many caregivers. With ``trace_dir``, each browser's DevTools trace of
    the streaming time is written there (browser<k>.json) and summed up (:func:`trace_summary`)."""
    from playwright.sync_api import sync_playwright

    from estimator.sim.building import demo_building
    from estimator.sim.walk import simulate_walk

    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    w = simulate_walk(demo_building(), "R1", seed=seed)
    n = int(np.searchsorted(w.samples.t_s, w.samples.t_s[0] + seconds))
    samples = w.samples.slice(0, n)
    fr = w.meta["estimator_frame"]
    frame = {"origin_m": fr["origin_m"], "yaw_rad": fr["yaw_rad"]}
    with tempfile.TemporaryDirectory(prefix="lodestone-bench-dash-") as d:
        data = Path(d)
        db_url = f"sqlite:///{data / 'lodestone.db'}"
        world = _prepare(db_url, data, walkers, browsers)
        port = _free_port()
        base = f"http://127.0.0.1:{port}"
        env = {**os.environ, "LODESTONE_DATA_DIR": str(data), "LODESTONE_DATABASE_URL": db_url}
        env.pop("LODESTONE_REDIS_URL", None)
        env.update(server_env or {})
        log = open(data / "server.log", "ab")  # noqa: SIM115
        proc = _start_server(port, env, log)
        try:
            asyncio.run(DeviceClient(f"ws://127.0.0.1:{port}/ws/device", world["warm"],
                                     samples.slice(0, min(len(samples), 1000)),
                                     start={"floor_id": world["floor_id"]}, speed=float("inf"),
                                     batch_samples=20).run())  # fmt: skip
            warm = _stored_samples(db_url)
            published: dict[str, list[float]] = {name: [] for name in world["names"]}
            latencies: list[float] = []

            def on_pose_of(name: str) -> Any:
                def on_pose(m: dict[str, Any]) -> None:
                    published[name].append(float(m["published_unix_s"]))
                    if "received_unix_s" in m:
                        latencies.append(1000.0 * (m["published_unix_s"] - m["received_unix_s"]))

                return on_pose

            clients = [
                DeviceClient(f"ws://127.0.0.1:{port}/ws/device", tok, samples,
                             start={"floor_id": world["floor_id"]}, speed=1.0, batch_samples=20,
                             frame=frame, on_pose=on_pose_of(name), seed=i, give_up_after_s=60.0)
                for i, (name, tok) in enumerate(zip(world["names"], world["tokens"], strict=True))
            ]  # fmt: skip
            results: list[Any] = []

            def stream() -> None:
                async def go() -> list[Any]:
                    async def one(i: int, c: DeviceClient) -> Any:
                        await asyncio.sleep(i / max(1, walkers))  # staggered over 1 s
                        return await c.run()

                    return await asyncio.gather(*(one(i, c) for i, c in enumerate(clients)),
                                                return_exceptions=True)  # fmt: skip

                results.extend(asyncio.run(go()))

            with contextlib.nullcontext(None) if readers_only else sync_playwright() as pw:
                pages, mains, launched = [], [], []
                for k, user in enumerate(world["carers"] if pw is not None else []):
                    assert pw is not None
                    known = set(_chromium_procs())
                    b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                    launched.append(b)
                    mains += [top for pid, (top, _, _) in _chromium_procs().items()
                              if pid == top and pid not in known][:1]  # fmt: skip
                    page = b.new_context(viewport={"width": 1600, "height": 900}).new_page()
                    page.add_init_script(COUNT_FRAMES)
                    page.add_init_script(COUNT_SCENE_WAITS)
                    page.add_init_script(COUNT_LONG_TASKS)
                    _share_priority(_chromium_procs())  # (else, on a busy machine, logging in
                    # took minutes: the browsers at the default priority, the rest raised)
                    _login(page, base, user, world["names"][k])
                    pages.append(page)
                print(f"streaming: server pid {proc.pid}, {walkers} walkers, {browsers} "
                      f"{'readers' if readers_only else 'browsers'}", file=sys.stderr,
                      flush=True)  # fmt: skip
                _share_priority(_chromium_procs())
                # one reader of the first caregiver's view beside the browsers, or (readers
                # only) one for each caregiver, following its first walker as its browser would
                n_raw = browsers if readers_only else 1
                raws: list[list[tuple[float, str, float]]] = [[] for _ in range(n_raw)]
                stop_raw = threading.Event()
                for k in range(n_raw):
                    threading.Thread(target=_raw_reader, daemon=True, args=(
                        f"ws://127.0.0.1:{port}/dashboard", _token(base, world["carers"][k]),
                        stop_raw, raws[k], world["names"][k] if readers_only else None),
                    ).start()  # fmt: skip
                if trace_dir is not None:
                    trace_dir.mkdir(parents=True, exist_ok=True)
                    for b, page in zip(launched, pages, strict=True):
                        b.start_tracing(page=page, categories=TRACE_CATEGORIES)
                cpu0, mcpu0, bcpu0 = _cpu_s(proc.pid), _machine_busy_s(), _chromium_procs()
                frames0 = [int(page.evaluate("window.__frames")) for page in pages]
                draws0 = [int(page.evaluate("window.__draws")) for page in pages]
                for page in pages:
                    page.evaluate("window.__sceneWaits.length = 0")
                long0 = [float(page.evaluate("performance.now()")) for page in pages]
                t0 = time.monotonic()
                streamer = threading.Thread(target=stream, daemon=True)
                streamer.start()
                reads: list[list[tuple[float, str, float | None]]] = [[] for _ in pages]
                read_ms: list[float] = []
                tick_unix_s: list[float] = []
                next_t = t0 + 1.0
                while streamer.is_alive():
                    time.sleep(max(0.0, next_t - time.monotonic()))
                    next_t += 1.0
                    if time.monotonic() - t0 < settle_s:
                        continue
                    tick_unix_s.append(time.time())
                    for k, page in enumerate(pages):
                        r0 = time.monotonic()
                        now_s, text = page.evaluate("() => [Date.now() / 1000, "
                                                    "document.body.innerText]")  # fmt: skip
                        read_ms.append(1000.0 * (time.monotonic() - r0))
                        seen = {m.group(1): m for m in UPDATED.finditer(text)}
                        for name in world["names"][k::browsers]:
                            m = seen.get(name)
                            shown = (
                                None
                                if m is None
                                else _shown_unix_s(
                                    m.group(2), m.group(3), m.group(4), m.group(5), float(now_s)
                                )
                            )
                            reads[k].append((float(now_s), name, shown))
                wall = time.monotonic() - t0
                frames = [int(page.evaluate("window.__frames")) - f0
                          for page, f0 in zip(pages, frames0, strict=True)]  # fmt: skip
                draws = [int(page.evaluate("window.__draws")) - d0
                         for page, d0 in zip(pages, draws0, strict=True)]  # fmt: skip
                waits = [np.asarray(page.evaluate("window.__sceneWaits"), float) / 1000.0
                         for page in pages]  # fmt: skip
                longs = [[d / 1000.0 for t, d in page.evaluate("window.__longTasks") if t >= t_0]
                         for page, t_0 in zip(pages, long0, strict=True)]  # fmt: skip
                stop_raw.set()
                ticks = ([r[0] for r in reads[0][:: max(1, len(world["names"][0::browsers]))]]
                         if pages else tick_unix_s)  # fmt: skip
                cpu = _cpu_s(proc.pid) - cpu0
                mcpu = _machine_busy_s() - mcpu0
                bcpu = _browser_cpu(bcpu0, _chromium_procs(), mains)
                traces = []  # (after the CPU readings: stopping a trace takes a while)
                if trace_dir is not None:
                    for k, b in enumerate(launched):
                        raw_trace = b.stop_tracing()
                        (trace_dir / f"browser{k}.json").write_bytes(raw_trace)
                        traces.append(trace_summary(json.loads(raw_trace)))
                streamer.join(60)
                # the canvas's drawing-buffer pixels per CSS pixel at the end (viser lowers it
                # from devicePixelRatio while frames come slowly)
                canvas_px = [page.evaluate("() => { const c = Array.from(document.querySelectorAll("
                                           "'canvas')).find(c => c.width > 0);"
                                           " return c ? c.width / c.clientWidth : null; }")
                             for page in pages]  # fmt: skip
        finally:
            proc.terminate()
            proc.wait(30)
        stored = _stored_samples(db_url) - warm
    per_browser = []
    for k, rs in enumerate(reads):
        # CPU % of the streaming wall time (100 % = one core), the browser's processes summed,
        # and by kind (the GPU process is where SwiftShader renders WebGL on the CPU)
        cpu_pct = ({kind: round(100.0 * v / wall, 1) for kind, v in bcpu[k].items()}
                   if k < len(bcpu) and len(mains) == len(pages) else {})  # fmt: skip
        per_browser.append({"caregiver": world["carers"][k], "follows": world["names"][k],
                            **_lag_stats(rs, published), "cpu_percent": cpu_pct,
                            "canvas_px_per_css_px": canvas_px[k],
                            "frames_per_s": round(frames[k] / wall, 1),
                            "draw_calls_per_frame": round(draws[k] / max(frames[k], 1), 1),
                            **_wait_stats(waits[k]),
                            "long_tasks": len(longs[k]),
                            "long_task_s": round(sum(longs[k]), 2),
                            "long_task_max_s": round(max(longs[k], default=0.0), 3),
                            "gpu_cpu_ms_per_frame": round(1000.0 * bcpu[k].get("gpu-process", 0.0)
                                                          / max(frames[k], 1), 1)
                            if k < len(bcpu) else None,
                            **({"trace": traces[k]} if k < len(traces) else {})})  # fmt: skip
    # The protocol-level readers, sampled at the first browser's read times (readers only:
    # once a second): the last window that had arrived by then, per walker of its caregiver.
    relay: dict[str, Any] | None = None
    if readers_only:
        per_browser = [{"caregiver": world["carers"][k] + " (reader)",
                        "follows": world["names"][k],
                        **_lag_stats(_raw_reads(raws[k], ticks, world["names"][k::browsers]),
                                     published)} for k in range(browsers)]  # fmt: skip
    else:
        relay = {"caregiver": world["carers"][0] + " (no browser)", "follows": "-",
                 **_lag_stats(_raw_reads(raws[0], ticks, world["names"][0::browsers]),
                              published)}  # fmt: skip
    lat = np.asarray(latencies) if latencies else np.asarray([np.nan])
    return {
        "walkers": walkers, "browsers": browsers, "seconds": seconds, "wall_s": round(wall, 1),
        "readers_only": readers_only,
        "server_env": server_env or {},
        "p50_latency_ms": round(float(np.percentile(lat, 50)), 2),
        "p99_latency_ms": round(float(np.percentile(lat, 99)), 2),
        "lost_samples": walkers * len(samples) - stored,
        "failed_devices": sum(1 for r in results if isinstance(r, BaseException)),
        "server_cpu_percent": round(100.0 * cpu / wall, 1),
        "machine_busy_percent": round(100.0 * mcpu / wall, 1),
        "page_read_ms_p50": round(float(np.median(read_ms)), 1) if read_ms else None,
        "per_browser": per_browser,
        "relay": relay,
    }  # fmt: skip


def _lag_stats(reads: list[tuple[float, str, float | None]],
               published: dict[str, list[float]]) -> dict[str, Any]:  # fmt: skip
    """lag = the newest pose published by the read's time − the pose shown (matched to the
    walker's published poses within its 0.1 s stamp); a read without a pose is missing."""
    lags, missing = [], 0
    for now_s, name, shown in reads:
        pub = published[name]
        newest_i = bisect.bisect_right(pub, now_s) - 1
        if shown is None or newest_i < 0:
            missing += 1
            continue
        j = bisect.bisect_left(pub, shown - 0.05)
        lags.append(max(0.0, pub[newest_i] - pub[min(j, newest_i)]))
    a = np.asarray(lags) if lags else np.asarray([np.nan])
    return {"reads": len(reads), "missing": missing,
            "p50_lag_s": round(float(np.percentile(a, 50)), 3),
            "p95_lag_s": round(float(np.percentile(a, 95)), 3),
            "max_lag_s": round(float(np.max(a)), 3)}  # fmt: skip


def _wait_stats(w: np.ndarray) -> dict[str, Any]:
    """Scene messages' wait in the page's queue, s (None: the page exposed no queue)."""
    if not len(w):
        return {"scene_wait_p50_s": None, "scene_wait_p95_s": None, "scene_wait_max_s": None}
    return {"scene_wait_p50_s": round(float(np.percentile(w, 50)), 3),
            "scene_wait_p95_s": round(float(np.percentile(w, 95)), 3),
            "scene_wait_max_s": round(float(np.max(w)), 3)}  # fmt: skip


def _ingest_ok(r: dict[str, Any]) -> bool:
    return bool(r["p99_latency_ms"] < BAR_P99_MS and r["lost_samples"] == 0
                and not r["failed_devices"])  # fmt: skip


def _browser_ok(b: dict[str, Any]) -> bool:
    return bool(b["max_lag_s"] <= BAR_LAG_S and b["missing"] == 0)


def report_lines(r: dict[str, Any]) -> list[str]:
    who = "protocol-level readers (no browser)" if r.get("readers_only") else "browsers"
    lines = [
        f"{r['walkers']} walkers streaming, {r['browsers']} caregiver {who}, "
        f"{r['seconds']:g} s of walking ({r['wall_s']} s wall)",
        f"ingest: p50 {r['p50_latency_ms']} ms, p99 {r['p99_latency_ms']} ms, lost "
        f"{r['lost_samples']}, failed devices {r['failed_devices']} "
        f"({'holds' if _ingest_ok(r) else 'FAILS'} p99 < {BAR_P99_MS:g} ms, 0 lost)",
        f"CPU: server {r['server_cpu_percent']} % (100 % = one core); the whole machine busy "
        f"{r.get('machine_busy_percent', '?')} % of {os.cpu_count()} cores' worth "
        f"(100 % each); reading a page's text took {r['page_read_ms_p50']} ms (median)",
        " browser    follows      reads  missing  p50 lag s  p95 lag s  max lag s  "
        f"bar (<= {BAR_LAG_S:g} s)  CPU % (gpu, renderer)",
    ]
    for b in [*r["per_browser"], *([r["relay"]] if r.get("relay") else [])]:
        c = b.get("cpu_percent") or {}
        cpu = (f"  {c['total']:>5.1f} ({c.get('gpu-process', 0.0):.1f}, "
               f"{c.get('renderer', 0.0):.1f})" if c else "")  # fmt: skip
        if b.get("frames_per_s") is not None:
            cpu += (f"  {b['frames_per_s']:.1f} frames/s, GPU process "
                    f"{b['gpu_cpu_ms_per_frame']} ms each")  # fmt: skip
            if b.get("draw_calls_per_frame") is not None:
                cpu += f" ({b['draw_calls_per_frame']:g} draw calls each)"
        if b.get("canvas_px_per_css_px"):
            cpu += f"  canvas {b['canvas_px_per_css_px']:.2f} px/CSS px"
        if b.get("scene_wait_p50_s") is not None:
            cpu += (f"  scene queued {b['scene_wait_p50_s']:.2f}/{b['scene_wait_p95_s']:.2f}/"
                    f"{b['scene_wait_max_s']:.2f} s (p50/p95/max)")  # fmt: skip
        if b.get("long_tasks") is not None:
            cpu += (f"  main-thread tasks >= 50 ms: {b['long_tasks']}, {b['long_task_s']:.1f} s, "
                    f"longest {b['long_task_max_s']:.2f} s")  # fmt: skip
        if b.get("trace", {}).get("longest_task_ms") is not None:
            cpu += f"  traced longest task {b['trace']['longest_task_ms'] / 1000:.2f} s"
        lines.append(f" {b['caregiver']:<10} {b['follows']:<11} {b['reads']:>6} {b['missing']:>8} "
                     f"{b['p50_lag_s']:>10.2f} {b['p95_lag_s']:>10.2f} {b['max_lag_s']:>10.2f}  "
                     f"{'holds' if _browser_ok(b) else 'FAILS':<13}{cpu}")  # fmt: skip
    return lines


def write_docs(path: Path, runs: list[dict[str, Any]], cmd: str) -> None:
    body: list[str] = []
    for r in runs:
        body += [*(["", f"server settings: {r['server_env']}"] if r["server_env"] else []),
                 *report_lines(r)]  # fmt: skip
    lines = [
        "## Dashboard: walkers streaming with caregiver browsers open",
        "",
        f"Written by `.venv/bin/python bench/dashboard.py {cmd}`.",
        "",
        "```",
        *body,
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs; Python {platform.python_version()}",
        "```",
        "",
        "One server process (uvicorn, SQLite WAL, the in-process live bus, the viser dashboard "
        "behind its relay); the devices stream a simulated R1 walk in real time from a thread of "
        "the benchmark's process (200 Hz, 20-sample batches, each its own session); each browser "
        "is a separate headless Debian chromium (SwiftShader: WebGL on the CPU) logged in as its "
        "own caregiver, linked to walkers/browsers walkers and following the first. Lag is "
        "read from the page's own text once a second: the walker line's `updated HH:MM:SS.s` "
        "(when the server published the pose the page shows) against the newest pose the server "
        "had published for that walker by then; missing = a line without a pose after the first "
        "seconds. Everything runs on the same machine, shared with other work: the browsers' "
        "CPU competes with the server's.",
    ]
    write_section(path, "bench/dashboard.py", lines, title="# Benchmarks")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walkers", type=int, default=20)
    ap.add_argument("--browsers", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=40.0, help="device seconds streamed")
    ap.add_argument(
        "--settle",
        type=float,
        default=8.0,
        help="seconds after the streams start before the pages are read",
    )
    ap.add_argument(
        "--frame-hz",
        default="",
        help="the dashboard's frame rates to compare, comma-separated (runs one "
        "after the other; default: the server's own)",
    )
    ap.add_argument(
        "--trail-step-m",
        default="",
        help="the dashboard's trail spacing per run, comma-separated, paired with "
        "--frame-hz (default: the server's own)",
    )
    ap.add_argument(
        "--software-fps",
        default="",
        help="the software-WebGL frame cap per run, comma-separated, paired with "
        "--frame-hz (0: no cap; default: the page's own, web/page_scripts.py)",
    )
    ap.add_argument(
        "--software-dpr",
        default="",
        help="the software-WebGL canvas resolution (px per CSS px) per run, comma-separated, "
        "paired with --frame-hz (0: viser's own; default: the page's own, web/page_scripts.py)",
    )
    ap.add_argument(
        "--readers-only",
        action="store_true",
        help="the caregivers as protocol-level readers (websocket clients, each "
        "following its first walker, no rendering) instead of browsers",
    )
    ap.add_argument(
        "--trace",
        type=Path,
        default=None,
        metavar="DIR",
        help="write each browser's DevTools trace of the streaming time to DIR "
        "and report what its longest main-thread task did",
    )
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-docs", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.browsers < 1 or args.walkers < args.browsers:
        raise SystemExit("--browsers must be at least 1 and at most --walkers")
    hz = [x for x in args.frame_hz.split(",") if x]
    step = [x for x in args.trail_step_m.split(",") if x]
    fps = [x for x in args.software_fps.split(",") if x]
    dpr = [x for x in args.software_dpr.split(",") if x]
    n = max(len(hz), len(step), len(fps), len(dpr), 1)
    if any(v and len(v) != n for v in (hz, step, fps, dpr)):
        raise SystemExit(
            "--frame-hz, --trail-step-m, --software-fps and --software-dpr need as many values "
            "as each other"
        )
    runs = []
    for i in range(n):
        env = {}
        if hz:
            env["LODESTONE_DASHBOARD_FRAME_HZ"] = str(float(hz[i]))
        if step:
            env["LODESTONE_DASHBOARD_TRAIL_STEP_M"] = str(float(step[i]))
        if fps:
            env["LODESTONE_DASHBOARD_SOFTWARE_FPS"] = str(float(fps[i]))
        if dpr:
            env["LODESTONE_DASHBOARD_SOFTWARE_DPR"] = str(float(dpr[i]))
        r = run_bench(
            args.walkers,
            args.browsers,
            args.seconds,
            args.settle,
            server_env=env,
            readers_only=args.readers_only,
            trace_dir=args.trace,
        )
        runs.append(r)
        if args.json:
            print(json.dumps(r), flush=True)
        else:
            print("\n".join(report_lines(r)), flush=True)
    if args.write_docs is not None:
        cmd = " ".join(a for a in (argv if argv is not None else sys.argv[1:]))
        write_docs(args.write_docs, runs, cmd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
