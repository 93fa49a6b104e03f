"""``facetrack export``: tracked states → ARKit blendshape curves for animation tools.

An export is a view of the states, never a new estimate (DESIGN.md "Beyond the paper"):
read the state file, map the filtered estimates ``x.*`` and ``pose.*`` through the one table
in :mod:`facetrack_cli.io.arkit`, treat the frames where the face was lost as the user asks,
and write a Live Link Face CSV or named curves atomically (:mod:`facetrack_cli.io.livelink`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.arkit import MAPPED_CONTROLS, angles, blendshapes
from facetrack_cli.io.atomic import scratch_dir
from facetrack_cli.io.livelink import write_blendshapes, write_live_link
from facetrack_cli.io.spill import SpilledTable
from facetrack_cli.io.states import read_exr_attributes, read_states, spill_states

FORMATS = ("live-link", "blendshapes")
LOST = ("hold", "neutral")
#: Rows of curves computed and written at a time: memory flat in the take's length.
BLOCK = 1024
#: Rows of a table on disk checked for lost frames at a time.
SPILL_BLOCK = 1 << 16


@dataclass(frozen=True)
class ExportOptions:
    """How to export.

    Attributes
    ----------
    format : {"live-link", "blendshapes"}
        Live Link Face CSV, or ``frame, timestamp`` and the 52 camelCase curves.
    lost : {"hold", "neutral"}
        Rows with ``success = 0``: hold the last good values (neutral before the first), or
        write neutral (every curve and angle 0).
    fps : float, optional
        The take's frame rate for the Live Link timecode; by default the EXR header's
        ``fps``, else from the timestamps.
    quiet : bool
        No progress bar.
    """

    format: str
    lost: str = "hold"
    fps: float | None = None
    quiet: bool = True


@dataclass(frozen=True)
class ExportSummary:
    """What was written: frames, rows treated as lost, and the timecode's frame rate
    (None for the blendshapes format, which has no timecode)."""

    frames: int
    lost: int
    fps: float | None


def frame_rate(seconds: np.ndarray) -> float:
    """Frames per second from increasing timestamps: one over the median frame interval.

    The median ignores a few dropped or doubled frames; rounded to 6 decimals so that
    29.97 (30000/1001) and 30 stay what they are.

    >>> frame_rate(np.arange(10) / 30.0)
    30.0
    """
    return round(float(1.0 / np.median(np.diff(seconds))), 6)


def _timestamps(table: pd.DataFrame, name: str) -> np.ndarray:
    if "timestamp" not in table.columns:
        raise FacetrackError(f"{name}: no 'timestamp' column")
    t = pd.to_numeric(table["timestamp"], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(t) | (t < 0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise FacetrackError(
            f"{name}: timestamp in data row {row + 1} is {table['timestamp'].iloc[row]!r}, "
            "not a non-negative number of seconds"
        )
    step = np.diff(t)
    if (step <= 0).any():
        row = int(np.flatnonzero(step <= 0)[0]) + 1
        raise FacetrackError(
            f"{name}: timestamps must increase, but data row {row + 1} ({t[row]:g} s) "
            f"does not follow {t[row - 1]:g} s"
        )
    return t


def _fps(path: Path, t: np.ndarray, given: float | None) -> float:
    if given is not None:
        return given
    if path.suffix.lower() == ".exr":
        stored = read_exr_attributes(path).get("fps")
        if stored is not None and math.isfinite(float(stored[0])) and float(stored[0]) > 0:
            return float(stored[0])
    if t.size < 2:
        raise FacetrackError(f"{path}: one frame gives no frame rate; give --fps")
    return frame_rate(t)


def _controls(table: pd.DataFrame, name: str) -> dict[str, np.ndarray]:
    estimated = [c[2:] for c in table.columns if c.startswith("x.")]
    if not estimated:
        raise FacetrackError(f"{name}: not a facetrack state file (no x.<muscle> columns)")
    used = [m for m in estimated if m in MAPPED_CONTROLS]
    if not used:
        raise FacetrackError(
            f"{name}: none of its columns {', '.join('x.' + m for m in estimated)} is a "
            "control the ARKit mapping uses"
        )
    return {m: _numeric(table, f"x.{m}", name) for m in used}


def _numeric(table: pd.DataFrame, column: str, name: str) -> np.ndarray:
    """The column's numbers: float32 as an EXR holds them (exact in float64, as they are
    computed with), else float64."""
    values = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=np.float64)
    text = table[column].notna().to_numpy() & np.isnan(values)
    if text.any():
        row = int(np.flatnonzero(text)[0])
        raise FacetrackError(f"{name}: column {column!r} has a non-number in data row {row + 1}")
    return values.astype(np.float32) if table[column].dtype == np.float32 else values


def _lost_rows(table: pd.DataFrame, inputs: list[np.ndarray]) -> np.ndarray:
    """Rows the tracker gave up on (success = 0) or whose estimates are missing."""
    lost = np.zeros(len(table), dtype=bool)
    if "success" in table.columns:
        lost |= table["success"].to_numpy() == 0
    for values in inputs:
        lost |= ~np.isfinite(values)
    return lost


def _shown_rows(lost: np.ndarray, policy: str) -> np.ndarray:
    """The row each row's values come from: itself, or for a lost row the last good row
    before it (hold) or -1, neutral (neutral, or hold with no good row yet)."""
    rows = np.where(lost, -1, np.arange(lost.size))
    return np.maximum.accumulate(rows) if policy == "hold" else rows


@dataclass
class _Inputs:
    """What an export reads of a state file: the times, frame numbers and lost rows of
    the whole take, and the controls' and pose angles' values by rows, from a column
    ``values(name, start, stop)`` reads."""

    frames: np.ndarray
    t: np.ndarray
    lost: np.ndarray
    controls: list[str]
    pose: list[str]
    values: Callable[[str, int, int], np.ndarray]


def _whole(table: pd.DataFrame, name: str) -> _Inputs:
    """The inputs of a table read whole, each column checked (the one-line errors)."""
    controls = _controls(table, name)
    if len(table) == 0:
        raise FacetrackError(f"{name}: no frames")
    t = _timestamps(table, name)
    pose = {
        axis: _numeric(table, f"pose.{axis}", name)
        for axis in ("yaw", "pitch", "roll")
        if f"pose.{axis}" in table.columns
    }
    lost = _lost_rows(table, [*controls.values(), *pose.values()])
    columns = {**{f"x.{m}": v for m, v in controls.items()},
               **{f"pose.{a}": v for a, v in pose.items()}}
    return _Inputs(table["frame"].to_numpy(), t, lost, list(controls), list(pose),
                   lambda column, start, stop: columns[column][start:stop])


def _spilled(table: SpilledTable) -> _Inputs | None:
    """The inputs of a table on disk, read a block of rows at a time; None where a check
    fails (the whole table, read again, says how)."""
    estimated = [c[2:] for c in table.columns if c.startswith("x.")]
    controls = [m for m in estimated if m in MAPPED_CONTROLS]
    if not controls or len(table) == 0 or "timestamp" not in table.columns:
        return None
    t = table.values("timestamp").astype(np.float64)
    if not (np.isfinite(t).all() and (t >= 0).all() and (np.diff(t) > 0).all()):
        return None
    pose = [a for a in ("yaw", "pitch", "roll") if f"pose.{a}" in table.columns]
    inputs = [f"x.{m}" for m in controls] + [f"pose.{a}" for a in pose]
    lost = np.zeros(len(table), bool)
    for start in range(0, len(table), SPILL_BLOCK):
        stop = start + SPILL_BLOCK
        if "success" in table.columns:
            lost[start:stop] |= table.values("success", start, stop) == 0
        for column in inputs:
            lost[start:stop] |= ~np.isfinite(table.values(column, start, stop))
    return _Inputs(table.values("frame"), t, lost, controls, pose, table.values)


def _curves_and_angles(inputs: _Inputs, shown: np.ndarray
                       ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Blocks of :data:`BLOCK` rows: each row's curves and head and eye angles from the
    inputs of the row it shows (:func:`_shown_rows`), 0 where neutral. Both are functions
    of one row's inputs, so a block's are those of the whole take.

    A block reads its own rows, and the one row before it that a held row shows (holding
    makes the rows shown increase, so all rows shown from before the block are one)."""
    for start in range(0, shown.size, BLOCK):
        rows = shown[start:start + BLOCK]
        stop = start + rows.size
        neutral = rows < 0
        at = np.where(neutral, start, rows)
        block = {m: _at(inputs, f"x.{m}", at, start, stop) for m in inputs.controls}
        curves = blendshapes(block, rows.size)
        turns = angles({a: _at(inputs, f"pose.{a}", at, start, stop) for a in inputs.pose},
                       block.get("gaze_x"), rows.size)
        curves[neutral] = 0.0
        turns[neutral] = 0.0
        yield curves, turns


