"""Recording formats: CSV v1 (read, write, and the errors it gives for bad input), the three public
formats on the shared data, and ``lodestone track`` writing its documented CSV."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest

from app.cli import main as lodestone
from estimator.types import STANDARD_GRAVITY_MPS2, Samples
from maps.formats.datasets import FOOT_IMU_RECORDINGS, MAGNETIC_WALKS, recordings_dir
from maps.formats.public import read_kok, read_sensorconnect, read_xio
from maps.formats.recording import (
    FORMAT,
    IMU_COLUMNS,
    MAG_COLUMNS,
    MTS_COLUMNS,
    RecordingFormatError,
    read_recording,
    read_truth,
    write_recording,
)
from tests.conftest import shared_recording
from tests.synthetic_walk import make_walk

TRACK_HEADER = "t,x,y,z,qw,qx,qy,qz,stance"


def _walk(rate_hz: float = 100.0, steps: int = 2, mag: bool = True) -> Samples:
    return make_walk(rate_hz=rate_hz, steps=steps, rest_s=1.6, seed=21, mag=mag).samples


def _with_mts(s: Samples) -> Samples:
    """Add MTS columns at a third of the rate (empty rows between), four distinct sensors."""
    assert s.mag_ut is not None
    mts = np.stack([s.mag_ut + 0.5 * k for k in range(4)], axis=1)
    mts[np.arange(len(s)) % 3 != 0] = np.nan
    return Samples(s.t_s, s.accel_mps2, s.gyro_radps, s.mag_ut, mts)


# --------------------------------------------------------------------------- CSV v1 round trip


def test_round_trip_is_exact(tmp_path: Path) -> None:
    s = _with_mts(_walk())
    assert s.mag_ut is not None and s.mts_ut is not None
    mag = s.mag_ut.copy()
    mag[1::2] = np.nan  # a magnetometer at half the IMU rate: empty cells
    s = Samples(s.t_s, s.accel_mps2, s.gyro_radps, mag, s.mts_ut)
    path = tmp_path / "walk.csv"
    write_recording(path, s, meta={"mts_baseline_m": 0.01, "device": "test"})
    rec = read_recording(path)
    assert rec.name == "walk"
    got = rec.samples
    np.testing.assert_array_equal(got.t_s, s.t_s)
    np.testing.assert_array_equal(got.accel_mps2, s.accel_mps2)
    np.testing.assert_array_equal(got.gyro_radps, s.gyro_radps)
    assert got.mag_ut is not None and got.mts_ut is not None
    np.testing.assert_array_equal(got.mag_ut, mag)  # NaN where empty, bit-exact elsewhere
    np.testing.assert_array_equal(got.mts_ut, s.mts_ut)
    assert rec.meta == {"format": FORMAT, "mts_baseline_m": 0.01, "device": "test"}
    assert rec.truth is None


def test_written_header_is_the_documented_one(tmp_path: Path) -> None:
    path = tmp_path / "walk.csv"
    write_recording(path, _with_mts(_walk()))
    header = path.read_text().splitlines()[0]
    assert header.split(",") == IMU_COLUMNS + MAG_COLUMNS + MTS_COLUMNS
    assert IMU_COLUMNS == ["t", "ax", "ay", "az", "gx", "gy", "gz"]
    assert MAG_COLUMNS == ["mx", "my", "mz"]
    assert MTS_COLUMNS[:3] == ["b1x", "b1y", "b1z"] and MTS_COLUMNS[-1] == "b4z"


def test_round_trip_without_magnetometer(tmp_path: Path) -> None:
    s = _walk(mag=False)
    path = tmp_path / "imu.csv"
    write_recording(path, s)
    rec = read_recording(path)
    assert rec.samples.mag_ut is None and rec.samples.mts_ut is None
    np.testing.assert_array_equal(rec.samples.accel_mps2, s.accel_mps2)
    assert path.read_text().splitlines()[0] == ",".join(IMU_COLUMNS)
    assert not (tmp_path / "imu.meta.json").exists()


def test_columns_in_any_order_extra_columns_ignored_all_empty_mag_is_none(tmp_path: Path) -> None:
    s = _walk(rate_hz=100.0, steps=1)
    path = tmp_path / "shuffled.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([" gz", "note", "t", "ay ", "gx", "az", "mx", "ax", "gy", "my", "mz"])
        for i in range(len(s)):
            a, g = s.accel_mps2[i], s.gyro_radps[i]
            r = [repr(float(v)) for v in (g[2], s.t_s[i], a[1], g[0], a[2], a[0], g[1])]
            w.writerow([r[0], "x", r[1], r[2], r[3], r[4], "", r[5], r[6], "", ""])
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.samples.t_s, s.t_s)
    np.testing.assert_array_equal(rec.samples.accel_mps2, s.accel_mps2)
    np.testing.assert_array_equal(rec.samples.gyro_radps, s.gyro_radps)
    assert rec.samples.mag_ut is None


def test_truth_file_beside_the_recording(tmp_path: Path) -> None:
    walk = make_walk(rate_hz=100.0, steps=2, rest_s=1.6, seed=22)
    path = tmp_path / "walk.csv"
    write_recording(path, walk.samples, meta={"closed_loop": False})
    idx = walk.footfall_index
    with (tmp_path / "walk.truth.csv").open("w") as f:
        f.write("t,x,y\n")  # z optional
        for i in idx:
            t, x, y = (float(v) for v in (walk.samples.t_s[i], *walk.position_m[i, :2]))
            f.write(f"{t!r},{x!r},{y!r}\n")
    rec = read_recording(path)
    assert rec.truth is not None
    np.testing.assert_array_equal(rec.truth.t_s, walk.samples.t_s[idx])
    np.testing.assert_array_equal(rec.truth.position_m[:, :2], walk.position_m[idx, :2])
    np.testing.assert_array_equal(rec.truth.position_m[:, 2], 0.0)
    assert rec.truth.index is None


def test_truth_with_z_and_bad_cells(tmp_path: Path) -> None:
    p = tmp_path / "a.truth.csv"
    p.write_text("t,x,y,z\n0,0,0,0\n1.5,2.0,-1.0,0.2\n")
    tr = read_truth(p)
    np.testing.assert_array_equal(tr.position_m[1], [2.0, -1.0, 0.2])
    p.write_text("t,x,y\n0,0,0\n1.5,two,0\n")
    with pytest.raises(RecordingFormatError, match=r"row 3, column 'x'"):
        read_truth(p)
    p.write_text("t,x\n0,0\n")
    with pytest.raises(RecordingFormatError, match=r"row 1.*'y'"):
        read_truth(p)


def test_truth_bad_index_cell_names_row_and_column(tmp_path: Path) -> None:
    p = tmp_path / "a.truth.csv"
    p.write_text("t,x,y,index\n0,0,0,1\n1,1,1,abc\n")
    with pytest.raises(RecordingFormatError, match=r"row 3, column 'index'"):
        read_truth(p)


def test_empty_truth_file_is_a_clear_error(tmp_path: Path) -> None:
    p = tmp_path / "e.truth.csv"
    p.write_text("")
    with pytest.raises(RecordingFormatError, match="empty"):
        read_truth(p)


# --------------------------------------------------------------------------- CSV v1 errors


def _lines(tmp_path: Path, s: Samples | None = None) -> list[list[str]]:
    """A valid CSV v1 file as rows of cells (header first), to be broken one cell at a time."""
    path = tmp_path / "base.csv"
    write_recording(path, s if s is not None else _walk())
    with path.open(newline="") as f:
        return list(csv.reader(f))


def _write(tmp_path: Path, rows: list[list[str]], name: str = "bad.csv") -> Path:
    path = tmp_path / name
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    return path


def _set(rows: list[list[str]], file_row: int, column: str, value: str) -> None:
    """Set the cell at 1-based ``file_row`` (the header is row 1) of ``column``."""
    rows[file_row - 1][rows[0].index(column)] = value


@pytest.mark.parametrize("column", ["t", "ax", "gz"])
def test_missing_column_is_named(tmp_path: Path, column: str) -> None:
    rows = _lines(tmp_path)
    j = rows[0].index(column)
    rows = [r[:j] + r[j + 1 :] for r in rows]
    path = _write(tmp_path, rows)
    with pytest.raises(RecordingFormatError) as e:
        read_recording(path)
    msg = str(e.value)
    assert str(path) in msg and "row 1" in msg and column in msg and "missing" in msg


def test_missing_file_empty_file_and_header_only(tmp_path: Path) -> None:
    with pytest.raises(RecordingFormatError, match="no such file"):
        read_recording(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(RecordingFormatError, match="empty"):
        read_recording(tmp_path / "empty.csv")
    (tmp_path / "head.csv").write_text(",".join(IMU_COLUMNS) + "\n")
    with pytest.raises(RecordingFormatError, match="no sample rows"):
        read_recording(tmp_path / "head.csv")


@pytest.mark.parametrize(
    ("how", "file_row"),
    [("repeat", 40), ("decrease", 17), ("repeat", 2 + 1)],
)
def test_non_increasing_time_names_the_row(tmp_path: Path, how: str, file_row: int) -> None:
    rows = _lines(tmp_path)
    prev = float(rows[file_row - 2][0])
    _set(rows, file_row, "t", repr(prev if how == "repeat" else prev - 0.5))
    path = _write(tmp_path, rows)
    with pytest.raises(RecordingFormatError, match=rf"row {file_row}, column 't'.*increase"):
        read_recording(path)


@pytest.mark.parametrize(
    ("column", "cell", "why"),
    [
        ("ay", "nan", "finite"),
        ("gx", "NaN", "finite"),
        ("az", "inf", "finite"),
        ("t", "-inf", "finite"),
        ("gz", "1e400", "finite"),  # overflows to infinity
        ("gy", "abc", "not a number"),
        ("ax", "1,5", "not a number"),  # a decimal comma (quoted, so one cell)
        ("ax", "", "empty"),
        ("mx", "nan", "finite"),  # optional columns may be empty, not NaN
        ("b3y", "x", "not a number"),
    ],
)
def test_bad_cell_names_row_and_column(tmp_path: Path, column: str, cell: str, why: str) -> None:
    rows = _lines(tmp_path, _with_mts(_walk()))
    _set(rows, 77, column, cell)
    path = _write(tmp_path, rows)
    with pytest.raises(RecordingFormatError) as e:
        read_recording(path)
    msg = str(e.value)
    assert f"row 77, column '{column}'" in msg, msg
    assert why in msg, msg
    assert str(path) in msg


@pytest.mark.parametrize(("column", "why"), [("my", "partly empty mx/my/mz"),
                                             ("b3y", "partly empty MTS row")])  # fmt: skip
def test_partly_empty_optional_row_names_the_row(tmp_path: Path, column: str, why: str) -> None:
    rows = _lines(tmp_path, _with_mts(_walk()))
    assert rows[4][rows[0].index(column)] != ""  # row 5 has magnetometer and MTS samples
    _set(rows, 5, column, "")
    with pytest.raises(RecordingFormatError) as e:
        read_recording(_write(tmp_path, rows))
    msg = str(e.value)
    assert "row 5" in msg and why in msg


def test_first_failing_column_then_row_is_reported(tmp_path: Path) -> None:
    """Cells are parsed a column at a time (docs/recording-format.md): with bad cells at row 50
    of gx and row 9 of gz, gx's is reported; a time error comes before both."""
    rows = _lines(tmp_path)
    _set(rows, 50, "gx", "bad")
    _set(rows, 9, "gz", "bad")
    with pytest.raises(RecordingFormatError, match=r"row 50, column 'gx'"):
        read_recording(_write(tmp_path, rows))
    _set(rows, 120, "t", rows[118][0])
    with pytest.raises(RecordingFormatError, match=r"row 120, column 't'"):
        read_recording(_write(tmp_path, rows))


