"""Streaming video input and atomic video output (DESIGN.md "File contracts").

Input is a video file decoded by FFmpeg through PyAV, or a folder of numbered images; either
is read as a stream of fixed-size batches into one reused buffer, so memory does not grow with
the length of the video. Video frames come as a player shows them: upright (the container's
display rotation applied), at the container's presentation times (a variable frame rate keeps
its true times), in BGR or, for tracking, as grey taken from the luma plane without a detour
through colour (any size, 4:2:0 to 4:4:4, grey or RGB pixel formats).

Output goes through :func:`facetrack_cli.io.atomic.atomic_path`: lossless HuffYUV or FFV1
(``.mkv``) for ground truth, ``mp4v`` (``.mp4``) for previews; each is byte-for-byte the same
for the same frames (Matroska identifiers are derived from the content,
:mod:`~facetrack_cli.io.matroska`).

A truncated video file decodes what it can: the stream simply ends early (``frame_count``, read
from the container, is then larger than the number of frames delivered); after the last batch,
:meth:`VideoSource.shortfall` says whether decoding stopped early.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
from collections.abc import Generator, Iterator
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.io.matroska import LayoutError, make_deterministic

DEFAULT_FPS = 30.0
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})
#: The codecs :class:`VideoSink` writes, by name: their FourCCs for OpenCV's FFmpeg writer.
#: HuffYUV and FFV1 are lossless RGB as OpenCV writes them (stored ``bgr0`` and ``bgra``);
#: HuffYUV, the default, decodes several times faster, in files about 1.4× larger
#: (``bench_targets.py --parts decode``).
CODECS = {"huffyuv": "HFYU", "ffv1": "FFV1", "mp4v": "mp4v"}
#: Frames a complete pass may fall short of the container's count. FFmpeg derives the count of
#: some containers from duration × fps, an estimate that can be off by one; for the mp4 and mkv
#: files of our writers it is exact (fixtures/clip/video.mp4: 120 of 120; an FFV1 .mkv cut to
#: half its bytes, fixtures/bad/truncated.mkv: 7 of 16).
FRAME_COUNT_TOLERANCE = 1


class TruncatedVideo(FacetrackError):
    """Decoding stopped before the container's frame count (a truncated or damaged file), or
    the decoder rejected some of the stream's packets (a damaged file)."""

    def __init__(
        self, path: Path, frames_read: int, frame_count: int | None, rejected: int = 0
    ) -> None:
        if rejected:
            of = "" if frame_count is None else f" of {frame_count}"
            message = (f"{path}: {rejected} damaged packet{'s' if rejected > 1 else ''} "
                       f"skipped, {frames_read} frames decoded{of} (damaged file)")
        else:
            message = (f"{path}: decoding stopped at frame {frames_read} of {frame_count} "
                       "(truncated or damaged file)")
        super().__init__(message)
        self.frames_read = frames_read
        self.frame_count = frame_count
        self.rejected = rejected


def natural_key(name: str) -> list[int | str]:
    """Sort key that orders embedded numbers numerically (``frame2`` before ``frame10``).

    >>> sorted(["f10.png", "f2.png", "f1.png"], key=natural_key)
    ['f1.png', 'f2.png', 'f10.png']
    """
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


class _Clock:
    """Frame timestamps: the container's where present and increasing, else extrapolated.

    A missing (None, NaN) or non-increasing container time is replaced by the last good time
    plus 1/fps per frame since it, or by ``frame / fps`` before any good time.

    >>> clock = _Clock(fps=10.0)
    >>> [clock.next(t) for t in (0.0, 0.1, None, 0.1, 0.5)]
    [0.0, 0.1, 0.2, 0.30000000000000004, 0.5]
    """

    def __init__(self, fps: float) -> None:
        self.fps = fps
        self.frame = 0
        self.previous = -math.inf
        self.last_good: tuple[int, float] | None = None  # (frame index, seconds)

    def next(self, stamp: float | None) -> float:
        """Timestamp (s) of the next frame given the container's ``stamp`` (s) or None."""
        if stamp is not None and math.isfinite(stamp) and stamp > self.previous:
            self.last_good = (self.frame, stamp)
            t = stamp
        elif self.last_good is None:
            t = self.frame / self.fps
        else:
            t = self.last_good[1] + (self.frame - self.last_good[0]) / self.fps
        self.previous = t
        self.frame += 1
        return t


