"""A state table's rows kept on disk as they are measured, so that tracking an hour holds
what tracking a minute holds.

A views model's row is 307 float32 values: an hour at 30 frames/s is 133 MB, and the table,
its estimates and the state files' copies of it held that several times over. Here a
run's rows (:class:`Rows`, a group at a time) go to a
:class:`RowStore`, one per pass or segment, a column file each in a folder the caller owns
(:class:`~facetrack_cli.io.spill.SpilledTable`); :class:`StoredTable` reads the passes
back as one table, a column or a block of rows at a time, as
:func:`~facetrack_cli.io.states.write_state_files` and the filters read it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from facetrack_cli.io.spill import SpilledTable


class Rows(NamedTuple):
    """Rows of the state table for a run of frames: those of
    :func:`~facetrack_cli.pipeline.measure.group_rows`."""

    timestamp: np.ndarray  # (B,) float64
    success: np.ndarray  # (B,) int64
    values: np.ndarray  # (B, len(value_columns(...))) float32


#: Rows gathered in memory before they are appended to the column files: 2.5 MB of a
#: views model's rows, so an hour's run opens each file some fifty times.
FLUSH_ROWS = 2048
#: The columns every state table starts with, before the measured values.
HEAD = ("frame", "timestamp", "success")
#: Their dtypes; every measured value is float32.
_HEAD_DTYPES = {"frame": np.int64, "timestamp": np.float64, "success": np.int64}


def _dtype(name: str) -> np.dtype[Any]:
    return np.dtype(_HEAD_DTYPES.get(name, np.float32))


class RowStore:
    """The rows of one pass over frames, appended group by group.

    Parameters
    ----------
    directory : Path
        A folder to create (it must not exist), removed by the caller's temporary folder.
    columns : list of str
        The names of the columns of :attr:`Rows.values`
        (:func:`~facetrack_cli.pipeline.measure.value_columns`).
    skip : int
        Rows to leave out at the start (a segment's overlap with the one before): their
        timestamps are kept in :attr:`skipped`.

    A store pickles (to a worker's parent) once :meth:`flush` has written what it holds.
    """

    def __init__(self, directory: Path, columns: list[str], skip: int = 0) -> None:
        directory.mkdir(parents=True)
        self.columns = list(columns)
        self._table = SpilledTable(directory)
        self._pending: list[Rows] = []
        self._held = 0  # rows in _pending
        self._skip = skip
        self._skipped: list[np.ndarray] = []
        self.rows = 0

    def __len__(self) -> int:
        return self.rows

    @property
    def skipped(self) -> np.ndarray:
        """The timestamps of the rows left out at the start."""
        return np.concatenate(self._skipped) if self._skipped else np.empty(0)

    def append(self, rows: Rows) -> None:
        """Add a group's rows (after the first ``skip`` rows of the pass)."""
        if self._skip:
            drop = min(self._skip, len(rows.timestamp))
            self._skipped.append(np.array(rows.timestamp[:drop]))
            rows = Rows(*(part[drop:] for part in rows))
            self._skip -= drop
        if len(rows.timestamp) == 0:
            return
        self._pending.append(rows)
        self.rows += len(rows.timestamp)
        self._held += len(rows.timestamp)
        if self._held >= FLUSH_ROWS:
            self.flush()

    def flush(self) -> None:
        """Write the rows held in memory to the column files."""
        if not self._pending:
            return
        values = np.concatenate([r.values for r in self._pending])
        chunk = {
            "timestamp": np.concatenate([r.timestamp for r in self._pending]),
            "success": np.concatenate([r.success for r in self._pending]),
            **{name: values[:, j] for j, name in enumerate(self.columns)},
        }
        self._pending.clear()
        self._held = 0
        self._table.append(chunk)

    def __getstate__(self) -> dict[str, Any]:
        if self._pending:
            raise ValueError("flush a row store before it is pickled")
        return self.__dict__

    def values(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start`` to ``stop`` of column ``name`` (``timestamp``, ``success`` or a
        value column), as measured."""
        self.flush()
        if not self._table.columns:
            return np.empty(0, _dtype(name))
        return self._table.values(name, start, stop)


def block_of(table: Any, start: int, stop: int) -> pd.DataFrame:
    """Rows ``start`` to ``stop`` of a table read a column at a time (its ``columns`` and
    ``values(name, start, stop)``), every column, indexed from ``start``."""
    stop = min(stop, len(table))
    return pd.DataFrame({name: table.values(name, start, stop) for name in table.columns},
                        index=pd.RangeIndex(start, stop))


class StoredTable:
    """Passes' stores read as one state table (:class:`~facetrack_cli.io.states.
    StateColumns`): ``frame`` (0, 1, ...), ``timestamp``, ``success``, then the value
    columns; the same columns and dtypes as
    :func:`~facetrack_cli.pipeline.measure.rows_table` gives."""

    def __init__(self, stores: list[RowStore]) -> None:
        if not stores:
            raise ValueError("a stored table needs a store")
        self.stores = stores
        self.columns = [*HEAD, *stores[0].columns]
        self._starts = np.cumsum([0, *(len(s) for s in stores)])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def dtype(self, name: str) -> np.dtype[Any]:
        if name not in self.columns:
            raise KeyError(name)
        return _dtype(name)

    def values(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start`` to ``stop`` (None: the last) of column ``name``."""
        stop = len(self) if stop is None else min(stop, len(self))
        if name == "frame":
            return np.arange(start, stop, dtype=np.int64)
        self.dtype(name)
        parts = []
        for store, first in zip(self.stores, self._starts, strict=False):
            lo, hi = max(start, first), min(stop, first + len(store))
            if lo < hi:
                parts.append(store.values(name, int(lo - first), int(hi - first)))
        return np.concatenate(parts) if parts else np.empty(0, self.dtype(name))

    def block(self, start: int, stop: int) -> pd.DataFrame:
        """Rows ``start`` to ``stop``, every column, indexed from ``start``."""
        return block_of(self, start, stop)

    def frame(self) -> pd.DataFrame:
        """The whole table in memory, as :func:`~facetrack_cli.pipeline.measure.rows_table`
        builds it: the value columns one float32 block."""
        names = self.columns[len(HEAD):]
        values = np.empty((len(self), len(names)), np.float32, order="F")
        for j, name in enumerate(names):
            values[:, j] = self.values(name)
        table = pd.DataFrame(values, columns=names, copy=False)
        table.insert(0, "frame", self.values("frame"))
        table.insert(1, "timestamp", self.values("timestamp"))
        table.insert(2, "success", self.values("success"))
        return table
