"""A debug-only profile of the server process's event loop thread, off by default.

With ``LODESTONE_PROFILE_OUT=/path/file.prof`` set, the ingest lifespan runs :mod:`cProfile` on
the thread that runs the event loop (the websockets, decoding, acknowledgements, the writer's
and the helper pipes' callbacks, the live bus) from start-up to shutdown and writes the
statistics there at shutdown (``python -m pstats FILE``). Times are that thread's CPU time
(``time.thread_time``), not wall time: on a busy machine a wall-clock profile charges whatever
call the thread was preempted in (a pipe write that wakes a helper process, say). cProfile adds
its own cost to every call (some 2× on small functions): read the shares, not the absolute
times. bench/ingest.py's
``--profile`` sets it. The helper processes (app.ingest.child) profile their own main thread
into ``FILE-KIND-PID`` beside it (:func:`helper_profile_path`), written when they exit.
"""

from __future__ import annotations

import contextlib
import cProfile
import logging
import os
import time
from collections.abc import Iterator

log = logging.getLogger("lodestone.ingest")
PROFILE_VAR = "LODESTONE_PROFILE_OUT"


def helper_profile_path(kind: str) -> str:
    """Where a helper process of ``kind`` writes its profile ("" when profiling is off)."""
    out = os.environ.get(PROFILE_VAR, "")
    if not out:
        return ""
    root, dot, ext = out.rpartition(".")
    stem, suffix = (root, dot + ext) if dot and "/" not in ext else (out, "")
    return f"{stem}-{kind}-{os.getpid()}{suffix}"


@contextlib.contextmanager
def loop_profile(path: str | None = None) -> Iterator[None]:
    """Profile the calling thread while inside, if ``path`` (default: the variable) is set."""
    out = path if path is not None else os.environ.get(PROFILE_VAR, "")
    if not out:
        yield
        return
    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        try:
            prof.dump_stats(out)
        except OSError as e:
            log.warning("profile not written to %s: %s", out, e)
