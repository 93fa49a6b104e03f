"""Score tracked states against ground truth: align by frame, compare per muscle.

The estimate (``x.*``, and the RBF observations ``y.*`` when present) is compared with the
truth's activations ``a.*`` — the paper's state — and with its deformation state ``q.*``.
One pair is primary (``x`` vs ``a`` by default) and gives the report's top-level summary
and muscles; every available pair is in ``Report.comparisons``.

Muscles are scored one at a time, each on its two columns aligned by frame, so that what is
held beside the metrics' own arrays is two columns, whatever the number of muscles:
:func:`evaluate_files` reads the files into a temporary folder
(:mod:`facetrack_cli.io.spill`) and takes the columns from there.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.atomic import scratch_dir
from facetrack_cli.io.spill import SpilledTable
from facetrack_cli.io.states import read_exr_attributes, read_states, spill_states
from facetrack_cli.io.truth import muscle_columns, read_truth, spill_truth
from facetrack_cli.metrics import MuscleMetrics, compare, is_flat, success_rate, summarize
from facetrack_cli.report import MEANING, Comparison, Report

#: States prefixes scored: the filtered estimate, the RBF observations, and the deformation
#: state an analysis measured (``facetrack analyze``'s ``analysis.csv``).
ESTIMATES = ("x", "y", "q")
REFERENCES = ("a", "q")
ALIGNMENTS = ("frame", "timestamp")
MAX_LAG_FRAMES = 30
# A truth signal whose range stays below this (activations are 0..1) never moves: its
# muscle is reported but left out of the correlation means and the median lag.
MOVING_THRESHOLD = 0.01


class _Table(Protocol):
    """A states or truth table as :func:`evaluate` reads it, one column at a time."""

    columns: list[str]
    attrs: dict[str, Any]

    def __len__(self) -> int: ...

    def numeric(self, column: str) -> np.ndarray:
        """``column`` as float64; its first value that is not a number is refused."""

    def coerced(self, column: str) -> np.ndarray:
        """``column`` as float64, NaN for a value that is not a number."""

    def check(self, columns: list[str]) -> None:
        """Refuse, as :meth:`numeric` would, the first of ``columns`` that holds text."""

    def select(self, rows: np.ndarray, frames: np.ndarray) -> _Table:
        """The table's ``rows``, numbered ``frames``."""


class _Frame:
    """A DataFrame: each column converted when asked (``name`` the file, for messages)."""

    def __init__(self, df: pd.DataFrame, name: str) -> None:
        self.df, self.name = df, name
        self.columns = [str(c) for c in df.columns]
        self.attrs = df.attrs

    def __len__(self) -> int:
        return len(self.df)

    def numeric(self, column: str) -> np.ndarray:
        return _numeric(self.df, column, self.name)

    def coerced(self, column: str) -> np.ndarray:
        return pd.to_numeric(self.df[column], errors="coerce").to_numpy(dtype=np.float64)

    def check(self, columns: list[str]) -> None:
        for column in columns:
            self.numeric(column)

    def select(self, rows: np.ndarray, frames: np.ndarray) -> _Table:
        return _Frame(self.df.iloc[rows].assign(frame=frames), self.name)


class _Spilled:
    """A :class:`~facetrack_cli.io.spill.SpilledTable`, whose values are numbers (or a
    selection of its rows)."""

    def __init__(self, table: SpilledTable, rows: np.ndarray | None = None,
                 frames: np.ndarray | None = None) -> None:
        self.table, self.rows, self.frames = table, rows, frames
        self.columns = table.columns
        self.attrs = table.attrs

    def __len__(self) -> int:
        return len(self.table) if self.rows is None else self.rows.size

    def numeric(self, column: str) -> np.ndarray:
        if self.frames is not None and column == "frame":
            return self.frames.astype(np.float64)
        values = self.table.values(column).astype(np.float64, copy=False)
        return values if self.rows is None else values[self.rows]

    coerced = numeric

    def check(self, columns: list[str]) -> None:
        pass  # spill_states kept numbers only

    def select(self, rows: np.ndarray, frames: np.ndarray) -> _Table:
        return _Spilled(self.table, rows if self.rows is None else self.rows[rows], frames)


