"""The dashboard's viser server and its login-gated relay (issue 7, docs/dashboard.md).

viser runs its own server (a thread with its own asyncio loop) bound to 127.0.0.1 on a free
port, with the share-URL feature removed. The FastAPI app exposes it on its own port through
:func:`make_router`:

- ``GET /dashboard/login`` — the login form (it calls ``POST /api/auth/login``, then
  ``POST /dashboard/session`` to turn the token into an HttpOnly cookie);
- ``GET /dashboard/`` — viser's page, relayed, only with a valid session cookie (else a redirect
  to the login page: a browser that has not logged in gets nothing else);
- ``WS /dashboard/`` — viser's websocket (subprotocol ``viser-v1.1.1``), relayed; the session is
  checked before anything is connected upstream;
- ``GET /dashboard/alive`` — 204 with a valid session, 401 without: the page's reconnect path for
  wall screens (viser's own page retries only while it has focus).

Upstream, the relay connects with a one-time ticket in the query string; ``on_client_connect``
redeems it for the user, so each viser client is bound to exactly one logged-in user, and every
scene node and GUI element is per client (``ClientHandle.scene``/``.gui``): nothing is ever put
on the shared, broadcast scene.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import secrets
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import viser
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from websockets.asyncio.client import connect as ws_connect
from websockets.exceptions import ConnectionClosed

from maps import repository as repo
from web.page_scripts import GUI_FIRST_SCRIPT, SOFTWARE_WEBGL_SCRIPT
from web.pose_shown import pose_shown

log = logging.getLogger("lodestone.web")

SUBPROTOCOL = "viser-v1.1.1"
COOKIE = "lodestone_session"
PREFIX = "/dashboard"


def _env_float(name: str, default: float) -> float:
    """A setting from the environment (bench/dashboard.py compares values), else its default."""
    raw = os.environ.get(name, "")
    try:
        return float(raw) if raw else default
    except ValueError:
        raise ValueError(f"{name} must be a number, got {raw!r}") from None


FRAME_HZ = _env_float("LODESTONE_DASHBOARD_FRAME_HZ", 10.0)
"""Screen updates per second: poses are coalesced to the newest per frame."""
STALE_AFTER_S = 3.0  # no pose for this long: "stale"
OFFLINE_AFTER_S = 30.0  # or disconnected: "offline"
TRAIL_POINTS = 600
TRAIL_STEP_M = _env_float("LODESTONE_DASHBOARD_TRAIL_STEP_M", 0.5)
"""A pose is added to the trail only this far (m) from the trail's last point (0: every pose):
the trail is redrawn only when it grows (the marker, 0.8 m across, covers the gap)."""


class Bus(Protocol):
    """What the dashboard needs of the live bus (``app.live``; web may not import app)."""

    def subscribe(self, *patterns: str) -> contextlib.AbstractAsyncContextManager[Any]: ...


@dataclass(frozen=True)
class Viewer:
    """A logged-in user as the dashboard sees them."""

    user_id: int
    username: str
    role: str  # admin, surveyor, caregiver


@dataclass
class LiveSession:
    """What the dashboard knows of one live session (from the bus), newest pose only."""

    session_id: int
    walker_id: int | None
    floor_id: int | None = None
    pose: dict[str, Any] | None = None
    pose_wall_s: float = 0.0
    status: str = "connected"
    status_wall_s: float = 0.0
    trail: list[tuple[float, float]] | None = None
    instruction: str = ""
    route_m: list[list[float]] | None = None
    alerts: list[str] | None = None
    version: int = 0  # bumped on every change; views redraw when it moved

    def connection(self, now_s: float) -> str:
        """live, stale or offline (docs/dashboard.md)."""
        if self.status in {"disconnected", "ended", "timed_out"}:
            return "offline"
        age = now_s - self.pose_wall_s if self.pose is not None else now_s - self.status_wall_s
        if age > OFFLINE_AFTER_S:
            return "offline"
        return "stale" if age > STALE_AFTER_S else "live"


class View(Protocol):
    """A per-client view (caregiver or surveyor): built on connect, redrawn per frame."""

    def frame(self, now_s: float) -> None: ...

    def close(self) -> None: ...


ADMIN_VIEWS = ("Live view", "Map editor")


class AdminView:
    """An admin reaches both views: a switch at the top of the panel swaps the caregiver's live
    view (every walker) and the surveyor's editor; the client's scene and GUI are rebuilt."""

    def __init__(self, dashboard: Dashboard, client: viser.ClientHandle, viewer: Viewer) -> None:
        self.d, self.client, self.viewer = dashboard, client, viewer
        self.lock = threading.Lock()
        self.inner: View | None = None
        self.closed = False
        self._show(ADMIN_VIEWS[0])

    def _show(self, which: str) -> None:
        from web.caregiver import CaregiverView
        from web.surveyor import SurveyorView

        with self.lock:
            if self.inner is not None:
                self.inner.close()
                self.inner = None
            self.client.gui.reset()
            self.client.scene.reset()
            switch = self.client.gui.add_button_group("Admin: show", ADMIN_VIEWS)
            switch.on_click(lambda _: self._show(switch.value))
            self.client.gui.add_markdown(f"Showing: **{which}**")
            self.inner = (CaregiverView if which == ADMIN_VIEWS[0] else SurveyorView)(
                self.d, self.client, self.viewer
            )

    def frame(self, now_s: float) -> None:
        with self.lock:  # never a frame of a view being torn down
            if self.inner is not None:
                self.inner.frame(now_s)

    def close(self) -> None:
        with self.lock:
            if self.inner is not None:
                self.inner.close()
            self.closed = True


class Dashboard:
    """The viser server, the tickets that bind its clients to users, and the live state."""

    def __init__(
        self,
        session_factory: Callable[[], Session],
        plan_reader: Callable[[str], bytes],
        plan_saver: Callable[[bytes], Any] | None = None,
        plan_deleter: Callable[[str], None] | None = None,
    ) -> None:
        self.session_factory = session_factory
        self.plan_reader = plan_reader
        self.plan_saver = plan_saver  # validates and stores an uploaded plan (FloorPlanStore.save)
        self.plan_deleter = plan_deleter  # removes a replaced plan's file
        self.server: viser.ViserServer | None = None
        self.lock = threading.Lock()
        self.sessions: dict[int, LiveSession] = {}
        self._tickets: dict[str, tuple[Viewer, float]] = {}
        self._views: dict[int, View] = {}
        self._page: bytes | None = None
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        self._bus_task: asyncio.Task[None] | None = None

    # -- lifecycle (the FastAPI lifespan calls these) --------------------------------------
    def start(self) -> None:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        _disable_share_url(server)
        server.gui.configure_theme(show_share_button=False, show_logo=False, dark_mode=False,
                                   control_width="large")  # fmt: skip
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        self.server = server
        self._stop.clear()
        self._ticker = threading.Thread(target=self._tick, name="dashboard-frames", daemon=True)
        self._ticker.start()

    async def follow(self, bus: Bus) -> None:
        """Start following the live bus (a task on the caller's loop)."""
        self._bus_task = asyncio.create_task(self._follow(bus))

    async def stop(self) -> None:
        self._stop.set()
        if self._bus_task is not None:
            self._bus_task.cancel()
            with contextlib.suppress(BaseException):
                await self._bus_task
        if self._ticker is not None:
            await run_in_threadpool(self._ticker.join, 5.0)
        if self.server is not None:
            await run_in_threadpool(self.server.stop)
            self.server = None

    @property
    def port(self) -> int:
        assert self.server is not None, "dashboard not started"
        return self.server.get_port()

    # -- users and tickets -----------------------------------------------------------------
    def viewer_for_token(self, token: str | None) -> Viewer | None:
        if not token:
            return None
        with self.session_factory() as db:
            user = repo.user_for_token(db, token)
            if user is None or not user.is_active:
                return None
            return Viewer(user.id, user.username, user.role)

    def issue_ticket(self, viewer: Viewer) -> str:
        ticket = secrets.token_urlsafe(24)
        with self.lock:
            now = time.monotonic()
            self._tickets = {k: v for k, v in self._tickets.items() if now - v[1] < 30.0}
            self._tickets[ticket] = (viewer, now)
        return ticket

    def _redeem(self, client: viser.ClientHandle) -> Viewer | None:
        assert self.server is not None
        conn = self.server._websock_server._live_connections.get(client.client_id)  # noqa: SLF001
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        ticket = path.partition("ticket=")[2].partition("&")[0]
        with self.lock:
            entry = self._tickets.pop(ticket, None)
        return entry[0] if entry is not None else None

    def _on_connect(self, client: viser.ClientHandle) -> None:
        viewer = self._redeem(client)
        if viewer is None:  # a direct connection that did not come through the relay
            log.warning("dashboard: client %s without a valid ticket: shown nothing",
                        client.client_id)  # fmt: skip
            return
        # Nothing on the floor casts a shadow (every mesh is added with cast_shadow=False), but
        # viser's default light does: three 1024² shadow-map cascades, rendered and sampled
        # every frame for nothing, on a wall screen's software WebGL too. Same look.
        client.scene.configure_default_lights(enabled=True, cast_shadow=False)
        view: View
        if viewer.role == "admin":
            view = AdminView(self, client, viewer)
        elif viewer.role == "surveyor":
            from web.surveyor import SurveyorView

            view = SurveyorView(self, client, viewer)
        else:
            from web.caregiver import CaregiverView

            view = CaregiverView(self, client, viewer)
        with self.lock:
            self._views[client.client_id] = view

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            view = self._views.pop(client.client_id, None)
        if view is not None:
            view.close()

    # -- live state ------------------------------------------------------------------------
    async def _follow(self, bus: Bus) -> None:
        patterns = ("session:*:pose", "session:*:status", "session:*:event",
                    "session:*:guidance")  # fmt: skip
        while not self._stop.is_set():
            try:
                async with bus.subscribe(*patterns) as sub:
                    async for channel, message in sub:
                        self.on_message(channel, message)
            except asyncio.CancelledError:
                raise
            except Exception:  # noqa: BLE001 (keep following whatever a message holds)
                log.exception("dashboard: live bus follower failed; resubscribing")
                await asyncio.sleep(1.0)

    def on_message(self, channel: str, m: dict[str, Any]) -> None:
        """One bus message into the live state (cheap: drawing happens per frame)."""
        try:
            sid = int(channel.split(":")[1])
        except (IndexError, ValueError):
            return
        now = time.monotonic()
        with self.lock:
            s = self.sessions.get(sid)
            if s is None:
                s = self.sessions[sid] = LiveSession(sid, m.get("walker_id"), trail=[],
                                                     alerts=[], status_wall_s=now)  # fmt: skip
                if s.walker_id is None:
                    s.walker_id = self._walker_of(sid)
            kind = m.get("type")
            if kind == "pose":
                s.pose, s.pose_wall_s = m, now
                s.walker_id = m.get("walker_id", s.walker_id)
                s.floor_id = m.get("floor_id", s.floor_id)
                if s.status not in {"active", "connected"}:
                    s.status = "active"
                xy = pose_shown(m).xy_m  # None (null or NaN) until an unknown start is placed
                assert s.trail is not None
                last = s.trail[-1] if s.trail else None
                step_m = math.inf if xy is None or last is None else math.dist(xy, last)
                if xy is not None and step_m >= TRAIL_STEP_M:
                    s.trail.append(xy)
                    del s.trail[:-TRAIL_POINTS]
            elif kind == "status":
                s.status, s.status_wall_s = str(m.get("status", "")), now
            elif kind == "event":
                assert s.alerts is not None
                s.alerts.append(str(m.get("kind", "event")).replace("_", " "))
                del s.alerts[:-5]
            elif kind == "guidance":
                s.instruction = str(m.get("text", ""))
                route = (m.get("details") or {}).get("route_m")
                if route:
                    s.route_m = route
            s.version += 1

    def _walker_of(self, session_id: int) -> int | None:
        with self.session_factory() as db:
            row = repo.find_session(db, session_id)
            return row.walker_id if row is not None else None

    def snapshot(self) -> list[LiveSession]:
        with self.lock:
            return list(self.sessions.values())

    def _tick(self) -> None:
        period = 1.0 / FRAME_HZ
        while not self._stop.wait(period):
            now = time.monotonic()
            with self.lock:
                views = list(self._views.values())
            for v in views:
                try:
                    v.frame(now)
                except Exception:  # noqa: BLE001 (one broken view must not stop the others)
                    log.exception("dashboard: a view's frame failed")

    # -- viser's page ----------------------------------------------------------------------
    def page(self) -> bytes:
        """viser's self-contained page, fetched once from the loopback server, with the
        reconnect script for wall screens and web/page_scripts.py's for software WebGL added."""
        if self._page is None:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/", timeout=10) as r:
                html = r.read().decode("utf-8")
            html = html.replace("<title>Viser</title>", "<title>Lodestone dashboard</title>", 1)
            # (first in the head, before viser's own script: the canvas's WebGL context and the
            # socket's worker are asked for through the wrappers)
            scripts = SOFTWARE_WEBGL_SCRIPT + GUI_FIRST_SCRIPT + RECONNECT_SCRIPT
            self._page = html.replace("<head>", "<head>" + scripts, 1).encode()
        return self._page


def _disable_share_url(server: viser.ViserServer) -> None:
    """Remove viser's public share tunnel: any client could ask for one otherwise."""
    from viser import _messages

    ws = server._websock_server  # noqa: SLF001
    for cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        with contextlib.suppress(AssertionError, KeyError):
            ws.unregister_handler(cls)

    def refuse(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("the share URL is disabled in Lodestone")

    server.request_share_url = refuse  # type: ignore[method-assign]


# The page's reconnect path: viser's page retries a lost socket only while it has focus, and a
# wall screen has none. viser 1.x opens its socket inside a Web Worker, which reports
# "connected" / "closed" to the page by postMessage: watch the workers the page starts (and,
# for a viser that opens its socket on the page, the page's own sockets). When the socket has
# been down for a while, poll /dashboard/alive and reload once the server answers (or go to the
# login page when the session has ended). The wait doubles with each reload that did not bring
# the socket back for a minute (sessionStorage), so a socket a proxy refuses is not a reload
# loop: 5 s, 10 s, ... at most 5 min.
RECONNECT_SCRIPT = """<script>
(function () {
  var KEY = 'lodestoneReconnects', lostAt = null, upSince = null, tries = 0;
  try { tries = parseInt(sessionStorage.getItem(KEY) || '0', 10) || 0; } catch (e) {}
  function up() {
    lostAt = null; upSince = Date.now(); window.__lodestoneSocketUp = true;
  }
  function down() {
    if (lostAt === null) lostAt = Date.now();
    upSince = null; window.__lodestoneSocketUp = false;
  }
  var NativeWorker = window.Worker;
  if (NativeWorker) {
    var WatchedWorker = function (url, opts) {
      var w = opts === undefined ? new NativeWorker(url) : new NativeWorker(url, opts);
      w.addEventListener('message', function (e) {
        var d = e.data, t = d && d.type;
        if (t === 'connected') up(); else if (t === 'closed') down();
      });
      return w;
    };
    WatchedWorker.prototype = NativeWorker.prototype;
    window.Worker = WatchedWorker;
  }
  var Native = window.WebSocket, open = 0;
  function Watched(url, protocols) {
    var ws = protocols === undefined ? new Native(url) : new Native(url, protocols);
    ws.addEventListener('open', function () { open += 1; up(); });
    ws.addEventListener('close', function () { open = Math.max(0, open - 1); if (!open) down(); });
    return ws;
  }
  Watched.prototype = Native.prototype;
  ['CONNECTING', 'OPEN', 'CLOSING', 'CLOSED'].forEach(function (k) { Watched[k] = Native[k]; });
  window.WebSocket = Watched;
  setInterval(function () {
    if (upSince !== null && tries && Date.now() - upSince > 60000) {
      tries = 0; try { sessionStorage.removeItem(KEY); } catch (e) {}
    }
    if (lostAt === null || Date.now() - lostAt < Math.min(5000 * Math.pow(2, tries), 300000))
      return;
    fetch('/dashboard/alive', {credentials: 'same-origin', cache: 'no-store'}).then(function (r) {
      if (r.status === 204) {
        try { sessionStorage.setItem(KEY, String(tries + 1)); } catch (e) {}
        location.reload();
      } else if (r.status === 401) location.href = '/dashboard/login';
    }).catch(function () {});
  }, 2000);
})();
</script>
"""

LOGIN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Lodestone — log in</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
 body { font-family: system-ui, sans-serif; background: #f4f5f7; display: flex;
        justify-content: center; align-items: center; height: 100vh; margin: 0; }
 form { background: #fff; padding: 2rem 2.5rem; border-radius: 8px;
        box-shadow: 0 2px 12px rgba(0,0,0,.12); width: 20rem; }
 h1 { font-size: 1.5rem; margin: 0 0 1.2rem; }
 label { display: block; margin: .8rem 0 .3rem; font-size: 1.05rem; }
 input { width: 100%; box-sizing: border-box; font-size: 1.1rem; padding: .5rem; }
 button { margin-top: 1.4rem; width: 100%; font-size: 1.15rem; padding: .6rem; }
 #error { color: #b00020; min-height: 1.3rem; margin-top: .8rem; }
</style></head>
<body><form id="login">
<h1>Lodestone dashboard</h1>
<label for="username">User name</label>
<input id="username" name="username" autocomplete="username" required>
<label for="password">Password</label>
<input id="password" name="password" type="password" autocomplete="current-password" required>
<button type="submit" id="submit">Log in</button>
<div id="error" role="alert"></div>
</form>
<script>
document.getElementById('login').addEventListener('submit', async function (e) {
  e.preventDefault();
  var err = document.getElementById('error'); err.textContent = '';
  try {
    var r = await fetch('/api/auth/login', {method: 'POST',
      headers: {'Content-Type': 'application/json'},
      body: JSON.stringify({username: document.getElementById('username').value,
                            password: document.getElementById('password').value})});
    if (!r.ok) { err.textContent = 'Unknown user or wrong password.'; return; }
    var tok = (await r.json()).access_token;
    var s = await fetch('/dashboard/session', {method: 'POST', credentials: 'same-origin',
      headers: {'Content-Type': 'application/json'}, body: JSON.stringify({token: tok})});
    if (!s.ok) { err.textContent = 'Could not start a session.'; return; }
    location.href = '/dashboard/';
  } catch (x) { err.textContent = 'The server did not answer.'; }
});
</script></body></html>
"""


def make_router(get_dashboard: Callable[[Request | WebSocket], Dashboard],
                cookie_max_age_s: int = 12 * 3600) -> APIRouter:  # fmt: skip
    """The dashboard's routes on the FastAPI app (see the module docstring)."""
    router = APIRouter(prefix=PREFIX, include_in_schema=False)

    @router.get("/login", response_class=HTMLResponse)
    def login_page() -> HTMLResponse:
        return HTMLResponse(LOGIN_PAGE, headers={"Cache-Control": "no-store"})

    @router.post("/session")
    async def start_session(request: Request) -> Response:
        try:
            body = await request.json()
            token = str(body["token"])
        except (ValueError, KeyError, TypeError):
            return Response(status_code=422)
        viewer = await run_in_threadpool(get_dashboard(request).viewer_for_token, token)
        if viewer is None:
            return Response(status_code=401)
        r = Response(status_code=204)
        r.set_cookie(COOKIE, token, max_age=cookie_max_age_s, httponly=True, samesite="strict",
                     path=PREFIX, secure=request.url.scheme == "https")  # fmt: skip
        return r

    @router.get("/logout")
    def logout() -> Response:
        r = RedirectResponse(f"{PREFIX}/login", status_code=303)
        r.delete_cookie(COOKIE, path=PREFIX)
        return r

    @router.get("/alive")
    async def alive(request: Request) -> Response:
        d = get_dashboard(request)
        viewer = await run_in_threadpool(d.viewer_for_token, request.cookies.get(COOKIE))
        return Response(status_code=204 if viewer is not None else 401)

    @router.get("")
    def bare() -> Response:
        return RedirectResponse(f"{PREFIX}/", status_code=307)

    @router.get("/")
    async def page(request: Request) -> Response:
        d = get_dashboard(request)
        viewer = await run_in_threadpool(d.viewer_for_token, request.cookies.get(COOKIE))
        if viewer is None:
            return RedirectResponse(f"{PREFIX}/login", status_code=303)
        html = await run_in_threadpool(d.page)
        return Response(html, media_type="text/html; charset=utf-8",
                        headers={"Cache-Control": "no-store"})  # fmt: skip

    @router.websocket("")  # viser's page connects to its own URL without the trailing slash
    @router.websocket("/")
    async def relay(websocket: WebSocket) -> None:
        d = get_dashboard(websocket)
        viewer = await run_in_threadpool(d.viewer_for_token, websocket.cookies.get(COOKIE))
        if viewer is None:  # refused before anything connects upstream
            await websocket.close(code=4401, reason="log in first")
            return
        ticket = d.issue_ticket(viewer)
        url = f"ws://127.0.0.1:{d.port}/?ticket={ticket}"
        async with ws_connect(url, subprotocols=[SUBPROTOCOL], max_size=None,  # type: ignore[list-item]
                              compression=None, open_timeout=10) as upstream:  # fmt: skip
            await websocket.accept(subprotocol=SUBPROTOCOL)
            await _pump(websocket, upstream)

    return router


async def _pump(websocket: WebSocket, upstream: Any) -> None:
    async def down() -> None:  # viser → browser
        async for msg in upstream:
            if isinstance(msg, bytes):
                await websocket.send_bytes(msg)
            else:
                await websocket.send_text(msg)

    async def up() -> None:  # browser → viser
        while True:
            m = await websocket.receive()
            if m["type"] == "websocket.disconnect":
                return
            if m.get("bytes") is not None:
                await upstream.send(m["bytes"])
            elif m.get("text") is not None:
                await upstream.send(m["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
        with contextlib.suppress(Exception):
            await websocket.close()
        with contextlib.suppress(ConnectionClosed, Exception):
            await upstream.close()


def plan_path_reader(root: Path) -> Callable[[str], bytes]:
    return lambda name: (root / name).read_bytes()
