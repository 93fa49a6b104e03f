"""Streaming video input and atomic video output (DESIGN.md "File contracts").

Input is a video file decoded by OpenCV's FFmpeg backend or a folder of numbered images; either
is read as a stream of fixed-size batches into one reused buffer, so memory does not grow with
the length of the video. Output goes through :func:`facetrack_cli.io.atomic.atomic_path`:
lossless FFV1 (``.mkv``) for ground truth, ``mp4v`` (``.mp4``) for previews; both are
byte-for-byte the same for the same frames (Matroska identifiers are derived from the content,
:mod:`~facetrack_cli.io.matroska`).

A truncated video file decodes what it can: the stream simply ends early (``frame_count``, read
from the container, is then larger than the number of frames delivered); after the last batch,
:meth:`VideoSource.shortfall` says whether decoding stopped early. FFmpeg may print a one-line
notice such as "File ended prematurely" on stderr.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.io.matroska import LayoutError, make_deterministic

DEFAULT_FPS = 30.0
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})
CODECS = {"ffv1": "FFV1", "mp4v": "mp4v"}
#: Frames a complete pass may fall short of the container's count. FFmpeg derives the count of
#: some containers from duration × fps, an estimate that can be off by one; for the mp4 and mkv
#: files of our writers it is exact (fixtures/clip/video.mp4: 120 of 120; an FFV1 .mkv cut to
#: half its bytes, fixtures/bad/truncated.mkv: 7 of 16).
FRAME_COUNT_TOLERANCE = 1


class TruncatedVideo(FacetrackError):
    """Decoding stopped before the container's frame count (a truncated or damaged file)."""

    def __init__(self, path: Path, frames_read: int, frame_count: int) -> None:
        super().__init__(f"{path}: decoding stopped at frame {frames_read} of {frame_count} "
                         "(truncated or damaged file)")
        self.frames_read = frames_read
        self.frame_count = frame_count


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