def _at(inputs: _Inputs, column: str, at: np.ndarray, start: int, stop: int) -> np.ndarray:
    """``column``'s values at rows ``at`` (float64): rows ``start`` to ``stop``, and before
    ``start`` at most one (:func:`_curves_and_angles`)."""
    block = inputs.values(column, start, stop)
    earlier = at[at < start]
    if earlier.size:
        before = inputs.values(column, int(earlier[0]), int(earlier[0]) + 1)
        block, at = np.concatenate([before, block]), np.maximum(at - start + 1, 0)
    else:
        at = at - start
    return block[at].astype(np.float64)


def export_states(states: Path, output: Path, options: ExportOptions) -> ExportSummary:
    """Read ``states``, map it to ARKit curves and write ``output`` atomically.

    The columns an export reads go to a temporary folder a piece at a time
    (:func:`~facetrack_cli.io.states.spill_states`) and are read back a block of rows at
    a time, so an hour's take holds its times and lost rows, not its columns. A file that
    reader passes over, or whose checks fail, is read whole, and refused with the reason.

    Parameters
    ----------
    states : Path
        A state file from ``facetrack track`` (.csv or .exr).
    output : Path
        The CSV to write.
    options : ExportOptions
        Format, lost-frame policy, frame rate, progress.

    Raises
    ------
    FacetrackError
        Not a state file, no frames, bad timestamps, no frame rate, or the output cannot be
        written; nothing is written then.
    """
    if options.format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {options.format!r}")
    if options.lost not in LOST:
        raise ValueError(f"lost must be one of {LOST}, got {options.lost!r}")
    with scratch_dir("export") as tmp:
        spilled = spill_states(states, tmp, columns=_read)
        inputs = _spilled(spilled) if spilled is not None else None
        if inputs is not None:
            return _write(inputs, states, output, options)
    return _write(_whole(read_states(states, columns=_read), str(states)), states, output,
                  options)


def _write(inputs: _Inputs, states: Path, output: Path,
           options: ExportOptions) -> ExportSummary:
    shown = _shown_rows(inputs.lost, options.lost)
    fps = None
    if options.format == "live-link":
        fps = _fps(states, inputs.t, options.fps)
        write_live_link(output, inputs.t, fps, _curves_and_angles(inputs, shown),
                        quiet=options.quiet)
    else:
        write_blendshapes(output, inputs.frames, inputs.t,
                          (c for c, _ in _curves_and_angles(inputs, shown)),
                          quiet=options.quiet)
    return ExportSummary(frames=inputs.t.size, lost=int(inputs.lost.sum()), fps=fps)


def _read(column: str) -> bool:
    """The columns an export reads: times, success, the estimates and the pose angles."""
    return column in ("timestamp", "success", "pose.yaw", "pose.pitch", "pose.roll") \
        or column.startswith("x.")