#: 8-bit pixel formats whose first plane is the luma Y, full width and height; their grey is
#: that plane (range-mapped), with no colour conversion.
LUMA_FORMATS = frozenset({
    "yuv420p", "yuv422p", "yuv444p", "yuv440p", "yuv411p", "yuv410p", "nv12", "nv21",
    "yuva420p", "yuva422p", "yuva444p", "yuvj420p", "yuvj422p", "yuvj444p", "yuvj440p",
    "yuvj411p", "gray",
})
#: 8-bit packed BGR pixel formats (a fourth byte unused or alpha): what OpenCV's writer stores
#: for HuffYUV (``bgr0``) and FFV1 (``bgra``). Their BGR and grey are taken from the plane as it
#: is, without a conversion by FFmpeg.
PACKED_BGR = frozenset({"bgr0", "bgra"})
#: Limited ("MPEG", 16–235) luma to full-range grey: the grey OpenCV's BGR→grey gives of the
#: same frame decoded to BGR, since BT.601 luma weights are those of ``cv2.COLOR_BGR2GRAY``.
_LIMITED_TO_FULL = np.clip(np.round((np.arange(256) - 16) * 255 / 219), 0, 255).astype(np.uint8)
#: Display rotations (degrees clockwise, the `rotate` tag's sense) as OpenCV rotation codes.
_ROTATE = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def _clockwise(frame: av.VideoFrame) -> int:
    """The turn a player gives ``frame`` to show it upright: 0, 90, 180 or 270 degrees
    clockwise, from its display matrix (FFmpeg gives it counter-clockwise); a turn between
    quarter turns is rounded to the nearest."""
    return int(round(-frame.rotation / 90.0)) % 4 * 90


def _decoded(packets: Iterator[av.Packet],
             rejected: list[int] | None = None) -> Iterator[av.VideoFrame]:
    """The decoded frames of a stream's ``packets`` (``container.demux(stream)``): a packet
    the decoder rejects is skipped, as FFmpeg's own tools do, and counted in
    ``rejected[0]``; a container that cannot be read further ends the stream there."""
    while True:
        try:
            packet = next(packets)
        except (StopIteration, av.FFmpegError):  # the end, or no more that can be read
            return
        try:
            yield from packet.decode()
        except av.FFmpegError:
            if rejected is not None:
                rejected[0] += 1


#: Packets demuxed past the frame a pass starts at, to see any that a keyframe before it
#: would show earlier (an open GOP's leading frames, or odd reordering): H.264 and HEVC
#: reorder at most 16 frames.
REORDER_WINDOW = 32


def _keyframe_plan(path: Path, start: int) -> tuple[int, int, list[int]] | None:
    """Where decoding may begin for a pass that starts at frame ``start``: ``(k, pts,
    earlier)`` for the last keyframe packet k ≤ ``start`` (in decode order) that shows as
    frame k of a whole decode, its pts, and the pts of the k packets before it in display
    order; None where that is not proven by the packets alone (demuxed, not decoded).

    Packet k shows as frame k when the stream's first packet is a keyframe, each packet
    before ``start`` + :data:`REORDER_WINDOW` carries a distinct pts (and is neither empty,
    corrupt nor to be discarded), every packet before k shows before it and every one after
    it shows after it (a closed GOP). A decode from packet k then gives the frames a whole
    decode gives from frame k, unless a packet before k would be rejected by the decoder,
    which only decoding tells (:meth:`VideoSource.batches`).
    """
    stamps: list[int] = []
    keys: list[int] = []
    with contextlib.suppress(av.FFmpegError), av.open(str(path)) as container:
        for packet in container.demux(container.streams.video[0]):
            if packet.size == 0 and packet.pts is None:  # the end: the decoder's flush
                break
            if packet.pts is None or packet.size == 0 or packet.is_corrupt or packet.is_discard:
                return None
            if packet.is_keyframe:
                keys.append(len(stamps))
            stamps.append(packet.pts)
            if len(stamps) > start + REORDER_WINDOW:
                break
        else:
            return None  # the container could not be read to its end
    k = _closed_keyframe(stamps, keys, start)
    return None if k is None else (k, stamps[k], sorted(stamps[:k]))


