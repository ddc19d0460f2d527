"""Scripts added to viser's page (``Dashboard.page``) for a browser drawing WebGL on the CPU
(SwiftShader, llvmpipe: a wall screen or kiosk without a GPU driver; headless chromium), where
a frame took 130-340 ms of CPU and the panel's text waited for it (bench/dashboard.py).

- ``SOFTWARE_WEBGL_SCRIPT``: on a software renderer the canvas is made without multisampling
  (MSAA), which SwiftShader resolves on the CPU at every frame, and its animation frames can
  be capped (``SOFTWARE_MAX_FRAMES_PER_S``, off by default: see there); a real GPU keeps
  viser's antialiased canvas and its frame rate, so a wall screen with one looks as before.
- ``GUI_FIRST_SCRIPT``: viser's page applies its queued messages at the next WebGL frame (at
  once only when a batch is GUI-only and nothing is queued before it), so the caregiver's
  walker lines (status, position, "updated" time: DOM, not WebGL) waited for a software frame.
  Every 50 ms (300 ms on software WebGL), GUI messages queued ahead of the first message that
  is neither a GUI message nor a plain scene-node update are applied at once; scene messages
  stay queued, in their order, for the frame. A reset, a theme or anything else unknown is a
  barrier: nothing behind it moves.

Both go in before viser's own script (the canvas's context must be asked for through the
wrapper); they use ``window.__viserMutable``, which viser 1.1.1's page exposes for its own
end-to-end tests (its queue, ``drainMessageQueue`` and render-request state).
"""

from __future__ import annotations

import os


def _env_cap(name: str, default: float | None) -> float | None:
    """The cap from the environment (bench/dashboard.py compares values; 0: no cap)."""
    raw = os.environ.get(name, "")
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{name} must be a number, got {raw!r}") from None
    return value if value > 0 else None


SOFTWARE_MAX_FRAMES_PER_S: float | None = _env_cap("LODESTONE_DASHBOARD_SOFTWARE_FPS", None)
"""WebGL frames a second at most on a software renderer (None: no cap; the environment's
LODESTONE_DASHBOARD_SOFTWARE_FPS, 0 for none, overrides it). viser renders on demand but, after
each update, for 250 ms on end; the dashboard updates at 10 Hz, so a software page draws frames
back to back and takes all the CPU it is given. At 4 a second a walker's marker (1.4 m/s) steps
0.35 m a frame, under a quarter of its width (1.6 m); the panel's text is not capped.

bench/dashboard.py, 20 walkers and 5 browsers, on a machine shared with other helpers' runs
(load 3-16), the cap 0/4/2/0/4/2 in turn: the pages drew 1.0-1.3 WebGL frames a second whatever
the cap (at that load it does not bind), GPU process 178/164/196/158/166/198 ms a frame, scene
messages (the marker) queued 1.14/0.80/0.83/1.12/0.73/0.96 s (p95, the median page), every page
within 1 s of the live position (worst 0.61-0.73 s), ingest p99 386/296/277/281/226/290 ms (the
bar's 100 ms out of reach in all six at that load). The cap was off until its cancel was mended
(see the script): a cap of 2 had left the pages at 0.1-0.3 counted frames a second, with 20-60
render loops each, and scene messages queued 6-30 s.

Off by default again: with a cap of 4, tests/test_dashboard_surveyor.py failed 2 runs of 2 (load
about 11; 2 of 2 passed with the cap off, same tree): the surveyor's click on a second node came
out as a drag of the first ("Moved node #28 ..."), so the node the surveyor selected was moved.
The pointer lifts the cap, but viser's hover and drag are worked out per frame, and a press can
be handled before the frame that would have moved the hover off the first node. On a quiet
machine the cap did not bind either (1.3-1.8 frames/s at 4, ingest p99 228 against 160 ms off)."""

