"""Helpers for the dashboard's browser tests: Debian's chromium driven by playwright (never
``playwright install``), a server with the demo building, a floor plan, people and devices."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import shutil
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.ingest_support import ROOT, Server, db_session, walk

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--enable-unsafe-swiftshader",
                 "--use-angle=swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
SCREENSHOTS = ROOT / "docs" / "screenshots"
PASSWORD = "dashboard-test-pw"


def need_chromium() -> None:
    """Skip loudly (fail under CI=true) where Debian's chromium is absent."""
    if Path(CHROMIUM).exists():
        return
    if os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run(["apt-get", "install", "-y", "-q", "chromium"], check=False,
                       stdout=subprocess.DEVNULL)  # fmt: skip
    if Path(CHROMIUM).exists():
        return
    msg = (f"SKIPPED: {CHROMIUM} is missing, so the dashboard's browser tests did not run "
           "(apt-get install -y chromium; python3 dev.py test does it as root)")  # fmt: skip
    if os.environ.get("CI") == "true":
        pytest.fail(msg)
    pytest.skip(msg)


@contextlib.contextmanager
def running_server(tmp_path_factory: pytest.TempPathFactory, name: str) -> Iterator[Server]:
    """A server (its own process and data folder) for one test module."""
    s = Server(tmp_path_factory.mktemp(name))
    s.start()
    try:
        yield s
    finally:
        s.stop()


def launched_browser() -> Iterator[Any]:
    """Debian's chromium, headless with SwiftShader, for a module's ``browser`` fixture
    (``yield from launched_browser()``); skips loudly where chromium is missing."""
    need_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def new_page(browser: Any) -> Any:
    """A page in a context of its own (its own cookies: one login), the screenshots' size."""
    return browser.new_context(viewport={"width": 1600, "height": 900}).new_page()


@dataclass
class DashWorld:
    building_id: int
    floor_id: int
    walker_a: int
    walker_b: int
    device_a: str  # token
    users: dict[str, str]  # role-ish name -> username


def make_dash_world(server: Server) -> DashWorld:
    """The demo building with a drawn floor plan; caregiver-a ↔ Walker Ada (device), caregiver-b
    ↔ Walker Bea; a surveyor."""
    from estimator.sim.building import building_geojson, demo_building
    from maps import repository as repo
    from maps.formats.geojson import import_building
    from maps.storage import FloorPlanStore
    from web.plans import render_plan

    b = demo_building()
    with db_session(server.database_url) as db:
        building = import_building(db, building_geojson(b), author="test")
        floor = repo.list_floors(db, building.id)[0]
        png, georef = render_plan(b.floors[0].walls_m, 0.05, title=b.floors[0].name)
        plan = FloorPlanStore(server.data_dir / "floorplans").save(png)
        repo.set_floor_plan(db, floor, plan)
        repo.update_floor(db, floor, **georef)
        users = {}
        for name, role in (("carol", "caregiver"), ("bob", "caregiver"), ("sue", "surveyor")):
            repo.create_user(db, name, PASSWORD, role)
            users[name] = name
        wa = repo.create_walker(db, "Walker Ada")
        wb = repo.create_walker(db, "Walker Bea")
        carol = repo.get_user_by_username(db, "carol")
        bob = repo.get_user_by_username(db, "bob")
        assert carol is not None and bob is not None
        repo.link_caregiver(db, wa.id, carol.id)
        repo.link_caregiver(db, wb.id, bob.id)
        _, token = repo.create_device(db, "foot-ada", walker_id=wa.id)
        db.commit()
        return DashWorld(building.id, floor.id, wa.id, wb.id, token, users)


def stream(server: Server, world: DashWorld, seconds: float, speed: float) -> dict[str, Any]:
    """A simulated walk of Walker Ada through the real device websocket (blocking)."""
    from app.device_client import DeviceClient

    samples, meta = walk(seconds)
    fr = meta["estimator_frame"]
    client = DeviceClient(server.ws, world.device_a, samples, start={"floor_id": world.floor_id},
                          speed=speed, batch_samples=20,
                          frame={"origin_m": fr["origin_m"], "yaw_rad": fr["yaw_rad"]})  # fmt: skip
    return dict(asyncio.run(client.run()))