def _closed_keyframe(stamps: list[int], keys: list[int], start: int) -> int | None:
    """The last keyframe packet k in 1 … ``start`` that shows as frame k, from the packets'
    pts ``stamps`` in decode order and the keyframes' indices ``keys`` into them: every
    packet before it shows before it and every one after it (of those given) after it; None
    if there is none, or if the first packet is no keyframe or two share a pts.

    >>> _closed_keyframe([0, 2, 1, 3, 5, 4], [0, 3], 4)  # closed GOPs: I B b I B b
    3
    >>> _closed_keyframe([0, 3, 1, 2, 6, 4, 5], [0, 1, 4], 6)  # 1, 4 open: b frames follow
    """
    if not keys or keys[0] != 0 or len(set(stamps)) != len(stamps):
        return None
    for k in reversed(keys):
        if 0 < k <= start and max(stamps[:k]) < stamps[k] < min(stamps[k + 1:], default=math.inf):
            return k
    return None


class _AvReader:
    """Frames of a video file decoded by FFmpeg (PyAV) into caller buffers, upright, with the
    container's presentation times (:func:`_decoded`; :meth:`VideoSource.shortfall` says
    whether the stream ended early or had damaged packets)."""

    def __init__(self, path: Path, rotation: int) -> None:
        self.path = path
        self.rotation = rotation
        self._open()
        self.size: tuple[int, int] | None = None  # stored (width, height), of the first frame
        self.timestamp: float | None = None
        self.duration: float | None = None

    def _open(self) -> None:
        """Open the file to be read from its first frame."""
        self.container = av.open(str(self.path))
        self.stream = self.container.streams.video[0]
        # frame threads where the codec has them: decoding overlaps matching on the other core
        self.stream.thread_type = "AUTO"
        start = self.stream.start_time
        self.start = 0 if start is None else start
        self.rejected = [0]  # packets the decoder rejected
        self.frames = _decoded(self.container.demux(self.stream), self.rejected)

    def read(self, out: np.ndarray, scale: float = 1.0) -> bool:
        """Decode the next frame into ``out``: (H, W, 3) uint8 BGR, or (h, w) uint8 grey
        (full range) resized by ``scale``; False at the end of the stream."""
        frame = next(self.frames, None)
        if frame is None:
            return False
        stored = (frame.width, frame.height)
        if self.size is None:
            self.size = stored
        elif stored != self.size:
            raise FacetrackError(
                f"{self.path}: frame size changed mid-stream from {self.size[0]}x{self.size[1]} "
                f"to {stored[0]}x{stored[1]}"
            )
        if out.ndim == 2:
            luma, full = _stored_grey(frame)
            _fit(luma, scale, full, self.rotation, out)
        else:
            _fit(_stored_bgr(frame), 1.0, True, self.rotation, out)
        self._time(frame)
        return True

    def pass_over(self, start: int) -> list[float | None]:
        """Demux the packets of frames before ``start`` without decoding them, up to the
        last keyframe where a decode gives the frames a whole decode gives
        (:func:`_keyframe_plan`), so that reading goes on from that keyframe; the times of
        the frames passed over, in display order (none if the keyframe cannot be used, and
        reading goes on from the first frame).

        The first frame decoded from the keyframe must carry the keyframe's pts, else the
        file is reopened to be read from its start.
        """
        plan = _keyframe_plan(self.path, start)
        if plan is None:
            return []
        k, pts, earlier = plan
        packets = self.container.demux(self.stream)
        try:
            for _ in range(k):
                next(packets)
            key = next(packets)
        except (StopIteration, av.FFmpegError):
            key = None
        if key is not None and key.pts == pts and key.is_keyframe:
            frames = _decoded(itertools.chain([key], packets), self.rejected)
            first = next(frames, None)
            if (first is not None and first.pts == pts
                    and first.time_base == self.stream.time_base):
                self.frames = itertools.chain([first], frames)
                tb = self.stream.time_base
                return [None if tb is None else float((p - self.start) * tb) for p in earlier]
        self.close()  # not the frame a whole decode gives there: read from the start
        self._open()
        return []

    def skip(self) -> bool:
        """Decode the next frame and drop it (its time is kept); False at the end."""
        frame = next(self.frames, None)
        if frame is None:
            return False
        self._time(frame)
        return True

    def _time(self, frame: av.VideoFrame) -> None:
        pts = frame.pts if frame.pts is not None else frame.best_effort_timestamp
        tb = frame.time_base
        self.timestamp = None if pts is None or tb is None else float((pts - self.start) * tb)
        self.duration = float(frame.duration * tb) if frame.duration and tb else None

    def close(self) -> None:
        self.container.close()


