"""Per-frame state tables as CSV (pandas) or OpenEXR (DESIGN.md "File contracts": States).

CSV is written with pandas' shortest round-trip float repr (the very text ``to_csv`` writes,
formatted in bulk by :mod:`facetrack_cli.io.csvtext`), so float64 and float32 values both
read back bit-exactly (a float32 column reads back as float64 holding the same value; cast it
back with ``astype(np.float32)``). A fixed ``'%.9g'`` would round-trip float32 but truncate
float64 timestamps. CSV carries no attributes.

EXR holds one FLOAT (float32) channel per column, named exactly as the column, in a 1 × n_frames
scanline image (width n_frames, height 1 — REFERENCE §5: smaller and faster than n × 1) with ZIP
compression. Header attributes: ``fps`` as a double, ``source``, ``model_hash``,
``facetrack_version`` strings, ``muscles`` and other names as string vectors, ``track``'s
``frame_scale`` (the factor it resized the frames by, video to tracker pixels) as a double, plus
``columns`` (the column order, since readers list channels alphabetically) and
``integer_columns`` (columns to read back as int64, e.g. ``frame`` and ``success``). float32
holds integers exactly up to 2**24 frames and times to about 2.4e-4 s at one hour.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import math
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from numbers import Real
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import pandas as pd

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.io.csvtext import csv_lines, write_csv
from facetrack_cli.io.exrchunk import attribute, read_channels, write_row_image
from facetrack_cli.io.spill import SpilledTable
from facetrack_cli.limits import reason, shown

INTEGER_COLUMNS = ("frame", "success")
# Attributes every EXR header has, or that this module writes itself.
_STRUCTURAL = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "type",
        "columns",
        "integer_columns",
    }
)
_FLOAT32_EXACT_INT = 2**24
T = TypeVar("T")
#: Python types of the header attributes ``read_states`` keeps in a frame's ``attrs``.
_ATTRIBUTE_TYPES = (str, int, float, list, tuple, np.ndarray)
#: Most values (frames × columns) a state file may hold, checked before any is read: 2**28,
#: 2 GiB as the float64 of a DataFrame. Eight hours of video at 30 frames/s tracked with a
#: views model (307 columns) hold 265 million.
MAX_STATE_VALUES = 1 << 28
#: Most columns (EXR channels) of a state file: a views model's table has 307.
MAX_STATE_COLUMNS = 10_000
#: Longest header line of a state CSV, in bytes: far beyond ``MAX_STATE_COLUMNS`` names.
_MAX_HEADER_BYTES = 1 << 20
#: Rows of a state CSV that :func:`spill_states` parses at a time. pandas holds a chunk's
#: text, every column of it, while it parses: fewer rows than a minute's take has (1,800 at
#: 30 frames/s), so that an hour's take read this way peaks no higher than a minute's read
#: whole (calibrated by ``benchmarks/bench_eval_memory.py``).
SPILL_CSV_ROWS = 1024
#: Channels of a state EXR that :func:`spill_states` keeps per pass over its pixels: each
#: pass inflates the whole image, each channel kept is held whole (calibrated with
#: :data:`SPILL_CSV_ROWS`).
SPILL_EXR_CHANNELS = 8


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".exr"):
        raise FacetrackError(f"{path}: state files must end in .csv or .exr, not '{path.suffix}'")
    return suffix[1:]


class StateColumns(Protocol):
    """A state table that need not be held whole: what :func:`write_state_files` reads of
    one besides a DataFrame (:class:`FrameColumns` wraps one)."""

    #: Names in the table's order, ``frame`` among them.
    columns: list[str]

    def __len__(self) -> int: ...

    def dtype(self, name: str) -> Any:
        """The dtype of column ``name``: numpy's, or a pandas extension dtype."""
        ...

    def values(self, name: str) -> np.ndarray:
        """Every row of column ``name``, shape (len(self),)."""
        ...

    def block(self, start: int, stop: int) -> pd.DataFrame:
        """Rows ``start`` to ``stop``, every column, in order and in its dtype."""
        ...


