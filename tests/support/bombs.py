"""Hostile model bundles written by hand: zips whose stated sizes the test chooses.

``zipfile`` cannot write an entry it did not compress itself, nor state sizes other than
the true ones, and compressing gigabytes of zeros takes seconds. These writers build the
zip's records directly (``fixtures/bad/make_fixtures.py`` and ``benchmarks/bench_fuzz.py``
use them too): a deflate stream of gigabytes of zeros is one compressed block of zeros
repeated, and its CRC-32 is found without the zeros (:func:`crc32_zeros`).
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_LOCAL = struct.Struct("<4s2B4HL2L2H")  # zipfile.structFileHeader
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")  # zipfile.structCentralDir
_END = struct.Struct("<4s4H2LH")  # zipfile.structEndArchive
_DOS_1980 = (0, 33)  # time 00:00:00, date 1980-01-01
_ZEROS = 1 << 20  # bytes of zeros compressed once and repeated


def crc32_zeros(n: int, crc: int = 0) -> int:
    """``zlib.crc32(bytes(n), crc)``, in O(log n) without the n bytes.

    CRC-32 over a zero byte is linear in the register (the pre- and post-inversion aside),
    so n zero bytes are the 32 × 32 matrix of one byte raised to the n-th power over GF(2),
    by squaring; the matrix is kept as its 32 columns.

    >>> crc32_zeros(1000, 12345) == zlib.crc32(bytes(1000), 12345)
    True
    """
    def times(columns: list[int], v: int) -> int:
        out, bit = 0, 0
        while v:
            if v & 1:
                out ^= columns[bit]
            v, bit = v >> 1, bit + 1
        return out

    flip = 0xFFFFFFFF
    power = [zlib.crc32(b"\0", (1 << i) ^ flip) ^ flip for i in range(32)]
    register = crc ^ flip
    while n:
        if n & 1:
            register = times(power, register)
        power = [times(power, column) for column in power]
        n >>= 1
    return register ^ flip


@dataclass
class Entry:
    """One file of a hand-made zip: its compressed parts and what its records state."""

    name: str
    parts: Sequence[bytes | tuple[bytes, int]]  # bytes, or (bytes, times repeated)
    crc: int
    size: int  # uncompressed bytes, as stated in both records
    method: int = 8  # deflate
    compressed: int = field(init=False)

    def __post_init__(self) -> None:
        self.compressed = sum(len(p) if isinstance(p, bytes) else len(p[0]) * p[1]
                              for p in self.parts)

    def chunks(self) -> Iterable[bytes]:
        for part in self.parts:
            if isinstance(part, bytes):
                yield part
            else:
                yield from (part[0] for _ in range(part[1]))


def deflated(data: bytes, name: str) -> Entry:
    """An entry holding ``data``, deflated as zipfile would."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return Entry(name, [c.compress(data) + c.flush()], zlib.crc32(data), len(data))


def zeros_after(head: bytes, zeros: int, name: str) -> Entry:
    """An entry holding ``head`` then ``zeros`` zero bytes: a few KB of deflate per
    megabyte of zeros, written in milliseconds whatever ``zeros`` is."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = c.compress(head) + c.flush(zlib.Z_FULL_FLUSH)
    # after a full flush the compressor starts afresh: one megabyte's block stands for all
    block = c.compress(bytes(_ZEROS)) + c.flush(zlib.Z_FULL_FLUSH)
    count, rest = divmod(zeros, _ZEROS)
    parts: list[bytes | tuple[bytes, int]] = [first, (block, count)] if count else [first]
    parts.append(c.compress(bytes(rest)) + c.flush())
    crc = crc32_zeros(zeros, zlib.crc32(head))
    return Entry(name, parts, crc, len(head) + zeros)


def write_zip(path: Path, entries: Sequence[Entry], directory_size: int | None = None) -> None:
    """A zip of ``entries`` (no zip64: every size under 4 GiB); ``directory_size`` states
    another size of the central directory in the end record than the true one."""
    directory = io.BytesIO()
    with path.open("wb") as out:
        for entry in entries:
            offset = out.tell()
            name = entry.name.encode()
            out.write(_LOCAL.pack(b"PK\x03\x04", 20, 0, 0, entry.method, *_DOS_1980, entry.crc,
                                  entry.compressed, entry.size, len(name), 0) + name)
            for chunk in entry.chunks():
                out.write(chunk)
            directory.write(_CENTRAL.pack(b"PK\x01\x02", 20, 3, 20, 0, 0, entry.method,
                                          *_DOS_1980, entry.crc, entry.compressed, entry.size,
                                          len(name), 0, 0, 0, 0, 0o644 << 16, offset) + name)
        start = out.tell()
        table = directory.getvalue()
        out.write(table)
        size = len(table) if directory_size is None else directory_size
        out.write(_END.pack(b"PK\x05\x06", 0, 0, len(entries), len(entries), size, start, 0))


def npy_header(dtype: str, shape: tuple[int, ...]) -> bytes:
    """The ``.npy`` header ``np.save`` writes for an array of ``dtype`` and ``shape``."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buffer, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buffer.getvalue()


def manifest_entry(name: str, dtype: str, shape: Sequence[int], sha256: str) -> Entry:
    """``manifest.json`` of a bundle with one array ``name`` as recorded."""
    manifest = {"schema_version": 1, "facetrack_version": "0.1.0", "kind": "facetrack-model",
                "arrays": {name: {"sha256": sha256, "dtype": dtype, "shape": list(shape)}}}
    return deflated(json.dumps(manifest).encode(), "manifest.json")


def write_bomb(path: Path, inflated: int, recorded: Sequence[int] | None = None) -> None:
    """A bundle whose one listed array ``bomb`` is a valid ``.npy`` of float64 zeros
    inflating to ``inflated`` bytes or just over (a whole number of float64 values).

    The manifest records its true dtype and shape (or ``recorded``) and the SHA-256 of an
    empty array, as a tampered bundle would: a reader that inflates before it checks holds
    the whole array before it can refuse it.
    """
    n = max(inflated // 8, 1)
    header = npy_header("<f8", (n,))
    shape = [n] if recorded is None else list(recorded)
    sha = hashlib.sha256(b"").hexdigest()
    write_zip(path, [manifest_entry("bomb", "<f8", shape, sha),
                     zeros_after(header, 8 * n, "arrays/bomb.npy")])
