"""Scripts added to viser's page (``Dashboard.page``) for a browser drawing WebGL on the CPU
(SwiftShader, llvmpipe: a wall screen or kiosk without a GPU driver; headless chromium), where
a frame took 130-340 ms of CPU and the panel's text waited for it (bench/dashboard.py).

- ``SOFTWARE_WEBGL_SCRIPT``: on a software renderer the canvas is made without multisampling
  (MSAA), which SwiftShader resolves on the CPU at every frame (a frame cap is there but off,
  ``SOFTWARE_MAX_FRAMES_PER_S``); a real GPU keeps viser's antialiased canvas, so a wall
  screen with one looks as before.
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

SOFTWARE_MAX_FRAMES_PER_S: float | None = None
"""WebGL frames a second at most on a software renderer (None: no cap). viser renders on demand
but, after each update, for 250 ms on end; the dashboard updates at 10 Hz, so a software page
draws frames back to back and takes all the CPU it is given. Off: in bench/dashboard.py's 5
browsers a cap of 2 left the pages at 0.1 WebGL frames/s and the marker's scene messages
queued 6-30 s (cause not found; one browser alone kept to the cap)."""

SOFTWARE_START_UNCAPPED_S = 15.0
"""Seconds after the page loads before the cap applies (viser builds the scene meanwhile)."""


def software_webgl_script(
    start_uncapped_s: float = SOFTWARE_START_UNCAPPED_S,
    max_frames_per_s: float | None = SOFTWARE_MAX_FRAMES_PER_S,
) -> str:
    """``SOFTWARE_WEBGL_SCRIPT`` with another start (tests: 0) or cap (None: no cap)."""
    min_frame_ms = round(1000.0 / max_frames_per_s) if max_frames_per_s else 0
    start_ms = round(1000.0 * start_uncapped_s)
    return _SOFTWARE_WEBGL.replace("@MIN_FRAME_MS@", str(min_frame_ms)).replace(
        "@START_UNCAPPED_MS@", str(start_ms)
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
  if (!isSoftware() || @MIN_FRAME_MS@ <= 0) return;
  // At most one animation frame every MIN_FRAME_MS: each frame then applies every message
  // queued since the last (the newest state), and a frame no longer follows another at once.
  var MIN_FRAME_MS = @MIN_FRAME_MS@, raf = window.requestAnimationFrame.bind(window);
  // Not while someone uses the page (pointer, wheel, keys, and 1 s after): viser's hover and
  // clicks on scene nodes are worked out per frame; nor in the first 15 s, while viser builds
  // the scene (its labels' glyph atlases and fade-in take frames).
  var caf = window.cancelAnimationFrame.bind(window), last = -Infinity, next = 1, pending = {};
  var busyUntil = performance.now() + @START_UNCAPPED_MS@, asks = {};
  window.requestAnimationFrame = function (cb) {
    var id = next++, now = performance.now();
    var wait = now < busyUntil ? 0 : last + MIN_FRAME_MS - now;
    function ask() {
      delete asks[id];
      pending[id] = [caf, raf(function (t) {
        delete pending[id]; last = performance.now(); cb(t); })];
    }
    if (wait > 0) { pending[id] = [clearTimeout, setTimeout(ask, wait)]; asks[id] = ask; }
    else ask();
    return id;
  };
  ['pointerdown', 'pointermove', 'pointerup', 'wheel', 'keydown'].forEach(function (e) {
    window.addEventListener(e, function () {
      busyUntil = performance.now() + 1000;
      Object.keys(asks).forEach(function (id) { clearTimeout(pending[id][1]); asks[id](); });
    }, {capture: true, passive: true});
  });
  window.cancelAnimationFrame = function (id) {
    var p = pending[id];
    if (p) { p[0](p[1]); delete pending[id]; }
  };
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
