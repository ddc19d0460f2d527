"""Compact binary storage of named numpy arrays (magnetic-map samples, raw chunks, track poses).

Format ``lodestone-arrays/1``, byte by byte::

    b"LSA1"                      magic (4 bytes)
    u32 little-endian            length H of the header
    H bytes                      UTF-8 JSON: {"arrays": [{"name", "dtype", "shape"}, ...]}
    rest                         zlib (deflate) of the arrays' C-order bytes, concatenated in
                                 header order

Deterministic (the same arrays give the same bytes), no pickle, little-endian numeric dtypes only,
so any language with zlib and JSON can read it. Decoding checks every size before trusting it.
"""

from __future__ import annotations

import functools
import json
import struct
import zlib
from collections.abc import Mapping

import numpy as np

MAGIC = b"LSA1"
ENCODING = "lodestone-arrays/1"
# Numeric little-endian dtypes only: no objects, no strings, nothing that could hide a pickle.
ALLOWED_DTYPES = frozenset(
    {"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1"}
)
MAX_DECODED_BYTES = 512 * 1024 * 1024
_MAX_NDIM = 4


class ArrayFormatError(ValueError):
    """A blob that is not a valid ``lodestone-arrays/1`` container; the message says why."""


def _dtype_str(a: np.ndarray) -> str:
    dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
    return dt.str


@functools.lru_cache(maxsize=256)
def _head(specs: tuple[tuple[str, str, tuple[int, ...]], ...]) -> bytes:
    """Magic, header length and header for arrays of these (name, dtype, shape): made once
    per layout (live ingest packs two blobs a batch, every one of a few layouts, and the
    JSON was a third of a small blob's packing)."""
    entries = [{"name": n, "dtype": d, "shape": list(sh)} for n, d, sh in specs]
    header = json.dumps({"arrays": entries}, separators=(",", ":"), sort_keys=True).encode()
    return MAGIC + struct.pack("<I", len(header)) + header


def pack_arrays(arrays: Mapping[str, np.ndarray], level: int = 6) -> bytes:
    """Encode named arrays as ``lodestone-arrays/1`` (see the module docstring)."""
    specs = []
    payload = bytearray()
    for name, value in arrays.items():
        a = np.asarray(value)
        dtype = _dtype_str(a)
        if dtype not in ALLOWED_DTYPES:
            raise ArrayFormatError(f"array {name!r}: dtype {a.dtype} is not a numeric type")
        if a.ndim > _MAX_NDIM:
            raise ArrayFormatError(f"array {name!r}: {a.ndim} dimensions, at most {_MAX_NDIM}")
        specs.append((str(name), dtype, tuple(int(n) for n in a.shape)))
        payload += np.ascontiguousarray(a, dtype=np.dtype(dtype)).tobytes()
    return _head(tuple(specs)) + zlib.compress(bytes(payload), level)


def unpack_arrays(blob: bytes) -> dict[str, np.ndarray]:
    """Decode a ``lodestone-arrays/1`` blob; raises :class:`ArrayFormatError` naming the fault."""
    if len(blob) < 8 or blob[:4] != MAGIC:
        raise ArrayFormatError("not a lodestone-arrays/1 blob (bad magic)")
    (hlen,) = struct.unpack("<I", blob[4:8])
    if 8 + hlen > len(blob):
        raise ArrayFormatError("header length runs past the end of the blob")
    try:
        header = json.loads(blob[8 : 8 + hlen])
        entries = header["arrays"]
        specs = [(str(e["name"]), str(e["dtype"]), [int(n) for n in e["shape"]]) for e in entries]
    except (ValueError, KeyError, TypeError) as e:
        raise ArrayFormatError(f"unreadable header: {e}") from None
    sizes = []
    for name, dtype, shape in specs:
        if dtype not in ALLOWED_DTYPES:
            raise ArrayFormatError(f"array {name!r}: dtype {dtype!r} not allowed")
        if len(shape) > _MAX_NDIM or any(n < 0 for n in shape):
            raise ArrayFormatError(f"array {name!r}: bad shape {shape}")
        sizes.append(int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    total = sum(sizes)
    if total > MAX_DECODED_BYTES:
        raise ArrayFormatError(f"arrays would decode to {total} bytes, limit {MAX_DECODED_BYTES}")
    try:
        d = zlib.decompressobj()
        raw = d.decompress(blob[8 + hlen :], total + 1)
    except zlib.error as e:
        raise ArrayFormatError(f"corrupt payload: {e}") from None
    if len(raw) != total or not d.eof:
        raise ArrayFormatError(f"payload is not the {total} bytes the header declares")
    out: dict[str, np.ndarray] = {}
    offset = 0
    for (name, dtype, shape), size in zip(specs, sizes, strict=True):
        out[name] = np.frombuffer(raw, dtype=np.dtype(dtype), count=int(np.prod(shape)),
                                  offset=offset).reshape(shape).copy()
        offset += size
    return out
