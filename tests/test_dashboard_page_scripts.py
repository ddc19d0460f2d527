"""web/page_scripts.py in Debian's headless chromium (SwiftShader: software WebGL): the canvas
made without MSAA on a software renderer, with the page's other context settings kept; and the
GUI messages in viser's queue applied ahead of scene messages, never past a barrier (a fake of
``window.__viserMutable``, the queue viser 1.1.1's page exposes)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.dashboard_support import launched_browser, new_page
from web.page_scripts import GUI_FIRST_SCRIPT, SOFTWARE_WEBGL_SCRIPT, software_webgl_script

CAP = 2.0  # frames/s (a cap other than the default, web/page_scripts.py)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    yield from launched_browser()


def _page(browser: Any, head: str) -> Any:
    page = new_page(browser)
    page.set_content(f"<!doctype html><html><head>{head}</head><body></body></html>")
    return page


def test_software_webgl_canvas_has_no_msaa_and_keeps_the_other_settings(browser: Any) -> None:
    page = _page(browser, SOFTWARE_WEBGL_SCRIPT)
    got = page.evaluate("""() => {
        const gl = document.createElement('canvas').getContext('webgl2',
            {antialias: true, preserveDrawingBuffer: true});
        const a = gl.getContextAttributes();
        return [window.__lodestoneSoftwareWebgl, a.antialias, a.preserveDrawingBuffer];
    }""")
    assert got == [True, False, True]  # SwiftShader is software; the caller's other setting kept


FAKE_VISER = """(state) => {
    window.__viserMutable = {
        firstMessageBatch: state.first, getRenderRequestState: state.render,
        messageQueue: state.queue.map(t => ({type: t})), drained: [],
        drainMessageQueue() { this.drained.push(this.messageQueue.splice(0).map(m => m.type)); },
    };
}"""


def _after(page: Any, queue: list[str], first: bool = False,
           render: str = "ready") -> tuple[list[list[str]], list[str]]:  # fmt: skip
    page.evaluate(FAKE_VISER, {"queue": queue, "first": first, "render": render})
    time.sleep(0.3)  # the script looks every 50 ms
    drained, left = page.evaluate("""() => [window.__viserMutable.drained,
        window.__viserMutable.messageQueue.map(m => m.type)]""")  # fmt: skip
    return drained, left


def test_gui_messages_go_ahead_of_scene_messages_up_to_a_barrier(browser: Any) -> None:
    page = _page(browser, GUI_FIRST_SCRIPT)
    queue = ["SetPositionMessage", "GuiUpdateMessage", "LineSegmentsMessage", "GuiMarkdownMessage",
             "ResetGuiMessage", "GuiUpdateMessage", "SetPositionMessage"]  # fmt: skip
    drained, left = _after(page, queue)
    assert drained == [["GuiUpdateMessage", "GuiMarkdownMessage"]]
    # the scene's messages and everything from the barrier on: queued, in their order
    assert left == ["SetPositionMessage", "LineSegmentsMessage", "ResetGuiMessage",
                    "GuiUpdateMessage", "SetPositionMessage"]  # fmt: skip


def test_gui_first_leaves_the_queue_alone_when_viser_is_not_ready(browser: Any) -> None:
    page = _page(browser, GUI_FIRST_SCRIPT)
    queue = ["SetPositionMessage", "GuiUpdateMessage"]
    # the first batch (viser applies the root's orientation first) and a render capture
    for first, render in ((True, "ready"), (False, "capture")):
        assert _after(page, queue, first, render) == ([], queue)
    # a 3D GUI element is a scene node: not moved
    assert _after(page, ["SetPositionMessage", "Gui3DMessage"]) == (
        [], ["SetPositionMessage", "Gui3DMessage"])  # fmt: skip


def test_software_webgl_frames_come_at_most_at_the_cap(browser: Any) -> None:
    page = _page(browser, software_webgl_script(start_uncapped_s=0.0, max_frames_per_s=CAP))
    frames, cancelled_ran = page.evaluate("""() => new Promise(done => {
        let n = 0, ran = false;
        const t0 = performance.now();
        const id = requestAnimationFrame(() => { ran = true; });
        cancelAnimationFrame(id);
        (function loop() {  // a page asking for frames back to back, as viser's settle window
            n += 1;
            if (performance.now() - t0 < 2000) requestAnimationFrame(loop);
            else done([n, ran]);
        })();
    })""")
    assert not cancelled_ran
    assert 2 * CAP - 1 <= frames <= 2 * CAP + 2


def test_a_frame_cancelled_while_it_waits_for_the_cap_never_comes(browser: Any) -> None:
    # (the cap's cancel once threw "Illegal invocation" for a frame still waiting on its timer
    # and left it asked for: react-three-fiber's loop, which cancels its next frame when the scene
    # is idle, then ran twice, and its loops piled up, each drawing the scene every frame)
    page = _page(browser, software_webgl_script(start_uncapped_s=0.0, max_frames_per_s=CAP))
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    ran, loops, thrown = page.evaluate("""() => new Promise(done => {
        let ran = 0, loops = 0, running = false, frames = 0, frame = 0, thrown = null;
        const cancel = id => {
            try { cancelAnimationFrame(id); } catch (e) { thrown = String(e); }
        };
        // react-three-fiber 9's loop (frameloop "demand"), as viser 1.1.1's page has it
        function loop() {
            frame = requestAnimationFrame(loop);
            running = true; loops += 1;
            if (frames > 0) frames -= 1;
            if (frames === 0) { running = false; cancel(frame); }
        }
        function invalidate() {
            frames = 1;
            if (!running) { running = true; requestAnimationFrame(loop); }
        }
        requestAnimationFrame(() => {  // a frame now; the next waits for the cap
            cancel(requestAnimationFrame(() => { ran += 1; }));
            const t = setInterval(invalidate, 100);  // the dashboard's 10 updates a second
            setTimeout(() => {
                clearInterval(t);
                setTimeout(() => done([ran, loops, thrown]), 1000);
            }, 2000);
        });
    })""")
    assert errors == [] and thrown is None
    assert ran == 0
    # one loop, one scene update a frame at most: 2 s of invalidations, then the loop's last
    # frame (without the fix, each cancelled frame came anyway and started another loop)
    assert loops <= 2 * (2 * CAP + 2)


def test_software_webgl_frames_are_not_capped_while_the_page_is_used(browser: Any) -> None:
    page = _page(browser, software_webgl_script(start_uncapped_s=0.0, max_frames_per_s=CAP))
    page.evaluate("""() => { window.__n = 0; (function loop() { window.__n += 1;
        requestAnimationFrame(loop); })(); }""")  # fmt: skip
    time.sleep(0.5)
    n0 = page.evaluate("window.__n")
    for i in range(20):  # 2 s of the mouse moving over the page
        page.mouse.move(100 + 10 * i, 100)
        time.sleep(0.1)
    assert page.evaluate("window.__n") - n0 > 2 * CAP + 4


def _at(browser: Any, head: str, url: str) -> Any:
    """A page at ``url`` (an address with a path and query, which ``set_content`` lacks)."""
    page = new_page(browser)
    html = f"<!doctype html><html><head>{head}</head><body></body></html>"
    page.route("http://lodestone.test/**", lambda route: route.fulfill(
        body=html, content_type="text/html"))  # fmt: skip
    page.goto(url)
    return page


def test_software_webgl_canvas_resolution_goes_in_viser_fixed_dpr_parameter(browser: Any) -> None:
    # viser 1.1.1's page reads fixedDpr from its address once, as it starts (after this script)
    page = _at(browser, software_webgl_script(canvas_dpr=0.55),
               "http://lodestone.test/dashboard/?follow=a#top")  # fmt: skip
    assert page.evaluate("[location.pathname, location.search, location.hash]") == [
        "/dashboard/", "?follow=a&fixedDpr=0.55", "#top"]  # fmt: skip
    # one the address already has is kept; none without a resolution (viser's adaptive one)
    page = _at(browser, software_webgl_script(canvas_dpr=0.55),
               "http://lodestone.test/dashboard/?fixedDpr=1")  # fmt: skip
    assert page.evaluate("location.search") == "?fixedDpr=1"
    page = _at(browser, software_webgl_script(canvas_dpr=None), "http://lodestone.test/dashboard/")
    assert page.evaluate("location.search") == ""
