"""Deterministic identifiers in the Matroska (``.mkv``) files facetrack writes.

FFmpeg's Matroska muxer gives every file a random SegmentUID and TrackUID unless it runs with
``-fflags +bitexact``, an option OpenCV's writer cannot pass (opencv/opencv#24570); so two
takes rendered from the same inputs would differ in 44 header bytes: the two identifiers, the
TagTrackUID that repeats the TrackUID, and the CRC-32 of the three elements holding them.
:func:`make_deterministic` replaces the identifiers, in place, with values derived from the
file's own content and rewrites those CRC-32s: the same frames give the same bytes, and
different content different identifiers.

EBML (RFC 8794) in brief: an element is its ID (a variable-length integer that keeps its
length marker), its data size (a variable-length integer without it, all ones meaning
"unknown") and its data. Matroska (RFC 9559) puts the Info, Tracks and Tags elements before
the first Cluster, each starting with a CRC-32 element: the IEEE CRC-32 (``zlib.crc32``) of
the rest of its parent's data, stored little-endian.
"""

from __future__ import annotations

import hashlib
import os
import zlib
from dataclasses import dataclass

EBML = 0x1A45DFA3
SEGMENT = 0x18538067
INFO = 0x1549A966
TRACKS = 0x1654AE6B
TRACK_ENTRY = 0xAE
TAGS = 0x1254C367
TAG = 0x7373
TARGETS = 0x63C0
CLUSTER = 0x1F43B675
CRC32 = 0xBF
SEGMENT_UID = 0x73A4
TRACK_UID = 0x73C5
TAG_TRACK_UID = 0x63C5

#: Bytes read for the elements before the first Cluster (FFmpeg writes a few hundred).
HEADER_LIMIT = 1 << 16
_READ = 1 << 20


@dataclass(frozen=True)
class Element:
    """One EBML element of a buffer: its ID and the offsets of its start, data and end."""

    id: int
    start: int
    data: int
    end: int


class LayoutError(ValueError):
    """The buffer is not laid out as the muxer writes it (refused, nothing is changed)."""


def _vint(buf: bytes | bytearray, pos: int, keep_marker: bool) -> tuple[int, int, bool]:
    """(value, length, all value bits set) of the variable-length integer at ``pos``."""
    if pos >= len(buf) or buf[pos] == 0:
        raise LayoutError(f"no EBML variable-length integer at byte {pos}")
    first = buf[pos]
    length = 9 - first.bit_length()
    if pos + length > len(buf):
        raise LayoutError(f"EBML integer at byte {pos} runs past the data read")
    value = first if keep_marker else first & (0xFF >> length)
    for b in buf[pos + 1:pos + length]:
        value = value << 8 | b
    ones = (first & (0xFF >> length)) == 0xFF >> length and all(
        b == 0xFF for b in buf[pos + 1:pos + length])
    return value, length, ones


def _header(buf: bytes | bytearray, pos: int, end: int) -> Element:
    """The element starting at ``pos``; one of unknown size runs to ``end``."""
    eid, n, _ = _vint(buf, pos, keep_marker=True)
    size, m, unknown = _vint(buf, pos + n, keep_marker=False)
    data = pos + n + m
    return Element(eid, pos, data, end if unknown else data + size)


def children(buf: bytes | bytearray, start: int, end: int) -> list[Element]:
    """The elements in ``buf[start:end]``, in order.

    Raises
    ------
    LayoutError
        An element is malformed or does not fit in ``end``.
    """
    out = []
    pos = start
    while pos < end:
        element = _header(buf, pos, end)
        if element.end > end:
            raise LayoutError(f"element {element.id:#x} at byte {pos} does not fit in its parent")
        out.append(element)
        pos = element.end
    return out


def _one(elements: list[Element], eid: int, where: str) -> Element:
    found = [e for e in elements if e.id == eid]
    if len(found) != 1:
        raise LayoutError(f"expected one {eid:#x} element in {where}, found {len(found)}")
    return found[0]


def _crc_of(buf: bytearray, parent: Element) -> Element:
    """The CRC-32 element opening ``parent``, checked against its data."""
    first = children(buf, parent.data, parent.end)[0]
    if first.id != CRC32 or first.end - first.data != 4:
        raise LayoutError(f"element {parent.id:#x} at byte {parent.start} has no CRC-32")
    stored = int.from_bytes(buf[first.data:first.end], "little")
    if stored != zlib.crc32(buf[first.end:parent.end]):
        raise LayoutError(f"CRC-32 of element {parent.id:#x} at byte {parent.start} is wrong")
    return first


