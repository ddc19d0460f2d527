"""Ingest settings: a frozen dataclass read from ``LODESTONE_*`` variables.

| variable                          | field                   | default |
|-----------------------------------|-------------------------|---------|
| ``LODESTONE_REDIS_URL``           | ``redis_url``           | none: the in-process live bus |
| ``LODESTONE_REDIS_PREFIX``        | ``redis_prefix``        | ``lodestone:`` (channel prefix) |
| ``LODESTONE_REFINE_AT_END``       | ``refine_at_end``       | 1 (refine maps at session end) |
| ``LODESTONE_REFINER_NICE``        | ``refiner_nice``        | 10 (refiner process niceness) |
| ``LODESTONE_DEVICE_OFFLINE_S``    | ``device_offline_s``    | 60 (silence → device_offline) |
| ``LODESTONE_SNAPSHOT_EVERY``      | ``snapshot_every``      | 50 batches |
| ``LODESTONE_SNAPSHOT_MIN_S``      | ``snapshot_min_s``      | 0 s (also this long since, s) |
| ``LODESTONE_INGEST_PROCESSES``    | ``processes``           | -1 (one per CPU; 0: threads) |
| ``LODESTONE_INGEST_THREADS``      | ``cpu_threads``         | the number of CPUs |
| ``LODESTONE_ROW_WRITER``          | ``row_writer``          | 1 (rows stored by a child) |
| ``LODESTONE_MAX_MESSAGES_PER_S``  | ``max_messages_per_s``  | 200 (burst twice that) |
| ``LODESTONE_MAX_SAMPLES_PER_S``   | ``max_samples_per_s``   | 20000 (100 × 200 Hz; burst 2×) |
| ``LODESTONE_QUEUE_BATCHES``       | ``queue_batches``       | 64 (per session queue bound) |
| ``LODESTONE_HELLO_TIMEOUT_S``     | ``hello_timeout_s``     | 10 |
| ``LODESTONE_TRACK_WRITES_IN_FLIGHT`` | ``track_writes_in_flight`` | 8 (per session) |
| ``LODESTONE_GIL_SWITCH_INTERVAL_S`` | ``gil_switch_interval_s`` | 0.0005 (0: Python's) |
| ``LODESTONE_TRACK_ZLIB_LEVEL``    | ``track_zlib_level``    | 1 (0: stored, 1-9: zlib's levels) |
| ``LODESTONE_RAW_ZLIB_LEVEL``      | ``raw_zlib_level``      | 1 (the same, for the raw batches) |
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass

PREFIX = "LODESTONE_"
_NAMES = {"cpu_threads": "INGEST_THREADS", "processes": "INGEST_PROCESSES"}


@dataclass(frozen=True)
class IngestSettings:
    redis_url: str = ""
    redis_prefix: str = "lodestone:"  # Redis channels are server-wide: one prefix per install
    device_offline_s: float = 60.0
    sweep_interval_s: float = 5.0
    snapshot_every: int = 50
    snapshot_min_s: float = 0.0  # 0: batches alone (hub.snapshot_due)
    processes: int = -1  # estimator processes (app.ingest.compute); -1: os.cpu_count()
    cpu_threads: int = 0  # 0: os.cpu_count()
    row_writer: bool = True  # raw and track rows stored by a child (app.ingest.rowwriter)
    max_messages_per_s: float = 200.0
    max_samples_per_s: float = 20000.0
    max_errors_per_min: int = 120  # beyond, the connection is closed (1008)
    queue_batches: int = 64
    hello_timeout_s: float = 10.0
    upload_batch_samples: int = 200
    track_writes_in_flight: int = 8
    gil_switch_interval_s: float = 0.0005
    refine_at_end: bool = True
    refiner_nice: int = 10  # the refiner process's niceness (0: as the server)
    # How hard a live batch's track chunk is compressed (zlib, in the estimator process), and
    # its raw batch (in the row writer). Float arrays: level 1 is within 0.2 % (track) and 4 %
    # (raw) of 6's bytes for 10-20 % less CPU (some 25 and 40 µs a batch here, against 28
    # and 51 at 6); 0 stores them (~2 µs) at 1.4× (track) and 2.8× (raw, whose unsampled MTS
    # rows are NaN) the bytes. The bytes differ by level, the arrays never: a batch resent
    # across a change of level is acknowledged as a duplicate with ``identical`` false.
    track_zlib_level: int = 1
    raw_zlib_level: int = 1

    def __post_init__(self) -> None:
        for name in ("track_zlib_level", "raw_zlib_level"):
            level = getattr(self, name)
            if not 0 <= level <= 9:
                raise ValueError(f"{name}: {level} is not a zlib level 0-9")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> IngestSettings:
        env = os.environ if environ is None else environ
        values: dict[str, object] = {}
        for f in dataclasses.fields(cls):
            var = PREFIX + _NAMES.get(f.name, f.name.upper())
            raw = env.get(var)
            if raw is None or raw == "":
                continue
            try:
                kind = type(f.default)
                if kind is bool:
                    values[f.name] = _boolean(raw)
                else:
                    values[f.name] = kind(raw)  # type: ignore[misc]
            except ValueError as e:
                raise ValueError(f"{var}={raw!r}: {e}") from None
        return cls(**values)  # type: ignore[arg-type]


def _boolean(raw: str) -> bool:
    v = raw.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise ValueError("want 1/0, true/false, yes/no or on/off")
