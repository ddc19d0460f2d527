"""The recording CSV, version 1 (docs/recording-format.md): read and write, with clear errors.

Errors name the file, the row (1-based, the header being row 1) and the column.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimator.types import Samples

FORMAT = "lodestone-recording/1"
IMU_COLUMNS = ["t", "ax", "ay", "az", "gx", "gy", "gz"]
MAG_COLUMNS = ["mx", "my", "mz"]
MTS_COLUMNS = [f"b{i}{c}" for i in range(1, 5) for c in "xyz"]
HAND_IMU_COLUMNS = ["hax", "hay", "haz", "hgx", "hgy", "hgz"]
"""Optional extension: an IMU on the MTS (m/s², rad/s, MTS frame), empty where no sample."""

# Plausibility limits used to catch wrong units (g instead of m/s², deg/s instead of rad/s, G or
# nT instead of µT). A foot can see 16 g and 2000 deg/s; beyond these the unit must be wrong.
MAX_ACCEL_MPS2 = 400.0
MAX_GYRO_RADPS = 50.0
MAX_MAG_UT = 5000.0
# A median field below this is no Earth field in µT (gauss, or mT, were logged); a sample
# interval above this is no foot IMU in seconds (milliseconds were logged).
MIN_MEDIAN_MAG_UT = 5.0
MAX_SAMPLE_INTERVAL_S = 0.5


class RecordingFormatError(ValueError):
    """A recording that cannot be read; the message names where and why."""


@dataclass(frozen=True)
class Truth:
    """Ground truth: positions (N, 3) in m at times t_s (s); ``index`` the sample index per row
    where the source gives it (per-stride ground truth); ``kind`` says what it is."""

    t_s: NDArray[np.float64]
    position_m: NDArray[np.float64]
    index: NDArray[np.int64] | None = None
    kind: str = "positions"


@dataclass(frozen=True)
class Recording:
    """A recording: its samples, optional truth and metadata, and where it came from."""

    name: str
    samples: Samples
    truth: Truth | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    closed_loop: bool = False


def _fail(path: Path, row: int | None, column: str | None, why: str) -> RecordingFormatError:
    where = str(path)
    if row is not None:
        where += f", row {row}"
    if column is not None:
        where += f", column '{column}'"
    return RecordingFormatError(f"{where}: {why}")


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header (names stripped) and the rows of a CSV file that has at least a header."""
    with path.open(newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise _fail(path, None, None, "the file is empty") from None
        return header, list(reader)


def read_recording(path: str | Path) -> Recording:
    """Read ``NAME.csv`` (CSV v1) and, beside it, ``NAME.meta.json`` and ``NAME.truth.csv``."""
    path = Path(path)
    if not path.exists():
        raise RecordingFormatError(f"{path}: no such file")
    header, rows = _read_csv(path)
    missing = [c for c in IMU_COLUMNS if c not in header]
    if missing:
        raise _fail(path, 1, None, f"missing column(s) {', '.join(missing)} in the header")
    col = {name: header.index(name) for name in header}
    if not rows:
        raise _fail(path, None, None, "no sample rows after the header")

    def column(name: str, optional: bool) -> NDArray[np.float64]:
        j = col[name]
        out = np.empty(len(rows))
        for i, r in enumerate(rows):
            cell = r[j].strip() if j < len(r) else ""
            if cell == "":
                if optional:
                    out[i] = math.nan
                    continue
                raise _fail(path, i + 2, name, "empty cell")
            try:
                v = float(cell)
            except ValueError:
                raise _fail(path, i + 2, name, f"not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise _fail(path, i + 2, name, f"not a finite number: {cell!r}")
            out[i] = v
        return out

    t = column("t", False)
    if t.size > 1 and float(np.median(np.diff(t))) > MAX_SAMPLE_INTERVAL_S:
        raise _fail(
            path,
            None,
            "t",
            f"median sample interval {float(np.median(np.diff(t))):g} "
            f"beyond {MAX_SAMPLE_INTERVAL_S:g} s: wrong unit (ms instead of s)?",
        )
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise _fail(path, i + 2, "t", f"time does not increase ({t[i - 1]!r} then {t[i]!r})")
    acc = np.stack([column(c, False) for c in ("ax", "ay", "az")], axis=1)
    gyr = np.stack([column(c, False) for c in ("gx", "gy", "gz")], axis=1)
    _check_magnitude(path, acc, ("ax", "ay", "az"), MAX_ACCEL_MPS2, "m/s²")
    _check_magnitude(path, gyr, ("gx", "gy", "gz"), MAX_GYRO_RADPS, "rad/s")
    rest = np.median(np.linalg.norm(acc, axis=1))
    if rest < 2.0:
        raise _fail(path, None, "ax", f"accelerometer reads {rest:.2f} at rest: g, not m/s²?")
    mag = None
    if all(c in col for c in MAG_COLUMNS):
        mag = np.stack([column(c, True) for c in MAG_COLUMNS], axis=1)
        _check_whole_rows(path, mag, "mx", "partly empty mx/my/mz")
        if np.isnan(mag).all():
            mag = None
        else:
            _check_magnitude(path, mag, tuple(MAG_COLUMNS), MAX_MAG_UT, "µT")
            median = float(np.nanmedian(np.linalg.norm(mag, axis=1)))
            if median < MIN_MEDIAN_MAG_UT:
                raise _fail(
                    path,
                    None,
                    "mx",
                    f"median |B| {median:.3g} is below "
                    f"{MIN_MEDIAN_MAG_UT:g} µT: wrong unit (gauss instead of µT)?",
                )
    mts = None
    if all(c in col for c in MTS_COLUMNS):
        flat = np.stack([column(c, True) for c in MTS_COLUMNS], axis=1)
        if not np.isnan(flat).all():
            _check_whole_rows(path, flat, "b1x", "partly empty MTS row")
            _check_magnitude(path, flat, tuple(MTS_COLUMNS), MAX_MAG_UT, "µT")
            mts = flat.reshape(-1, 4, 3)
    hand = None
    if any(c in col for c in HAND_IMU_COLUMNS):
        absent = [c for c in HAND_IMU_COLUMNS if c not in col]
        if absent:
            raise _fail(path, 1, None, f"hand IMU column(s) {', '.join(absent)} missing "
                        f"(all of {' '.join(HAND_IMU_COLUMNS)} or none)")  # fmt: skip
        flat = np.stack([column(c, True) for c in HAND_IMU_COLUMNS], axis=1)
        if not np.isnan(flat).all():
            _check_whole_rows(path, flat, "hax", "partly empty hand IMU row")
            _check_magnitude(path, flat[:, :3], tuple(HAND_IMU_COLUMNS[:3]), MAX_ACCEL_MPS2, "m/s²")
            _check_magnitude(
                path, flat[:, 3:], tuple(HAND_IMU_COLUMNS[3:]), MAX_GYRO_RADPS, "rad/s"
            )
            hand = flat
    meta_path = path.with_name(path.name.removesuffix(".csv") + ".meta.json")
    meta: dict[str, Any] = {}
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as e:
            raise RecordingFormatError(f"{meta_path}: not valid JSON ({e})") from None
        if meta.get("format", FORMAT) != FORMAT:
            raise RecordingFormatError(f"{meta_path}: format {meta.get('format')!r}, want {FORMAT}")
    truth_path = path.with_name(path.name.removesuffix(".csv") + ".truth.csv")
    truth = read_truth(truth_path) if truth_path.exists() else None
    return Recording(
        name=path.name.removesuffix(".csv"),
        samples=Samples(t, acc, gyr, mag, mts, hand),
        truth=truth,
        meta=meta,
        source=str(path),
        closed_loop=bool(meta.get("closed_loop", False)),
    )


def _check_whole_rows(path: Path, arr: NDArray[np.float64], column: str, why: str) -> None:
    """Optional columns come as whole rows: each row of ``arr`` all given or all empty (NaN)."""
    partial = np.isnan(arr).any(axis=1) & ~np.isnan(arr).all(axis=1)
    if partial.any():
        raise _fail(path, int(np.flatnonzero(partial)[0]) + 2, column, why)


def _check_magnitude(
    path: Path, arr: NDArray[np.float64], names: tuple[str, ...], limit: float, unit: str
) -> None:
    over = np.abs(np.nan_to_num(arr)) > limit
    if over.any():
        i, j = (int(v[0]) for v in np.nonzero(over))
        raise _fail(path, i + 2, names[j], f"{arr[i, j]:g} is beyond {limit:g} {unit}: wrong unit?")


def read_truth(path: str | Path) -> Truth:
    """Read ``NAME.truth.csv``: columns ``t x y [z]`` in s and m."""
    path = Path(path)
    header, rows = _read_csv(path)
    for c in ("t", "x", "y"):
        if c not in header:
            raise _fail(path, 1, None, f"missing column '{c}'")
    data = np.empty((len(rows), 4))
    for i, r in enumerate(rows):
        for k, c in enumerate(("t", "x", "y", "z")):
            if c not in header:
                data[i, k] = 0.0
                continue
            try:
                data[i, k] = float(r[header.index(c)])
            except (ValueError, IndexError):
                raise _fail(path, i + 2, c, "not a number") from None
    index = None
    if "index" in header:
        j = header.index("index")
        values = []
        for i, r in enumerate(rows):
            try:
                values.append(int(float(r[j])))
            except (ValueError, IndexError):
                raise _fail(path, i + 2, "index", "not a sample index") from None
        index = np.array(values, dtype=np.int64)
    return Truth(data[:, 0], data[:, 1:4], index)


def write_recording(path: str | Path, rec: Samples, meta: dict[str, Any] | None = None) -> None:
    """Write CSV v1 (and ``.meta.json`` when ``meta`` is given). Empty cells for NaN."""
    path = Path(path)
    header = list(IMU_COLUMNS)
    blocks = [rec.t_s[:, None], rec.accel_mps2, rec.gyro_radps]
    if rec.mag_ut is not None:
        header += MAG_COLUMNS
        blocks.append(rec.mag_ut)
    if rec.mts_ut is not None:
        header += MTS_COLUMNS
        blocks.append(rec.mts_ut.reshape(-1, 12))
    if rec.hand_imu is not None:
        header += HAND_IMU_COLUMNS
        blocks.append(rec.hand_imu)
    table = np.concatenate(blocks, axis=1)
    with path.open("w", newline="") as f:
        f.write(",".join(header) + "\n")
        for row in table:
            f.write(",".join("" if math.isnan(v) else repr(float(v)) for v in row) + "\n")
    if meta is not None:
        m = {"format": FORMAT, **meta}
        path.with_name(path.name.removesuffix(".csv") + ".meta.json").write_text(
            json.dumps(m, indent=2) + "\n"
        )