def _packed(frame: av.VideoFrame) -> np.ndarray:
    """(H, W, 4) uint8 view of a packed 4-byte frame's plane (its rows' padding left out)."""
    plane = frame.planes[0]
    rows = np.frombuffer(memoryview(plane), np.uint8).reshape(-1, plane.line_size)
    return rows[:frame.height, :4 * frame.width].reshape(frame.height, frame.width, 4)


def _stored_bgr(frame: av.VideoFrame) -> np.ndarray:
    """(H, W, 3) uint8 BGR of a decoded frame as stored: a packed BGR frame's first three
    bytes per pixel (:data:`PACKED_BGR`), else FFmpeg's conversion to ``bgr24``."""
    if frame.format.name in PACKED_BGR:
        return cv2.cvtColor(_packed(frame), cv2.COLOR_BGRA2BGR)
    return frame.to_ndarray(format="bgr24")


def _stored_grey(frame: av.VideoFrame) -> tuple[np.ndarray, bool]:
    """(H, W) uint8 grey of a decoded frame as stored, and whether it is full range (else
    limited, 16–235).

    Where the first plane is luma it is that plane, without a conversion to colour and back;
    other formats (RGB, more than 8 bits) go through BGR and ``cv2.COLOR_BGR2GRAY`` (full
    range). Both give the same grey within rounding once the range is mapped: the BT.601
    luma weights are OpenCV's grey weights.
    """
    name = frame.format.name
    if name in PACKED_BGR:  # COLOR_BGRA2GRAY: COLOR_BGR2GRAY's weights, the fourth byte unread
        return cv2.cvtColor(_packed(frame), cv2.COLOR_BGRA2GRAY), True
    if name not in LUMA_FORMATS:
        return cv2.cvtColor(frame.to_ndarray(format="bgr24"), cv2.COLOR_BGR2GRAY), True
    plane = frame.planes[0]
    rows = np.frombuffer(memoryview(plane), np.uint8).reshape(-1, plane.line_size)
    if frame.color_range in (1, 2):  # tagged: MPEG (limited) or JPEG (full)
        full = frame.color_range == 2
    else:  # untagged: FFmpeg's defaults, limited for YUV, full for yuvj and grey
        full = name.startswith("yuvj") or name == "gray"
    return rows[:frame.height, :frame.width], full


def _shrink(image: np.ndarray, k: int, shape: tuple[int, ...]) -> np.ndarray:
    """``cv2.resize(image, None, fx=1/k, fy=1/k, interpolation=cv2.INTER_AREA)`` for an odd
    integer k ≥ 3, byte for byte and faster: OpenCV's area resize averages each k×k block
    with a plain loop, its box filter with vectors (``benchmarks/bench_track.py`` decodes
    and tracks 1280×720 H.264 through it).

    A whole block's mean is the box filter's at the block's centre (both round sum / k² to
    the nearest integer, which an odd k² never ties); the blocks that the right or bottom
    border cuts, which ``shape`` (h, w) keeps where OpenCV's size rounds up, are the means
    of the pixels inside them, as OpenCV takes them (float32 sum / count, rounded to the
    nearest, ties to even)."""
    H, W = image.shape
    out_h, out_w = shape
    h, w = H // k, W // k
    out = np.empty((out_h, out_w), np.uint8)
    out[:h, :w] = cv2.blur(image, (k, k))[k // 2:h * k:k, k // 2:w * k:k]
    if out_h > h:  # the bottom row of blocks
        cols = np.arange(out_w) * k
        sums = np.add.reduceat(image[h * k:, :out_w * k].sum(axis=0, dtype=np.int64), cols)
        count = (np.minimum(cols + k, W) - cols) * (H - h * k)
        out[h] = np.rint(sums.astype(np.float32) / count.astype(np.float32))
    if out_w > w:  # the right column of blocks, and the corner
        rows = np.arange(out_h) * k
        sums = np.add.reduceat(image[:out_h * k, w * k:].sum(axis=1, dtype=np.int64), rows)
        count = (np.minimum(rows + k, H) - rows) * (W - w * k)
        out[:, w] = np.rint(sums.astype(np.float32) / count.astype(np.float32))
    return out


def _fit(image: np.ndarray, scale: float, full: bool, rotation: int, out: np.ndarray) -> None:
    """``image`` as stored → ``out``: resized by ``scale`` (area interpolation), limited range
    mapped to full, turned upright — in that order, so the per-pixel steps run on the smaller
    image (the grey is the same within a level of rounding)."""
    if scale != 1.0:
        k = round(1.0 / scale)
        if k % 2 == 1 and k > 1 and 1.0 / scale == k:
            image = _shrink(image, k, out.shape if rotation in (0, 180) else out.shape[::-1])
        else:
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if not full:
        image = cv2.LUT(image, _LIMITED_TO_FULL)
    turn = _ROTATE.get(rotation)
    if turn is None:
        np.copyto(out, image)
    else:
        cv2.rotate(image, turn, dst=out)


class _FolderReader:
    """Frames of a folder of numbered images, in natural order; no timestamps."""

    def __init__(self, images: list[Path], size: tuple[int, int]) -> None:
        self.images = images
        self.size = size  # (width, height) of the first image
        self.index = 0
        self.timestamp: float | None = None
        self.duration: float | None = None
        self.rejected = [0]  # an image that cannot be read is an error, never skipped

    def read(self, out: np.ndarray, scale: float = 1.0) -> bool:
        """Load the next image into ``out``: (H, W, 3) uint8 BGR, or (h, w) uint8 grey
        (``cv2.COLOR_BGR2GRAY``) resized by ``scale``; False after the last one."""
        if self.index >= len(self.images):
            return False
        path = self.images[self.index]
        image = _read_image(path)
        if image.shape[:2] != self.size[::-1]:
            h, w = self.size[::-1]
            raise FacetrackError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]} but the folder's first "
                f"image is {w}x{h}; all images must have the same size"
            )
        if out.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        _fit(image, scale if out.ndim == 2 else 1.0, True, 0, out)
        self.index += 1
        return True

    def skip(self) -> bool:
        """Pass over the next image; False after the last one."""
        self.index += 1
        return self.index <= len(self.images)

    def close(self) -> None:
        pass


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FacetrackError(f"{path}: not an image OpenCV can read")
    return image