def _frames(table: _Table, name: str) -> np.ndarray:
    if "frame" not in table.columns:
        raise FacetrackError(f"{name}: missing column 'frame'")
    frames = table.coerced("frame")
    bad = ~np.isfinite(frames) | (frames != np.round(frames))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FacetrackError(
            f"{name}: column 'frame' has a non-integer value in data row {row + 1}"
        )
    frames = frames.astype(np.int64)
    if _increasing(frames):
        return frames
    unique, counts = np.unique(frames, return_counts=True)
    if (counts > 1).any():
        raise FacetrackError(f"{name}: frame {int(unique[counts > 1][0])} appears more than once")
    return frames


def _increasing(values: np.ndarray) -> bool:
    """Whether ``values`` rise strictly (a table in frame order, as written): no sort is
    needed to order them or to find a repeat."""
    return bool(np.all(values[1:] > values[:-1]))


def _numeric(table: pd.DataFrame, column: str, name: str) -> np.ndarray:
    values = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=np.float64)
    text = table[column].notna().to_numpy() & np.isnan(values)
    if text.any():
        row = int(np.flatnonzero(text)[0])
        raise FacetrackError(
            f"{name}: column {column!r} has a non-numeric value in data row {row + 1}"
        )
    return values


class _OnGrid:
    """Where the rows of a table numbered ``frames`` go on the frame ``grid``: nothing is
    held for a table whose frames are the grid itself, in order (a whole take)."""

    def __init__(self, frames: np.ndarray, grid: np.ndarray) -> None:
        self.size = grid.size
        self.inside: np.ndarray | None = None
        self.at: np.ndarray | None = None
        if frames.size == grid.size and bool(np.all(frames == grid)):
            return
        rows = np.searchsorted(grid, frames)
        self.inside = (rows < grid.size) & (grid[np.minimum(rows, grid.size - 1)] == frames)
        self.at = rows[self.inside]

    def column(self, table: _Table, column: str) -> np.ndarray:
        """A column of ``table`` on the grid, shape (len(grid),), NaN for absent frames."""
        values = table.numeric(column)
        if self.at is None:
            return values
        out = np.full(self.size, np.nan)
        out[self.at] = values[self.inside]
        return out


def _frame_step(table: _Table) -> float | None:
    """Seconds per frame: the median timestamp step per frame number; None without at
    least two timestamped frames."""
    if "timestamp" in table.columns and "frame" in table.columns and len(table) > 1:
        t = table.coerced("timestamp")
        f = table.coerced("frame")
        ok = np.isfinite(t) & np.isfinite(f)
        if ok.sum() > 1:
            if not ok.all():
                t, f = t[ok], f[ok]
            if not _increasing(f):
                order = np.argsort(f)
                t, f = t[order], f[order]
            dt = np.diff(t)
            dt /= np.diff(f)
            dt = dt[np.isfinite(dt) & (dt > 0)]
            if dt.size:
                return float(np.median(dt))
    return None


def _fps(states: _Table, *tables: _Table) -> float | None:
    """Frame rate from the states' attributes (EXR header), else from the timestamps of
    ``tables`` (the first that has them)."""
    fps = states.attrs.get("fps")
    if fps:
        return float(fps)
    for table in tables:
        step = _frame_step(table)
        if step is not None:
            return round(1.0 / step, 6)
    return None


def _bounds(frames: np.ndarray) -> list[int] | None:
    return [int(frames.min()), int(frames.max())] if frames.size else None


def _span(frames: np.ndarray) -> str:
    """``"0-899 (900 frames)"``."""
    if frames.size == 0:
        return "no frames"
    return f"{frames.min()}-{frames.max()} ({frames.size} frames)"


def _rates(states: _Table, truth: _Table) -> str:
    """``"30 vs 25 fps"`` from the timestamps, for messages."""
    steps = [_frame_step(t) for t in (states, truth)]
    return " vs ".join("? fps" if s is None else f"{1.0 / s:.4g} fps" for s in steps)


def _half_frame(states: _Table, truth: _Table) -> float | None:
    """Half the shorter frame step of the two tables (s): timestamps of one frame that
    differ by more disagree."""
    steps = [s for s in (_frame_step(states), _frame_step(truth)) if s is not None]
    return 0.5 * min(steps) if steps else None