def stream_in_background(server: Server, world: DashWorld, seconds: float,
                         speed: float) -> threading.Thread:  # fmt: skip
    t = threading.Thread(target=stream, args=(server, world, seconds, speed), daemon=True)
    t.start()
    return t


def login(page: Any, base: str, username: str) -> None:
    page.goto(base + "/dashboard/")
    page.wait_for_url("**/dashboard/login")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    page.click("#submit")
    page.wait_for_url("**/dashboard/")
    page.get_by_text(f"Logged in as {username}").wait_for(timeout=30_000)


def dismiss_notices(page: Any, timeout_s: float = 4.0) -> None:
    """Close viser's notifications (the "Software WebGL rendering detected" notice that
    headless chromium's SwiftShader raises) with their close buttons, so that screenshots show
    the dashboard and not the test machine's GPU."""
    import time

    close = page.locator(
        "xpath=//*[@role='alert']//button | //*[contains(@class, 'Notification')]//button"
    )
    deadline = time.monotonic() + timeout_s
    seen = False
    while time.monotonic() < deadline:
        n = close.count()
        if n:
            seen = True
            for i in reversed(range(n)):
                with contextlib.suppress(Exception):
                    close.nth(i).click(timeout=1_000)
        elif seen:
            break
        time.sleep(0.2)