def test_an_incomplete_magnetometer_group_is_ignored(tmp_path: Path) -> None:
    rows = _lines(tmp_path)
    j = rows[0].index("mz")
    rows = [r[:j] + r[j + 1 :] for r in rows]
    rec = read_recording(_write(tmp_path, rows))
    assert rec.samples.mag_ut is None


def test_short_row_names_the_missing_cell(tmp_path: Path) -> None:
    rows = _lines(tmp_path, _walk(mag=False))
    rows[9] = rows[9][:4]  # file row 10 stops after az
    with pytest.raises(RecordingFormatError, match=r"row 10, column 'gx'.*empty"):
        read_recording(_write(tmp_path, rows))


def test_partly_empty_magnetometer_row(tmp_path: Path) -> None:
    rows = _lines(tmp_path)
    _set(rows, 12, "my", "")
    with pytest.raises(RecordingFormatError, match=r"row 12, column 'mx'.*partly empty"):
        read_recording(_write(tmp_path, rows))


def test_accelerometer_in_g_is_refused(tmp_path: Path) -> None:
    s = _walk()
    g = Samples(s.t_s, s.accel_mps2 / STANDARD_GRAVITY_MPS2, s.gyro_radps, s.mag_ut)
    path = tmp_path / "g.csv"
    write_recording(path, g)
    with pytest.raises(RecordingFormatError) as e:
        read_recording(path)
    msg = str(e.value)
    # A whole-file judgement (the reading at rest), so the column and the unit, not a row.
    assert "column 'ax'" in msg and "g, not m/s²" in msg and "1.00" in msg