class _CaptureReader:
    """Frames of a video file via OpenCV's FFmpeg backend, decoded into caller buffers."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
        self.timestamp: float | None = None

    def read(self, out: np.ndarray) -> bool:
        """Decode the next frame into ``out`` (H, W, 3) uint8; False at the end of the stream."""
        ok, image = self.capture.read(out)
        if not ok or image is None:
            return False
        if not np.shares_memory(image, out):  # OpenCV allocated anew: size or layout changed
            if image.shape != out.shape:
                h, w = out.shape[:2]
                raise FacetrackError(
                    f"{self.path}: frame size changed mid-stream from {w}x{h} to "
                    f"{image.shape[1]}x{image.shape[0]}"
                )
            out[...] = image
        msec = self.capture.get(cv2.CAP_PROP_POS_MSEC)
        self.timestamp = msec / 1000.0 if msec >= 0 else None
        return True

    def close(self) -> None:
        self.capture.release()


class _FolderReader:
    """Frames of a folder of numbered images, in natural order; no timestamps."""

    def __init__(self, images: list[Path]) -> None:
        self.images = images
        self.index = 0
        self.timestamp: float | None = None

    def read(self, out: np.ndarray) -> bool:
        """Load the next image into ``out`` (H, W, 3) uint8 BGR; False after the last one."""
        if self.index >= len(self.images):
            return False
        path = self.images[self.index]
        image = _read_image(path)
        if image.shape != out.shape:
            h, w = out.shape[:2]
            raise FacetrackError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]} but the folder's first "
                f"image is {w}x{h}; all images must have the same size"
            )
        out[...] = image
        self.index += 1
        return True

    def close(self) -> None:
        pass


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FacetrackError(f"{path}: not an image OpenCV can read")
    return image


class VideoSource:
    """A stream of BGR frames with timestamps; made by :func:`open_video`.

    Attributes
    ----------
    path : Path
        The video file or image folder.
    fps : float
        Frames per second: the container's rate, or 30 for image folders and containers that
        carry none, unless the caller overrides it.
    size : tuple of int
        Frame size ``(width, height)`` in pixels, from the first decoded frame.
    frame_count : int or None
        Number of frames announced by the container (None if unknown), or the number of
        images. A truncated file announces more than it delivers.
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
    ) -> None:
        self.path = path
        self.fps = fps
        self.size = size
        self.frame_count = frame_count
        self.frames_read = 0
        self._images = images

    def batches(self, n: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Yield the whole stream, from the first frame, in batches of at most ``n`` frames.

        Each call starts a new pass (the file is reopened). Memory is one (n, H, W, 3) buffer.

        Parameters
        ----------
        n : int
            Batch size B; the last batch may be shorter.

        Yields
        ------
        frames : np.ndarray
            (B, H, W, 3) uint8 BGR — a view of one buffer that the next batch overwrites,
            so copy what you keep.
        timestamps : np.ndarray
            (B,) float64 seconds: the container's presentation times where present and
            increasing, otherwise ``frame / fps`` continued from the last good time
            (always ``frame / fps`` for image folders).
        """
        if n < 1:
            raise ValueError(f"batch size must be >= 1, got {n}")
        w, h = self.size
        frames = np.empty((n, h, w, 3), dtype=np.uint8)
        times = np.empty(n, dtype=np.float64)
        clock = _Clock(self.fps)
        reader: _CaptureReader | _FolderReader
        reader = _CaptureReader(self.path) if self._images is None else _FolderReader(self._images)
        self.frames_read = 0
        b = 0
        try:
            while reader.read(frames[b]):
                times[b] = clock.next(reader.timestamp)
                self.frames_read += 1
                b += 1
                if b == n:
                    yield frames, times.copy()
                    b = 0
            if b:
                yield frames[:b], times[:b].copy()
        finally:
            reader.close()


    def shortfall(self) -> TruncatedVideo | None:
        """After a whole :meth:`batches` pass: the error to report if decoding stopped more
        than :data:`FRAME_COUNT_TOLERANCE` frames before ``frame_count``, else None."""
        if self.frame_count is None or self.frames_read >= self.frame_count - FRAME_COUNT_TOLERANCE:
            return None
        return TruncatedVideo(self.path, self.frames_read, self.frame_count)


def open_video(path: str | os.PathLike[str], fps: float | None = None) -> VideoSource:
    """Open a video file or a folder of numbered images as a :class:`VideoSource`.

    The first frame is decoded here, so a file that opens but holds no decodable frame is
    refused at once. Image folders take every ``.png/.jpg/.jpeg/.bmp/.tif/.tiff`` file (not
    hidden ones) in natural order ("frame2" before "frame10"); a later image whose size differs
    from the first is refused when the stream reaches it.

    Parameters
    ----------
    path : path-like
        Video file (any format OpenCV's FFmpeg backend decodes) or folder of images.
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
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    try:
        if not capture.isOpened():
            raise FacetrackError(f"{path}: not a video file OpenCV's FFmpeg backend can decode")
        ok, first = capture.read()
        if not ok or first is None:
            raise FacetrackError(f"{path}: no decodable video frame (corrupt or truncated file)")
        container_fps = capture.get(cv2.CAP_PROP_FPS)
        count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    finally:
        capture.release()
    if fps is None:
        fps = container_fps if math.isfinite(container_fps) and container_fps > 0 else DEFAULT_FPS
    frame_count = int(count) if math.isfinite(count) and count > 0 else None
    return VideoSource(path, fps, (first.shape[1], first.shape[0]), frame_count)


class VideoSink:
    """Write frames to a video file atomically; use as a context manager.

    Frames go to a temporary file beside ``path`` (same extension, so FFmpeg picks the
    container) that is renamed onto ``path`` when the ``with`` block ends normally; if the
    block raises, the temporary file is removed and nothing appears under ``path``.

    Parameters
    ----------
    path : path-like
        Output file: ``.mkv`` for FFV1 (lossless), ``.mp4`` for mp4v.
    fps : float
        Frame rate written to the container.
    size : tuple of int
        Frame size ``(width, height)`` in pixels.
    codec : {"ffv1", "mp4v"}
        FFV1 is lossless (ground truth); mp4v is lossy (previews).
    is_color : bool
        Frames are (H, W, 3) uint8 BGR if True, (H, W) uint8 grey otherwise.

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
        codec: str = "ffv1",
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
                str(tmp), cv2.CAP_FFMPEG, fourcc, self.fps, self.size, self.is_color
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
        self._writer.write(frame)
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
