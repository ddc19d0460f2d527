"""The dashboard in a real browser (Debian's chromium via playwright): the login gate, a
caregiver watching their walker move live, another caregiver seeing nothing of that walker, and
a past session replayed to its end. Screenshots go to docs/screenshots/."""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import Iterator
from typing import Any

import pytest
import websockets

from tests.dashboard_support import (
    PASSWORD,
    DashWorld,
    Server,
    choose,
    launched_browser,
    login,
    make_dash_world,
    new_page,
    running_server,
    shot,
    stream,
    stream_in_background,
    wait_labels_drawn,
    wait_text,
)

SUBPROTOCOL = "viser-v1.1.1"
MATCH_BUTTON = "DTW matches of the estimator"


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, DashWorld]]:
    with running_server(tmp_path_factory, "dashboard") as s:
        world = make_dash_world(s)
        _survey_maps(s)  # maps of the first edges of R1
        stream(s, world, 30.0, float("inf"))  # a past session, for the replay
        yield s, world


MAPPED = ("n-north-entrance", "j-nw", "j-nc", "j-cl")  # e-vestibule, e-n-1, e-c-1


def _survey_maps(server: Server) -> None:
    """Edge maps from a simulated survey of MAPPED (built and stored as a survey upload is)."""
    import dataclasses

    from estimator.sim.building import Route
    from estimator.sim.walk import simulate_survey
    from maps import repository as repo
    from maps.survey import build_edge_maps, store_edge_maps, survey_edges_from_db
    from tests.dashboard_support import db_session
    from tests.survey_support import building, calibrated_suite, marks_of

    b = building()
    b = dataclasses.replace(b, routes=(*b.routes, Route("mapped", MAPPED)))
    w = simulate_survey(b, "mapped", seed=5, sensors=calibrated_suite())
    with db_session(server.database_url) as db:
        ids = [e.id for bl in repo.list_buildings(db) for e in repo.list_edges(db, bl.id)]
        built = build_edge_maps(w.samples, marks_of(w), survey_edges_from_db(db, ids))
        store_edge_maps(db, built, author="test", reason="simulated survey")
        db.commit()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from launched_browser()


def _walker_line(page: Any, name: str) -> str:
    text = page.inner_text("body")
    m = re.search(rf"{name} — .*", text)
    return m.group(0) if m else ""


def _token(server: Server, username: str) -> str:
    import json
    import urllib.request

    req = urllib.request.Request(server.http + "/api/auth/login", method="POST",
                                 data=json.dumps({"username": username,
                                                  "password": PASSWORD}).encode(),
                                 headers={"Content-Type": "application/json"})  # fmt: skip
    with urllib.request.urlopen(req) as r:
        return str(json.loads(r.read())["access_token"])


async def _ws_bytes(url: str, cookie: str | None, seconds: float) -> tuple[bool, bytes]:
    """Connect as viser's page would; return (accepted, every byte received in ``seconds``)."""
    headers = {"Cookie": f"lodestone_session={cookie}"} if cookie else None
    got = b""
    try:
        async with websockets.connect(url, subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                                      additional_headers=headers, max_size=None) as ws:  # fmt: skip
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                try:
                    m = await asyncio.wait_for(ws.recv(), end - time.monotonic())
                except (TimeoutError, websockets.ConnectionClosed):
                    break
                got += m if isinstance(m, bytes) else m.encode()
            return True, got
    except (websockets.InvalidStatus, websockets.ConnectionClosed, OSError):
        return False, got


def test_without_login_the_page_and_socket_deliver_nothing(env: tuple[Server, DashWorld]) -> None:
    import urllib.error
    import urllib.request

    server, world = env
    ws_url = server.http.replace("http", "ws") + "/dashboard"
    # The page: a redirect to the login form, which names no walker, floor or node.
    with urllib.request.urlopen(server.http + "/dashboard/") as r:
        assert r.url.endswith("/dashboard/login")
        body = r.read().decode()
    for secret in ("Walker Ada", "North entrance", "Level 1", "position"):
        assert secret not in body
    # The socket: refused, not a byte of the scene (also with a bogus cookie).
    for cookie in (None, "lsu_not-a-token"):
        accepted, got = asyncio.run(_ws_bytes(ws_url, cookie, 3.0))
        assert not accepted and got == b""
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(server.http + "/dashboard/alive")
    assert e.value.code == 401
    # With a caregiver's session the same socket is accepted and carries viser's messages (so
    # the check above is not vacuous; what they show is checked in the browser tests).
    accepted, got = asyncio.run(_ws_bytes(ws_url, _token(server, "carol"), 3.0))
    assert accepted and len(got) > 100
    del world


def test_caregiver_sees_their_walker_move_live(env: tuple[Server, DashWorld], browser: Any) -> None:
    server, world = env
    streamer = stream_in_background(server, world, 40.0, 2.0)
    page = new_page(browser)
    login(page, server.http, "carol")
    deadline = time.monotonic() + 30
    first = _walker_line(page, "Walker Ada")
    while not re.search(r"LIVE — x", first) and time.monotonic() < deadline:
        time.sleep(0.3)
        first = _walker_line(page, "Walker Ada")
    assert "LIVE — x" in first, first

    # The line's own clock ("updated ...") changes while a walker stands at the start (the walk
    # begins with a still warm-up, where the position rightly stays put): wait for x, y to move.
    def xy_of(line: str) -> tuple[float, ...]:
        return tuple(map(float, re.findall(r"[xy] (-?[\d.]+) m", line)))

    deadline = time.monotonic() + 20
    moved = first
    while (xy_of(moved) == xy_of(first) or "LIVE" not in moved) and time.monotonic() < deadline:
        time.sleep(0.5)
        moved = _walker_line(page, "Walker Ada")
    assert "LIVE" in moved, moved
    assert len(xy_of(first)) == 2 and xy_of(moved) != xy_of(first), (
        f"the position did not change: {first!r} -> {moved!r}"
    )
    # The node labels and Ada's own are WebGL glyphs drawn over frames, not page text: under
    # load the screenshot was taken before them and showed none (and nothing noticed).
    wait_labels_drawn(page, "/floor/nodes/", ("Walker Ada ·",))
    shot(page, "caregiver-live")
    # Bob, another caregiver, sees nothing of Walker Ada while she streams.
    other = new_page(browser)
    login(other, server.http, "bob")
    other.get_by_text("Walker Bea").first.wait_for(timeout=10_000)
    time.sleep(3.0)
    assert "Walker Ada" not in other.inner_text("body")
    assert "Walker Ada" not in other.content()
    shot(other, "caregiver-other")
    other.context.close()
    page.context.close()
    streamer.join(60)


