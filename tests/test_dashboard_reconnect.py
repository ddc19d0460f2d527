"""A wall screen's dashboard comes back by itself after the server restarts.

viser's page retries a lost socket only while it has focus (a wall screen has none), and viser
opens that socket in a Web Worker, out of reach of a page-level ``WebSocket`` wrapper: the
dashboard's reconnect script watches the worker's "connected" / "closed" reports and reloads the
page once ``/dashboard/alive`` answers again (web/dashboard.py ``RECONNECT_SCRIPT``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.dashboard_support import (
    DashWorld,
    launched_browser,
    login,
    make_dash_world,
    new_page,
    running_server,
)
from tests.ingest_support import Server


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, DashWorld]]:
    with running_server(tmp_path_factory, "dashboard-reconnect") as s:
        yield s, make_dash_world(s)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from launched_browser()


def _wait(page: Any, js: str, timeout_s: float) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            v = page.evaluate(js)
        except Exception:  # noqa: BLE001 - the page is navigating (reloading): ask again
            v = None
        if v:
            return v
        time.sleep(0.25)
    try:
        state = page.evaluate("[location.href, window.__lodestoneSocketUp, window.__lodestoneMark,"
                              " sessionStorage.getItem('lodestoneReconnects')]")  # fmt: skip
    except Exception as e:  # noqa: BLE001
        state = repr(e)
    raise AssertionError(f"not within {timeout_s} s: {js} (page: {state})")


def test_the_page_reloads_itself_after_a_server_restart(
    env: tuple[Server, DashWorld], browser: Any
) -> None:
    server, _ = env
    page = new_page(browser)
    login(page, server.http, "carol")
    # The script sees viser's own socket come up (through its worker) ...
    _wait(page, "window.__lodestoneSocketUp === true", 30.0)
    # A wall screen's page has no focus (a headless page has): viser then does not retry.
    page.evaluate("window.__lodestoneMark = 1; document.hasFocus = function () { return false; };"
                  " window.dispatchEvent(new Event('blur'))")  # fmt: skip
    server.stop()
    # ... and go down.
    _wait(page, "window.__lodestoneSocketUp === false", 30.0)
    server.start()
    # Reloaded (the mark is gone) and live again, logged in as before.
    _wait(page, "window.__lodestoneMark === undefined && window.__lodestoneSocketUp === true",
          60.0)  # fmt: skip
    page.get_by_text("Logged in as carol").wait_for(timeout=30_000)
    page.context.close()
