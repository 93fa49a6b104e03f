"""One long video on every core: segments tracked in parallel processes, then joined.

The video is cut at seams (multiples of the tracker's group, so each segment's groups are
those of a whole pass). Each later segment starts ``overlap`` frames before its seam with a
fresh tracker, which acquires the face there; by the seam its pose search has settled on
the pose a whole pass holds, and the overlap's rows are dropped. The filters then run once
over the joined observations Y(t) in the parent (:func:`~facetrack_cli.pipeline.track.
estimate`), so X̂(t) carries across the seams exactly; what differs from a whole pass is
only what the tracker measured just after a seam (tests/pipeline/test_segments.py).

The first segment is tracked in the calling process while worker processes track the others
(:mod:`~facetrack_cli.pipeline.segment_pool`, which can start them before this process has
imported the tracker).
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
from pathlib import Path
from typing import NamedTuple

import numpy as np

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.video import TruncatedVideo, VideoSource, open_video
from facetrack_cli.match.tracker import GROUP
from facetrack_cli.pipeline import segment_pool
from facetrack_cli.pipeline.measure import TrackOptions, measure_rows, value_columns
from facetrack_cli.pipeline.rowstore import RowStore, StoredTable
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.segment_pool import (
    MIN_FRAMES,
    OVERLAP,
    available_cores,
    interrupt_deferred,
    segment_count,
)
from facetrack_cli.pipeline.trackmodel import TrackModel, load_model
from facetrack_cli.progress import progress

__all__ = ["MIN_FRAMES", "OVERLAP", "Segment", "available_cores", "measure_segments", "plan",
           "segment_count"]


class Segment(NamedTuple):
    """Frames ``begin`` to ``stop`` are tracked (``stop`` None: to the end of the stream);
    the rows from ``seam`` on are kept."""

    begin: int
    seam: int
    stop: int | None


def plan(frame_count: int, segments: int, overlap: int = OVERLAP) -> list[Segment]:
    """Cut ``frame_count`` frames into ``segments`` near-equal segments at multiples of
    :data:`GROUP`; each later one begins ``overlap`` (rounded up to a group) before its seam."""
    overlap = -(-overlap // GROUP) * GROUP
    seams = [GROUP * (frame_count * i // segments // GROUP) for i in range(segments)]
    stops: list[int | None] = [*seams[1:], None]
    return [Segment(max(0, seam - overlap), seam, stop)
            for seam, stop in zip(seams, stops, strict=True)]


def measure_segments(
    video_path: Path, model: TrackModel, options: TrackOptions, segments: list[Segment],
    scale: FrameScale, directory: Path,
) -> tuple[StoredTable, float, TruncatedVideo | None]:
    """:func:`~facetrack_cli.pipeline.measure.measure_stored` by segments, the later ones in
    worker processes, every one resized by ``scale`` (chosen once, for the whole video),
    each one's rows kept in a folder of ``directory`` (an existing folder the caller
    removes). A segment that ends before its stop (a truncated file) ends the table there,
    as a whole pass would.

    A worker reaches its segment by passing over the packets before a keyframe undecoded
    (:meth:`~facetrack_cli.io.video.VideoSource.batches`), which numbers the frames as a
    whole pass does unless a damaged packet lies there. Its overlap's timestamps, those of
    frames the segment before it also tracked, tell: where they differ the segment is
    tracked again here, decoding every frame before it, so that its rows, and the last
    pass's count of damaged packets, are those of a whole pass."""
    video = open_video(video_path)
    columns = value_columns(model.muscles, model.manifest["templates"], model.pose is not None)
    bar = progress(total=video.frame_count, desc=Path(video_path).name, quiet=options.quiet)
    quiet = TrackOptions(filter=options.filter, batch=options.batch, quiet=True,
                         engine=options.engine)
    pool = None
    try:
        with interrupt_deferred():  # a Ctrl-C while the pool starts, once it has started
            pool = _workers(len(segments) - 1, model.path)
        later = [pool.apply_async(_measure, (video_path, model.path, quiet, scale, s,
                                             directory / f"segment{i}", columns))
                 for i, s in enumerate(segments[1:], 1)]
        first = RowStore(directory / "segment0", columns)
        measure_rows(video, model, options, scale, first.append, segments[0].begin,
                     segments[0].stop, on_group=bar.update)
        parts = [first]
        results = []
        for result in later:
            results.append(result.get())
            bar.update(len(results[-1][0]))
        pool.close()
    except BaseException:  # an error or Ctrl-C here: the workers' segments are not needed
        if pool is not None:
            pool.terminate()
        raise
    finally:
        if pool is not None:
            pool.join()
        bar.close()
    shortfall = None
    for i, (before, segment, (store, shortfall)) in enumerate(
            zip(segments, segments[1:], results, strict=False), 1):
        if not _continues(parts[-1], before, segment, store.skipped):
            store = RowStore(directory / f"segment{i}-again", columns, segment.seam - segment.begin)
            measure_rows(video, model, quiet, scale, store.append, segment.begin, segment.stop,
                         pass_over=False)
            shortfall = _shortfall(video, segment)
        parts.append(store)
    stores = []
    for store, segment in zip(parts, segments, strict=True):
        if len(store):
            stores.append(store)
        if segment.stop is not None and segment.seam + len(store) < segment.stop:
            break  # the stream ended inside this segment
    if not stores:
        raise FacetrackError(f"{video_path}: no frames decoded")
    return StoredTable(stores), float(video.fps), \
        None if shortfall is None else TruncatedVideo(*shortfall)


def _continues(rows: RowStore, before: Segment, segment: Segment, overlap: np.ndarray) -> bool:
    """Whether ``overlap``, the timestamps of the frames ``segment`` tracked before its
    seam, are those the segment ``before`` it (kept ``rows``) has for the same frames:
    the two passes number the frames alike. True where the segment before ended first."""
    a, b = segment.begin - before.seam, segment.seam - before.seam
    if len(rows) < b:
        return True  # the stream ended before this segment's seam: nothing of it is kept
    return bool(np.array_equal(rows.values("timestamp", a, b), overlap))


def _workers(n: int, model_path: Path | None = None) -> multiprocessing.pool.Pool:
    """``n`` worker processes, each with the model at ``model_path`` loaded
    (:func:`~facetrack_cli.pipeline.segment_pool.start`: those started early, if any)."""
    return segment_pool.start(n, model_path)


def _measure(
    video_path: Path, model_path: Path, options: TrackOptions, scale: FrameScale,
    segment: Segment, directory: Path, columns: list[str],
) -> tuple[RowStore, tuple[Path, int, int | None, int] | None]:
    """A worker's segment: its rows from its seam on, kept in ``directory`` (the store
    also holds the timestamps of the overlap's frames, before the seam), and its pass's
    shortfall as the arguments of :class:`~facetrack_cli.io.video.TruncatedVideo` (which
    does not pickle)."""
    video = open_video(video_path)
    model = segment_pool.loaded(model_path) or load_model(model_path)
    store = RowStore(directory, columns, segment.seam - segment.begin)
    measure_rows(video, model, options, scale, store.append, segment.begin, segment.stop)
    store.flush()
    return store, _shortfall(video, segment)


def _shortfall(video: VideoSource,
               segment: Segment) -> tuple[Path, int, int | None, int] | None:
    """The last pass's shortfall of the last segment (``stop`` None), as arguments of
    :class:`~facetrack_cli.io.video.TruncatedVideo`; None for the others."""
    short = video.shortfall() if segment.stop is None else None
    if short is None:
        return None
    return video.path, short.frames_read, short.frame_count, short.rejected