class FrameColumns:
    """A DataFrame as :class:`StateColumns` (its columns as held, no copy)."""

    def __init__(self, df: pd.DataFrame) -> None:
        self.df = df
        self.columns = list(df.columns)

    def __len__(self) -> int:
        return len(self.df)

    def dtype(self, name: str) -> Any:
        return self.df[name].dtype

    def values(self, name: str) -> np.ndarray:
        return self.df[name].to_numpy()

    def block(self, start: int, stop: int) -> pd.DataFrame:
        return self.df.iloc[start:stop]


#: Rows of a :class:`StateColumns` table written to CSV at a time, each block read from
#: the table then formatted (:func:`~facetrack_cli.io.csvtext.csv_lines`): 5 MB of a
#: views model's 307 float32 columns.
CSV_BLOCK_ROWS = 4096


def write_states(
    path: str | os.PathLike[str], df: pd.DataFrame, attrs: Mapping[str, Any] | None = None
) -> None:
    """Write a per-frame table to ``path`` (.csv or .exr), atomically.

    Parameters
    ----------
    path : path-like
        Output file; the extension chooses the format.
    df : pandas.DataFrame
        One row per frame, numeric columns, starting ``frame`` (int).
    attrs : mapping, optional
        EXR header attributes (ignored for CSV): ``fps`` (number, stored as a double),
        ``source``, ``model_hash`` (str), ``muscles`` (list of str), others as str, list of
        str, number (stored as a double) or float array (as
        :func:`~facetrack_cli.io.exrchunk.attribute` stores it). ``facetrack_version``
        defaults to this version.

    Raises
    ------
    FacetrackError
        Wrong extension or the file cannot be written.
    ValueError
        No ``frame`` column, a non-numeric column, or an attribute EXR cannot hold.
    """
    write_state_files([(path, df, attrs)])


def write_state_files(
    files: Iterable[tuple[str | os.PathLike[str], pd.DataFrame | StateColumns,
                          Mapping[str, Any] | None]],
) -> None:
    """Write several state files, each (path, table, attributes) as :func:`write_states`
    takes them: all land, or none does. A table is a DataFrame or any
    :class:`StateColumns` (one kept on disk, say): either is read a block of rows or a
    column at a time, so writing holds no copy of it.

    Every table is checked before any file is written. Each is written straight into its
    own temporary file (:func:`~facetrack_cli.io.atomic.atomic_path`, one level: a
    temporary inside another's name would outlive a killed run unrecognised), and the
    temporaries are renamed onto their targets only once all are whole.

    Raises
    ------
    FacetrackError, ValueError
        As :func:`write_states`; no file is written then.
    """
    checked = [(Path(path), _format(Path(path)),
                FrameColumns(table) if isinstance(table, pd.DataFrame) else table,
                dict(attrs or {}))
               for path, table, attrs in files]
    for _, _, table, _ in checked:
        _check_table(table)
    with contextlib.ExitStack() as stack:
        for target, kind, table, attrs in checked:
            tmp = stack.enter_context(atomic_path(target))  # an OSError names the target
            if kind == "csv":
                _write_csv(tmp, table)
            else:
                _write_exr(tmp, table, attrs)


def _check_table(table: StateColumns) -> None:
    if "frame" not in table.columns:
        raise ValueError("a state table needs a 'frame' column")
    if len(set(table.columns)) != len(table.columns):
        raise ValueError("state table column names must be unique")
    for name in table.columns:
        dtype = table.dtype(name)
        if not (pd.api.types.is_numeric_dtype(dtype) or pd.api.types.is_bool_dtype(dtype)):
            raise ValueError(f"state column {name!r} is not numeric ({table.dtype(name)})")


def _write_csv(tmp: Path, table: StateColumns) -> None:
    """The CSV of ``table``: one DataFrame as it is, another a block of rows at a time
    (the same text: each cell is formatted on its own)."""
    if isinstance(table, FrameColumns):
        write_csv(tmp, table.df)
        return
    with open(tmp, "w", encoding="utf-8", newline="") as out:
        for start in range(0, max(len(table), 1), CSV_BLOCK_ROWS):
            lines = csv_lines(table.block(start, min(start + CSV_BLOCK_ROWS, len(table))))
            header = next(lines)
            if start == 0:
                out.write(header)
            out.writelines(lines)