def test_accelerometer_in_milli_g_is_refused(tmp_path: Path) -> None:
    s = _walk()
    mg = Samples(s.t_s, s.accel_mps2 / STANDARD_GRAVITY_MPS2 * 1000, s.gyro_radps, s.mag_ut)
    write_recording(tmp_path / "mg.csv", mg)
    with pytest.raises(RecordingFormatError, match=r"row 2, column 'a[xyz]'.*m/s².*wrong unit"):
        read_recording(tmp_path / "mg.csv")


def test_gyroscope_in_degrees_per_second_is_refused(tmp_path: Path) -> None:
    s = _walk()
    deg = Samples(s.t_s, s.accel_mps2, np.rad2deg(s.gyro_radps), s.mag_ut)
    write_recording(tmp_path / "deg.csv", deg)
    # The first row where a rate passes 50 (50 rad/s is beyond any foot; 50 °/s is a slow swing).
    over = np.abs(np.rad2deg(s.gyro_radps)) > 50
    i, j = (int(v[0]) for v in np.nonzero(over))
    col = ["gx", "gy", "gz"][j]
    with pytest.raises(RecordingFormatError, match=rf"row {i + 2}, column '{col}'.*rad/s.*unit"):
        read_recording(tmp_path / "deg.csv")


@pytest.mark.parametrize("where", ["mag", "mts"])
def test_field_in_nanotesla_is_refused(tmp_path: Path, where: str) -> None:
    s = _with_mts(_walk())
    assert s.mag_ut is not None and s.mts_ut is not None
    if where == "mag":
        bad = Samples(s.t_s, s.accel_mps2, s.gyro_radps, s.mag_ut * 1000, s.mts_ut)
        pattern = r"row 2, column 'm[xyz]'.*µT.*wrong unit"
    else:
        bad = Samples(s.t_s, s.accel_mps2, s.gyro_radps, s.mag_ut, s.mts_ut * 1000)
        pattern = r"row 2, column 'b1[xyz]'.*µT.*wrong unit"
    write_recording(tmp_path / "nt.csv", bad)
    with pytest.raises(RecordingFormatError, match=pattern):
        read_recording(tmp_path / "nt.csv")


