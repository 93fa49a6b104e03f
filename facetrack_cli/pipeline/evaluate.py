"""Score tracked states against ground truth: align by frame, compare per muscle.

The estimate (``x.*``, and the RBF observations ``y.*`` when present) is compared with the
truth's activations ``a.*`` — the paper's state — and with its deformation state ``q.*``.
One pair is primary (``x`` vs ``a`` by default) and gives the report's top-level summary
and muscles; every available pair is in ``Report.comparisons``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.truth import muscle_columns
from facetrack_cli.metrics import compare, is_flat, success_rate, summarize
from facetrack_cli.report import MEANING, Comparison, Report

ESTIMATES = ("x", "y")
REFERENCES = ("a", "q")
MAX_LAG_FRAMES = 30
# A truth signal whose range stays below this (activations are 0..1) never moves: its
# muscle is reported but left out of the correlation means and the median lag.
MOVING_THRESHOLD = 0.01


def _frames(table: pd.DataFrame, name: str) -> np.ndarray:
    if "frame" not in table.columns:
        raise FacetrackError(f"{name}: missing column 'frame'")
    frames = pd.to_numeric(table["frame"], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(frames) | (frames != np.round(frames))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FacetrackError(
            f"{name}: column 'frame' has a non-integer value in data row {row + 1}"
        )
    frames = frames.astype(np.int64)
    unique, counts = np.unique(frames, return_counts=True)
    if (counts > 1).any():
        raise FacetrackError(f"{name}: frame {int(unique[counts > 1][0])} appears more than once")
    return frames


def _numeric(table: pd.DataFrame, column: str, name: str) -> np.ndarray:
    values = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=np.float64)
    text = table[column].notna().to_numpy() & np.isnan(values)
    if text.any():
        row = int(np.flatnonzero(text)[0])
        raise FacetrackError(
            f"{name}: column {column!r} has a non-numeric value in data row {row + 1}"
        )
    return values


def _on_grid(
    table: pd.DataFrame, frames: np.ndarray, grid: np.ndarray, columns: list[str], name: str
) -> np.ndarray:
    """Columns of ``table`` as an array (len(grid), len(columns)), NaN for absent frames."""
    out = np.full((grid.size, len(columns)), np.nan)
    rows = np.searchsorted(grid, frames)
    inside = (rows < grid.size) & (grid[np.minimum(rows, grid.size - 1)] == frames)
    for j, column in enumerate(columns):
        out[rows[inside], j] = _numeric(table, column, name)[inside]
    return out


def _fps(states: pd.DataFrame, truth: pd.DataFrame) -> float | None:
    """Frame rate from the states' attributes (EXR header), else from the timestamps."""
    fps = states.attrs.get("fps")
    if fps:
        return float(fps)
    for table in (truth, states):
        if "timestamp" in table.columns and "frame" in table.columns and len(table) > 1:
            t = pd.to_numeric(table["timestamp"], errors="coerce").to_numpy(dtype=np.float64)
            f = pd.to_numeric(table["frame"], errors="coerce").to_numpy(dtype=np.float64)
            ok = np.isfinite(t) & np.isfinite(f)
            if ok.sum() > 1:
                order = np.argsort(f[ok])
                dt = np.diff(t[ok][order]) / np.diff(f[ok][order])
                dt = dt[np.isfinite(dt) & (dt > 0)]
                if dt.size:
                    return round(float(1.0 / np.median(dt)), 6)
    return None


def evaluate(
    states: pd.DataFrame,
    truth: pd.DataFrame,
    *,
    reference: str = "a",
    estimate: str = "x",
    max_lag_frames: int = MAX_LAG_FRAMES,
    fps: float | None = None,
    moving_threshold: float = MOVING_THRESHOLD,
    states_name: str = "states",
    truth_name: str = "truth",
) -> Report:
    """Compare tracked states with the truth of the same take, muscle by muscle.

    Parameters
    ----------
    states : DataFrame
        Tracking output: ``frame``, optional ``timestamp`` and ``success`` (0/1), and
        ``x.<muscle>`` (and/or ``y.<muscle>``) columns.
    truth : DataFrame
        synth's truth: ``frame``, ``timestamp``, ``a.<muscle>``, ``q.<muscle>``, ...
    reference : {"a", "q"}
        Truth prefix of the primary comparison (activation, or deformation state).
    estimate : {"x", "y"}
        States prefix of the primary comparison.
    max_lag_frames : int
        Lag search range ±frames (capped at half the take).
    fps : float, optional
        Frame rate for lags in ms; by default the states' ``fps`` attribute, else the
        timestamps' median step.
    moving_threshold : float
        Truth range below which a muscle counts as never moving.
    states_name, truth_name : str
        Names (file paths) used in error messages and the config.

    Returns
    -------
    Report
        Frames are aligned on the consecutive range spanned by the frames both tables
        share; a frame missing from either, or with ``success`` = 0, is left out of every
        metric and counts against the success rate when it is in both.

    Raises
    ------
    FacetrackError
        A missing ``frame`` column or prefix columns (named), non-numeric values,
        repeated frames, no muscles in common, or no frames in common.
    """
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")
    if estimate not in ESTIMATES:
        raise ValueError(f"estimate must be one of {ESTIMATES}, got {estimate!r}")
    if max_lag_frames < 0:
        raise ValueError(f"max_lag_frames must be >= 0, got {max_lag_frames}")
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
    common = np.intersect1d(state_frames, truth_frames)
    if common.size == 0:
        raise FacetrackError(
            f"{states_name}: no frames in common with {truth_name} (frames "
            f"{state_frames.min()}-{state_frames.max()} vs "
            f"{truth_frames.min()}-{truth_frames.max()})"
            if state_frames.size and truth_frames.size
            else f"{states_name}: no frames in common with {truth_name} (a table is empty)"
        )
    grid = np.arange(common[0], common[-1] + 1)
    in_both = np.isin(grid, common)
    if "success" in states.columns:
        success = _on_grid(states, state_frames, grid, ["success"], states_name)[:, 0]
        success = np.where(in_both, success, np.nan)
    else:
        success = np.where(in_both, 1.0, np.nan)
    valid = in_both & (success == 1)
    rate = success_rate(success[in_both])
    if fps is None:
        fps = _fps(states, truth)
    K = max(0, min(int(max_lag_frames), (grid.size - 1) // 2))

    comparisons: dict[str, Comparison] = {}
    pairs = [(estimate, reference)] + [
        (e, r) for e in ESTIMATES for r in REFERENCES if (e, r) != (estimate, reference)
    ]
    for e, r in pairs:
        ours = muscle_columns(states, e)
        theirs = set(muscle_columns(truth, r))
        names = [m for m in ours if m in theirs]
        if not names:
            continue
        X = _on_grid(states, state_frames, grid, [f"{e}.{m}" for m in names], states_name)
        T = _on_grid(truth, truth_frames, grid, [f"{r}.{m}" for m in names], truth_name)
        muscles = {
            m: compare(X[:, j], T[:, j], valid=valid, fps=fps, max_lag_frames=K)
            for j, m in enumerate(names)
        }
        static = tuple(
            m
            for j, m in enumerate(names)
            if is_flat(T[valid, j]) or np.ptp(T[valid, j]) < moving_threshold
        )
        summary = summarize(muscles, set(names) - set(static), rate, int(in_both.sum()))
        comparison = Comparison(e, r, muscles, summary, static, X, T)
        comparisons[comparison.key] = comparison

    timestamps = _timestamps(truth, truth_frames, grid, fps, truth_name)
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
    return Report(comparisons, primary.key, grid, timestamps, valid, config)


def _timestamps(
    truth: pd.DataFrame, frames: np.ndarray, grid: np.ndarray, fps: float | None, name: str
) -> np.ndarray:
    """Seconds for each grid frame: the truth's timestamps, filled in by frame/fps."""
    if "timestamp" in truth.columns:
        t = _on_grid(truth, frames, grid, ["timestamp"], name)[:, 0]
        known = np.isfinite(t)
        if known.sum() >= 2:
            return np.interp(grid, grid[known], t[known])
    return grid / fps if fps and math.isfinite(fps) else grid.astype(np.float64)