SOFTWARE_CANVAS_DPR: float | None = _env_cap("LODESTONE_DASHBOARD_SOFTWARE_DPR", None)
"""The canvas's drawing-buffer pixels per CSS pixel on a software renderer (None: viser's own,
1 lowered to 0.75 while frames come slowly; the environment's LODESTONE_DASHBOARD_SOFTWARE_DPR,
0 for viser's own, overrides it). Set through viser's own ``fixedDpr`` page parameter (which
also stops its adaptive resolution); one the page's address already has is kept.

Off by default. bench/dashboard.py --walkers 20 --browsers 5 --seconds 20, two rounds on a
machine shared with a CI run (load 4-15), viser's own (the canvas stayed at 1.0) / 0.6 / 0.5 at a
cap of 4: 1.2|1.3 / 1.8|2.1 / 1.8|2.0 frames/s, GPU process 192|221 / 125|126 / 117|111 ms a
frame (not a third: most of a frame does not scale with its pixels), the marker's messages
queued 0.81|0.78 / 0.55|0.47 / 0.54|0.45 s (p95); at a cap of 2: 0.9|1.1 / 1.2|1.4 / 1.3|1.6
frames/s. The cap bound in none; the browsers took the same CPU (the machine 207-211 % busy of
its 2 cores in all), so the server got none back and the ingest p99 (246-1082 ms) followed the
other load. At 0.5-0.6 the glyphs are soft and the page framed the plan smaller, which hid a
node label ("Room N186") that the full-resolution page shows."""

SOFTWARE_START_UNCAPPED_S = 15.0
"""Seconds after the page loads before the cap applies (viser builds the scene meanwhile)."""


def software_webgl_script(
    start_uncapped_s: float = SOFTWARE_START_UNCAPPED_S,
    max_frames_per_s: float | None = SOFTWARE_MAX_FRAMES_PER_S,
    canvas_dpr: float | None = SOFTWARE_CANVAS_DPR,
) -> str:
    """``SOFTWARE_WEBGL_SCRIPT`` with another start (tests: 0), cap (None: no cap) or canvas
    resolution (None: viser's own)."""
    min_frame_ms = round(1000.0 / max_frames_per_s) if max_frames_per_s else 0
    start_ms = round(1000.0 * start_uncapped_s)
    dpr = f"{canvas_dpr:g}" if canvas_dpr else "0"
    return (
        _SOFTWARE_WEBGL.replace("@MIN_FRAME_MS@", str(min_frame_ms))
        .replace("@START_UNCAPPED_MS@", str(start_ms))
        .replace("@CANVAS_DPR@", dpr)
    )


