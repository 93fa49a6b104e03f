"""Where many independent tasks run: in this process, on a Dask ``LocalCluster``, or on a
Dask cluster the user already runs (``dask scheduler`` + ``dask worker``).

The engine is Dask distributed; this module only chooses the cluster, sends what every
task needs to each worker once, shows a progress bar over the tasks on the client, turns
a task that raised (or whose workers kept dying, ``KilledWorker``) into a result row, and
cancels everything on Ctrl-C. A worker that dies mid-task is Dask's to handle: the
scheduler runs the task again on another worker, up to :data:`ALLOWED_FAILURES` times on a
local cluster (on the user's, as its ``distributed.scheduler.allowed-failures`` says).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from facetrack_cli.errors import FacetrackError
from facetrack_cli.pipeline import segment_pool
from facetrack_cli.progress import progress

if TYPE_CHECKING:
    import distributed

# Dask is imported where a cluster is used: a run of many videos in this process (one job,
# no scheduler; ``track --out-dir``, ``eval --truth-dir``) starts without paying for it.

R = TypeVar("R")
#: Seconds to keep trying to reach a scheduler. Dask retries a refused connection until
#: then, so a scheduler started a moment after the command is still found; the command's
#: imports and model check come first, and with them an address where nothing listens is
#: refused, named, within 10 s of the command's start (issue 26).
CONNECT_TIMEOUT = 3
#: Seconds to wait, once connected, for the scheduler's first worker to join (workers
#: may still be starting on their hosts).
WORKER_TIMEOUT = 60
#: Seconds a local worker is given to stop, its task cancelled by Ctrl-C (or a failure),
#: before its nanny kills it: a task does not stop mid-video, so waiting longer only delays
#: the command's exit.
STOP_TIMEOUT = 0.5
#: Workers that may die running one task before it counts as failed (``KilledWorker``):
#: a video that crashes every worker it meets must not take the whole run with it.
ALLOWED_FAILURES = 3


class Interrupted(FacetrackError):
    """Ctrl-C during a run of tasks: the tasks were cancelled (exit status 1)."""


@contextlib.contextmanager
def connect(jobs: int = 1, scheduler: str | None = None) -> Iterator[distributed.Client | None]:
    """A Dask client for ``jobs`` local worker processes or for ``scheduler``; ``None``
    (run in this process, one task after another) for one job and no scheduler.

    Parameters
    ----------
    jobs : int
        Worker processes of a ``LocalCluster`` (one thread each) when ``scheduler`` is None.
    scheduler : str, optional
        Address of a running scheduler, e.g. ``tcp://host:8786``; its workers must see the
        same files (a shared disk) and have facetrack installed.

    Raises
    ------
    FacetrackError
        The scheduler cannot be reached within :data:`CONNECT_TIMEOUT` seconds, or no
        worker joins it within :data:`WORKER_TIMEOUT` seconds.
    """
    if scheduler is None and jobs == 1:
        yield None
        return
    import dask
    import distributed

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            # the workers fork from facetrack's server, started here with its tasks'
            # modules imported (Dask's own preload list, set when it first asks for the
            # context, does not apply to a server already running)
            method = segment_pool.worker_context().get_start_method()
            stack.enter_context(dask.config.set({
                "distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                "distributed.worker.multiprocessing-method": method,
            }))
            # a Ctrl-C while the cluster starts is held until it has started, and then
            # ends it: interrupted half made, the cluster could not be closed, and Dask's
            # exit hook and the workers then starting printed their tracebacks
            with segment_pool.interrupt_deferred():
                cluster = stack.enter_context(
                    distributed.LocalCluster(
                        n_workers=jobs,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        # its small HTTP server (health checks) on a free port: by default it
                        # tries 8787 and warns when another cluster holds it
                        scheduler_kwargs={"dashboard_address": ":0"},
                        # facetrack reports a task's failure itself, in one line; the workers'
                        # own errors while the cluster shuts down (a heartbeat to a scheduler
                        # already gone, after Ctrl-C) are noise on the user's terminal
                        silence_logs=logging.CRITICAL,
                    )
                )
                client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(
                    distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
                )
            except (OSError, TimeoutError, ValueError) as exc:
                reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise FacetrackError(
                    f"--scheduler {scheduler}: cannot connect within {CONNECT_TIMEOUT} s "
                    f"({reason})"
                ) from None
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
            except TimeoutError:
                raise FacetrackError(
                    f"--scheduler {scheduler}: no worker joined within {WORKER_TIMEOUT} s"
                ) from None
        try:
            yield client
        except BaseException:
            # Ctrl-C, or a failure: the tasks are cancelled, but a local worker closes only
            # once the task it runs returns (the cluster's close waits 4 s for each, then
            # kills it): this run's own workers are stopped at once instead. Their temporary
            # files are the caller's to remove (io.atomic.remove_partials).
            if scheduler is None:
                _stop_workers(cluster)
            raise


def _stop_workers(cluster: distributed.LocalCluster) -> None:
    """Close the workers of a ``LocalCluster`` this process started, each given
    :data:`STOP_TIMEOUT` seconds to stop before its nanny kills it. A closed nanny starts no
    other worker, so the cluster's own close then finds nothing left to wait for."""

    async def close_all() -> None:
        await asyncio.gather(*(nanny.close(timeout=STOP_TIMEOUT)
                               for nanny in list(cluster.workers.values())),
                             return_exceptions=True)

    with contextlib.suppress(Exception):  # the cluster's own close is there to fall back on
        cluster.sync(close_all)


