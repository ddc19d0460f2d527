"""The entry point of the server's helper processes (app.ingest.pipes):
``python -m app.ingest.child compute`` (an estimator process, app.ingest.compute) or
``python -m app.ingest.child rowwriter`` (the row writer, app.ingest.rowwriter).

A module of its own, so that the helper's module is imported once under its own name (run as
``__main__`` it would be a second copy, and the exceptions it pickles would name ``__main__``,
which the server could not unpickle).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

PARENT_VAR = "LODESTONE_HELPER_PARENT"  # the server's pid, set by app.ingest.pipes


def _exit_with_parent() -> None:
    """Go when the server goes, even one killed with SIGKILL and even mid start-up (a helper
    reads its input, and sees it end, only once it has loaded): the kernel's parent-death
    signal where there is one, and a watch on the parent's pid besides (as the refiner's)."""
    parent = int(os.environ.get(PARENT_VAR, "0") or 0)
    if not parent:
        return
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # gone already, before the signal was asked for
        os._exit(0)

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(0)
            time.sleep(1.0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str]) -> int:
    _exit_with_parent()
    which = argv[1] if len(argv) > 1 else ""
    if which == "compute":
        from app.ingest.compute import child_main
    elif which == "rowwriter":
        from app.ingest.rowwriter import child_main
    else:
        raise SystemExit(f"usage: python -m app.ingest.child compute|rowwriter (not {which!r})")
    from app.ingest.profiling import helper_profile_path, loop_profile

    with loop_profile(helper_profile_path(which)):  # off unless LODESTONE_PROFILE_OUT is set
        return child_main()


if __name__ == "__main__":
    sys.exit(main(sys.argv))