_SOFTWARE_WEBGL = """<script>
(function () {
  var native = HTMLCanvasElement.prototype.getContext, software = null;
  function isSoftware() {
    if (software !== null) return software;
    software = false;
    try {
      var c = document.createElement('canvas');
      var gl = native.call(c, 'webgl2') || native.call(c, 'webgl');
      var info = gl && gl.getExtension('WEBGL_debug_renderer_info');
      var r = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : '';
      software = /swiftshader|llvmpipe|softpipe|software/i.test(r);
      var lose = gl && gl.getExtension('WEBGL_lose_context');
      if (lose) lose.loseContext();
    } catch (e) {}
    window.__lodestoneSoftwareWebgl = software;
    return software;
  }
  HTMLCanvasElement.prototype.getContext = function (type, attrs) {
    if ((type === 'webgl2' || type === 'webgl') && isSoftware())
      attrs = Object.assign({}, attrs || {}, {antialias: false});
    return native.call(this, type, attrs);
  };
  // A fixed canvas resolution: viser reads its fixedDpr page parameter once, as it starts.
  var search = new URLSearchParams(window.location.search);
  if (isSoftware() && @CANVAS_DPR@ > 0 && !search.has('fixedDpr')) {
    search.set('fixedDpr', '@CANVAS_DPR@');
    try {
      history.replaceState(history.state, '', window.location.pathname + '?' + search +
                           window.location.hash);
    } catch (e) {}
  }
  if (!isSoftware() || @MIN_FRAME_MS@ <= 0) return;
  // At most one animation frame every MIN_FRAME_MS: each frame then applies every message
  // queued since the last (the newest state), and a frame no longer follows another at once.
  // Not while someone uses the page (pointer, wheel, keys, and 1 s after): viser's hover and
  // clicks on scene nodes are worked out per frame; nor in the first 15 s, while viser builds
  // the scene (its labels' glyph atlases and fade-in take frames).
  var MIN_FRAME_MS = @MIN_FRAME_MS@;
  var raf = window.requestAnimationFrame.bind(window);
  var caf = window.cancelAnimationFrame.bind(window);
  // id -> {timer, cb} while it waits for the cap, {frame} once the browser's frame is asked for
  var pending = {}, next = 1, last = -Infinity;
  var busyUntil = performance.now() + @START_UNCAPPED_MS@;
  function ask(id, cb) {
    pending[id] = {frame: raf(function (t) {
      delete pending[id]; last = performance.now(); cb(t); })};
  }
  window.requestAnimationFrame = function (cb) {
    var id = next++, now = performance.now();
    var wait = now < busyUntil ? 0 : last + MIN_FRAME_MS - now;
    if (wait > 0) pending[id] = {timer: setTimeout(function () { ask(id, cb); }, wait), cb: cb};
    else ask(id, cb);
    return id;
  };
  // (clearTimeout and the frame's cancel are called bare: as a method of the record, with
  // `this` the record, chromium refuses them ("Illegal invocation"). A cancel that threw left
  // the frame asked for; three.js's loop (react-three-fiber, frameloop "demand") had marked
  // itself stopped just before its cancel, so the next invalidate started a second loop, and
  // loops piled up (20-60 on a page), each drawing the scene once a frame.)
  window.cancelAnimationFrame = function (id) {
    var p = pending[id];
    if (!p) return;
    delete pending[id];
    if (p.timer !== undefined) clearTimeout(p.timer);
    else caf(p.frame);
  };
  ['pointerdown', 'pointermove', 'pointerup', 'wheel', 'keydown'].forEach(function (e) {
    window.addEventListener(e, function () {
      busyUntil = performance.now() + 1000;
      Object.keys(pending).forEach(function (id) {
        var p = pending[id];
        if (p.timer === undefined) return;
        clearTimeout(p.timer);
        ask(id, p.cb);
      });
    }, {capture: true, passive: true});
  });
})();
</script>
"""
SOFTWARE_WEBGL_SCRIPT = software_webgl_script()

GUI_FIRST_SCRIPT = """<script>
(function () {
  var GUI = new RegExp('^(Gui(?!3D)[A-Za-z0-9]*|SetGuiPanelLabel|NotificationShow|' +
                       'NotificationUpdate|RemoveNotification)Message$');
  var SCENE = new RegExp('^(SceneNodeUpdate|SetPosition|SetOrientation|SetSceneNodeVisibility|' +
                         'RemoveSceneNode|LineSegments|Label|Frame|Icosphere|Image|' +
                         'SetCamera[A-Za-z]*)Message$');
  // (on software WebGL every 300 ms: each applied update is a page composite on the CPU, and at
  // 10 a second they took the GPU process's time from the WebGL frames: 0.1 frames/s)
  var lastMs = -Infinity;
  setInterval(function () {
    var m = window.__viserMutable, now = performance.now();
    if (!m || !m.drainMessageQueue || m.firstMessageBatch || m.getRenderRequestState !== 'ready')
      return;
    if (window.__lodestoneSoftwareWebgl && now - lastMs < 300) return;
    var q = m.messageQueue, gui = [], rest = [], i = 0;
    for (; i < q.length; i++) {
      var t = q[i].type;
      if (GUI.test(t)) gui.push(q[i]);
      else if (SCENE.test(t)) rest.push(q[i]);
      else break;
    }
    if (gui.length === 0) return;
    lastMs = now;
    for (; i < q.length; i++) rest.push(q[i]);
    q.length = 0;
    for (i = 0; i < gui.length; i++) q.push(gui[i]);
    m.drainMessageQueue();
    for (i = 0; i < rest.length; i++) q.push(rest[i]);
  }, 50);
})();
</script>
"""
