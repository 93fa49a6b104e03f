"""A one-row ZIP state image, written and read a channel at a time, never held whole.

A state EXR is one scanline (1 × n_frames, :mod:`facetrack_cli.io.states`), so its pixels are
one chunk, which OpenEXR inflates whole and copies into every channel: a reader that wants
a few of the 300 columns of an hour-long take holds all of them, twice. Here the chunk is
inflated a piece at a time (``zlib``: OpenEXR's ZIP is a zlib stream) and only the chosen
channels' bytes are kept. :func:`write_row_image` writes such an image one channel at a
time (twice: the even bytes, then the odd), deflating as it goes, so that the writer of an
hour-long take holds one column, not the table and OpenEXR's copy of it.

The layout undone is OpenEXR's ZIP compression of a scanline chunk (``ImfZip.cpp``): the
channels' little-endian values one channel after the other in the header's (alphabetical)
order; the bytes split into those at even offsets then those at odd offsets; each byte
then stored as its difference from the one before plus 128 (mod 256); deflated. A chunk
that deflate did not shrink is stored as it is. Any other file (tiled, several parts or
chunks, other compression or pixel types) is not read here: :func:`read_channels` returns
None, and the caller reads it with OpenEXR.

The header is OpenEXR's: its attributes in name order, each ``name\\0type\\0`` then the
value's size and bytes, a zero byte, then the chunk's offset; the file layout is the
OpenEXR file format's (openexr.com, "OpenEXR File Layout"). The tests check the header's
bytes against OpenEXR's own writer and the pixels through OpenEXR's reader.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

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
#: zlib's level for the pixels: OpenEXR's default ZIP level.
LEVEL = 4
#: Names longer than this set the file's long-names flag (bit 10 of the version field).
_SHORT_NAME = 31
_LONG_NAMES = 0x400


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


def attribute(value: Any) -> tuple[str, bytes]:
    """An attribute value as OpenEXR's Python binding stores it: its type name and bytes.

    ``str`` → ``string``; a list of ``str`` → ``stringvector``; a float64 array of 1, 2
    or 3 values → ``double``, ``v2d``, ``v3d``; a float32 array of 2 or 3 → ``v2f``,
    ``v3f``, of any other length → ``floatvector``.

    Raises
    ------
    ValueError
        A value of another kind (OpenEXR has no type for a float64 array of 4 or more).

    Examples
    --------
    >>> attribute("v.mp4")
    ('string', b'v.mp4')
    >>> attribute(np.array([30.0]))
    ('double', b'\\x00\\x00\\x00\\x00\\x00\\x00>@')
    """
    if isinstance(value, str):
        return "string", value.encode()
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return "stringvector", b"".join(
            struct.pack("<i", len(b)) + b for b in (v.encode() for v in value))
    if isinstance(value, np.ndarray) and value.ndim == 1:
        if value.dtype == np.float64 and 1 <= value.size <= 3:
            kind = ("double", "v2d", "v3d")[value.size - 1]
            return kind, value.astype("<f8").tobytes()
        if value.dtype == np.float32 and value.size:
            kind = {2: "v2f", 3: "v3f"}.get(value.size, "floatvector")
            return kind, value.astype("<f4").tobytes()
    raise ValueError(f"OpenEXR has no attribute type for {type(value).__name__} {value!r}")


def write_row_image(
    f: BinaryIO,
    attributes: Mapping[str, tuple[str, bytes]],
    names: Sequence[str],
    column: Callable[[str], np.ndarray],
    width: int,
) -> None:
    """Write a 1 × ``width`` ZIP scanline image of FLOAT channels ``names`` to ``f`` (a file
    open for writing and reading, at its start), reading each channel as ``column(name)``
    (``width`` values, cast to float32) when it is needed: twice, never two at once (and
    a third time for the rare image that deflate does not shrink, stored as it is).

    ``attributes`` are the header's own (type name and bytes, as :func:`attribute` makes
    them), without ``channels``, ``compression``, ``dataWindow``, ``displayWindow``,
    ``lineOrder``, ``pixelAspectRatio``, ``screenWindowCenter`` and
    ``screenWindowWidth``, which this writes as OpenEXR does.
    """
    if width < 1 or not names:
        raise ValueError("an image needs a channel and a pixel")
    order = sorted(names)  # OpenEXR keeps channels in name order
    window = struct.pack("<4i", 0, 0, width - 1, 0)
    header = {
        **attributes,
        "channels": ("chlist", b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", _FLOAT, 0, 1, 1)
                                        for n in order) + b"\0"),
        "compression": ("compression", bytes([_ZIP])),
        "dataWindow": ("box2i", window),
        "displayWindow": ("box2i", window),
        "lineOrder": ("lineOrder", b"\0"),
        "pixelAspectRatio": ("float", struct.pack("<f", 1.0)),
        "screenWindowCenter": ("v2f", struct.pack("<2f", 0.0, 0.0)),
        "screenWindowWidth": ("float", struct.pack("<f", 1.0)),
    }
    long_names = any(len(n) > _SHORT_NAME for n in (*header, *order)) or any(
        len(kind) > _SHORT_NAME for kind, _ in header.values())
    head = bytearray(_MAGIC + struct.pack("<i", 2 | (_LONG_NAMES if long_names else 0)))
    for name in sorted(header):
        kind, value = header[name]
        head += name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value))
        head += value
    head += b"\0"
    chunk = len(head) + 8
    f.write(head + struct.pack("<Q", chunk) + struct.pack("<ii", 0, 0))
    size = 4 * width * len(order)

    def values(name: str) -> np.ndarray:
        v = np.ascontiguousarray(column(name), dtype="<f4").reshape(-1)
        if v.size != width:
            raise ValueError(f"channel {name!r} has {v.size} values, the image {width}")
        return v

    packed = _deflated(f, order, values)
    if packed >= size:  # stored as it is, as OpenEXR does when deflate does not shrink it
        f.seek(chunk + 8)
        f.truncate()
        for name in order:
            f.write(values(name).tobytes())
        packed = size
    f.seek(chunk + 4)
    f.write(struct.pack("<i", packed))
    f.seek(0, 2)


def _deflated(f: BinaryIO, order: Sequence[str], values: Callable[[str], np.ndarray]) -> int:
    """Write the chunk's bytes, split and predicted as :func:`_inflated` undoes them, then
    deflated; the number of bytes written."""
    deflate = zlib.compressobj(LEVEL)
    written = 0
    before: int | None = None  # the byte before, across channels and halves
    for side in (0, 1):  # the bytes at even offsets (0 and 2 of each value), then odd
        for name in order:
            quads = values(name).view(np.uint8).reshape(-1, 4)
            part = np.ascontiguousarray(quads[:, side::2]).reshape(-1)
            stored = np.empty_like(part)
            stored[1:] = part[1:] - part[:-1]
            stored[1:] += np.uint8(128)
            stored[0] = part[0] if before is None else (int(part[0]) - before + 128) & 0xFF
            before = int(part[-1])
            written += f.write(deflate.compress(stored.tobytes()))
    return written + f.write(deflate.flush())
