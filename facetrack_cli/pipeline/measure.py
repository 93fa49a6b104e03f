"""Measuring a video: frames → scores V(t), peaks, ROIs, pose and observations Y(t).

The rows of a state table before any filter (paper §3): decoded in a background thread,
regrouped into the tracker's fixed groups, measured group by group. Memory stays flat in
video length: frames are read and dropped batch by batch, and the per-frame rows (a few
hundred float32 values) go to disk (:mod:`~facetrack_cli.pipeline.rowstore`).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from queue import Empty, Queue

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.atomic import scratch_dir
from facetrack_cli.io.video import TruncatedVideo, VideoSource, open_video
from facetrack_cli.match import align
from facetrack_cli.match.tracker import GROUP, ROI_REGIONS, Measurement, one_thread
from facetrack_cli.match.views import Readings, ViewTracker
from facetrack_cli.pipeline.rowstore import Rows, RowStore, StoredTable
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.trackmodel import TrackModel, video_scale
from facetrack_cli.progress import progress


@dataclass(frozen=True)
class TrackOptions:
    filter: str = "predictive"
    batch: int = 16
    quiet: bool = False
    #: Write the states of a truncated video under the requested names and succeed; by
    #: default they go to ``<name>.partial.<ext>`` and the run fails (:func:`track_one`).
    allow_truncated: bool = False
    #: Processes for one video, each tracking a segment of it (None: every core for a
    #: long video, :mod:`facetrack_cli.pipeline.segments`).
    jobs: int | None = 1
    #: The correlation engine of the template searches, a name of
    #: :data:`~facetrack_cli.match.regions.COMMAND_ENGINES` ("auto": GEMMs or FFTs per
    #: window by the cost model).
    engine: str = "auto"


def prefetch(
    batches: Iterable[tuple[np.ndarray, np.ndarray]],
    convert: Callable[[np.ndarray], np.ndarray],
    depth: int = 2,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Decode ahead in a background thread, so that on two cores decoding and matching
    overlap: FFmpeg (PyAV) and OpenCV release the GIL while decoding and resizing, and
    ``convert`` runs there too. ``convert`` must return new arrays, as the
    reader reuses its buffer."""
    queue: Queue[tuple[np.ndarray, np.ndarray] | BaseException | None] = Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for frames, stamps in batches:
                if stop.is_set():
                    return
                queue.put((convert(frames), np.array(stamps)))
            queue.put(None)
        except BaseException as exc:  # handed to the consumer, raised there
            queue.put(exc)

    worker = threading.Thread(target=produce, name="decode", daemon=True)
    worker.start()
    try:
        while (item := queue.get()) is not None:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while worker.is_alive():  # unblock a producer waiting on a full queue
            try:
                queue.get_nowait()
            except Empty:
                worker.join(timeout=0.05)