class VideoSource:
    """A stream of upright frames with timestamps; made by :func:`open_video`.

    Attributes
    ----------
    path : Path
        The video file or image folder.
    fps : float
        Frames per second: the container's average rate (frames over duration, which a
        variable-rate file also has), or 30 for image folders and containers that carry
        none, unless the caller overrides it.
    size : tuple of int
        Frame size ``(width, height)`` in pixels as delivered: upright, i.e. after the
        container's display rotation (a phone's portrait clip stored 1920x1080 with
        ``rotate=90`` is 1080x1920).
    frame_count : int or None
        Number of frames announced by the container (None if unknown), or the number of
        images; for containers that store no count (Matroska) it is estimated as duration ×
        fps. A truncated file announces more than it delivers.
    rotation : int
        Degrees (0, 90, 180, 270) each stored frame is turned clockwise to be upright.
    frames_read : int
        Frames delivered so far by the current (or last) :meth:`batches` pass.
    """

    def __init__(
        self,
        path: Path,
        fps: float,
        size: tuple[int, int],
        frame_count: int | None,
        images: list[Path] | None = None,
        rotation: int = 0,
        duration: float | None = None,
    ) -> None:
        self.path = path
        self.fps = fps
        self.size = size
        self.frame_count = frame_count
        self.rotation = rotation
        self.frames_read = 0
        self._images = images
        #: the container's duration (s) where it stores no frame count; see :meth:`shortfall`
        self._duration = duration
        self._end = 0.0  # end time (s) of the last frame delivered
        self._rejected = 0  # packets the decoder rejected in the last pass

    def batches(
        self, n: int, grey: bool = False, scale: float = 1.0, start: int = 0,
        pass_over: bool = True,
    ) -> Generator[tuple[np.ndarray, np.ndarray], None, None]:
        """Yield the stream from frame ``start`` (0: the whole stream) to its end, in
        batches of at most ``n`` frames.

        Each call starts a new pass (the file is reopened). Memory is one (n, H, W, 3) buffer
        ((n, h, w) for grey).

        Parameters
        ----------
        n : int
            Batch size B; the last batch may be shorter.
        grey : bool
            Deliver full-range grey frames, the grey of ``cv2.COLOR_BGR2GRAY`` (what
            ``train`` makes of its images): a video's luma plane where it has one, which
            skips the conversion to colour.
        scale : float
            Grey frames only: resize them by this factor (area interpolation, as
            ``cv2.resize(fx=scale, fy=scale)`` sizes it), before the per-pixel steps.
        start : int
            First frame delivered. A video's frames before it are passed over: their
            packets are read without decoding up to the last keyframe that is proven to
            show as the frame of the same number in a whole decode (a closed GOP, checked
            on the packets' timestamps and on the first frame decoded from it,
            :meth:`_AvReader.pass_over`), the frames from there on are decoded and dropped;
            where nothing is proven, all of them are (720p H.264 with a keyframe every 250
            frames: at most 249 decoded instead of ``start``). Either way the pass then
            ends as a whole one does: ``frames_read`` counts them and :meth:`shortfall`
            holds, except that it does not see a damaged packet before the keyframe (only
            decoding finds one).
        pass_over : bool
            False: decode and drop every frame before ``start``, as a whole pass numbers
            and counts them on a damaged file too.

        Yields
        ------
        frames : np.ndarray
            (B, H, W, 3) uint8 BGR, or (B, h, w) uint8 grey — upright, a view of one buffer
            that the next batch overwrites, so copy what you keep.
        timestamps : np.ndarray
            (B,) float64 seconds from the stream's start: the container's presentation times
            (so a variable frame rate keeps its true times) where present and increasing,
            otherwise ``frame / fps`` continued from the last good time (always
            ``frame / fps`` for image folders).
        """
        if n < 1:
            raise ValueError(f"batch size must be >= 1, got {n}")
        if not (math.isfinite(scale) and scale > 0) or (scale != 1.0 and not grey):
            raise ValueError(f"scale must be a positive number, for grey frames; got {scale}")
        w, h = self.size
        if grey:  # the size cv2.resize gives
            h, w = cv2.resize(np.zeros((h, w), np.uint8), None, fx=scale, fy=scale).shape
        frames = np.empty((n, h, w) if grey else (n, h, w, 3), dtype=np.uint8)
        times = np.empty(n, dtype=np.float64)
        clock = _Clock(self.fps)
        reader: _AvReader | _FolderReader
        if self._images is None:
            reader = _AvReader(self.path, self.rotation)
        else:
            reader = _FolderReader(self._images, self.size)
        self.frames_read = 0
        self._end = 0.0
        self._rejected = 0
        b = 0
        try:
            if start > 0 and pass_over and isinstance(reader, _AvReader):
                for stamp in reader.pass_over(start):  # their packets are not decoded
                    self._end = clock.next(stamp) + 1.0 / self.fps  # a decoded frame follows
                    self.frames_read += 1
            while self.frames_read < start and reader.skip():
                self._end = clock.next(reader.timestamp) + (reader.duration or 1.0 / self.fps)
                self.frames_read += 1
            while reader.read(frames[b], scale):
                times[b] = clock.next(reader.timestamp)
                self._end = times[b] + (reader.duration or 1.0 / self.fps)
                self.frames_read += 1
                b += 1
                if b == n:
                    yield frames, times.copy()
                    b = 0
            if b:
                yield frames[:b], times[:b].copy()
        finally:
            self._rejected = reader.rejected[0]
            reader.close()

    def shortfall(self) -> TruncatedVideo | None:
        """After a whole :meth:`batches` pass: the error to report if decoding stopped early
        or skipped damaged packets, else None.

        Early means more than :data:`FRAME_COUNT_TOLERANCE` frames before the container's
        frame count; where the container stores no count (``frame_count`` is then duration
        × fps), more than that many frame periods before its duration, so that a
        variable-rate file, whose frames are not 1/fps apart, is not taken for a cut one.

        A pass from a later frame sees the damaged packets from the keyframe it decoded
        from on, not those it passed over undecoded (:meth:`batches`).
        """
        if self.frame_count is not None:
            if self._duration is None:
                complete = self.frames_read >= self.frame_count - FRAME_COUNT_TOLERANCE
            else:
                complete = self._end >= self._duration - FRAME_COUNT_TOLERANCE / self.fps
            if not complete:
                return TruncatedVideo(self.path, self.frames_read, self.frame_count)
        if self._rejected:
            return TruncatedVideo(self.path, self.frames_read, self.frame_count, self._rejected)
        return None


