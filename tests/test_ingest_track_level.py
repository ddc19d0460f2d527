"""IngestSettings.track_zlib_level and raw_zlib_level: how hard the estimator process
compresses a live batch's track chunk (and the row writer its raw batch) changes its bytes,
never its arrays."""

from __future__ import annotations

import numpy as np
import pytest

from app.ingest import protocol as P  # noqa: N812
from app.ingest.compute import SessionInfo, Sessions
from app.ingest.settings import IngestSettings
from maps.arrays import unpack_arrays
from tests.ingest_support import walk


def _tracks(level: int) -> list[bytes]:
    samples, _ = walk(6.0)
    s = Sessions(level)
    s.run("open", 1, (SessionInfo(1, "navigation", 1, None, 1, 1), None, None))
    out = []
    for seq, i in enumerate(range(0, len(samples), 20)):
        wire = P.encode_batch_binary(P.Batch(seq, samples.slice(i, i + 20)), float64=True)
        out.append(s.run("step", 1, (wire, seq, False))[1][0])
    out.append(s.run("flush", 1, (seq + 1,))[1][0])
    return out


def test_the_level_changes_the_bytes_not_the_arrays() -> None:
    stored, packed = _tracks(0), _tracks(6)
    assert sum(map(len, stored)) > sum(map(len, packed))  # level 0: stored, not compressed
    for a, b in zip(stored, packed, strict=True):
        x, y = unpack_arrays(a), unpack_arrays(b)
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_the_level_is_read_from_the_environment_and_checked() -> None:
    assert IngestSettings().track_zlib_level == 1
    assert IngestSettings().raw_zlib_level == 1
    assert IngestSettings.from_env({"LODESTONE_TRACK_ZLIB_LEVEL": "0"}).track_zlib_level == 0
    assert IngestSettings.from_env({"LODESTONE_RAW_ZLIB_LEVEL": "9"}).raw_zlib_level == 9
    for var in ("LODESTONE_TRACK_ZLIB_LEVEL", "LODESTONE_RAW_ZLIB_LEVEL"):
        with pytest.raises(ValueError, match="zlib level"):
            IngestSettings.from_env({var: "10"})


def test_the_raw_level_changes_the_bytes_not_the_arrays() -> None:
    from app.ingest.hub import RawBatch

    samples, _ = walk(2.0)
    for i in range(0, len(samples), 20):
        batch = RawBatch(1, P.Batch(i // 20, samples.slice(i, i + 20)))
        stored, packed = batch.row(0).data, batch.row(1).data
        assert len(stored) > len(packed)
        x, y = unpack_arrays(stored), unpack_arrays(packed)
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
