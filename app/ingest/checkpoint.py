"""SQLite WAL checkpoints off the commit path.

SQLite's automatic checkpoint (every 1000 WAL pages) runs inside the commit that crosses the
mark: that commit copies the WAL into the database file and syncs it, some 50-150 ms under live
ingest, and every batch in the group (and every batch queued behind it) waits that long for its
acknowledgement. Here the engine's connections do no automatic checkpoint and a thread with its
own connection runs a PASSIVE checkpoint every ``interval_s``: in WAL mode that runs alongside
the writer (it never takes the write lock), so commits only sync the WAL. Durability is
unchanged: a commit is durable once its WAL frames are synced, checkpointed or not.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

from sqlalchemy import Engine, event, text

log = logging.getLogger("lodestone.ingest")


def _no_autocheckpoint(dbapi_connection: Any, _record: Any) -> None:
    cur = dbapi_connection.cursor()
    cur.execute("PRAGMA wal_autocheckpoint=0")
    cur.close()


class Checkpointer:
    """Runs ``PRAGMA wal_checkpoint(PASSIVE)`` every ``interval_s`` on its own connection."""

    def __init__(self, engine: Engine, interval_s: float = 1.0) -> None:
        self.engine = engine
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.checkpoints = 0

    def start(self) -> None:
        event.listen(self.engine, "connect", _no_autocheckpoint)
        # Connections the pool opened before this point: switch theirs off too, at next checkout.
        event.listen(self.engine, "checkout", self._on_checkout)
        self._thread = threading.Thread(target=self._run, name="wal-checkpoint", daemon=True)
        self._thread.start()

    @staticmethod
    def _on_checkout(dbapi_connection: Any, record: Any, _proxy: Any) -> None:
        if not record.info.get("no_autocheckpoint"):
            _no_autocheckpoint(dbapi_connection, record)
            record.info["no_autocheckpoint"] = True

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        with contextlib.suppress(Exception):
            event.remove(self.engine, "connect", _no_autocheckpoint)
            event.remove(self.engine, "checkout", self._on_checkout)
        self.checkpoint()  # what is left, so the database file is whole at shutdown

    def checkpoint(self) -> tuple[int, int, int] | None:
        """One PASSIVE checkpoint: (busy, WAL pages, pages checkpointed), or None on failure.
        Once a checkpoint has copied every frame, the next commit starts the WAL over (SQLite
        does that itself), so the file stays as large as a second or two of writes."""
        try:
            with self.engine.connect() as c:
                row = c.execute(text("PRAGMA wal_checkpoint(PASSIVE)")).one()
            self.checkpoints += 1
            return int(row[0]), int(row[1]), int(row[2])
        except Exception as e:  # the next one tries again; commits are durable regardless
            log.warning("WAL checkpoint failed: %s", e)
            return None

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.checkpoint()