def test_replay_a_past_session_to_its_end(env: tuple[Server, DashWorld], browser: Any) -> None:
    server, _ = env
    page = new_page(browser)
    login(page, server.http, "carol")
    label = re.compile(r"^#(\d+) Walker Ada .*\(ended\)")
    choose(page, "Session", label)
    sid = label.search(page.get_by_label("Session", exact=True).input_value())
    assert sid, page.get_by_label("Session", exact=True).input_value()
    page.get_by_text("Replay: paused").wait_for(timeout=10_000)
    choose(page, "Speed", "64×")
    page.get_by_role("button", name="Play").click()
    page.get_by_text("Replay finished").wait_for(timeout=30_000)
    text = page.inner_text("body")
    m = re.search(r"t = ([\d.]+) s of ([\d.]+) s", text)
    assert m and m.group(1) == m.group(2), text
    # The session's DTW matches: what the page shows must be the fused estimator's own match
    # records, pushed batch by batch here (not through web.matchcost) with each edge map.
    # (Whether the matches are right is the estimator's business: see docs/dashboard.md.)
    page.get_by_role("button", name=MATCH_BUTTON).click()
    text = wait_text(page, r"matching steps against", 180).string
    m = re.search(r"(\d+) matching steps against (\d+) edge maps \(best edge each step\): "
                  r"(\d+) accepted", text)  # fmt: skip
    assert m, text
    oracle = _estimator_matches(server, int(sid.group(1)))
    best = _best_per_step(oracle)
    print(f"replay matches: {m.group(0)}; costs {[round(r[2], 3) for r in best]}")
    assert (int(m.group(1)), int(m.group(2)), int(m.group(3))) == (
        len(best), 3, sum(r[4] for r in best))  # fmt: skip
    assert len(best) >= 5  # 30 s of walking: a match a metre or so after the first 8 m
    shown = re.findall(r"([\d.]+)\s+#(\d+)\s+([\d.]+)\s+([\d.]+)\s+(\S[^\n]*)", text.split(
        "Latest matches:", 1)[1])  # fmt: skip
    want = [(f"{t:.1f}", str(e), f"{c:.3f}", f"{q:.2f}") for t, e, c, q, _, _ in best[-6:]]
    assert [row[:4] for row in shown] == want, (shown, want)
    page.get_by_text("DTW match cost of the session").wait_for(timeout=20_000)
    time.sleep(1.0)
    shot(page, "caregiver-replay", panel_at=MATCH_BUTTON)
    page.context.close()


def _estimator_matches(server: Server, session_id: int) -> list[tuple[Any, ...]]:
    """Every match the fused estimator records on the session's stored batches, pushed one by
    one with each edge map of its floor (B only, start unknown): (t from the session's first
    sample of the batch that made it, edge id, mean cost, confidence, accepted, reason)."""
    import dataclasses

    import numpy as np

    from estimator.fusion import FusedEstimator
    from estimator.magmap import MagneticMap
    from estimator.types import Samples
    from maps import repository as repo
    from maps.arrays import unpack_arrays
    from tests.dashboard_support import db_session

    out = []
    with db_session(server.database_url) as db:
        s = repo.get_session(db, session_id)
        assert s.floor_id is not None
        f = repo.get_floor(db, s.floor_id)
        maps = {}
        for e in repo.list_edges(db, f.building_id, floor_id=f.id):
            if repo.list_map_versions(db, e.id):
                row = repo.get_map_version(db, e.id)
                maps[e.id] = MagneticMap.from_arrays(repo.map_arrays(row))
        batches = []
        for c in repo.list_raw_chunks(db, session_id, after_seq=-1, limit=10**9):
            a = unpack_arrays(c.data)
            batches.append(Samples(a["t_s"], a["accel_mps2"], a["gyro_radps"], a.get("mag_ut"),
                                   a.get("mts_ut")))  # fmt: skip
    t0 = float(batches[0].t_s[0])
    for edge_id, mm in sorted(maps.items()):
        mm = dataclasses.replace(mm, g5_ut_per_m=np.full_like(mm.g5_ut_per_m, np.nan))
        fe = FusedEstimator(None, mm)
        for b in batches:
            n0 = len(fe.matches)
            fe.push(b)
            out += [(float(b.t_s[-1]) - t0, edge_id, x.mean_cost, x.confidence, x.accepted,
                     x.reason) for x in fe.matches[n0:]]  # fmt: skip
    assert len(maps) == 3
    return out


def _best_per_step(rows: list[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    """Per batch time, the accepted match if any, else the lowest cost."""
    by_t: dict[float, tuple[Any, ...]] = {}
    for r in rows:
        cur = by_t.get(r[0])
        if cur is None or (r[4], -r[2]) > (cur[4], -cur[2]):
            by_t[r[0]] = r
    return [by_t[t] for t in sorted(by_t)]
