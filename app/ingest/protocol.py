"""The device wire protocol, version 1 (docs/protocol.md): messages, codecs and validation.

Pure functions, no I/O: ``decode_text`` (a JSON message), ``decode_binary`` (a binary batch),
``encode_batch_json`` / ``encode_batch_binary`` (what a client sends), ``check_continuity``
(a batch against the one before it). Every refusal is a :class:`ProtocolError` carrying a stable
``code``, the ``field`` at fault and a ``msg`` for a person; ``error_message`` makes the wire form.

Units on the wire are the project's SI units (s, m/s², rad/s, µT); nothing is converted here.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.ingest import fastcheck
from estimator.types import Samples
from maps.formats.recording import MAX_ACCEL_MPS2, MAX_GYRO_RADPS, MAX_MAG_UT

PROTOCOL_VERSION = 1
BINARY_MAGIC = b"LSB1"
BINARY_HEADER = struct.Struct("<4sBBHII")  # magic, version, flags, reserved, seq, count
FLAG_FLOAT64 = 0x01
FLAG_MAG = 0x02
FLAG_MTS = 0x04
KNOWN_FLAGS = FLAG_FLOAT64 | FLAG_MAG | FLAG_MTS

MAX_MESSAGE_BYTES = 512 * 1024  # either encoding; bigger is refused with code too_large
MAX_BATCH_SAMPLES = 2000  # 10 s at 200 Hz
MAX_SEQ = 2**31 - 1  # sequence numbers are 0 .. 2^31 - 1 (a 32-bit column)
MAX_ABS_TIME_S = 1e9  # device time beyond ±31 years is no clock
MAX_RATE_HZ = 5000.0
MAX_ID = 2**31 - 1
MAX_HELLO_BYTES = 16 * 1024

# Error codes (docs/protocol.md lists them with what the device should do).
MALFORMED_JSON = "malformed_json"
MALFORMED_BINARY = "malformed_binary"
UNKNOWN_TYPE = "unknown_type"
UNKNOWN_FIELD = "unknown_field"
MISSING = "missing"
WRONG_TYPE = "wrong_type"
WRONG_SHAPE = "wrong_shape"
NOT_FINITE = "not_finite"
OUT_OF_RANGE = "out_of_range"
NON_MONOTONIC_TIME = "non_monotonic_time"
TOO_LARGE = "too_large"
RATE_LIMITED = "rate_limited"
UNSUPPORTED_VERSION = "unsupported_version"


class ProtocolError(Exception):
    """A message refused: ``code`` (stable), ``field`` (where), ``msg`` (why, for a person)."""

    def __init__(self, code: str, field: str, msg: str, **extra: Any) -> None:
        super().__init__(f"{field}: {msg} ({code})")
        self.code = code
        self.field = field
        self.msg = msg
        self.extra = extra


def error_message(e: ProtocolError, seq: int | None = None) -> dict[str, Any]:
    """The wire form of an error: ``{"type": "error", "code", "field", "msg", "seq"?, ...}``."""
    out: dict[str, Any] = {"type": "error", "code": e.code, "field": e.field, "msg": e.msg}
    if seq is not None:
        out["seq"] = seq
    out.update(e.extra)
    return out


# --------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Batch:
    """A batch of samples with its sequence number. ``samples.mag_ut`` / ``mts_ut`` are None when
    the batch carries no such group, else arrays with NaN rows where no sample fell."""

    seq: int
    samples: Samples
    # The binary message it was decoded from, if any: what the server hands its helper processes
    # (app.ingest.pipes), one bytes object instead of five pickled arrays.
    wire: bytes | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class StartSession:
    floor_id: int
    building_id: int | None = None
    destination_node_id: int | None = None
    kind: str = "navigation"


@dataclass(frozen=True)
class Hello:
    protocol: int
    rates_hz: dict[str, float]
    token: str | None = None
    device: dict[str, Any] = field(default_factory=dict)
    mts_baseline_m: float | None = None
    resume_session_id: int | None = None
    start: StartSession | None = None
    # The estimator's frame placed on the floor: floor xy = Rz(yaw_rad) · estimator xy + origin_m
    frame_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_yaw_rad: float = 0.0
    frame_given: bool = False  # whether the hello had a frame (else the start is unknown)

    def meta(self) -> dict[str, Any]:
        """What the session stores of the hello (never the token)."""
        return {
            "protocol": self.protocol,
            "device": self.device,
            "rates_hz": self.rates_hz,
            "mts_baseline_m": self.mts_baseline_m,
            "frame": {"origin_m": list(self.frame_origin_m), "yaw_rad": self.frame_yaw_rad},
            "frame_given": self.frame_given,
        }


@dataclass(frozen=True)
class Control:
    """``pause``, ``resume``, ``end``, ``ping`` or ``repeat`` (say the instruction again)."""

    type: str


Message = Hello | Batch | Control
CONTROL_TYPES = ("pause", "resume", "end", "ping", "repeat")


# --------------------------------------------------------------------------------- helpers
def _refuse_constant(name: str) -> Any:
    raise ProtocolError(NOT_FINITE, "message", f"{name} is not JSON: send finite numbers only")


def _is_number(v: Any) -> bool:
    return type(v) is float or type(v) is int


def _number(obj: dict[str, Any], key: str, where: str, *, required: bool = True,
            lo: float = -math.inf, hi: float = math.inf) -> float | None:  # fmt: skip
    if key not in obj or obj[key] is None:
        if required:
            raise ProtocolError(MISSING, f"{where}{key}", "required")
        return None
    v = obj[key]
    if not _is_number(v):
        raise ProtocolError(WRONG_TYPE, f"{where}{key}", f"must be a number, got {_jtype(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise ProtocolError(OUT_OF_RANGE, f"{where}{key}", "number too large") from None
    if not lo <= f <= hi:
        raise ProtocolError(OUT_OF_RANGE, f"{where}{key}", f"must be within [{lo:g}, {hi:g}]")
    return f


def _int(obj: dict[str, Any], key: str, where: str, *, required: bool = True, lo: int = 0,
         hi: int = MAX_ID) -> int | None:  # fmt: skip
    if key not in obj or obj[key] is None:
        if required:
            raise ProtocolError(MISSING, f"{where}{key}", "required")
        return None
    v = obj[key]
    if type(v) is not int:
        raise ProtocolError(WRONG_TYPE, f"{where}{key}", f"must be an integer, got {_jtype(v)}")
    if not lo <= v <= hi:
        raise ProtocolError(OUT_OF_RANGE, f"{where}{key}", f"must be within [{lo}, {hi}]")
    return v


def _jtype(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "an object"
    return "a number"


def _object(v: Any, where: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ProtocolError(WRONG_TYPE, where or "message", f"must be an object, got {_jtype(v)}")
    return v


def _only(obj: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    for k in obj:
        if k not in allowed:
            raise ProtocolError(
                UNKNOWN_FIELD, f"{where}{k}", "unknown field (refused, not ignored)"
            )


# --------------------------------------------------------------------------------- decoding
def decode_text(text: str | bytes) -> Message:
    """One JSON message (hello, batch or control), strictly validated."""
    if len(text) > MAX_MESSAGE_BYTES:
        raise ProtocolError(TOO_LARGE, "message",
                            f"{len(text)} bytes; at most {MAX_MESSAGE_BYTES}")  # fmt: skip
    try:
        obj = json.loads(text, parse_constant=_refuse_constant)
    except ProtocolError:
        raise
    except RecursionError:
        raise ProtocolError(MALFORMED_JSON, "message", "nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ProtocolError(MALFORMED_JSON, "message", f"not valid JSON: {e}") from None
    obj = _object(obj, "message")
    kind = obj.get("type")
    if kind is None:
        raise ProtocolError(MISSING, "type", "every message has a type")
    if kind == "batch":
        return _decode_json_batch(obj)
    if kind == "hello":
        if len(text) > MAX_HELLO_BYTES:
            raise ProtocolError(TOO_LARGE, "message", f"a hello is at most {MAX_HELLO_BYTES} bytes")
        return _decode_hello(obj)
    if kind in CONTROL_TYPES:
        _only(obj, ("type",), "")
        return Control(str(kind))
    raise ProtocolError(UNKNOWN_TYPE, "type", f"unknown message type {str(kind)[:40]!r}")


def _decode_hello(obj: dict[str, Any]) -> Hello:
    _only(obj, ("type", "protocol", "token", "device", "rates_hz", "mts_baseline_m", "session",
                "frame"), "")  # fmt: skip
    protocol = _int(obj, "protocol", "", lo=0, hi=1000)
    if protocol != PROTOCOL_VERSION:
        raise ProtocolError(UNSUPPORTED_VERSION, "protocol",
                            f"this server speaks protocol {PROTOCOL_VERSION}")  # fmt: skip
    token = obj.get("token")
    if token is not None and (not isinstance(token, str) or not 0 < len(token) <= 200):
        raise ProtocolError(WRONG_TYPE, "token", "must be a string of 1 to 200 characters")
    device = _object(obj.get("device", {}), "device")
    for k, v in device.items():
        if not isinstance(v, str | int | float | bool) or (isinstance(v, str) and len(v) > 200):
            raise ProtocolError(WRONG_TYPE, f"device.{k}", "must be a string (≤ 200) or a number")
        if isinstance(v, float) and not math.isfinite(v):
            raise ProtocolError(NOT_FINITE, f"device.{k}", "must be finite")
    rates = _object(obj.get("rates_hz"), "rates_hz") if "rates_hz" in obj else None
    if rates is None:
        raise ProtocolError(MISSING, "rates_hz", 'required: {"imu": Hz, "mag"?, "mts"?}')
    _only(rates, ("imu", "mag", "mts"), "rates_hz.")
    rates_hz: dict[str, float] = {}
    for k in ("imu", "mag", "mts"):
        v = _number(rates, k, "rates_hz.", required=k == "imu", lo=0.0, hi=MAX_RATE_HZ)
        if v is not None:
            if v <= 0:
                raise ProtocolError(OUT_OF_RANGE, f"rates_hz.{k}", "must be positive")
            rates_hz[k] = v
    baseline = _number(obj, "mts_baseline_m", "", required=False, lo=0.0, hi=1.0)
    if baseline is not None and baseline <= 0:
        raise ProtocolError(OUT_OF_RANGE, "mts_baseline_m", "must be positive (metres)")
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw = 0.0
    if "frame" in obj:
        fr = _object(obj["frame"], "frame")
        _only(fr, ("origin_m", "yaw_rad"), "frame.")
        o = fr.get("origin_m", [0.0, 0.0, 0.0])
        if not isinstance(o, list) or len(o) not in (2, 3) or not all(_is_number(x) for x in o):
            raise ProtocolError(WRONG_TYPE, "frame.origin_m", "must be [x, y] or [x, y, z] in m")
        if not all(abs(float(x)) <= 1e6 for x in o):
            raise ProtocolError(OUT_OF_RANGE, "frame.origin_m", "must be within ±1e6 m")
        origin = (float(o[0]), float(o[1]), float(o[2]) if len(o) == 3 else 0.0)
        yaw = _number(fr, "yaw_rad", "frame.", required=False, lo=-100.0, hi=100.0) or 0.0
    sess = _object(obj.get("session"), "session") if "session" in obj else None
    if sess is None:
        raise ProtocolError(MISSING, "session", 'required: {"resume": id} or {"start": {...}}')
    _only(sess, ("resume", "start"), "session.")
    if ("resume" in sess) == ("start" in sess):
        raise ProtocolError(MISSING, "session", "give exactly one of resume and start")
    resume = _int(sess, "resume", "session.", required=False, lo=1)
    start = None
    if "start" in sess:
        st = _object(sess["start"], "session.start")
        _only(st, ("floor_id", "building_id", "destination_node_id", "kind"), "session.start.")
        kind = st.get("kind", "navigation")
        if kind not in ("navigation", "survey"):
            raise ProtocolError(OUT_OF_RANGE, "session.start.kind", "navigation or survey")
        floor_id = _int(st, "floor_id", "session.start.", lo=1)
        assert floor_id is not None
        start = StartSession(
            floor_id=floor_id,
            building_id=_int(st, "building_id", "session.start.", required=False, lo=1),
            destination_node_id=_int(
                st, "destination_node_id", "session.start.", required=False, lo=1
            ),  # fmt: skip
            kind=str(kind),
        )
    assert protocol is not None
    return Hello(protocol, rates_hz, token, dict(device), baseline, resume, start, origin, yaw,
                 "frame" in obj)  # fmt: skip


def _matrix(obj: dict[str, Any], key: str, n: int, width: int | None, nullable: bool) \
        -> NDArray[np.float64]:  # fmt: skip
    """A JSON array of n rows (numbers, or arrays of ``width`` numbers; null rows if
    ``nullable``) as float64, NaN for null rows."""
    v = obj[key]
    if not isinstance(v, list):
        raise ProtocolError(WRONG_TYPE, key, f"must be an array, got {_jtype(v)}")
    if len(v) != n:
        raise ProtocolError(WRONG_SHAPE, key, f"has {len(v)} rows; t_s has {n}")
    if width is None:
        for i, x in enumerate(v):
            if not _is_number(x):
                raise ProtocolError(WRONG_TYPE, f"{key}[{i}]", f"must be a number, got {_jtype(x)}")
        try:
            return np.array(v, dtype=np.float64)
        except OverflowError:
            raise ProtocolError(OUT_OF_RANGE, key, "number too large") from None
    out = np.full((n, width), np.nan)
    for i, row in enumerate(v):
        if row is None and nullable:
            continue
        if not isinstance(row, list) or len(row) != width:
            what = "an array of" if not isinstance(row, list) else f"{len(row)} values, want"
            raise ProtocolError(WRONG_SHAPE if isinstance(row, list) else WRONG_TYPE,
                                f"{key}[{i}]", f"{what} {width} numbers"
                                + (" or null" if nullable else ""))  # fmt: skip
        for j, x in enumerate(row):
            if not _is_number(x):
                raise ProtocolError(WRONG_TYPE, f"{key}[{i}][{j}]",
                                    f"must be a number, got {_jtype(x)}")  # fmt: skip
        try:
            out[i] = row
        except OverflowError:
            raise ProtocolError(OUT_OF_RANGE, f"{key}[{i}]", "number too large") from None
    return out


def _decode_json_batch(obj: dict[str, Any]) -> Batch:
    _only(obj, ("type", "seq", "t_s", "accel_mps2", "gyro_radps", "mag_ut", "mts_ut"), "")
    seq = _int(obj, "seq", "", lo=0, hi=MAX_SEQ)
    assert seq is not None
    for k in ("t_s", "accel_mps2", "gyro_radps"):
        if k not in obj:
            raise ProtocolError(MISSING, k, "required")
    t = obj["t_s"]
    if not isinstance(t, list):
        raise ProtocolError(WRONG_TYPE, "t_s", f"must be an array, got {_jtype(t)}")
    n = len(t)
    _check_count(n)
    t_s = _matrix(obj, "t_s", n, None, False)
    acc = _matrix(obj, "accel_mps2", n, 3, False)
    gyr = _matrix(obj, "gyro_radps", n, 3, False)
    mag = _matrix(obj, "mag_ut", n, 3, True) if obj.get("mag_ut") is not None else None
    mts = None
    if obj.get("mts_ut") is not None:
        v = obj["mts_ut"]
        if not isinstance(v, list):
            raise ProtocolError(WRONG_TYPE, "mts_ut", f"must be an array, got {_jtype(v)}")
        if len(v) != n:
            raise ProtocolError(WRONG_SHAPE, "mts_ut", f"has {len(v)} rows; t_s has {n}")
        flat: list[list[Any] | None] = []
        for i, row in enumerate(v):
            if row is None:
                flat.append(None)
                continue
            if not isinstance(row, list) or len(row) != 4:
                raise ProtocolError(WRONG_SHAPE, f"mts_ut[{i}]",
                                    "must be 4 magnetometers [[x, y, z] × 4] or null")  # fmt: skip
            cells: list[Any] = []
            for m, b in enumerate(row):
                if not isinstance(b, list) or len(b) != 3:
                    raise ProtocolError(WRONG_SHAPE, f"mts_ut[{i}][{m}]", "must be [x, y, z]")
                cells.extend(b)
            flat.append(cells)
        mts = _matrix({"mts_ut": flat}, "mts_ut", n, 12, True).reshape(n, 4, 3)
    samples = Samples(t_s, acc, gyr, mag, mts)
    check_samples(samples)
    return Batch(seq, samples)


def _check_count(n: int) -> None:
    if n == 0:
        raise ProtocolError(WRONG_SHAPE, "t_s", "a batch has at least one sample")
    if n > MAX_BATCH_SAMPLES:
        raise ProtocolError(TOO_LARGE, "t_s", f"{n} samples; at most {MAX_BATCH_SAMPLES} a batch")


def decode_binary(data: bytes) -> Batch:
    """One binary batch (docs/protocol.md, "Binary batch"), strictly validated."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(TOO_LARGE, "message", f"{len(data)} bytes; at most {MAX_MESSAGE_BYTES}")
    if len(data) < BINARY_HEADER.size:
        raise ProtocolError(
            MALFORMED_BINARY,
            "header",
            f"{len(data)} bytes; the header alone is {BINARY_HEADER.size}",
        )
    magic, version, flags, reserved, seq, n = BINARY_HEADER.unpack_from(data)
    if magic != BINARY_MAGIC:
        raise ProtocolError(MALFORMED_BINARY, "magic", f"{magic!r}, want {BINARY_MAGIC!r}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(UNSUPPORTED_VERSION, "version", f"{version}, want {PROTOCOL_VERSION}")
    if flags & ~KNOWN_FLAGS:
        raise ProtocolError(MALFORMED_BINARY, "flags", f"unknown flag bits 0x{flags:02x}")
    if reserved != 0:
        raise ProtocolError(MALFORMED_BINARY, "reserved", "must be 0")
    if seq > MAX_SEQ:
        raise ProtocolError(OUT_OF_RANGE, "seq", f"must be within [0, {MAX_SEQ}]")
    _check_count(n)
    fast = fastcheck.decode(data, n, float64=bool(flags & FLAG_FLOAT64),
                            has_mag=bool(flags & FLAG_MAG), has_mts=bool(flags & FLAG_MTS),
                            max_t=MAX_ABS_TIME_S, max_acc=MAX_ACCEL_MPS2,
                            max_gyr=MAX_GYRO_RADPS, max_mag=MAX_MAG_UT)  # fmt: skip
    if fast is not None:  # the common case, in one compiled pass; else the code below names it
        return Batch(int(seq), Samples(*fast), bytes(data))
    return _decode_binary_body(data, int(seq), n, flags)


def _decode_binary_body(data: bytes, seq: int, n: int, flags: int) -> Batch:
    """The arrays after the header, read and checked with numpy: raises naming what is wrong."""
    fdt = np.dtype("<f8") if flags & FLAG_FLOAT64 else np.dtype("<f4")
    pos = BINARY_HEADER.size
    bitmap_len = (n + 7) // 8

    def take(count: int, dtype: np.dtype[Any], what: str) -> NDArray[Any]:
        nonlocal pos
        size = count * dtype.itemsize
        if pos + size > len(data):
            raise ProtocolError(MALFORMED_BINARY, what,
                                f"message ends at byte {len(data)}; {what} needs bytes "
                                f"{pos}..{pos + size}")  # fmt: skip
        out = np.frombuffer(data, dtype=dtype, count=count, offset=pos)
        pos += size
        return out

    t_s = take(n, np.dtype("<f8"), "t_s").astype(np.float64)
    acc = take(n * 3, fdt, "accel_mps2").astype(np.float64).reshape(n, 3)
    gyr = take(n * 3, fdt, "gyro_radps").astype(np.float64).reshape(n, 3)

    def group(width: int, what: str) -> NDArray[np.float64]:
        bits = take(bitmap_len, np.dtype("u1"), f"{what} bitmap")
        present = np.unpackbits(bits, bitorder="little")
        if present[n:].any():
            raise ProtocolError(MALFORMED_BINARY, f"{what} bitmap", "bits beyond count must be 0")
        rows = np.flatnonzero(present[:n])
        vals = take(rows.size * width, fdt, what).astype(np.float64).reshape(rows.size, width)
        out = np.full((n, width), np.nan)
        out[rows] = vals
        return out

    mag = group(3, "mag_ut") if flags & FLAG_MAG else None
    mts = group(12, "mts_ut").reshape(n, 4, 3) if flags & FLAG_MTS else None
    if pos != len(data):
        raise ProtocolError(MALFORMED_BINARY, "message",
                            f"{len(data) - pos} bytes after the last array (length {len(data)}, "
                            f"layout says {pos})")  # fmt: skip
    samples = Samples(t_s, acc, gyr, mag, mts)
    check_samples(samples)
    return Batch(int(seq), samples, bytes(data))


# --------------------------------------------------------------------------------- validation
def _first_bad(mask: NDArray[np.bool_]) -> tuple[int, ...]:
    return tuple(int(v[0]) for v in np.nonzero(mask))


def _index(name: str, idx: tuple[int, ...]) -> str:
    return name + "".join(f"[{i}]" for i in idx)


def check_samples(s: Samples) -> None:
    """Finite numbers, time strictly increasing, magnitudes a foot sensor can produce.

    In the optional groups a row is either all NaN (no sample there) or all finite.
    """
    if fastcheck.valid(s.t_s, s.accel_mps2, s.gyro_radps, s.mag_ut, s.mts_ut,
                       max_t=MAX_ABS_TIME_S, max_acc=MAX_ACCEL_MPS2, max_gyr=MAX_GYRO_RADPS,
                       max_mag=MAX_MAG_UT):  # fmt: skip
        return  # the common case, in one compiled pass
    explain_samples(s)


def explain_samples(s: Samples) -> None:
    """The checks of :func:`check_samples` one by one: raises naming the first problem."""
    t = s.t_s
    if not np.isfinite(t).all():
        raise ProtocolError(NOT_FINITE, _index("t_s", _first_bad(~np.isfinite(t))), "not finite")
    if (np.abs(t) > MAX_ABS_TIME_S).any():
        raise ProtocolError(OUT_OF_RANGE, _index("t_s", _first_bad(np.abs(t) > MAX_ABS_TIME_S)),
                            f"device time beyond ±{MAX_ABS_TIME_S:g} s")  # fmt: skip
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        raise ProtocolError(NON_MONOTONIC_TIME, f"t_s[{i}]",
                            f"time must increase: {t[i - 1]!r} then {t[i]!r}")  # fmt: skip
    for name, arr, limit, unit, optional in (
        ("accel_mps2", s.accel_mps2, MAX_ACCEL_MPS2, "m/s²", False),
        ("gyro_radps", s.gyro_radps, MAX_GYRO_RADPS, "rad/s", False),
        ("mag_ut", s.mag_ut, MAX_MAG_UT, "µT", True),
        ("mts_ut", s.mts_ut, MAX_MAG_UT, "µT", True),
    ):
        if arr is None:
            continue
        flat = arr.reshape(arr.shape[0], -1)
        if optional:
            nan = np.isnan(flat)
            partial = nan.any(axis=1) & ~nan.all(axis=1)
            if partial.any():
                i = int(np.flatnonzero(partial)[0])
                raise ProtocolError(
                    NOT_FINITE,
                    f"{name}[{i}]",
                    "a row is all numbers or absent (null), never partly NaN",
                )
            bad = ~np.isfinite(flat) & ~nan
        else:
            bad = ~np.isfinite(flat)
        if bad.any():
            raise ProtocolError(NOT_FINITE, _index(name, _unflat(arr, _first_bad(bad))),
                                "not finite")  # fmt: skip
        over = np.abs(np.nan_to_num(flat)) > limit
        if over.any():
            idx = _first_bad(over)
            raise ProtocolError(
                OUT_OF_RANGE,
                _index(name, _unflat(arr, idx)),
                f"{flat[idx]:g} beyond ±{limit:g} {unit}: wrong unit?",
            )


def _unflat(arr: NDArray[Any], idx: tuple[int, ...]) -> tuple[int, ...]:
    if arr.ndim == 3:
        i, j = idx
        return (i, j // 3, j % 3)
    return idx


def check_continuity(batch: Batch, last_t_s: float | None) -> None:
    """The batch's first sample must come after the last sample of the batch before it."""
    if last_t_s is not None and not batch.samples.t_s[0] > last_t_s:
        raise ProtocolError(NON_MONOTONIC_TIME, "t_s[0]",
                            f"{batch.samples.t_s[0]!r} is not after the previous batch's last "
                            f"sample {last_t_s!r}")  # fmt: skip


# --------------------------------------------------------------------------------- encoding
def _rows(arr: NDArray[np.float64] | None) -> list[Any] | None:
    if arr is None:
        return None
    flat = arr.reshape(arr.shape[0], -1)
    absent_rows = np.asarray(np.isnan(flat).all(axis=1), dtype=np.bool_)
    absent = [bool(v) for v in absent_rows]
    rows: list[Any] = arr.tolist()
    return [None if a else r for a, r in zip(absent, rows, strict=True)]


def batch_json_object(batch: Batch) -> dict[str, Any]:
    s = batch.samples
    out: dict[str, Any] = {
        "type": "batch",
        "seq": batch.seq,
        "t_s": s.t_s.tolist(),
        "accel_mps2": s.accel_mps2.tolist(),
        "gyro_radps": s.gyro_radps.tolist(),
    }
    if s.mag_ut is not None:
        out["mag_ut"] = _rows(s.mag_ut)
    if s.mts_ut is not None:
        out["mts_ut"] = _rows(s.mts_ut)
    return out


def encode_batch_json(batch: Batch) -> str:
    """The JSON form (floats as shortest repr: they round-trip exactly)."""
    return json.dumps(batch_json_object(batch), separators=(",", ":"), allow_nan=False)


def encode_batch_binary(batch: Batch, float64: bool = False) -> bytes:
    """The binary form; ``float64=False`` rounds the sensor arrays to float32 (time stays f64)."""
    s = batch.samples
    n = len(s)
    flags = (FLAG_FLOAT64 if float64 else 0) | (FLAG_MAG if s.mag_ut is not None else 0) \
        | (FLAG_MTS if s.mts_ut is not None else 0)  # fmt: skip
    fdt = "<f8" if float64 else "<f4"
    parts = [
        BINARY_HEADER.pack(BINARY_MAGIC, PROTOCOL_VERSION, flags, 0, batch.seq, n),
        np.ascontiguousarray(s.t_s, dtype="<f8").tobytes(),
        np.ascontiguousarray(s.accel_mps2, dtype=fdt).tobytes(),
        np.ascontiguousarray(s.gyro_radps, dtype=fdt).tobytes(),
    ]
    for arr in (s.mag_ut, s.mts_ut):
        if arr is None:
            continue
        flat = arr.reshape(n, -1)
        present = ~np.isnan(flat).all(axis=1)
        parts.append(np.packbits(present.astype(np.uint8), bitorder="little").tobytes())
        parts.append(np.ascontiguousarray(flat[present], dtype=fdt).tobytes())
    return b"".join(parts)


# --------------------------------------------------------------------------------- storage form
def batch_arrays(samples: Samples) -> dict[str, NDArray[np.float64]]:
    """The arrays stored in a raw chunk (``lodestone-arrays/1``), float64, NaN where absent."""
    out = {"t_s": samples.t_s, "accel_mps2": samples.accel_mps2, "gyro_radps": samples.gyro_radps}
    if samples.mag_ut is not None:
        out["mag_ut"] = samples.mag_ut
    if samples.mts_ut is not None:
        out["mts_ut"] = samples.mts_ut
    return {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in out.items()}


def samples_from_arrays(arrays: dict[str, NDArray[Any]]) -> Samples:
    """The inverse of :func:`batch_arrays`."""
    return Samples(
        np.asarray(arrays["t_s"], dtype=np.float64),
        np.asarray(arrays["accel_mps2"], dtype=np.float64),
        np.asarray(arrays["gyro_radps"], dtype=np.float64),
        np.asarray(arrays["mag_ut"], dtype=np.float64) if "mag_ut" in arrays else None,
        np.asarray(arrays["mts_ut"], dtype=np.float64) if "mts_ut" in arrays else None,
    )


def warm_up() -> None:
    """Load the compiled checks (app.ingest.fastcheck, numba's cache) by decoding a small
    binary and a JSON batch: the server calls this at start-up, on a thread, so that the first
    batch after a start does not compile or load them on the event loop (which holds every
    connection for as long: seconds, minutes on a loaded machine with a stale cache)."""
    n = 2
    t = np.array([0.0, 0.005])
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    gyr = np.zeros((n, 3))
    s = Samples(t, acc, gyr, np.tile([20.0, 0.0, -40.0], (n, 1)), np.full((n, 4, 3), 30.0))
    for float64 in (True, False):
        decode_binary(encode_batch_binary(Batch(0, s), float64=float64))
    decode_text(encode_batch_json(Batch(0, s)))