def open_video(path: str | os.PathLike[str], fps: float | None = None) -> VideoSource:
    """Open a video file or a folder of numbered images as a :class:`VideoSource`.

    The first frame is decoded here, so a file that opens but holds no decodable frame is
    refused at once. Image folders take every ``.png/.jpg/.jpeg/.bmp/.tif/.tiff`` file (not
    hidden ones) in natural order ("frame2" before "frame10"); a later image whose size differs
    from the first is refused when the stream reaches it.

    Parameters
    ----------
    path : path-like
        Video file (any format FFmpeg decodes) or folder of images.
    fps : float, optional
        Frame rate overriding the container's (or the default of 30 for image folders).

    Returns
    -------
    VideoSource

    Raises
    ------
    UsageProblem
        The path does not exist.
    FacetrackError
        Zero-byte or unreadable file, not a video, no decodable frame, a folder with no
        images or an unreadable first image.
    """
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")
    source = Path(path)
    if not source.exists():
        raise UsageProblem(f"{source}: no such video file or image folder")
    if source.is_dir():
        return _open_folder(source, fps)
    return _open_file(source, fps)


def _open_folder(folder: Path, fps: float | None) -> VideoSource:
    images = sorted(
        (
            p
            for p in folder.iterdir()
            if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()
        ),
        key=lambda p: natural_key(p.name),
    )
    if not images:
        kinds = "/".join(sorted(IMAGE_SUFFIXES))
        raise FacetrackError(f"{folder}: folder holds no images ({kinds})")
    first = _read_image(images[0])
    size = (first.shape[1], first.shape[0])
    return VideoSource(folder, fps or DEFAULT_FPS, size, len(images), images)


def _open_file(path: Path, fps: float | None) -> VideoSource:
    try:
        with path.open("rb") as f:
            empty = not f.read(1)
    except OSError as e:
        raise FacetrackError(f"{path}: cannot read ({e.strerror})") from e
    if empty:
        raise FacetrackError(f"{path}: file is empty (0 bytes)")
    try:
        container = av.open(str(path))
    except av.FFmpegError as e:
        raise FacetrackError(f"{path}: not a video file FFmpeg can decode ({e.strerror})") from e
    with container:
        if not container.streams.video:
            raise FacetrackError(f"{path}: holds no video stream")
        stream = container.streams.video[0]
        first = next(_decoded(container.demux(stream)), None)
        if first is None:
            raise FacetrackError(f"{path}: no decodable video frame (corrupt or truncated file)")
        rotation = _clockwise(first)
        rate = stream.average_rate or stream.guessed_rate
        count = stream.frames
        duration = None
        if stream.duration is not None and stream.time_base is not None:
            duration = float(stream.duration * stream.time_base)
        elif container.duration is not None:
            duration = container.duration / av.time_base
    if fps is None:
        fps = float(rate) if rate is not None and rate > 0 else DEFAULT_FPS
    width, height = first.width, first.height
    size = (height, width) if rotation in (90, 270) else (width, height)
    if count > 0:
        return VideoSource(path, fps, size, count, rotation=rotation)
    # no stored count: estimated from the duration, and a pass judged against the duration
    estimate = round(duration * fps) if duration and duration > 0 else None
    return VideoSource(path, fps, size, estimate, rotation=rotation,
                       duration=duration if estimate else None)