def _check_timestamps(
    states: _Table,
    truth: _Table,
    state_frames: np.ndarray,
    truth_frames: np.ndarray,
    common: np.ndarray,
    states_name: str,
    truth_name: str,
) -> None:
    """Refuse to pair by frame number frames whose timestamps disagree by more than half
    a frame (other frame rates, a shifted or cut take)."""
    tolerance = _half_frame(states, truth)
    if tolerance is None or not {"timestamp"} <= {*states.columns} & {*truth.columns}:
        return
    ts = _by_frame(states, state_frames, common, "timestamp")
    tt = _by_frame(truth, truth_frames, common, "timestamp")
    off = np.abs(ts - tt) > tolerance
    if off.any():
        k = int(np.flatnonzero(off)[0])
        raise FacetrackError(
            f"{states_name}: timestamps disagree with {truth_name} by more than half a frame "
            f"(frame {common[k]}: {ts[k]:.6g} s vs {tt[k]:.6g} s; {_rates(states, truth)}); "
            "pair them by time with --align timestamp"
        )


def _by_frame(table: _Table, frames: np.ndarray, wanted: np.ndarray, column: str) -> np.ndarray:
    """``table[column]`` at the frame numbers ``wanted`` (all present in ``frames``)."""
    if frames.size == wanted.size and bool(np.all(frames == wanted)):
        return table.numeric(column)
    order = np.argsort(frames)
    rows = order[np.searchsorted(frames, wanted, sorter=order)]
    return table.numeric(column)[rows]