def regroup(
    batches: Iterable[tuple[np.ndarray, np.ndarray]], size: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Re-chunk a stream of (frames, timestamps) batches into groups of exactly ``size``
    frames (the last one may be shorter), so results do not depend on the read size.
    The batches must not be overwritten afterwards (see :func:`prefetch`); a group that
    lies within one batch is a view of it."""
    frames_buf: list[np.ndarray] = []
    stamps_buf: list[np.ndarray] = []
    pending = 0
    for frames, stamps in batches:
        frames_buf.append(frames)
        stamps_buf.append(np.asarray(stamps))
        pending += len(frames)
        if pending < size:
            continue
        f = frames_buf[0] if len(frames_buf) == 1 else np.concatenate(frames_buf)
        t = stamps_buf[0] if len(stamps_buf) == 1 else np.concatenate(stamps_buf)
        start = 0
        while pending - start >= size:
            yield f[start:start + size], t[start:start + size]
            start += size
        frames_buf, stamps_buf = [f[start:]], [t[start:]]
        pending -= start
    if pending:
        yield np.concatenate(frames_buf), np.concatenate(stamps_buf)


def measure_video(
    video_path: Path, model: TrackModel, options: TrackOptions,
    scale: FrameScale | None = None,
) -> tuple[pd.DataFrame, float, TruncatedVideo | None]:
    """Scores V, peaks, ROIs, pose and observations Y for every frame decoded; the fps; and
    whether decoding stopped before the container's frame count (a truncated file).
    ``scale``: how the frames are resized (None: :func:`video_scale`). The table in
    memory, as :func:`measure_stored` keeps it on disk."""
    with scratch_dir("rows") as tmp:
        table, fps, shortfall = measure_stored(video_path, model, options, tmp, scale)
        return table.frame(), fps, shortfall


def measure_stored(
    video_path: Path, model: TrackModel, options: TrackOptions, directory: Path,
    scale: FrameScale | None = None,
) -> tuple[StoredTable, float, TruncatedVideo | None]:
    """:func:`measure_video`'s table kept in ``directory`` (an existing folder the caller
    removes), as a :class:`~facetrack_cli.pipeline.rowstore.StoredTable`."""
    video = open_video(video_path)
    if scale is None:
        scale = video_scale(video, model, options.engine)
    store = RowStore(directory / "rows", value_columns(
        model.muscles, model.manifest["templates"], model.pose is not None))
    bar = progress(total=video.frame_count, desc=Path(video_path).name, quiet=options.quiet)
    try:
        measure_rows(video, model, options, scale, store.append, on_group=bar.update)
    finally:
        bar.close()
    if not len(store):
        raise FacetrackError(f"{video_path}: no frames decoded")
    return StoredTable([store]), float(video.fps), video.shortfall()


def measure_rows(
    video: VideoSource,
    model: TrackModel,
    options: TrackOptions,
    scale: FrameScale,
    into: Callable[[Rows], object],
    start: int = 0,
    stop: int | None = None,
    on_group: Callable[[int], object] = lambda n: None,
    pass_over: bool = True,
) -> None:
    """Measure frames ``start`` to ``stop`` (None: the end) of ``video``, resized as
    ``scale`` says and tracked from a fresh tracker at ``start``, handing each group's rows
    to ``into`` (a :class:`~facetrack_cli.pipeline.rowstore.RowStore`'s ``append``, or a
    list's); ``on_group(n)`` after each group of n frames.
    ``start`` and ``stop`` should be multiples of :data:`GROUP`, so that the groups are
    those of a whole pass. ``pass_over``: as :meth:`~facetrack_cli.io.video.VideoSource.
    batches` reaches ``start`` (False: decoding every frame before it)."""
    tracker = model.tracker(scale.face_scale, options.engine)
    bounds = activation_bounds(model.muscles)
    left = None if stop is None else stop - start
    # one torch and OpenCV thread for matching; the second core decodes ahead (prefetch)
    with one_thread():
        grey = prefetch(video.batches(options.batch, grey=True, scale=scale.factor,
                                      start=start, pass_over=pass_over),
                        lambda frames: frames.astype(np.float32))
        for frames, stamps in regroup(grey, GROUP):
            if left is not None:
                frames, stamps = frames[:left], stamps[:left]
                left -= len(frames)
            if len(frames):
                into(_measure_group(tracker, model, frames, stamps, scale.factor, bounds))
                on_group(len(frames))
            if left == 0:
                break


def _measure_group(
    tracker: ViewTracker,
    model: TrackModel,
    frames: np.ndarray,
    stamps: np.ndarray,
    scale: float,
    bounds: tuple[np.ndarray, np.ndarray],
) -> Rows:
    """One group's rows from its grey frames (:func:`group_rows` of the tracker's
    measurement)."""
    return group_rows(tracker, model, tracker.track(frames), stamps, scale, bounds)


def group_rows(
    tracker: ViewTracker,
    model: TrackModel,
    tracked: tuple[Measurement, Readings, np.ndarray],
    stamps: np.ndarray,
    scale: float,
    bounds: tuple[np.ndarray, np.ndarray],
) -> Rows:
    """One group's rows from ``tracker``'s measurement of it (:meth:`ViewTracker.track`):
    confidence, observations, scores, peaks, ROIs and pose side by side
    (:func:`value_columns`), as one float32 block; frame positions divided by ``scale``,
    the factor the frames were resized by. The scores, peaks and ROIs are those of the view
    each frame was tracked with; Y(t) and the confidence blend the views around its head
    turn (:meth:`TrackModel.observe`). A failed frame's Y(t) is NaN."""
    m, readings, pose = tracked
    B = len(m.success)
    # Y(t) observes bounded controls: an extrapolating network is held to the range
    Y = np.clip(model.observe(readings), *bounds)
    rois = tracker.rois(m.S, readings.view)
    s, angle, tx, ty = align.decompose(m.S)
    values = np.concatenate(
        [
            m.confidence[:, None],
            np.where(m.success[:, None], Y, np.nan),
            m.scores,
            m.peaks.reshape(B, -1) / scale,
            np.concatenate([rois[r] for r in ROI_REGIONS], axis=1) / scale,
            np.stack([s, angle, tx / scale, ty / scale], axis=1),
            pose if model.pose is not None else np.empty((B, 0)),
        ],
        axis=1,
        dtype=np.float32,
    )
    return Rows(np.asarray(stamps, dtype=np.float64), m.success.astype(np.int64), values)


def value_columns(muscles: list[str], templates: list[str], turns: bool = False) -> list[str]:
    """The float32 columns of a state table, in order, after ``frame, timestamp, success``;
    ``pose.yaw|pitch`` with ``turns`` (a model with head views estimates them)."""
    return [
        "confidence",
        *(f"y.{m}" for m in muscles),
        *(f"score.{t}" for t in templates),
        *(f"peak.{t}.{c}" for t in templates for c in "xy"),
        *(f"roi.{r}.{c}" for r in ROI_REGIONS for c in "xywh"),
        *(f"pose.{c}" for c in ("scale", "roll", "tx", "ty")),
        *(f"pose.{c}" for c in ("yaw", "pitch") if turns),
    ]


def rows_table(chunks: list[Rows], muscles: list[str], templates: list[str],
           turns: bool = False) -> pd.DataFrame:
    """The per-frame table from the groups' rows, which are released as they are copied:
    the table's float32 values are one block, held once (memory flat in video length
    but for that block)."""
    columns = value_columns(muscles, templates, turns)
    n = sum(len(c.timestamp) for c in chunks)
    # column-major: each column (an EXR channel) is contiguous, written without a copy
    values = np.empty((n, len(columns)), np.float32, order="F")
    stamps = np.empty(n)
    success = np.empty(n, np.int64)
    pending = deque(chunks)
    chunks.clear()
    start = 0
    while pending:
        rows = pending.popleft()
        stop = start + len(rows.timestamp)
        values[start:stop], stamps[start:stop], success[start:stop] = (
            rows.values, rows.timestamp, rows.success)
        start = stop
    table = pd.DataFrame(values, columns=columns, copy=False)
    table.insert(0, "frame", np.arange(n, dtype=np.int64))
    table.insert(1, "timestamp", stamps)
    table.insert(2, "success", success)
    return table

