"""Ground truth of a synthetic take: ``truth.csv`` (DESIGN.md "File contracts").

Columns ``frame, timestamp, a.*, q.*, pose.*, light.*, roi.*``: one row per frame, everything
needed to score a run. This module checks what scoring relies on — ``frame`` (integers),
``timestamp`` and at least one ``a.`` activation column, all numeric and finite.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.spill import SpilledTable
from facetrack_cli.io.states import read_states, spill_states


class Columned(Protocol):
    """A table as :func:`muscle_columns` reads it: a DataFrame, a
    :class:`~facetrack_cli.io.spill.SpilledTable`."""

    @property
    def columns(self) -> Iterable[Any]: ...


def muscle_columns(df: Columned, prefix: str) -> list[str]:
    """Muscle names of the columns ``<prefix>.<muscle>`` of a table, in column order.

    >>> muscle_columns(pd.DataFrame(columns=["frame", "a.jaw_open", "a.gaze_x", "q.jaw_open"]), "a")
    ['jaw_open', 'gaze_x']
    """
    head = prefix if prefix.endswith(".") else f"{prefix}."
    return [str(c)[len(head) :] for c in df.columns if str(c).startswith(head) and str(c) != head]


def _finite(df: pd.DataFrame, columns: list[str], source: Path,
            rows: np.ndarray | None = None) -> pd.DataFrame:
    """``df`` with ``columns`` as float64, refused on the first value that is not a finite
    number (among ``rows`` only, where given), naming the column and the data row."""
    for column in columns:
        values = pd.to_numeric(df[column], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values) if rows is None else ~np.isfinite(values) & rows
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise FacetrackError(
                f"{source}: column '{column}' needs finite numbers; data row {row + 1} has "
                f"'{df[column].iloc[row]}'")
        df[column] = values
    return df


#: Columns :func:`read_truth` checks: the times and activations, and what tells an
#: analysis (``score``, ``residual`` and ``q.*``).
_CHECKED, _CHECKED_PREFIXES = ("timestamp", "score", "residual"), ("a.", "q.")


def read_truth(
    path: str | os.PathLike[str], columns: Callable[[str], bool] | None = None
) -> pd.DataFrame:
    """Read a truth table (CSV, or EXR like the state files) and check its columns.

    ``columns``: which to read besides ``frame`` (None: all), as :func:`~facetrack_cli.io.
    states.read_states` takes it; those checked here (``timestamp``, ``a.*``, and ``score``,
    ``residual``, ``q.*``, which an analysis has) are read whatever it says.

    Returns
    -------
    pandas.DataFrame
        ``frame`` as int64, the other columns as read.

    Raises
    ------
    UsageProblem
        The file does not exist.
    FacetrackError
        Unreadable, no ``frame`` or ``timestamp`` column, no ``a.`` column, or a
        non-numeric or non-finite value in one of those.
    """
    source = Path(path)
    if not source.exists():
        raise UsageProblem(f"{source}: no such truth file")
    df = read_states(source, None if columns is None else (
        lambda c: c in _CHECKED or c.startswith(_CHECKED_PREFIXES) or columns(c)))
    missing = [c for c in ("frame", "timestamp") if c not in df.columns]
    if missing:
        raise FacetrackError(f"{source}: truth needs column(s) {', '.join(missing)}")
    activations = [f"a.{m}" for m in muscle_columns(df, "a")]
    if {"score", "residual"} <= set(df.columns) and muscle_columns(df, "q"):
        raise FacetrackError(f"{source}: an analysis (states measured by facetrack analyze) "
                             "is no ground truth; score it with --truth against a synth take's "
                             "truth.csv")
    if not activations:
        raise FacetrackError(f"{source}: truth has no activation (a.*) columns")
    return _finite(df, ["timestamp", *activations], source)


def spill_truth(
    path: str | os.PathLike[str], directory: Path, columns: Callable[[str], bool] | None = None
) -> SpilledTable | None:
    """:func:`read_truth`'s columns, checked as it checks them, read into a
    :class:`~facetrack_cli.io.spill.SpilledTable` in ``directory`` by
    :func:`~facetrack_cli.io.states.spill_states`.

    Returns
    -------
    SpilledTable or None
        None where :func:`read_truth` would refuse the file (or
        :func:`~facetrack_cli.io.states.spill_states` gives None): it says why.
    """
    source = Path(path)
    if not source.exists():
        return None
    table = spill_states(source, directory, None if columns is None else (
        lambda c: c in _CHECKED or c.startswith(_CHECKED_PREFIXES) or columns(c)))
    if table is None or "timestamp" not in table.columns:
        return None
    analysis = {"score", "residual"} <= set(table.columns) and muscle_columns(table, "q")
    activations = [f"a.{m}" for m in muscle_columns(table, "a")]
    if analysis or not activations:
        return None
    for column in ["timestamp", *activations]:
        if not np.isfinite(table.values(column)).all():
            return None
    return table


def read_analysis(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read the states ``facetrack analyze`` measured (``analysis.csv``) and check them.

    Columns ``frame, timestamp, success, score, residual, q.*, roi.*, pose.*``: one row per
    analysed frame (``--every`` may leave frames out). Checked: ``frame`` and ``success``
    (0 or 1) integers, and ``timestamp`` and every ``q.`` column finite where ``success``
    is 1.

    Raises
    ------
    UsageProblem
        The file does not exist.
    FacetrackError
        Unreadable, a column missing, no ``q.`` column, or a bad value.
    """
    source = Path(path)
    if not source.exists():
        raise UsageProblem(f"{source}: no such analysis file")
    df = read_states(source)
    missing = [c for c in ("frame", "timestamp", "success") if c not in df.columns]
    if missing:
        raise FacetrackError(f"{source}: an analysis needs column(s) {', '.join(missing)}")
    states = [f"q.{m}" for m in muscle_columns(df, "q")]
    if not states:
        raise FacetrackError(f"{source}: an analysis has no state (q.*) columns")
    success = pd.to_numeric(df["success"], errors="coerce").to_numpy(dtype=np.float64)
    if not np.isin(success, (0.0, 1.0)).all():
        row = int(np.flatnonzero(~np.isin(success, (0.0, 1.0)))[0])
        raise FacetrackError(f"{source}: column 'success' needs 0 or 1; data row {row + 1} has "
                             f"'{df['success'].iloc[row]}'")
    df["success"] = success.astype(np.int64)
    return _finite(df, ["timestamp", *states], source, rows=success == 1.0)