def test_field_in_gauss_is_refused(tmp_path: Path) -> None:
    s = _walk()
    assert s.mag_ut is not None
    write_recording(tmp_path / "gauss.csv",
                    Samples(s.t_s, s.accel_mps2, s.gyro_radps, s.mag_ut / 100))  # fmt: skip
    with pytest.raises(RecordingFormatError, match=r"column 'mx'.*unit"):
        read_recording(tmp_path / "gauss.csv")


def test_time_in_milliseconds_is_refused(tmp_path: Path) -> None:
    s = _walk()
    write_recording(tmp_path / "ms.csv",
                    Samples(s.t_s * 1000, s.accel_mps2, s.gyro_radps, s.mag_ut))  # fmt: skip
    with pytest.raises(RecordingFormatError, match=r"column 't'.*unit"):
        read_recording(tmp_path / "ms.csv")


def test_bad_meta_json(tmp_path: Path) -> None:
    path = tmp_path / "walk.csv"
    write_recording(path, _walk(steps=1))
    (tmp_path / "walk.meta.json").write_text("{not json")
    with pytest.raises(RecordingFormatError, match=r"walk\.meta\.json.*JSON"):
        read_recording(path)
    (tmp_path / "walk.meta.json").write_text('{"format": "lodestone-recording/2"}')
    with pytest.raises(RecordingFormatError, match="lodestone-recording/1"):
        read_recording(path)


