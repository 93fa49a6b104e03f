"""Content-derived Matroska identifiers: same frames, same bytes; FFmpeg's CRC-32s as oracle."""

from __future__ import annotations

import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from facetrack_cli.io.matroska import (
    SEGMENT_UID,
    LayoutError,
    children,
    identifiers,
    make_deterministic,
)
from facetrack_cli.io.video import VideoSink, open_video

SIZE = (64, 48)


def frames(seed: int, n: int = 6) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, SIZE[1], SIZE[0], 3), np.uint8)


def raw_ffmpeg(path: Path, clip: np.ndarray, fourcc: str = "HFYU") -> Path:
    """The file exactly as OpenCV's FFmpeg writer leaves it (random identifiers)."""
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*fourcc), 30.0,
                             SIZE, True)
    for frame in clip:
        writer.write(frame)
    writer.release()
    return path


def sink(path: Path, clip: np.ndarray, codec: str = "huffyuv") -> bytes:
    with VideoSink(path, 30.0, SIZE, codec=codec) as out:
        for frame in clip:
            out.write(frame)
    return path.read_bytes()


def decoded(path: Path) -> np.ndarray:
    return np.concatenate([f.copy() for f, _ in open_video(path).batches(16)])


@pytest.mark.parametrize("codec", ["huffyuv", "ffv1"])
def test_the_same_frames_give_the_same_bytes(tmp_path: Path, codec: str) -> None:
    clip = frames(0)
    first = sink(tmp_path / "a.mkv", clip, codec)
    assert sink(tmp_path / "b.mkv", clip, codec) == first
    np.testing.assert_array_equal(decoded(tmp_path / "b.mkv"), clip)  # still lossless
    assert sink(tmp_path / "a.mp4", clip, "mp4v") == sink(tmp_path / "b.mp4", clip, "mp4v")


def test_other_frames_give_other_identifiers(tmp_path: Path) -> None:
    uids = []
    for seed in (0, 1):
        data = bytearray(sink(tmp_path / f"{seed}.mkv", frames(seed)))
        uid = identifiers(data)[1][SEGMENT_UID][0]
        uids.append(bytes(data[uid.data:uid.end]))
    assert uids[0] != uids[1]


@pytest.mark.parametrize("fourcc", ["HFYU", "FFV1"])
def test_only_the_identifiers_and_their_crcs_change(tmp_path: Path, fourcc: str) -> None:
    clip = frames(2)
    a, b = (raw_ffmpeg(tmp_path / name, clip, fourcc) for name in ("a.mkv", "b.mkv"))
    before = [bytearray(p.read_bytes()) for p in (a, b)]
    assert before[0] != before[1]  # FFmpeg's random identifiers
    # FFmpeg's own CRC-32s match zlib.crc32 over the data as this module delimits it
    _, fields, checked = identifiers(before[0])
    allowed = set()
    for e in [*(e for group in fields.values() for e in group),
              *(children(before[0], p.data, p.end)[0] for p in checked)]:
        allowed.update(range(e.data, e.end))
    assert len(allowed) == 44
    for path in (a, b):
        make_deterministic(path)
    after = a.read_bytes()
    assert after == b.read_bytes()
    changed = {i for i, (x, y) in enumerate(zip(before[0], after, strict=True)) if x != y}
    assert changed and changed <= allowed
    for parent in identifiers(bytearray(after))[2]:  # its CRC-32s hold again
        crc = children(after, parent.data, parent.end)[0]
        assert int.from_bytes(after[crc.data:crc.end], "little") == zlib.crc32(
            after[crc.end:parent.end])
    np.testing.assert_array_equal(decoded(a), clip)


def test_an_unknown_layout_is_refused_and_left_as_it_was(tmp_path: Path) -> None:
    good = raw_ffmpeg(tmp_path / "good.mkv", frames(3)).read_bytes()
    checked = identifiers(bytearray(good))[2]
    info = checked[0]
    corrupt = bytearray(good)
    corrupt[info.end - 1] ^= 0xFF  # its CRC-32 no longer matches
    mp4 = sink(tmp_path / "clip.mp4", frames(3), "mp4v")
    for name, data in {"crc.mkv": bytes(corrupt), "clip.mp4": mp4,
                       "short.mkv": good[:info.data + 8]}.items():
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(LayoutError):
            make_deterministic(path)
        assert path.read_bytes() == data, name
