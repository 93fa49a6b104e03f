"""Chosen channels of a one-row ZIP state image, read without holding the image whole.

A state EXR is one scanline (1 × n_frames, :mod:`facetrack_cli.io.states`), so its pixels are
one chunk, which OpenEXR inflates whole and copies into every channel: a reader that wants
a few of the 300 columns of an hour-long take holds all of them, twice. Here the chunk is
inflated a piece at a time (``zlib``: OpenEXR's ZIP is a zlib stream) and only the chosen
channels' bytes are kept.

The layout undone is OpenEXR's ZIP compression of a scanline chunk (``ImfZip.cpp``): the
channels' little-endian values one channel after the other in the header's (alphabetical)
order; the bytes split into those at even offsets then those at odd offsets; each byte
then stored as its difference from the one before plus 128 (mod 256); deflated. A chunk
that deflate did not shrink is stored as it is. Any other file (tiled, several parts or
chunks, other compression or pixel types) is not read here: :func:`read_channels` returns
None, and the caller reads it with OpenEXR.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

_MAGIC = b"\x76\x2f\x31\x01"
#: Version flags of a single-part scanline file: bit 9 tiled, 11 deep, 12 multi-part.
_NOT_SCANLINE = 0x200 | 0x800 | 0x1000
_ZIPS, _ZIP = 2, 3
_FLOAT = 2
#: Bytes inflated at a time (and read from the file at a time).
PIECE = 1 << 20
#: Longest header a state file has room for: far beyond its channel list.
_MAX_HEADER = 1 << 24


class _Unsupported(Exception):
    """Not a file this reader reads (OpenEXR will)."""


def read_channels(
    path: Path, keep: Callable[[str], bool]
) -> tuple[dict[str, np.ndarray], int] | None:
    """The float32 values of the channels of ``path`` for which ``keep(name)`` holds, and
    the image's width; None for a file other than a one-row, one-chunk ZIP scanline image
    of FLOAT channels, or one whose chunk does not inflate to its stated size.

    Returns
    -------
    channels : dict of str to (width,) float32
        In the header's channel order.
    width : int
    """
    try:
        with path.open("rb") as f:
            return _read(f, keep)
    except (_Unsupported, zlib.error, struct.error, ValueError, IndexError, OSError):
        return None  # OpenEXR reads it, or says what is wrong with it


def _read(f: BinaryIO, keep: Callable[[str], bool]) -> tuple[dict[str, np.ndarray], int]:
    magic, version = f.read(4), _int32(f)
    if magic != _MAGIC or version & 0xFF != 2 or version & _NOT_SCANLINE:
        raise _Unsupported
    attributes = _attributes(f)
    channels = _channel_list(attributes["channels"])
    compression = attributes["compression"][0]
    x0, y0, x1, y1 = struct.unpack("<4i", attributes["dataWindow"])
    width = x1 - x0 + 1
    if y1 != y0 or width < 1 or compression not in (_ZIPS, _ZIP) or not channels:
        raise _Unsupported
    if any(kind != _FLOAT or sampling != (1, 1) for kind, sampling in channels.values()):
        raise _Unsupported
    (offset,) = struct.unpack("<Q", f.read(8))  # the one chunk's
    f.seek(offset)
    y, packed = _int32(f), _int32(f)
    names = list(channels)
    size = 4 * width * len(names)  # the chunk's bytes as inflated
    if y != y0 or not 0 < packed <= size:
        raise _Unsupported
    wanted = [j for j, name in enumerate(names) if keep(name)]
    if packed == size:  # stored as it is
        out = {}
        for j in wanted:
            f.seek(offset + 8 + 4 * width * j)
            out[names[j]] = np.frombuffer(_exactly(f, 4 * width), "<f4").astype(np.float32)
        return out, width
    return _inflated(f, packed, width, names, wanted), width


def _inflated(f: BinaryIO, packed: int, width: int, names: list[str],
              wanted: list[int]) -> dict[str, np.ndarray]:
    """Undo the predictor and the split of even and odd bytes piece by piece, keeping the
    bytes of channels ``wanted``: channel j's even bytes are those at 2·width·j onwards in
    the first half, its odd bytes the same offsets in the second."""
    half = 2 * width * len(names)
    span = 2 * width  # each channel's bytes in each half
    parts = {j: np.empty((2, span), np.uint8) for j in wanted}
    position, carry = 0, np.uint8(128)  # the first byte is stored as it is
    for piece in _pieces(f, packed):
        # byte i is byte i-1 plus (stored - 128), mod 256: a running sum that wraps
        decoded = np.cumsum(np.frombuffer(piece, np.uint8) ^ np.uint8(128), dtype=np.uint8)
        decoded += carry
        carry = decoded[-1]
        end = position + len(decoded)
        if end > 2 * half:
            raise _Unsupported
        for j, part in parts.items():
            for side in (0, 1):
                start = side * half + span * j
                lo, hi = max(start, position), min(start + span, end)
                if lo < hi:
                    part[side, lo - start:hi - start] = decoded[lo - position:hi - position]
        position = end
    if position != 2 * half:
        raise _Unsupported
    out = {}
    for j in wanted:  # each channel's bytes let go of once its values are made
        part = parts.pop(j)
        values = np.empty(4 * width, np.uint8)
        values[0::2], values[1::2] = part
        out[names[j]] = values.view("<f4").astype(np.float32, copy=False)
    return out


def _pieces(f: BinaryIO, packed: int) -> Iterator[bytes]:
    """The ``packed`` bytes of a zlib stream at ``f``'s position, inflated, at most
    :data:`PIECE` bytes a piece (but the last)."""
    inflate = zlib.decompressobj()
    left = packed
    while left:
        data = _exactly(f, min(PIECE, left))
        left -= len(data)
        while data:
            piece = inflate.decompress(data, PIECE)
            data = inflate.unconsumed_tail
            if piece:
                yield piece
    if tail := inflate.flush():
        yield tail
    if not inflate.eof:
        raise _Unsupported


def _int32(f: BinaryIO) -> int:
    (value,) = struct.unpack("<i", _exactly(f, 4))
    return int(value)


def _exactly(f: BinaryIO, n: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise _Unsupported
    return data


def _name(f: BinaryIO) -> str:
    """A null-terminated name (at most 255 bytes, OpenEXR's long names)."""
    out = bytearray()
    while (byte := _exactly(f, 1)) != b"\0":
        out += byte
        if len(out) > 255:
            raise _Unsupported
    return out.decode()


def _attributes(f: BinaryIO) -> dict[str, bytes]:
    """The header's attributes as raw values, by name."""
    out: dict[str, bytes] = {}
    total = 0
    while name := _name(f):
        _name(f)  # the type, known from the name for the attributes read here
        size = _int32(f)
        total += size
        if size < 0 or total > _MAX_HEADER:
            raise _Unsupported
        out[name] = _exactly(f, size)
    if not {"channels", "compression", "dataWindow"} <= out.keys():
        raise _Unsupported
    return out


def _channel_list(value: bytes) -> dict[str, tuple[int, tuple[int, int]]]:
    """``chlist``: name, pixel type and sampling of each channel, in the file's order."""
    out = {}
    at = 0
    while value[at] != 0:
        end = value.index(b"\0", at)
        name = value[at:end].decode()
        kind, _, x, y = struct.unpack_from("<iB3xii", value, end + 1)
        out[name] = (kind, (x, y))
        at = end + 1 + 16
    return out