def run_tasks(
    client: distributed.Client | None,
    function: Callable[..., R],
    calls: Sequence[tuple[str, tuple[Any, ...]]],
    failed: Callable[[int, BaseException], R],
    *,
    shared: dict[str, Any] | None = None,
    desc: str = "",
    unit: str = "task",
    quiet: bool = False,
) -> list[R]:
    """``function(*args, **shared)`` for each ``(key, args)`` of ``calls``, in order.

    Parameters
    ----------
    client : distributed.Client or None
        From :func:`connect`; ``None`` runs the calls here, one after another.
    function : callable
        Importable by the workers (a module-level function of facetrack).
    calls : sequence of (str, tuple)
        A Dask key prefix naming the task (e.g. ``"track-take1"``) and its arguments.
    failed : callable
        ``failed(i, exc)`` → the result for call ``i`` when it raised (on a cluster: also
        when Dask gave up on it, e.g. ``KilledWorker``). It must not raise.
    shared : dict, optional
        Keyword arguments every call gets, sent to each worker once rather than with
        every task: held by a worker plugin (:class:`~facetrack_cli.pipeline.workers.Shared`),
        which the scheduler also gives to the workers that join later — one restarted
        after it was killed.

    Raises
    ------
    Interrupted
        Ctrl-C: the tasks not yet finished were cancelled.
    """
    shared = shared or {}
    bar = progress(total=len(calls), desc=desc, unit=unit, quiet=quiet)
    results: dict[int, R] = {}
    try:
        if client is None:
            for i, (_, args) in enumerate(calls):
                try:
                    results[i] = function(*args, **shared)
                except Exception as exc:  # as on a cluster: a row, and the others go on
                    results[i] = failed(i, exc)
                bar.update(1)
        else:
            _on_cluster(client, function, calls, failed, shared, bar, results)
    except KeyboardInterrupt:
        raise Interrupted(
            f"interrupted; {len(results)} of {len(calls)} {unit}s had finished, "
            "the others were cancelled"
        ) from None
    finally:
        bar.close()
    return [results[i] for i in range(len(calls))]


def _on_cluster(
    client: distributed.Client,
    function: Callable[..., R],
    calls: Sequence[tuple[str, tuple[Any, ...]]],
    failed: Callable[[int, BaseException], R],
    shared: dict[str, Any],
    bar: Any,
    results: dict[int, R],
) -> None:
    """Submit every call, then fill ``results`` as the tasks finish (see :func:`run_tasks`)."""
    import distributed

    from facetrack_cli.pipeline.workers import Shared, with_shared

    # unique names per run, so that two runs on one cluster never share a task or a plugin
    plugin = f"facetrack-shared-{uuid.uuid4().hex}"
    client.register_plugin(Shared(shared), name=plugin)
    futures = {
        client.submit(
            with_shared, function, plugin, *args, key=f"{key}-{uuid.uuid4().hex}"
        ): i
        for i, (key, args) in enumerate(calls)
    }
    try:
        for future in distributed.as_completed(list(futures)):
            i = futures[future]
            try:
                results[i] = future.result()
            except Exception as exc:  # the task raised, or Dask gave up on it
                results[i] = failed(i, exc)
            bar.update(1)
    except BaseException:
        client.cancel(list(futures), force=True)
        raise
    finally:
        with contextlib.suppress(Exception):  # a cluster going away forgets it anyway
            client.unregister_worker_plugin(plugin)