def identifiers(buf: bytearray) -> tuple[int, dict[int, list[Element]], list[Element]]:
    """Where the identifiers are in a Matroska file's first bytes ``buf``.

    Returns
    -------
    (cluster, fields, checked)
        The offset of the first Cluster; the SegmentUID, TrackUID and TagTrackUID elements by
        ID; and the Info, Tracks and Tags elements, whose CRC-32s were verified.

    Raises
    ------
    LayoutError
        Not a Matroska file laid out as FFmpeg writes it, or a CRC-32 that does not match.
    """
    ebml = _header(buf, 0, len(buf))
    if ebml.id != EBML or ebml.end > len(buf):
        raise LayoutError("not a Matroska file (no EBML header)")
    segment = _header(buf, ebml.end, len(buf))
    if segment.id != SEGMENT:
        raise LayoutError("not a Matroska file (no Segment after the EBML header)")
    level1 = []
    pos = segment.data
    while (element := _header(buf, pos, len(buf))).id != CLUSTER:
        if element.end > len(buf):
            raise LayoutError(f"no Cluster within the first {len(buf)} bytes")
        level1.append(element)
        pos = element.end
    cluster = element.start
    info, tracks, tags = (_one(level1, eid, "the Segment") for eid in (INFO, TRACKS, TAGS))
    checked = [info, tracks, tags]
    for parent in checked:
        _crc_of(buf, parent)
    segment_uid = _one(children(buf, info.data, info.end), SEGMENT_UID, "Info")
    if segment_uid.end - segment_uid.data != 16:
        raise LayoutError("the SegmentUID is not 16 bytes")
    track_uids = [_one(children(buf, e.data, e.end), TRACK_UID, "a TrackEntry")
                  for e in children(buf, tracks.data, tracks.end) if e.id == TRACK_ENTRY]
    tag_uids = [u for tag in children(buf, tags.data, tags.end) if tag.id == TAG
                for targets in children(buf, tag.data, tag.end) if targets.id == TARGETS
                for u in children(buf, targets.data, targets.end) if u.id == TAG_TRACK_UID]
    known = {bytes(buf[u.data:u.end]) for u in track_uids}
    if not track_uids or any(bytes(buf[u.data:u.end]) not in known for u in tag_uids):
        raise LayoutError("the Tags refer to a TrackUID that no TrackEntry has")
    return cluster, {SEGMENT_UID: [segment_uid], TRACK_UID: track_uids,
                     TAG_TRACK_UID: tag_uids}, checked


def make_deterministic(path: str | os.PathLike[str]) -> None:
    """Give the Matroska file at ``path`` content-derived identifiers, in place.

    The SegmentUID becomes the first 16 bytes of a BLAKE2b digest of the file with its
    identifiers and the CRC-32s of Info, Tracks and Tags zeroed; each TrackUID (and the
    TagTrackUIDs that name it) a non-zero value of the same length from a digest of that and
    the track's position. The CRC-32s are then rewritten; nothing else changes.

    Raises
    ------
    LayoutError
        The file is not laid out as expected (it is left as it was).
    OSError
        It cannot be read or written.
    """
    with open(path, "r+b") as f:
        head = bytearray(f.read(HEADER_LIMIT))
        cluster, fields, checked = identifiers(head)
        del head[cluster:]
        old = {e: bytes(head[e.data:e.end]) for elements in fields.values() for e in elements}
        crcs = [_crc_of(head, parent) for parent in checked]
        for e in [*old, *crcs]:
            head[e.data:e.end] = bytes(e.end - e.data)
        digest = hashlib.blake2b(head)
        f.seek(cluster)
        while chunk := f.read(_READ):
            digest.update(chunk)
        content = digest.digest()
        uid = fields[SEGMENT_UID][0]
        head[uid.data:uid.end] = content[:16]
        for k, track in enumerate(fields[TRACK_UID]):
            size = track.end - track.data
            value = hashlib.blake2b(content + k.to_bytes(4, "big"), digest_size=size).digest()
            value = value if any(value) else (1).to_bytes(size, "big")  # 0 is no valid UID
            for e in [track, *(t for t in fields[TAG_TRACK_UID] if old[t] == old[track])]:
                head[e.data:e.end] = value
        for parent, crc in zip(checked, crcs, strict=True):
            head[crc.data:crc.end] = zlib.crc32(head[crc.end:parent.end]).to_bytes(4, "little")
        f.seek(0)
        f.write(head)