class VideoSink:
    """Write frames to a video file atomically; use as a context manager.

    Frames go to a temporary file beside ``path`` (same extension, so FFmpeg picks the
    container) that is renamed onto ``path`` when the ``with`` block ends normally; if the
    block raises, the temporary file is removed and nothing appears under ``path``.

    Parameters
    ----------
    path : path-like
        Output file: ``.mkv`` for HuffYUV or FFV1 (lossless), ``.mp4`` for mp4v.
    fps : float
        Frame rate written to the container.
    size : tuple of int
        Frame size ``(width, height)`` in pixels.
    codec : {"huffyuv", "ffv1", "mp4v"}
        HuffYUV and FFV1 are lossless (ground truth): HuffYUV decodes faster, FFV1 makes
        smaller files; mp4v is lossy (previews).
    is_color : bool
        Frames are (H, W, 3) uint8 BGR if True, (H, W) uint8 grey otherwise. Grey frames are
        written as BGR with three equal channels, so that a lossless codec returns them
        exactly (OpenCV would store HuffYUV's grey as limited-range YUV).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "clip.mkv"
    >>> with VideoSink(out, fps=25.0, size=(32, 24)) as sink:
    ...     sink.write(np.zeros((24, 32, 3), np.uint8))
    >>> open_video(out).size
    (32, 24)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        fps: float,
        size: tuple[int, int],
        codec: str = "huffyuv",
        is_color: bool = True,
    ) -> None:
        if codec not in CODECS:
            raise ValueError(f"codec must be one of {sorted(CODECS)}, got {codec!r}")
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps}")
        width, height = size
        if width < 1 or height < 1:
            raise ValueError(f"size must be positive (width, height), got {size}")
        self.path = Path(path)
        self.fps = float(fps)
        self.size = (int(width), int(height))
        self.codec = codec
        self.is_color = is_color
        self.frames_written = 0
        self._writer: cv2.VideoWriter | None = None
        self._tmp = self.path
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> VideoSink:
        with contextlib.ExitStack() as stack:
            try:
                tmp = stack.enter_context(atomic_path(self.path))
            except OSError as e:
                raise FacetrackError(f"{self.path}: cannot write ({e.strerror})") from e
            fourcc = cv2.VideoWriter.fourcc(*CODECS[self.codec])
            writer = cv2.VideoWriter(
                str(tmp), cv2.CAP_FFMPEG, fourcc, self.fps, self.size, True
            )
            if not writer.isOpened():
                raise FacetrackError(
                    f"{self.path}: OpenCV cannot write {self.codec} video to a "
                    f"'{self.path.suffix}' file"
                )
            self._writer = writer
            self._tmp = tmp
            self._stack = stack.pop_all()
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one frame: (H, W, 3) uint8 BGR, or (H, W) uint8 if ``is_color`` is False."""
        if self._writer is None:
            raise RuntimeError("VideoSink.write called outside its with block")
        w, h = self.size
        shape = (h, w, 3) if self.is_color else (h, w)
        if frame.shape != shape or frame.dtype != np.uint8:
            raise ValueError(f"frame must be {shape} uint8, got {frame.shape} {frame.dtype}")
        self._writer.write(frame if self.is_color else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
        self.frames_written += 1

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.release()
            if exc_type is None and self.path.suffix.lower() == ".mkv":
                try:
                    self._fix_identifiers()
                except FacetrackError as e:  # nothing lands under path
                    self._stack.__exit__(type(e), e, e.__traceback__)
                    raise
        return bool(self._stack.__exit__(exc_type, exc, tb))

    def _fix_identifiers(self) -> None:
        """Content-derived Matroska identifiers (:mod:`~facetrack_cli.io.matroska`), so that
        the same frames give the same bytes; a layout it does not know is left as written."""
        try:
            make_deterministic(self._tmp)
        except LayoutError:
            pass
        except OSError as e:
            raise FacetrackError(f"{self.path}: cannot write ({e.strerror or e})") from e
