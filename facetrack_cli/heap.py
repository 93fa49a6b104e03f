"""The C allocator's free memory given back to the system (glibc's ``malloc_trim``)."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):  # not glibc: no malloc_trim
        return None


def trim() -> None:
    """Return the pages the C allocator holds free to the system (glibc; elsewhere nothing).

    glibc keeps freed memory in its heaps for reuse. After a video is measured that is the
    frame batches and search buffers of every thread, tens of MB; the state files written
    next (an EXR of one chunk, which OpenEXR holds about three times over) would come on top
    of it.
    """
    release = _malloc_trim()
    if release is not None:
        release(0)