# --------------------------------------------------------------------------- public formats


@pytest.mark.recordings
@pytest.mark.parametrize("name", ["short_walk", "long_walk"])
def test_xio_reader_units_and_shapes(name: str) -> None:
    rec = shared_recording(name)
    s = rec.samples
    n = len(s)
    assert s.accel_mps2.shape == (n, 3) and s.gyro_radps.shape == (n, 3)
    assert s.mag_ut is None  # that dataset has no magnetometer
    assert np.all(np.diff(s.t_s) > 0)  # repeated stamps spread, none lost
    rate = float(1.0 / np.median(np.diff(s.t_s)))
    assert 390 < rate < 405  # ~398 Hz
    _check_imu_units(s, rate)
    assert rec.closed_loop
    duration = {"short_walk": 41.6, "long_walk": 70.7}[name]
    assert s.t_s[-1] - s.t_s[0] == pytest.approx(duration, abs=0.1)


@pytest.mark.recordings
@pytest.mark.parametrize("name", [f"SensorConnectData_{n}" for n in range(31, 36)])
def test_sensorconnect_reader_units_shapes_and_stride_truth(name: str) -> None:
    rec = shared_recording(name)
    s = rec.samples
    n = len(s)
    assert s.mag_ut is not None and s.mag_ut.shape == (n, 3)
    assert np.all(np.diff(s.t_s) > 0)
    rate = float(1.0 / np.median(np.diff(s.t_s)))
    assert rate == pytest.approx(200.0, rel=0.01)
    _check_imu_units(s, rate)
    field = np.linalg.norm(s.mag_ut, axis=1)
    assert 20.0 < np.median(field) < 80.0  # µT (the file is in gauss)
    assert np.all((field > 5.0) & (field < 200.0))
    tr = rec.truth
    assert tr is not None and tr.index is not None and tr.kind == "footfalls"
    strides = {31: 34, 32: 62, 33: 48, 34: 25, 35: 29}[int(name[-2:])]
    assert len(tr.t_s) == strides == len(tr.index) == tr.position_m.shape[0]
    assert np.all((tr.index >= 0) & (tr.index < n))
    assert np.all(np.diff(tr.index) > 0)
    # The truth's time stamps are the samples' times at its indices.
    np.testing.assert_allclose(s.t_s[tr.index], tr.t_s, atol=1e-6)
    np.testing.assert_array_equal(tr.position_m[0], [0.0, 0.0, 0.0])  # first footprint at 0,0
    steps = np.linalg.norm(np.diff(tr.position_m[:, :2], axis=0), axis=1)
    assert np.all(steps < 3.5) and np.median(steps) > 0.8  # metres per stride (not mm or ft)


