"""Progress bars on stderr that stay quiet when stderr is not a terminal or with --quiet."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(
    items: Iterable[T] | None = None,
    *,
    total: int | None = None,
    desc: str = "",
    unit: str = "frame",
    quiet: bool = False,
) -> tqdm:
    """A tqdm bar on stderr, disabled when ``quiet`` or when stderr is not a TTY.

    Use it as an iterator wrapper or call ``.update(n)`` by hand; the rate it shows
    is in ``unit``/s (frames per second for the video commands).
    """
    disable = quiet or not sys.stderr.isatty()
    return tqdm(
        items,
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        disable=disable,
        dynamic_ncols=True,
        leave=False,
    )


def iterate(items: Iterable[T], **kwargs: object) -> Iterator[T]:
    """Iterate ``items`` behind a progress bar (see :func:`progress`)."""
    yield from progress(items, **kwargs)  # type: ignore[arg-type]