def _pair_by_time(
    states: _Table, truth: _Table, states_name: str, truth_name: str
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of states and truth that are each other's nearest timestamp, within half a
    frame: (states rows, truth rows), one to one, in the states' order."""
    for table, name in ((states, states_name), (truth, truth_name)):
        if "timestamp" not in table.columns:
            raise FacetrackError(f"{name}: no 'timestamp' column to align by")
    tolerance = _half_frame(states, truth)
    if tolerance is None:
        raise FacetrackError(
            f"{states_name}: cannot align by timestamp with {truth_name}: neither has two "
            "timestamped frames to tell its frame rate"
        )
    ts = states.numeric("timestamp")
    tt = truth.numeric("timestamp")
    to_truth = _nearest(ts, tt)
    to_states = _nearest(tt, ts)
    rows = np.arange(ts.size)
    keep = (to_states[to_truth] == rows) & (np.abs(ts - tt[to_truth]) <= tolerance)
    return rows[keep], to_truth[keep]


def _nearest(query: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Index into ``values`` of the nearest value to each ``query`` (the earlier on a tie)."""
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    right = np.clip(np.searchsorted(ordered, query), 0, ordered.size - 1)
    left = np.clip(right - 1, 0, ordered.size - 1)
    closer = np.abs(query - ordered[left]) <= np.abs(query - ordered[right])
    return order[np.where(closer, left, right)]


def _pair(
    states: _Table,
    truth: _Table,
    state_frames: np.ndarray,
    truth_frames: np.ndarray,
    align: str,
    states_name: str,
    truth_name: str,
) -> tuple[_Table, np.ndarray, np.ndarray, str]:
    """The truth numbered by the states' frames it pairs with, its frame numbers, the
    sorted paired frames, and how they paired (for messages)."""
    if align == "timestamp":
        state_rows, truth_rows = _pair_by_time(states, truth, states_name, truth_name)
        if state_rows.size == 0:
            raise FacetrackError(
                f"{states_name}: no timestamps within half a frame of {truth_name}'s "
                f"({_rates(states, truth)})"
            )
        frames = state_frames[state_rows]
        return truth.select(truth_rows, frames), frames, np.sort(frames), "pair by timestamp"
    common = np.intersect1d(state_frames, truth_frames)
    if common.size == 0:
        raise FacetrackError(
            f"{states_name}: no frames in common with {truth_name} (frames "
            f"{state_frames.min()}-{state_frames.max()} vs "
            f"{truth_frames.min()}-{truth_frames.max()})"
            if state_frames.size and truth_frames.size
            else f"{states_name}: no frames in common with {truth_name} (a table is empty)"
        )
    _check_timestamps(states, truth, state_frames, truth_frames, common, states_name, truth_name)
    return truth, truth_frames, common, "are in both"


def evaluate(
    states: pd.DataFrame | SpilledTable,
    truth: pd.DataFrame | SpilledTable,
    *,
    reference: str = "a",
    estimate: str | None = None,
    max_lag_frames: int = MAX_LAG_FRAMES,
    fps: float | None = None,
    moving_threshold: float = MOVING_THRESHOLD,
    states_name: str = "states",
    truth_name: str = "truth",
    allow_partial: bool = False,
    align: str = "frame",
    series: bool = True,
) -> Report:
    """Compare tracked states with the truth of the same take, muscle by muscle.

    Parameters
    ----------
    states : DataFrame or SpilledTable
        Tracking output: ``frame``, optional ``timestamp`` and ``success`` (0/1), and
        ``x.<muscle>`` (and/or ``y.<muscle>``) columns; a
        :class:`~facetrack_cli.io.spill.SpilledTable` (numbers only, as
        :func:`~facetrack_cli.io.states.spill_states` reads them) is read a column at a time.
    truth : DataFrame or SpilledTable
        synth's truth: ``frame``, ``timestamp``, ``a.<muscle>``, ``q.<muscle>``, ...
    reference : {"a", "q"}
        Truth prefix of the primary comparison (activation, or deformation state).
    estimate : {"x", "y", "q"}, optional
        States prefix of the primary comparison; by default ``x``, or ``q`` for states that
        have neither ``x.*`` nor ``y.*`` but ``q.*`` (an analysis's measured states).
    max_lag_frames : int
        Lag search range ±frames (capped at half the take).
    fps : float, optional
        Frame rate for lags in ms; by default the states' ``fps`` attribute, else the
        timestamps' median step.
    moving_threshold : float
        Truth range below which a muscle counts as never moving.
    states_name, truth_name : str
        Names (file paths) used in error messages and the config.
    allow_partial : bool
        Score the frames both tables have when they cover different frames, rather than
        refuse; ``Report.coverage`` says how many of each were scored.
    align : {"frame", "timestamp"}
        Pair rows by frame number — whose timestamps, when both tables have them, must
        then agree within half a frame — or each states row with the truth row of the
        nearest timestamp (mutually nearest, within half a frame; e.g. truth at another
        frame rate, or numbered from another start). Never row by row.
    series : bool
        Keep the aligned signals in the report (``Comparison.estimates`` and
        ``references``), which :func:`~facetrack_cli.report.write_plots` draws; without
        them a report holds no column of the take.

    Returns
    -------
    Report
        Frames are aligned on the consecutive range spanned by the paired frames (by the
        states' frame numbers); a frame missing from either, or with ``success`` = 0, is
        left out of every metric and counts against the success rate when it is in both.
        Its ``config`` holds the states' ``engine`` attribute (the correlation engine that
        tracked them, from an EXR header or a tracked table) where they have one.

    Raises
    ------
    FacetrackError
        A missing ``frame`` column or prefix columns (named), non-numeric values,
        repeated frames, no muscles in common, no frames in common; timestamps that
        disagree by more than half a frame (``align="frame"``); tables that cover
        different frames, without ``allow_partial`` (naming both files and both ranges).
    """
    return _scored_tables(
        _table(states, states_name), _table(truth, truth_name), reference=reference,
        estimate=estimate, max_lag_frames=max_lag_frames, fps=fps,
        moving_threshold=moving_threshold, states_name=states_name, truth_name=truth_name,
        allow_partial=allow_partial, align=align, series=series)


def _table(table: pd.DataFrame | SpilledTable, name: str) -> _Table:
    return _Frame(table, name) if isinstance(table, pd.DataFrame) else _Spilled(table)


def _scored_tables(
    states: _Table, truth: _Table, *, reference: str, estimate: str | None,
    max_lag_frames: int, fps: float | None, moving_threshold: float, states_name: str,
    truth_name: str, allow_partial: bool, align: str, series: bool,
) -> Report:
    """:func:`evaluate`, on the tables as it reads them."""
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")
    if estimate is None:
        analysis = not muscle_columns(states, "x") and not muscle_columns(states, "y") \
            and bool(muscle_columns(states, "q"))
        estimate = "q" if analysis else "x"
    if estimate not in ESTIMATES:
        raise ValueError(f"estimate must be one of {ESTIMATES}, got {estimate!r}")
    if max_lag_frames < 0:
        raise ValueError(f"max_lag_frames must be >= 0, got {max_lag_frames}")
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got {align!r}")
    state_frames = _frames(states, states_name)
    truth_frames = _frames(truth, truth_name)
    main_muscles = muscle_columns(states, estimate)
    if not main_muscles:
        raise FacetrackError(
            f"{states_name}: missing columns {estimate}.* ({MEANING[estimate]}, one per muscle)"
        )
    truth_muscles = muscle_columns(truth, reference)
    if not truth_muscles:
        raise FacetrackError(
            f"{truth_name}: missing columns {reference}.* ({MEANING[reference]}, one per muscle)"
        )
    if not set(main_muscles) & set(truth_muscles):
        raise FacetrackError(
            f"{states_name}: no muscles in common with {truth_name} "
            f"({estimate}.{main_muscles[0]}, ... vs {reference}.{truth_muscles[0]}, ...)"
        )
    n_states, n_truth = state_frames.size, truth_frames.size
    coverage: dict[str, Any] = {
        "paired_by": align,
        "frames_states": int(n_states),
        "frames_truth": int(n_truth),
        "states_frames": _bounds(state_frames),
        "truth_frames": _bounds(truth_frames),
    }
    paired, paired_frames, common, how = _pair(
        states, truth, state_frames, truth_frames, align, states_name, truth_name
    )
    coverage["frames_evaluated"] = int(common.size)
    coverage["partial"] = bool(common.size < max(n_states, n_truth))
    if coverage["partial"] and not allow_partial:
        raise FacetrackError(
            f"{states_name}: covers frames {_span(state_frames)} but {truth_name} covers "
            f"frames {_span(truth_frames)}; only {common.size} frames {how} "
            "(--allow-partial scores those)"
        )
    truth = paired
    grid = np.arange(common[0], common[-1] + 1)
    in_both = np.isin(grid, common)
    on_states, on_truth = _OnGrid(state_frames, grid), _OnGrid(paired_frames, grid)
    del state_frames, truth_frames, paired_frames, common  # what is held per muscle is a column
    if "success" in states.columns:
        success = np.where(in_both, on_states.column(states, "success"), np.nan)
    else:
        success = np.where(in_both, 1.0, np.nan)
    valid = in_both & (success == 1)
    rate = success_rate(success[in_both])
    del success
    if fps is None:
        # by timestamp, the grid is the states' frames: their own rate first
        fps = _fps(states, states, truth) if align == "timestamp" else _fps(states, truth, states)
    K = max(0, min(int(max_lag_frames), (grid.size - 1) // 2))

    comparisons: dict[str, Comparison] = {}
    pairs = [(estimate, reference)] + [
        (e, r) for e in ESTIMATES for r in REFERENCES if (e, r) != (estimate, reference)
    ]
    # the signals kept (series), one array per prefix and muscles, shared by the
    # comparisons that use it
    kept: dict[tuple[str, ...], np.ndarray] = {}

    def signals(table: str, columns: list[str]) -> np.ndarray | None:
        key = (table, *columns)
        if series and key not in kept:
            kept[key] = np.full((grid.size, len(columns)), np.nan)
        return kept.get(key)

    for e, r in pairs:
        ours = muscle_columns(states, e)
        theirs = set(muscle_columns(truth, r))
        names = [m for m in ours if m in theirs]
        if not names:
            continue
        states.check([f"{e}.{m}" for m in names])
        truth.check([f"{r}.{m}" for m in names])
        muscles: dict[str, MuscleMetrics] = {}
        static: list[str] = []
        X = signals("states", [f"{e}.{m}" for m in names])
        T = signals("truth", [f"{r}.{m}" for m in names])
        for j, m in enumerate(names):  # one muscle's two columns at a time
            x = on_states.column(states, f"{e}.{m}")
            t = on_truth.column(truth, f"{r}.{m}")
            muscles[m] = compare(x, t, valid=valid, fps=fps, max_lag_frames=K)
            if is_flat(t[valid]) or np.ptp(t[valid]) < moving_threshold:
                static.append(m)
            if X is not None and T is not None:
                X[:, j], T[:, j] = x, t
        summary = summarize(muscles, set(names) - set(static), rate, int(in_both.sum()))
        comparison = Comparison(e, r, muscles, summary, tuple(static), X, T)
        comparisons[comparison.key] = comparison

    timestamps = _timestamps(truth, on_truth, grid, fps)
    primary = comparisons[f"{estimate}_vs_{reference}"]
    config: dict[str, Any] = {
        "states": states_name,
        "truth": truth_name,
        "estimate": estimate,
        "reference": reference,
        "summary_compares": f"{primary.title} (top-level summary and muscles)",
        "fps": fps,
        "max_lag_frames": K,
        "lag_sign": "positive when the estimate trails the truth",
        "moving_threshold": moving_threshold,
        "static_muscles": list(primary.static),
        "static_rule": (
            "muscles whose truth range over the scored frames is below moving_threshold are "
            "reported but left out of mean_r, mean_ccc and median_lag_frames"
        ),
        "success_column": "success" in states.columns,
        "frame_range": [int(grid[0]), int(grid[-1])],
        "unmatched_muscles": sorted(set(main_muscles) ^ set(truth_muscles)),
    }
    if "engine" in states.attrs:
        config["engine"] = str(states.attrs["engine"])
    return Report(comparisons, primary.key, grid, timestamps, valid, config, coverage)


def _timestamps(truth: _Table, on_grid: _OnGrid, grid: np.ndarray, fps: float | None
                ) -> np.ndarray:
    """Seconds for each grid frame: the truth's timestamps, filled in by frame/fps."""
    if "timestamp" in truth.columns:
        t = on_grid.column(truth, "timestamp")
        known = np.isfinite(t)
        if known.all() and t.size >= 2:
            return t  # np.interp at its own points: the very values
            return np.interp(grid, grid[known], t[known])
    return grid / fps if fps and math.isfinite(fps) else grid.astype(np.float64)


def evaluate_files(
    states_path: Path, truth_path: Path, *, series: bool = False, **options: Any
) -> Report:
    """:func:`evaluate` on a state file (CSV or EXR, whose header's ``fps`` is used) and a
    truth file; ``options`` are :func:`evaluate`'s keywords, the names are the paths.

    The columns scored are read a piece at a time into a temporary folder and scored from
    there (:func:`~facetrack_cli.io.states.spill_states`), so that no more of the take
    is held than :func:`evaluate` holds of one muscle; ``series`` (off by default) keeps
    the aligned signals for plots. A file those readers pass over (text in a column,
    another EXR layout) is read whole, and refused, as :func:`evaluate` reads it.
    """
    if states_path.suffix.lower() == ".exr" and options.get("fps") is None:
        stored = read_exr_attributes(states_path).get("fps")
        options["fps"] = float(stored[0]) if stored is not None else None
    options.update(series=series, states_name=str(states_path), truth_name=str(truth_path))
    state_columns = lambda c: _scored(c, ("timestamp", "success"), ESTIMATES)  # noqa: E731
    truth_columns = lambda c: _scored(c, (), REFERENCES)  # noqa: E731
    with scratch_dir("eval") as folder:
        (folder / "states").mkdir()
        (folder / "truth").mkdir()
        states = spill_states(states_path, folder / "states", state_columns)
        truth = spill_truth(truth_path, folder / "truth", truth_columns) \
            if states is not None else None
        if states is not None and truth is not None:
            return evaluate(states, truth, **options)
    return evaluate(read_states(states_path, columns=state_columns),
                    read_truth(truth_path, columns=truth_columns), **options)


def _scored(column: str, names: tuple[str, ...], prefixes: tuple[str, ...]) -> bool:
    """Whether :func:`evaluate` reads ``column``: one of ``names``, or a muscle's of one of
    ``prefixes``."""
    return column in names or ("." in column and column.split(".", 1)[0] in prefixes)