def _header_value(name: str, value: Any) -> tuple[str, bytes]:
    """An attribute's EXR type and bytes: a number as a double (REFERENCE §5)."""
    if isinstance(value, Real) and not isinstance(value, bool):
        value = np.array([float(value)], dtype=np.float64)  # not a float32
    elif isinstance(value, tuple):
        value = list(value)
    try:
        if isinstance(value, list) and not value:
            raise ValueError("an empty list")
        return attribute(value)
    except ValueError:
        raise ValueError(
            f"EXR attribute {name!r}: cannot store {type(value).__name__} "
            "(use str, a non-empty list of str, a number or a float array)"
        ) from None


def _write_exr(tmp: Path, table: StateColumns, attrs: dict[str, Any]) -> None:
    """The 1 × n EXR of ``table``, a column at a time
    (:func:`~facetrack_cli.io.exrchunk.write_row_image`)."""
    if len(table) == 0:
        raise ValueError("an EXR state file needs at least one row")
    reserved = _STRUCTURAL.intersection(attrs)
    if reserved:
        raise ValueError(f"EXR attributes {sorted(reserved)} are reserved")
    attrs.setdefault("facetrack_version", __version__)
    integer = [c for c in table.columns if pd.api.types.is_integer_dtype(table.dtype(c))
               or pd.api.types.is_bool_dtype(table.dtype(c))]
    for name in integer:
        if np.abs(table.values(name)).max() > _FLOAT32_EXACT_INT:
            raise ValueError(f"column {name!r} exceeds 2**24, which float32 cannot hold exactly")
    header = {name: _header_value(name, value) for name, value in attrs.items()}
    header["type"] = attribute("scanlineimage")
    header["columns"] = attribute([str(c) for c in table.columns])
    if integer:
        header["integer_columns"] = attribute([str(c) for c in integer])
    with open(tmp, "w+b") as f:
        write_row_image(f, header, [str(c) for c in table.columns],
                        lambda name: np.asarray(table.values(name), dtype=np.float32),
                        len(table))


def _check_readable(path: Path) -> str:
    if not path.exists():
        raise UsageProblem(f"{path}: no such state file")
    kind = _format(path)
    if not path.is_file() or not os.access(path, os.R_OK):
        raise FacetrackError(f"{path}: cannot read")
    return kind


def read_states(
    path: str | os.PathLike[str], columns: Callable[[str], bool] | None = None
) -> pd.DataFrame:
    """Read a state table written by :func:`write_states` (or any CSV/1-row EXR of that shape).

    Parameters
    ----------
    path : path-like
        A .csv or .exr state file.
    columns : callable, optional
        Which columns to read besides ``frame``, by name (None: all). The others are never
        held: a reader of a few columns of an hour-long take holds those few.

    Returns
    -------
    pandas.DataFrame
        Columns in their written order; ``frame`` and ``success`` (and, for EXR, every column
        listed in ``integer_columns``) as int64, the rest float64 (CSV) or float32 (EXR). An
        EXR's header attributes are in ``DataFrame.attrs`` (``fps`` a float, ``source``,
        ``model_hash``, ``muscles``, ...: what :func:`write_states` was given); a CSV has none.

    Raises
    ------
    UsageProblem
        The file does not exist.
    FacetrackError
        Not a .csv/.exr, unreadable or corrupt, no ``frame`` column, non-integer frame numbers.
    """
    source = Path(path)
    kind = _check_readable(source)
    keep = None if columns is None else (lambda name: name == "frame" or columns(name))
    if kind == "csv":
        _check_csv_size(source)
        try:
            df = pd.read_csv(source, usecols=None if keep is None else keep)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
            raise FacetrackError(f"{source}: not a readable CSV ({reason(e)})") from e
        _overflow_to_inf(df)
        integer = [c for c in INTEGER_COLUMNS if c in df.columns]
    else:
        df, integer, header = _read_exr(source, keep)
        # an attribute of a type OpenEXR does not know comes as an opaque object, which
        # pandas could not copy with the frame: none of facetrack's own, so left out
        df.attrs = {name: _plain(value) for name, value in header.items()
                    if name not in _STRUCTURAL and isinstance(value, _ATTRIBUTE_TYPES)}
    if "frame" not in df.columns:
        if keep is not None:  # the message lists every column
            return read_states(source)
        names = ", ".join(shown(str(c)) for c in df.columns[:10])
        more = f" and {len(df.columns) - 10:,} more" if len(df.columns) > 10 else ""
        raise FacetrackError(f"{source}: no 'frame' column (columns: {names}{more})")
    for name in integer:
        df[name] = _as_int(source, df, name)
    return df


