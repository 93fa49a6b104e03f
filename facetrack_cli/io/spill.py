"""A table's columns kept on disk, appended a chunk of rows at a time, read back one at a time.

A reader that scores an hour-long take column by column (``facetrack eval``) would otherwise
hold every column it scores at once. Each column is a raw file of its values in a temporary
folder the caller owns; a column reads back as the very values appended, in their dtype.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


class SpilledTable:
    """Numeric columns of one table, in a folder, with the table's header attributes.

    Parameters
    ----------
    directory : Path
        An existing, empty folder the caller removes afterwards.
    attrs : mapping, optional
        The table's attributes (an EXR header's, as :func:`~facetrack_cli.io.states.
        read_states` keeps them in ``DataFrame.attrs``).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     table = SpilledTable(Path(tmp))
    ...     table.append({"frame": np.array([0, 1]), "x.jaw_open": np.array([0.5, 0.25])})
    ...     table.append({"frame": np.array([2]), "x.jaw_open": np.array([0.125])})
    ...     table.columns, len(table), table.values("x.jaw_open").tolist()
    (['frame', 'x.jaw_open'], 3, [0.5, 0.25, 0.125])
    """

    def __init__(self, directory: Path, attrs: Mapping[str, Any] | None = None) -> None:
        self.directory = directory
        self.attrs: dict[str, Any] = dict(attrs or {})
        self.columns: list[str] = []
        self._dtypes: dict[str, np.dtype[Any]] = {}
        self._rows = 0

    def __len__(self) -> int:
        return self._rows

    def _file(self, column: str) -> Path:
        return self.directory / f"{self.columns.index(column)}.raw"

    def append(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Append rows: one 1-D array per column, all of one length; the first chunk names
        the columns (in order) and their dtypes, later chunks give the same columns."""
        if not self.columns:
            self.columns = list(chunk)
            self._dtypes = {name: np.asarray(values).dtype for name, values in chunk.items()}
        elif list(chunk) != self.columns:
            raise ValueError(f"columns {list(chunk)} differ from the table's {self.columns}")
        lengths = {np.asarray(values).size for values in chunk.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns of one chunk differ in length ({sorted(lengths)})")
        for name, values in chunk.items():
            with self._file(name).open("ab") as f:
                np.ascontiguousarray(values, dtype=self._dtypes[name]).tofile(f)
        self._rows += lengths.pop() if lengths else 0

    def add_column(self, name: str, values: np.ndarray) -> None:
        """Add a whole column, as long as those already added (a table read channel by
        channel); it goes after them."""
        values = np.ascontiguousarray(values).reshape(-1)
        if self.columns and values.size != self._rows:
            raise ValueError(f"column {name!r} has {values.size} rows, the table {self._rows}")
        if name in self.columns:
            raise ValueError(f"column {name!r} is already in the table")
        self.columns.append(name)
        self._dtypes[name] = values.dtype
        values.tofile(self._file(name))
        self._rows = values.size

    def dtype(self, column: str) -> np.dtype[Any]:
        """The dtype ``column`` was first appended in."""
        if column not in self.columns:
            raise KeyError(column)
        return self._dtypes[column]

    def values(self, column: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start`` to ``stop`` (None: the last) of ``column``, in the dtype first
        appended; all of them by default, shape (len(self),)."""
        dtype = self.dtype(column)
        stop = self._rows if stop is None else min(stop, self._rows)
        if not 0 <= start <= stop:
            raise ValueError(f"rows {start} to {stop} of a table of {self._rows}")
        with self._file(column).open("rb") as f:
            f.seek(start * dtype.itemsize)
            return np.fromfile(f, dtype=dtype, count=stop - start)