def _check_imu_units(s: Samples, rate_hz: float) -> None:
    """m/s² (|a| ≈ 9.8 at rest at the start) and rad/s (still at rest, ~10 rad/s in swing)."""
    k = int(0.5 * rate_hz)
    rest_a = np.linalg.norm(s.accel_mps2[:k], axis=1)
    assert np.median(rest_a) == pytest.approx(9.8, abs=0.35)
    rest_w = np.linalg.norm(s.gyro_radps[:k], axis=1)
    assert np.median(rest_w) < 0.1
    peak_w = np.linalg.norm(s.gyro_radps, axis=1).max()
    assert 4.0 < peak_w < 35.0
    assert 15.0 < np.linalg.norm(s.accel_mps2, axis=1).max() < 20 * 9.81  # SC35 peaks at 17 g


def _kok(name: str) -> Path:
    """The conftest pattern for a shared file: skip loudly when absent, fail under CI."""
    path = recordings_dir() / MAGNETIC_WALKS[name]
    if not path.exists():
        msg = (
            f"SKIPPED: shared recording {name} not found at {path} (set "
            "LODESTONE_RECORDINGS_DIR; it comes from github.com/manonkok/1d-magnetic-field-slam)"
        )
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.mark.recordings
@pytest.mark.parametrize(
    ("name", "samples", "path_m"), [("eight", 466, 44), ("square", 747, 82), ("library", 1585, 167)]
)
def test_kok_reader_units_and_shapes(name: str, samples: int, path_m: float) -> None:
    walk = read_kok(_kok(name))
    assert walk.t_s.shape == (samples,)
    assert walk.mag_ut.shape == walk.position_m.shape == (samples, 3)
    assert walk.orientation.shape == (samples, 4)
    np.testing.assert_allclose(np.linalg.norm(walk.orientation, axis=1), 1.0, atol=1e-6)
    assert np.all(np.diff(walk.t_s) > 0)
    assert 1.0 / np.median(np.diff(walk.t_s)) == pytest.approx(10.0, rel=0.05)  # 10 Hz
    assert 20.0 < np.median(np.linalg.norm(walk.mag_ut, axis=1)) < 80.0  # µT
    length = float(np.linalg.norm(np.diff(walk.position_m, axis=0), axis=1).sum())
    assert length == pytest.approx(path_m, rel=0.1)  # metres


def test_public_readers_name_what_is_missing(tmp_path: Path) -> None:
    p = tmp_path / "xio.csv"
    p.write_text("Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s)\n0,1,2\n")
    with pytest.raises(RecordingFormatError, match=r"Gyroscope Z \(deg/s\)"):
        read_xio(p)
    p = tmp_path / "sc.csv"
    p.write_text("Time,x:scaledAccelX,x:scaledAccelY,x:scaledAccelZ\n0,1,2,3\n")
    with pytest.raises(RecordingFormatError, match="scaledGyroX"):
        read_sensorconnect(p)
    with pytest.raises(RecordingFormatError, match="no such file"):
        read_kok(tmp_path / "none.mat")


def test_shared_recordings_are_listed_with_their_source() -> None:
    names = [r.name for r in FOOT_IMU_RECORDINGS]
    assert names == ["short_walk", "long_walk", *(f"SensorConnectData_{n}" for n in range(31, 36))]
    assert all(r.repository.startswith("https://github.com/") for r in FOOT_IMU_RECORDINGS)


# --------------------------------------------------------------------------- lodestone track


