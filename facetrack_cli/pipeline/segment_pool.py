"""The worker processes of one long video's segments (:mod:`~facetrack_cli.pipeline.segments`),
their start before this process has imported the tracker, and the start method of every
worker pool of facetrack (:func:`worker_context`).

A worker pays its start-up before it can track: the tracker's libraries (torch among them)
and the model bundle. The workers are forked from a server process that imports those
libraries once (:func:`worker_context`), so a pool of n workers pays the imports once, and
later pools of the same process not at all. Started where the segments are measured, after
this process has paid the same start-up, the workers begin their segments that much later
than this process begins the first one, and this process then waits for them at the end.
:func:`started_early` starts the workers as soon as the video's length says that it will be
cut into segments, before the tracker's imports here, so that both start-ups run side by
side; each worker loads the model in its initializer, while it waits for its segment.

This module imports no more than the standard library and the video reader (no torch), so
that the command can call it first.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.pool
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from facetrack_cli.pipeline.worker_server import SERVER_VARIABLE

#: Frames tracked before each seam and dropped (about 2 s at 30 fps): a fresh tracker's
#: pose settles on a whole pass's within a few groups of acquiring the face
#: (tests/pipeline/test_segments.py holds the joined rows to a whole pass).
OVERLAP = 64
#: Videos shorter than this are tracked in one process: segments save tracking time but add
#: a worker's start (imports and the model), so they pay only from a few thousand frames
#: (``benchmarks/bench_targets.py`` measures ``--jobs`` against one process).
MIN_FRAMES = 3000
#: The tracker's group of frames (:data:`facetrack_cli.match.tracker.GROUP`, which
#: tests/pipeline/test_segments.py holds equal): seams fall on its multiples.
GROUP = 8

#: What facetrack's worker processes run, imported once by the server they are forked from:
#: a long video's segments, ``analyze``'s units, and a local Dask cluster's tasks (videos
#: of a batch, takes of a corpus). One list for every pool, as a process has one server.
WORKER_MODULES = ("facetrack_cli.pipeline.segments", "facetrack_cli.pipeline.analyze",
                  "distributed", "facetrack_cli.pipeline.workers",
                  "facetrack_cli.pipeline.batch", "facetrack_cli.pipeline.people",
                  "facetrack_cli.pipeline.corpus")

#: Imported by the server before :data:`WORKER_MODULES`: SIGINT ignored there, and in the
#: workers (its SERVER_VARIABLE marks the server's start).
SERVER_MODULE = "facetrack_cli.pipeline.worker_server"

#: Models the initializer of this worker process loaded, by bundle path.
_loaded: dict[str, Any] = {}
#: A pool :func:`started_early` started and no segments have taken yet, with its size.
_early: tuple[int, multiprocessing.pool.Pool] | None = None


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def segment_count(frame_count: int | None, jobs: int | None, overlap: int = OVERLAP) -> int:
    """Segments to cut a video of ``frame_count`` frames into: ``jobs`` (None: the cores
    for a video of :data:`MIN_FRAMES` frames or more, else 1), at most one per
    2 × ``overlap`` frames; 1 when the container does not announce its length."""
    if frame_count is None:
        return 1
    if jobs is None:
        jobs = available_cores() if frame_count >= MIN_FRAMES else 1
    return max(1, min(jobs, frame_count // max(2 * overlap, 2 * GROUP)))


def _ready(model_path: str | None) -> None:
    """A worker's initializer: SIGINT ignored (from before it imports torch: Ctrl-C is the
    parent's to handle, which ends the workers, and no worker prints a traceback of its
    own), then the model at ``model_path`` loaded for its segment. A model that does not
    load is left to the segment, whose error the parent then raises."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if model_path is None:
        return
    try:
        from facetrack_cli.pipeline.trackmodel import load_model

        _loaded[model_path] = load_model(Path(model_path))
    except Exception:  # an initializer that raises is restarted by the pool, for ever
        pass


def loaded(model_path: Path) -> Any:
    """The model this worker's initializer loaded from ``model_path``, or None."""
    return _loaded.get(str(model_path))


def worker_context() -> multiprocessing.context.BaseContext:
    """The start method of facetrack's worker processes (pools and Dask's local workers):
    ``forkserver``, the server preloaded with :data:`WORKER_MODULES` (``spawn`` where there
    is no fork server).

    A worker is forked from the server, which has imported the modules and run nothing
    else: it starts without importing torch and the tracker again, from a process with one
    thread (the current process is not forked: torch's thread pools do not survive a
    fork; a worker starts its own at its first operation). The server is started here, the
    first time, and keeps the environment variables of that moment; the working directory
    and ``sys.path`` are each worker's parent's.

    The server ignores SIGINT from before its imports, and so do its workers
    (:mod:`~facetrack_cli.pipeline.worker_server`): a Ctrl-C is this process's to handle.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    from multiprocessing import forkserver

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([SERVER_MODULE, *WORKER_MODULES])
    saved = os.environ.get(SERVER_VARIABLE)
    os.environ[SERVER_VARIABLE] = "1"  # inherited by the server if it starts now, not later
    try:
        forkserver.ensure_running()
    finally:
        if saved is None:
            del os.environ[SERVER_VARIABLE]
        else:
            os.environ[SERVER_VARIABLE] = saved
    return context


def start(n: int, model_path: Path | None = None) -> multiprocessing.pool.Pool:
    """``n`` worker processes (:func:`worker_context`), each with the model at
    ``model_path`` loaded: the one :func:`started_early` started for this many, or new
    ones."""
    global _early
    if _early is not None and _early[0] == n:
        pool, _early = _early[1], None
        return pool
    return worker_context().Pool(
        n, initializer=_ready, initargs=(None if model_path is None else str(model_path),))


@contextlib.contextmanager
def started_early(video: Path, model_path: Path, jobs: int | None) -> Iterator[None]:
    """Within the block, the workers that tracking ``video`` with ``jobs`` will ask
    :func:`start` for, started now (none when it will not cut the video into segments, or
    when the video does not open: the tracking then says why). On leaving the block, the
    pool is ended if nothing took it."""
    global _early
    from facetrack_cli.errors import FacetrackError
    from facetrack_cli.io.video import open_video

    count = 1
    if jobs != 1:
        # a video that does not open starts no workers: the tracking then says why
        with contextlib.suppress(FacetrackError, OSError, ValueError):
            count = segment_count(open_video(video).frame_count, jobs)
    if count > 1:
        with interrupt_deferred():  # a Ctrl-C while the pool starts, once it has started
            _early = (count - 1, start(count - 1, model_path))
    try:
        yield
    finally:
        if _early is not None:
            pool, _early = _early[1], None
            pool.terminate()
            pool.join()


@contextlib.contextmanager
def interrupt_deferred() -> Iterator[None]:
    """Hold a SIGINT that arrives in the block until it ends (in the main thread): a pool
    interrupted half-built could be neither used nor ended."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda number, frame: caught.append(number))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt
