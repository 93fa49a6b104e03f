"""``facetrack plot``: curves of a state file over time, for footage without ground truth.

What ``facetrack eval --plots`` draws against the truth, drawn from the states alone: per
muscle group (:func:`facetrack_cli.report.muscle_groups`) a panel per muscle with the filtered
estimate ``x.*`` and the RBF observation ``y.*``; the tracker's ``confidence`` and
``success``; and the pose (``pose.scale``, ``roll`` in degrees, ``tx``, ``ty`` in pixels, and
``yaw``/``pitch`` in degrees where a state file has them). Frames with ``success = 0`` are
shaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.states import read_states
from facetrack_cli.report import failure_runs, muscle_groups, save_figure

REQUIRED = ("frame", "timestamp", "success", "confidence")
POSE = ("scale", "roll", "tx", "ty", "yaw", "pitch")
POSE_UNITS = {"scale": "×", "roll": "°", "tx": "px", "ty": "px", "yaw": "°", "pitch": "°"}


def read_state_table(path: Path) -> pd.DataFrame:
    """A state file with what the plots need, or a one-line refusal naming the file."""
    states = read_states(path)
    missing = [c for c in REQUIRED if c not in states.columns]
    if missing or not any(c.startswith("x.") for c in states.columns):
        what = ", ".join(missing) if missing else "x.* estimate"
        raise FacetrackError(f"{path}: not a state file from facetrack track (no {what} column)")
    if states.empty:
        raise FacetrackError(f"{path}: the state file has no rows")
    return states


def _shade_failures(ax: Any, t: np.ndarray, success: np.ndarray) -> None:
    for start, stop in failure_runs(success):
        ax.axvspan(t[start], t[min(stop, t.size - 1)], color="tab:orange", alpha=0.15,
                   linewidth=0)


def state_figures(states: pd.DataFrame, title: str = "") -> dict[str, Any]:
    """The figures of :func:`plot_states`, by file stem, not yet saved.

    Parameters
    ----------
    states : pandas.DataFrame
        A state table (:func:`read_state_table`).
    title : str
        Shown above every figure (the state file's name).

    Returns
    -------
    dict of str to matplotlib.figure.Figure
        ``<group>`` per muscle group, ``confidence``, and ``pose`` if any ``pose.*`` column.
    """
    from matplotlib.figure import Figure

    t = states["timestamp"].to_numpy(np.float64)
    success = states["success"].to_numpy() != 0
    muscles = [c[2:] for c in states.columns if c.startswith("x.")]
    figures: dict[str, Any] = {}
    for group, members in muscle_groups(muscles).items():
        figure = Figure(figsize=(9.0, 0.8 + 1.6 * len(members)), layout="constrained")
        axes = figure.subplots(len(members), 1, sharex=True, squeeze=False)[:, 0]
        for ax, name in zip(axes, members, strict=True):
            if f"y.{name}" in states.columns:
                ax.plot(t, states[f"y.{name}"].to_numpy(np.float64), color="0.6", linewidth=0.8,
                        label=f"y.{name} (observation)")
            ax.plot(t, states[f"x.{name}"].to_numpy(np.float64), color="tab:red", linewidth=1.0,
                    label=f"x.{name} (estimate)")
            _shade_failures(ax, t, success)
            ax.set_title(name, fontsize=9, loc="left")
            ax.legend(loc="upper right", fontsize=7, frameon=False)
            ax.tick_params(labelsize=8)
        axes[-1].set_xlabel("time (s)")
        figure.suptitle(f"{title} {group}".strip(), fontsize=10)
        figures[group] = figure

    figure = Figure(figsize=(9.0, 3.6), layout="constrained")
    top, bottom = figure.subplots(2, 1, sharex=True)
    top.plot(t, states["confidence"].to_numpy(np.float64), color="tab:blue", linewidth=1.0,
             label="confidence")
    top.set_ylim(-0.05, 1.05)
    bottom.step(t, success.astype(np.float64), where="mid", color="black", linewidth=1.0,
                label="success")
    bottom.set_ylim(-0.1, 1.1)
    bottom.set_yticks([0, 1])
    for ax in (top, bottom):
        _shade_failures(ax, t, success)
        ax.legend(loc="lower right", fontsize=7, frameon=False)
        ax.tick_params(labelsize=8)
    bottom.set_xlabel("time (s)")
    figure.suptitle(f"{title} confidence {100 * success.mean():.1f} % success".strip(),
                    fontsize=10)
    figures["confidence"] = figure

    pose = [p for p in POSE if f"pose.{p}" in states.columns]
    if pose:
        figure = Figure(figsize=(9.0, 0.8 + 1.3 * len(pose)), layout="constrained")
        axes = figure.subplots(len(pose), 1, sharex=True, squeeze=False)[:, 0]
        for ax, name in zip(axes, pose, strict=True):
            ax.plot(t, states[f"pose.{name}"].to_numpy(np.float64), color="tab:green",
                    linewidth=1.0, label=f"pose.{name} ({POSE_UNITS[name]})")
            _shade_failures(ax, t, success)
            ax.legend(loc="upper right", fontsize=7, frameon=False)
            ax.tick_params(labelsize=8)
        axes[-1].set_xlabel("time (s)")
        figure.suptitle(f"{title} pose".strip(), fontsize=10)
        figures["pose"] = figure
    return figures


def plot_states(states_path: Path, out_dir: Path) -> list[Path]:
    """Draw the curves of ``states_path`` (CSV or EXR) as PNGs in ``out_dir``.

    ``out_dir`` is created if its parent exists; each PNG is written atomically. Returns the
    files written, in order.
    """
    states = read_state_table(states_path)
    figures = state_figures(states, title=states_path.name)
    out_dir.mkdir(exist_ok=True)
    written = []
    for stem, figure in figures.items():
        target = out_dir / f"{stem}.png"
        save_figure(figure, target)
        written.append(target)
    return written