def spill_states(
    path: str | os.PathLike[str],
    directory: Path,
    columns: Callable[[str], bool] | None = None,
) -> SpilledTable | None:
    """A state file's columns (as :func:`read_states` takes ``columns``), read into a
    :class:`~facetrack_cli.io.spill.SpilledTable` in ``directory`` a piece at a time.

    A CSV is parsed :data:`SPILL_CSV_ROWS` rows at a time, an EXR's pixels inflated once
    per :data:`SPILL_EXR_CHANNELS` channels. The values are those :func:`read_states`
    reads: ``frame``, ``success`` and an EXR's ``integer_columns`` as int64, the other
    columns of a CSV as float64 (also one it reads as int64: a column's first chunk may be
    whole numbers and a later one not), of an EXR as float32; the columns in the same
    order, an EXR's header attributes in ``attrs``.

    Returns
    -------
    SpilledTable or None
        None for a file that is not a plain numeric table — no ``frame`` column, text or
        integers beyond a float's range in a column, whole-number columns that are not,
        no rows, an EXR of another layout — or that :func:`read_states` refuses: it reads
        that one whole, or says what is wrong with it.
    """
    source = Path(path)
    kind = _check_readable(source)
    keep = None if columns is None else (lambda name: name == "frame" or columns(name))
    try:
        table = (_spill_csv if kind == "csv" else _spill_exr)(source, directory, keep)
    except FacetrackError:
        return None
    return table if table is not None and "frame" in table.columns and len(table) else None


def _spill_csv(source: Path, directory: Path, keep: Callable[[str], bool] | None
               ) -> SpilledTable | None:
    _check_csv_size(source)
    table = SpilledTable(directory)
    try:
        with pd.read_csv(source, usecols=keep, chunksize=SPILL_CSV_ROWS) as chunks:
            for chunk in chunks:
                arrays = {}
                for name in chunk.columns:
                    values = chunk[name].to_numpy()
                    if values.dtype.kind not in "fi":
                        return None  # text, booleans, huge integers: read_states' care
                    converted = (_whole(values) if name in INTEGER_COLUMNS
                                 else values.astype(np.float64))
                    if converted is None:
                        return None
                    arrays[str(name)] = converted
                table.append(arrays)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError):
        return None
    return table


def _spill_exr(source: Path, directory: Path, keep: Callable[[str], bool] | None
               ) -> SpilledTable | None:
    header = _exr_header(source)
    try:
        (x0, y0), (x1, y1) = (tuple(int(v) for v in corner) for corner in header["dataWindow"])
    except (KeyError, TypeError, ValueError):
        return None
    _check_size(source, max(x1 - x0 + 1, 0) * max(y1 - y0 + 1, 0), header.get("channels", 0))
    channels = _from_exr(source, lambda exr: [c.name for c in exr.header()["channels"]],
                         header_only=True)
    order, integer = (_names(source, header, key) for key in ("columns", "integer_columns"))
    wanted = {name for name in channels if keep is None or keep(name)}
    names = [c for c in order if c in wanted] + sorted(wanted - set(order))
    integer += INTEGER_COLUMNS
    table = SpilledTable(directory, {name: _plain(value) for name, value in header.items()
                                     if name not in _STRUCTURAL
                                     and isinstance(value, _ATTRIBUTE_TYPES)})
    for start in range(0, len(names), SPILL_EXR_CHANNELS):
        group = names[start:start + SPILL_EXR_CHANNELS]
        streamed = read_channels(source, set(group).__contains__)
        if streamed is None or set(streamed[0]) != set(group):
            return None
        for name in group:
            values = streamed[0].pop(name)
            whole = _whole(values) if name in integer else values
            if whole is None or (table.columns and whole.size != len(table)):
                return None
            table.add_column(name, whole)
    return table


def _not_whole(values: np.ndarray) -> np.ndarray:
    """(N,) bool: which float ``values`` are no whole number an int64 holds (beyond ±2**63 a
    whole float is none: the cast would wrap)."""
    return ~np.isfinite(values) | (values != np.round(values)) | (np.abs(values) >= 2.0**63)


