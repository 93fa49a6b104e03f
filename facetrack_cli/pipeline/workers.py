"""What the Dask workers of :mod:`facetrack_cli.pipeline.cluster` run: the values every
task of a run shares, and the call that hands them to a task (imported where a cluster is
used, so that a run in one process does not import Dask)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, TypeVar

import distributed
from distributed.diagnostics.plugin import WorkerPlugin
from tqdm import tqdm

R = TypeVar("R")


class Shared(WorkerPlugin):
    """Values every task of a run needs (e.g. a model bundle's bytes), held by each worker."""

    def __init__(self, values: dict[str, Any]) -> None:
        self.values = values


def with_shared(function: Callable[..., R], plugin: str, *args: Any) -> R:
    """``function(*args, **shared)`` on a worker, ``shared`` from its :class:`Shared` plugin."""
    shared: Shared = distributed.get_worker().plugins[plugin]  # type: ignore[assignment]
    # tqdm's default lock is a multiprocessing RLock, a named semaphore: a worker that is
    # terminated (Ctrl-C, a lost node) leaves it to multiprocessing's resource tracker,
    # which then warns on the client's stderr. A worker's bars are off; a thread lock does.
    tqdm.set_lock(threading.RLock())
    return function(*args, **shared.values)