def shot(page: Any, name: str, panel_at: str | None = None) -> Path:
    """A screenshot in docs/screenshots/. The GUI panel is scrolled so that the element whose
    text is ``panel_at`` starts at its top (or to its very top): never a half-clipped line."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    dismiss_notices(page, 1.5)
    if panel_at is None:
        page.evaluate("document.querySelectorAll('*').forEach(e => {"
                      " if (e.scrollTop > 0) e.scrollTop = 0; })")  # fmt: skip
    else:
        page.get_by_text(panel_at).first.evaluate("e => e.scrollIntoView({block: 'start'})")
    import time

    time.sleep(0.5)
    page.screenshot(path=str(path))
    return path


# The labels the page's scene holds (viser's scene tree, visible ones), and how many glyphs the
# label renderer's glyph meshes drew at their last frame (hooked on each mesh's onAfterRender;
# viser swaps a glyph mesh's geometry, not the mesh, when its labels change). viser draws labels
# in WebGL (signed-distance glyph atlases, rasterized over several frames within a budget), so
# they are not in the DOM and can lag the text panel by seconds on a loaded software renderer.
_LABELS_DRAWN = """() => {
  const tree = window.__viserSceneTree, m = window.__viserMutable;
  if (!tree || !m || !m.scene) return null;
  const labels = [];
  for (const [name, node] of Object.entries(tree.getState())) {
    const msg = node && node.message;
    if (msg && msg.type === 'LabelMessage' && node.effectiveVisibility !== false)
      labels.push([name, String(msg.props.text)]);
  }
  let drawn = 0;
  m.scene.traverse((o) => {
    if (!o.isMesh || !o.material || !o.material.uniforms || !o.material.uniforms.uAtlas) return;
    if (!o.__lodestoneHooked) {
      o.__lodestoneHooked = true;
      o.__lodestoneDrawn = 0;
      const after = o.onAfterRender;
      o.onAfterRender = function (r, s, c, geometry) {
        this.__lodestoneDrawn = geometry.instanceCount;
        return after.apply(this, arguments);
      };
    }
    drawn += o.geometry.instanceCount > 0 ? o.__lodestoneDrawn : 0;
  });
  if (m.requestRender) m.requestRender();
  return {labels, drawn};
}"""


def wait_labels_drawn(page: Any, under: str, text_starts: tuple[str, ...] = (),
                      timeout_s: float = 60.0) -> list[str]:  # fmt: skip
    """Wait until the page has drawn its scene's labels: at least one label under the scene
    path ``under`` (e.g. the floor's node labels), one starting with each of ``text_starts``,
    and every glyph of every visible label drawn at the glyph meshes' last frame; the labels'
    texts. Fails with what the page holds and drew if not within ``timeout_s`` (60 s: on this
    2-core machine under load a software frame takes 0.3-3 s and glyphs stream in over frames).
    A screenshot taken after this shows the labels."""
    import time

    deadline = time.monotonic() + timeout_s
    state: Any = None
    need = 0
    while time.monotonic() < deadline:
        state = page.evaluate(_LABELS_DRAWN)
        if state is not None:
            texts = [t for _, t in state["labels"]]
            need = sum(1 for t in texts for ch in t if ch.strip())  # non-blank graphemes
            if (any(name.startswith(under) for name, _ in state["labels"])
                    and all(any(t.startswith(p) for t in texts) for p in text_starts)
                    and 0 < need <= state["drawn"]):  # fmt: skip
                return texts
        time.sleep(0.3)
    if state is None:
        raise AssertionError(f"the page's scene never appeared within {timeout_s:g} s")
    raise AssertionError(
        f"labels not drawn within {timeout_s:g} s: the scene holds {len(state['labels'])} "
        f"({sum(1 for n, _ in state['labels'] if n.startswith(under))} under {under!r}, "
        f"wanted texts starting {list(text_starts)}), {state['drawn']} of their {need} glyphs "
        f"drawn at the last frame; labels: {state['labels'][:12]}"
    )


def wait_text(page: Any, pattern: str, timeout_s: float = 30.0) -> re.Match[str]:
    """Wait until the page's text matches ``pattern``; the match (or fail with the text).

    30 s: on this 2-core machine at load 10-17 (the suite beside other work), SwiftShader's
    chromium sent a floor click up to 9 s after the mouse-up and showed the server's answer
    (sent within 0.5 s) up to 19 s after the click, once not within 60 s (a /tmp repro of
    test_surveyor_adds_connects_and_drags's first click, 17 pages): 15 s failed 4 of 17."""
    import time

    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = page.inner_text("body")
        m = re.search(pattern, text)
        if m:
            return m
        time.sleep(0.2)
    raise AssertionError(f"{pattern!r} never appeared; the page says:\n{text}")


def wait_click_ready(page: Any, timeout_s: float = 30.0) -> None:
    """Wait until a click on the surveyor's floor is taken: the view says it is ready (its
    click handler registered, its camera fitted; web/surveyor.py READY) and the page has the
    handler's binding (viser's own test probe). A click before that is dropped by the page,
    or lands through a camera that is still being fitted."""
    import time

    wait_text(page, r"Ready: click on the floor", timeout_s)
    deadline = time.monotonic() + timeout_s
    probe = "() => !!(window.__viserPointer && window.__viserPointer.hasSceneClickFilter())"
    while not page.evaluate(probe):
        assert time.monotonic() < deadline, "the page never got the scene's click binding"
        time.sleep(0.1)


def field(page: Any, label: str) -> Any:
    """viser's input labelled ``label`` (its <label> is not tied to a text input's id)."""
    return page.locator(f"xpath=//label[normalize-space(.)='{label}']"
                        "/ancestor::div[.//input][1]//input").first  # fmt: skip


def fill(page: Any, label: str, text: str) -> None:
    """Type into viser's text input and send it (Enter); give the value time to reach the
    server before anything is clicked."""
    import time

    f = field(page, label)
    f.fill(text)
    f.press("Enter")
    time.sleep(0.4)


def choose(page: Any, label: str, option: Any) -> None:
    """Pick ``option`` in viser's dropdown labelled ``label`` (a Mantine select)."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option).first.click()


def click_floor(page: Any, x_px: float, y_px: float) -> None:
    page.mouse.move(x_px, y_px)
    page.mouse.down()
    page.mouse.up()


def open_tab(page: Any, name: str) -> None:
    page.get_by_role("tab", name=name, exact=True).click()


__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "math", "db_session", "dismiss_notices", "running_server",
           "launched_browser", "new_page",
           "need_chromium", "make_dash_world", "stream", "stream_in_background", "login", "shot",
           "wait_text", "wait_labels_drawn", "wait_click_ready", "field", "fill", "choose",
           "click_floor", "open_tab",
           "DashWorld", "Server"]  # fmt: skip