def _whole(values: np.ndarray) -> np.ndarray | None:
    """``values`` as int64 when every one is a whole number int64 holds, else None."""
    if values.dtype.kind == "i":
        return values.astype(np.int64)
    return None if _not_whole(values).any() else values.astype(np.int64)


def _overflow_to_inf(df: pd.DataFrame) -> None:
    """Integers beyond a float's range, which pandas keeps as Python ints in an object
    column (and ``pd.to_numeric`` then refuses with ``OverflowError``), as ±inf: every
    reader of the table sees a non-finite number and says so."""
    def finite_or_inf(value: Any) -> Any:
        if not isinstance(value, int):
            return value
        try:
            return float(value)
        except OverflowError:
            return math.inf if value > 0 else -math.inf

    for name in [c for c in df.columns if pd.api.types.is_object_dtype(df[c])]:
        df[name] = df[name].map(finite_or_inf)


def _as_int(source: Path, df: pd.DataFrame, name: str) -> pd.Series:
    values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
    bad = _not_whole(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FacetrackError(
            f"{source}: column '{name}' must hold integers; "
            f"data row {row + 1} has {df[name].iloc[row]}"
        )
    return pd.Series(values.astype(np.int64), index=df.index, name=name)


def _check_size(source: Path, frames: int, columns: int) -> None:
    """Refuse a table of more than :data:`MAX_STATE_COLUMNS` columns or
    :data:`MAX_STATE_VALUES` values, before any is read."""
    if columns > MAX_STATE_COLUMNS:
        raise FacetrackError(f"{source}: {columns:,} columns, more than the "
                             f"{MAX_STATE_COLUMNS:,} a state file may have")
    if frames * columns > MAX_STATE_VALUES:
        raise FacetrackError(f"{source}: {frames:,} frames of {columns:,} columns, more than "
                             f"the {MAX_STATE_VALUES:,} values a state file may hold")


def _check_csv_size(source: Path) -> None:
    """:func:`_check_size` on upper bounds of the CSV's columns (the header's fields) and
    rows (its line endings, ``\\n``, ``\\r\\n`` or ``\\r``, after the header's and before
    a last row without one), streamed through without holding the file."""
    try:
        with source.open("rb") as f:
            head = f.read(_MAX_HEADER_BYTES + 1)
            ends = [i for i in (head.find(b"\n"), head.find(b"\r")) if i >= 0]
            header = head[:min(ends)] if ends else head
            if len(header) > _MAX_HEADER_BYTES:
                raise FacetrackError(f"{source}: a header line of more than "
                                     f"{_MAX_HEADER_BYTES:,} bytes")
            newlines, returns, last = head.count(b"\n"), head.count(b"\r"), head[-1:]
            for chunk in iter(lambda: f.read(1 << 20), b""):
                newlines += chunk.count(b"\n")
                returns += chunk.count(b"\r")
                last = chunk[-1:]
    except OSError as e:
        raise FacetrackError(f"{source}: cannot read ({e.strerror or e})") from e
    rows = max(newlines, returns) - (last in (b"\n", b"\r"))
    _check_size(source, rows, header.count(b",") + 1)


@contextlib.contextmanager
def _output_kept(messages: list[str]) -> Iterator[None]:
    """Lines written meanwhile to stdout and stderr go to ``messages``, not to the
    terminal, so that a refusal stays one line: OpenEXR's C library reports a damaged file
    on file descriptor 2 itself, its binding on ``sys.stdout``. The descriptors and streams
    are the process's: EXR files read in several threads at once would mix their lines."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = out, err = io.StringIO(), io.StringIO()
    try:
        with tempfile.TemporaryFile() as sink:
            for fd in (1, 2):
                os.dup2(sink.fileno(), fd)
            try:
                yield
            finally:
                ctypes.CDLL(None).fflush(None)  # C stdio's buffers
                for fd, copy in zip((1, 2), saved, strict=True):
                    os.dup2(copy, fd)
                sink.seek(0)
                messages.extend(sink.read().decode(errors="replace").splitlines())
                messages.extend((out.getvalue() + err.getvalue()).splitlines())
    finally:
        sys.stdout, sys.stderr = streams
        for copy in saved:
            os.close(copy)


def _from_exr(source: Path, read: Callable[[Any], T], **options: Any) -> T:
    """``read(file)`` on the EXR file opened with ``options``; a file OpenEXR raises on or
    complains of is refused, quoting its first complaint."""
    import OpenEXR

    messages: list[str] = []
    error: Exception | None = None
    with _output_kept(messages):
        try:
            with OpenEXR.File(str(source), **options) as exr:
                result = read(exr)
        except (RuntimeError, ValueError) as e:  # OpenEXR: I/O errors, corrupt parts
            error = e
    if messages:
        complaint = messages[0].removeprefix(f"{source}: ")[:200]
        raise FacetrackError(f"{source}: not a readable EXR file ({complaint})") from error
    if error is not None:
        raise FacetrackError(f"{source}: not a readable EXR file ({reason(error)})") from error
    return result


def _exr_header(source: Path) -> dict[str, Any]:
    """Every header attribute of an EXR file, copied out of it; ``channels`` as their
    number."""
    # OpenEXR empties header() when the with block exits (REFERENCE §5): copy inside it
    return _from_exr(source, lambda exr: {
        name: len(value) if name == "channels" else _copy(value)
        for name, value in exr.header().items()
    }, header_only=True)


def _read_exr(
    source: Path, keep: Callable[[str], bool] | None = None
) -> tuple[pd.DataFrame, list[str], dict[str, Any]]:
    """The table (its columns that ``keep`` accepts, None: all), its integer columns and
    the file's header (see :func:`_exr_header`); its size is checked on the header before
    the pixels are read, a piece at a time (:func:`~facetrack_cli.io.exrchunk.
    read_channels`) or, for an EXR of another layout, by OpenEXR."""
    header = _exr_header(source)
    try:
        (x0, y0), (x1, y1) = (tuple(int(v) for v in corner) for corner in header["dataWindow"])
    except (KeyError, TypeError, ValueError):
        raise FacetrackError(f"{source}: not a readable EXR file (no data window)") from None
    _check_size(source, max(x1 - x0 + 1, 0) * max(y1 - y0 + 1, 0), header.get("channels", 0))
    wanted = keep or (lambda name: True)
    streamed = read_channels(source, wanted)
    if streamed is not None:
        pixels = {name: values[None] for name, values in streamed[0].items()}
    else:
        pixels = _from_exr(source, lambda exr: {
            name: np.array(ch.pixels) for name, ch in exr.channels().items() if wanted(name)
        }, separate_channels=True)
    shapes = {p.shape for p in pixels.values()}
    if (len(shapes) != 1 and (keep is None or shapes)) or any(s[0] != 1 for s in shapes):
        raise FacetrackError(f"{source}: not a 1 x n_frames state image (shapes {sorted(shapes)})")
    order, integer = (_names(source, header, key) for key in ("columns", "integer_columns"))
    names = [c for c in order if c in pixels] + sorted(set(pixels) - set(order))
    df = pd.DataFrame({name: pixels.pop(name)[0] for name in names})
    integer += [c for c in INTEGER_COLUMNS if c not in integer]
    return df, [c for c in integer if c in df.columns], header


def _names(source: Path, header: dict[str, Any], key: str) -> list[str]:
    """The header's string vector ``key`` (empty where absent)."""
    names = header.get(key, [])
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
        raise FacetrackError(f"{source}: header attribute {key!r} is not a list of names")
    return names


def read_exr_attributes(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Header attributes of an EXR state file, copied out of the file.

    Returns
    -------
    dict
        Every header attribute except ``channels``; ``fps`` is a (1,) float64 array, string
        vectors are lists of str.

    Raises
    ------
    UsageProblem, FacetrackError
        As :func:`read_states`.
    """
    source = Path(path)
    if _check_readable(source) != "exr":
        raise FacetrackError(f"{source}: attributes are only stored in .exr state files")
    return {name: value for name, value in _exr_header(source).items() if name != "channels"}


def _plain(value: Any) -> Any:
    """A header value as plain Python: a float array as a float (one value) or a list of them.
    pandas compares the attrs of frames it combines, which an array's ``==`` cannot answer."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        return float(value[0]) if value.size == 1 else [float(v) for v in value.ravel()]
    return value


def _copy(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, list):
        return list(value)
    if isinstance(value, tuple):
        return tuple(_copy(v) for v in value)
    return value