def _read_track(path: Path) -> tuple[str, np.ndarray]:
    text = path.read_text().splitlines()
    return text[0], np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_track_writes_the_documented_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    s = _walk(rate_hz=200.0, steps=3)
    rec = tmp_path / "walk.csv"
    write_recording(rec, s)
    out = tmp_path / "out" / "track.csv"
    assert lodestone(["track", str(rec), "-o", str(out)]) == 0
    assert f"wrote {len(s)} poses" in capsys.readouterr().out
    header, table = _read_track(out)
    assert header == TRACK_HEADER
    assert table.shape == (len(s), 9)  # one row per input sample
    np.testing.assert_allclose(table[:, 0], s.t_s, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(table[:, 4:8], axis=1), 1.0, atol=1e-5)
    assert set(np.unique(table[:, 8])) <= {0.0, 1.0} and table[:, 8].any()
    np.testing.assert_allclose(table[0, 1:4], 0.0, atol=1e-6)  # starts at the origin
    # ... heading along +x: the first displacement of 0.3 m or more points along +x.
    d = table[:, 1:3]
    first = int(np.flatnonzero(np.linalg.norm(d, axis=1) >= 0.3)[0])
    assert abs(math.atan2(d[first, 1], d[first, 0])) < 1e-3
    # The walk goes forward three strides of 1.2 m (the estimator's own accuracy aside).
    assert 2.5 < np.linalg.norm(d[-1]) < 4.5


def test_track_honours_the_recordings_initial_pose(tmp_path: Path) -> None:
    s = _walk(rate_hz=200.0, steps=2)
    rec = tmp_path / "walk.csv"
    write_recording(rec, s, meta={"initial_position_m": [3.0, -1.0, 0.0],
                                  "initial_heading_rad": math.pi / 2})  # fmt: skip
    out = tmp_path / "track.csv"
    assert lodestone(["track", str(rec), "-o", str(out)]) == 0
    _, table = _read_track(out)
    np.testing.assert_allclose(table[0, 1:4], [3.0, -1.0, 0.0], atol=1e-6)
    d = table[:, 1:3] - table[0, 1:3]
    first = int(np.flatnonzero(np.linalg.norm(d, axis=1) >= 0.3)[0])
    assert math.atan2(d[first, 1], d[first, 0]) == pytest.approx(math.pi / 2, abs=1e-3)


@pytest.mark.recordings
def test_track_reads_a_public_format(tmp_path: Path) -> None:
    rec = shared_recording("SensorConnectData_34")
    source = next(r.path() for r in FOOT_IMU_RECORDINGS if r.name == "SensorConnectData_34")
    out = tmp_path / "t34.csv"
    assert lodestone(["track", str(source), "-o", str(out)]) == 0
    header, table = _read_track(out)
    assert header == TRACK_HEADER and table.shape == (len(rec.samples), 9)
    np.testing.assert_allclose(table[:, 0], rec.samples.t_s, atol=1e-6)


def test_track_reports_bad_input_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = _lines(tmp_path)
    _set(rows, 33, "gy", "oops")
    bad = _write(tmp_path, rows)
    out = tmp_path / "never.csv"
    assert lodestone(["track", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "lodestone track: error:" in err and "row 33, column 'gy'" in err
    assert "Traceback" not in err
    assert not out.exists()
    assert lodestone(["track", str(tmp_path / "missing.csv"), "-o", str(out)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_sensorconnect_footprints_are_read_into_a_right_handed_frame() -> None:
    """The footprint files are left-handed; the reader mirrors them. Only a mirror can make a
    rigid fit of the (right-handed) estimate this much better, so this checks the frame."""
    from estimator import Estimator
    from estimator.evaluate import errors_against_footfalls

    rec = shared_recording("SensorConnectData_32")
    assert rec.truth is not None and rec.truth.index is not None
    est = Estimator().run(rec.samples).position_m[rec.truth.index, :2]
    ref = rec.truth.position_m[:, :2]
    n = len(ref)
    as_read = errors_against_footfalls(est, ref, align_on=n).mean_error_m
    mirrored_back = errors_against_footfalls(est, ref * np.array([1.0, -1.0]), align_on=n)
    assert as_read < 1.0
    assert as_read < 0.25 * mirrored_back.mean_error_m
