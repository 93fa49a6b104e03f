"""Evaluation reports: a terminal table, markdown, JSON-ready dicts and PNG plots.

A :class:`Report` holds one or more :class:`Comparison` s — an estimate prefix (``x.``
filtered estimate, ``y.`` RBF observation) scored against a truth prefix (``a.``
activation, the paper's state; ``q.`` deformation state) — plus the aligned time series
for the plots. :func:`facetrack_cli.pipeline.evaluate.evaluate` builds it; this module
only presents it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facetrack_cli.io.atomic import atomic_path
from facetrack_cli.metrics import MuscleMetrics, Summary

if TYPE_CHECKING:
    import pandas as pd

MEANING = {
    "x": "filtered estimate",
    "y": "RBF observation",
    "a": "activation",
    "q": "deformation state",
}

# Plot groups, by muscle-name prefix; muscles matching none go to "other".
MUSCLE_GROUPS: dict[str, tuple[str, ...]] = {
    "brows": ("frontalis", "corrugator"),
    "eyes": ("orbicularis_oculi",),
    "mouth": ("levator_labii", "zygomatic", "depressor", "orbicularis_oris"),
    "jaw_gaze": ("jaw", "gaze"),
}

STATIC_NOTE = "* truth never moves: reported, left out of mean r, mean CCC and median lag"


@dataclass(frozen=True)
class Comparison:
    """One estimate prefix scored against one truth prefix, muscle by muscle.

    Attributes
    ----------
    estimate, reference : str
        Column prefixes, e.g. ``"x"`` and ``"a"``.
    muscles : dict[str, MuscleMetrics]
        Per muscle, in the states' column order.
    summary : Summary
    static : tuple of str
        Muscles whose reference never moves (left out of the correlation means).
    estimates, references : ndarray, shape (N, k), or None
        The aligned signals (NaN where a frame is missing), columns in ``muscles`` order;
        None when the report was made without them (``evaluate(..., series=False)``).
    """

    estimate: str
    reference: str
    muscles: dict[str, MuscleMetrics]
    summary: Summary
    static: tuple[str, ...]
    estimates: np.ndarray | None
    references: np.ndarray | None

    @property
    def key(self) -> str:
        """``"<estimate>_vs_<reference>"``, e.g. ``"x_vs_a"``."""
        return f"{self.estimate}_vs_{self.reference}"

    @property
    def title(self) -> str:
        """E.g. ``"x (filtered estimate) vs a (activation)"``."""
        return (f"{self.estimate} ({MEANING.get(self.estimate, self.estimate)}) vs "
                f"{self.reference} ({MEANING.get(self.reference, self.reference)})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: estimate, reference, summary, muscles, static_muscles (NaN → null)."""
        return {
            "estimate": self.estimate,
            "reference": self.reference,
            "summary": _json_numbers(self.summary.as_dict()),
            "muscles": {name: _json_numbers(m.as_dict()) for name, m in self.muscles.items()},
            "static_muscles": list(self.static),
        }


@dataclass(frozen=True)
class Report:
    """Everything ``facetrack eval`` writes.

    Attributes
    ----------
    comparisons : dict[str, Comparison]
        By :attr:`Comparison.key`; ``primary`` names the one reported at the top level.
    primary : str
    frames : ndarray of int, shape (N,)
        Frame numbers of the aligned rows (consecutive).
    timestamps : ndarray, shape (N,)
        Seconds.
    valid : ndarray of bool, shape (N,)
        Frames present in both tables and tracked successfully.
    config : dict
        What was compared and how (JSON-ready).
    coverage : dict
        What was scored of what: ``paired_by`` ("frame" or "timestamp"),
        ``frames_evaluated`` (frames paired), ``frames_states``, ``frames_truth`` (rows of
        each table), ``states_frames``, ``truth_frames`` ([first, last] frame numbers) and
        ``partial`` (a table had frames the other had not).
    """

    comparisons: dict[str, Comparison]
    primary: str
    frames: np.ndarray
    timestamps: np.ndarray
    valid: np.ndarray
    config: dict[str, Any] = field(default_factory=dict)
    coverage: dict[str, Any] = field(default_factory=dict)

    @property
    def main(self) -> Comparison:
        """The primary comparison (estimate vs reference as asked)."""
        return self.comparisons[self.primary]

    @property
    def summary(self) -> dict[str, float | int]:
        """The primary comparison's summary: mean r, mean CCC, mean RMSE, median lag (frames),
        success rate, frames — the JSON's ``summary``, with NaN where the JSON has null."""
        return self.main.summary.as_dict()

    @property
    def muscles(self) -> pd.DataFrame:
        """The primary comparison per muscle: one row per muscle (index ``muscle``, in the
        states' column order), columns rmse, mae (the signal's units), r, ccc, lag_frames and
        lag_ms (positive when the estimate trails) — the JSON's ``muscles``, NaN for null."""
        import pandas as pd

        table = pd.DataFrame.from_dict(
            {name: m.as_dict() for name, m in self.main.muscles.items()}, orient="index"
        )
        table.index.name = "muscle"
        return table

    def to_dict(self) -> dict[str, Any]:
        """``{"summary", "coverage", "muscles", "config", "comparisons"}``; summary and
        muscles are the primary comparison's, ``comparisons`` holds every pair by key,
        primary included."""
        main = self.main.to_dict()
        return {
            "summary": main["summary"],
            "coverage": self.coverage,
            "muscles": main["muscles"],
            "config": self.config,
            "comparisons": {key: c.to_dict() for key, c in self.comparisons.items()},
        }


def _json_numbers(numbers: Mapping[str, float | int]) -> dict[str, float | int | None]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in numbers.items()}


def _fmt(value: float, spec: str) -> str:
    return format(value, spec) if math.isfinite(value) else "n/a"


def _summary_line(s: Summary) -> str:
    return (f"mean r {_fmt(s.mean_r, '.3f')} | mean CCC {_fmt(s.mean_ccc, '.3f')} | "
            f"mean RMSE {_fmt(s.mean_rmse, '.4f')} | "
            f"median lag {_fmt(s.median_lag_frames, '.2f')} frames | "
            f"success {_fmt(100 * s.success_rate, '.1f')} % | {s.frames} frames")


def coverage_line(coverage: Mapping[str, Any]) -> str:
    """What was scored of what, e.g. ``frames: 100 evaluated of 900 in the states (0-899)
    and 100 in the truth (0-99), paired by frame (partial)``; empty without coverage.

    >>> coverage_line({"paired_by": "frame", "frames_evaluated": 20, "frames_states": 20,
    ...                "frames_truth": 20, "states_frames": [0, 19], "truth_frames": [0, 19],
    ...                "partial": False})
    'frames: 20 evaluated of 20 in the states (0-19) and 20 in the truth (0-19), paired by frame'
    """
    if not coverage:
        return ""

    def span(key: str) -> str:
        bounds = coverage[key]
        return f"{bounds[0]}-{bounds[1]}" if bounds else "none"

    line = (f"frames: {coverage['frames_evaluated']} evaluated of {coverage['frames_states']} "
            f"in the states ({span('states_frames')}) and {coverage['frames_truth']} in the "
            f"truth ({span('truth_frames')}), paired by {coverage['paired_by']}")
    return line + (" (partial)" if coverage["partial"] else "")


def format_table(report: Report) -> str:
    """The terminal table: one row per muscle of the primary comparison, then summaries.

    Static muscles are starred. Other comparisons get one summary line each.
    """
    main = report.main
    width = max([len(name) for name in main.muscles] + [6]) + 1
    lines = [main.title, ""]
    lines.append(f"{'muscle':<{width}} {'rmse':>8} {'mae':>8} {'r':>7} {'ccc':>7} "
                 f"{'lag/fr':>7} {'lag/ms':>8}")
    lines.append("-" * (width + 52))
    for name, m in main.muscles.items():
        label = name + ("*" if name in main.static else "")
        lines.append(f"{label:<{width}} {_fmt(m.rmse, '8.4f')} {_fmt(m.mae, '8.4f')} "
                     f"{_fmt(m.r, '7.3f'):>7} {_fmt(m.ccc, '7.3f'):>7} "
                     f"{_fmt(m.lag_frames, '7.2f'):>7} {_fmt(m.lag_ms, '8.1f'):>8}")
    if main.static:
        lines.append(STATIC_NOTE)
    lines += ["", _summary_line(main.summary)]
    if report.coverage:
        lines.append(coverage_line(report.coverage))
    others = [c for key, c in report.comparisons.items() if key != report.primary]
    if others:
        lines += ["", "other comparisons:"]
        lines += [f"  {c.estimate} vs {c.reference}: {_summary_line(c.summary)}" for c in others]
    return "\n".join(lines) + "\n"


def format_markdown(report: Report, plots: Sequence[str] = ()) -> str:
    """The report as GitHub-flavoured markdown; ``plots`` are image links to embed."""
    main = report.main
    out = ["# facetrack eval", ""]
    states, truth = report.config.get("states"), report.config.get("truth")
    if states and truth:
        out += [f"States `{states}` against truth `{truth}`.", ""]
    out += [f"## {main.title}", "",
            "| muscle | RMSE | MAE | r | CCC | lag (frames) | lag (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for name, m in main.muscles.items():
        label = name + (" \\*" if name in main.static else "")
        out.append(f"| {label} | {_fmt(m.rmse, '.4f')} | {_fmt(m.mae, '.4f')} | "
                   f"{_fmt(m.r, '.3f')} | {_fmt(m.ccc, '.3f')} | {_fmt(m.lag_frames, '.2f')} | "
                   f"{_fmt(m.lag_ms, '.1f')} |")
    if main.static:
        out += ["", "\\" + STATIC_NOTE]
    out += ["", "## Summary", "",
            "| comparison | mean r | mean CCC | mean RMSE | median lag (frames) | success | "
            "frames |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for c in report.comparisons.values():
        s = c.summary
        out.append(f"| {c.title} | {_fmt(s.mean_r, '.3f')} | {_fmt(s.mean_ccc, '.3f')} | "
                   f"{_fmt(s.mean_rmse, '.4f')} | {_fmt(s.median_lag_frames, '.2f')} | "
                   f"{_fmt(100 * s.success_rate, '.1f')} % | {s.frames} |")
    if report.coverage:
        out += ["", coverage_line(report.coverage).capitalize() + "."]
    if plots:
        out += ["", "## Plots", ""]
        out += [f"![{Path(p).stem}]({p})" for p in plots]
    out += ["", "## Configuration", ""]
    out += [f"- **{key}**: {value}" for key, value in report.config.items()]
    return "\n".join(out) + "\n"


def muscle_groups(names: Sequence[str]) -> dict[str, list[str]]:
    """Muscles by plot group (:data:`MUSCLE_GROUPS`), empty groups dropped.

    >>> muscle_groups(["jaw_open", "corrugator_l", "gaze_x", "nose_wrinkle"])
    {'brows': ['corrugator_l'], 'jaw_gaze': ['jaw_open', 'gaze_x'], 'other': ['nose_wrinkle']}
    """
    groups: dict[str, list[str]] = {group: [] for group in [*MUSCLE_GROUPS, "other"]}
    for name in names:
        group = next((g for g, prefixes in MUSCLE_GROUPS.items()
                      if name.startswith(prefixes)), "other")
        groups[group].append(name)
    return {group: members for group, members in groups.items() if members}


# PNG metadata that would otherwise carry the matplotlib version: fixed so that the
# same report gives the same bytes.
_PNG_METADATA = {"Software": None}


def save_figure(figure: Any, target: Path) -> None:
    """Write a matplotlib figure as PNG atomically, with deterministic bytes."""
    with atomic_path(target) as tmp:
        figure.savefig(tmp, format="png", dpi=100, metadata=_PNG_METADATA)


def failure_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index ranges where ``valid`` is False."""
    bad = np.concatenate([[False], ~valid, [False]])
    edges = np.flatnonzero(np.diff(bad.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def write_plots(report: Report, directory: str | Path) -> list[Path]:
    """Draw estimate vs truth over time per muscle group, and a lag chart, as PNGs.

    One ``<group>.png`` per muscle group (a panel per muscle: the truth, the primary
    estimate and, if scored, the RBF observation against the same truth; failed or
    missing frames shaded) and ``lag.png`` (a bar per muscle, in frames, for every
    estimate scored against the primary reference). ``directory`` must exist. Returns
    the files written, in order.

    Raises
    ------
    ValueError
        The report holds no signals (made with ``series=False``).
    """
    from matplotlib.figure import Figure

    directory = Path(directory)
    main = report.main
    if main.estimates is None or main.references is None:
        raise ValueError("the report holds no signals to plot (evaluate with series=True)")
    names = list(main.muscles)
    t = report.timestamps
    observation = next((c for c in report.comparisons.values()
                        if c.reference == main.reference and c.estimate != main.estimate), None)
    written = []
    for group, members in muscle_groups(names).items():
        figure = Figure(figsize=(9.0, 0.6 + 1.7 * len(members)), layout="constrained")
        axes = figure.subplots(len(members), 1, sharex=True, squeeze=False)[:, 0]
        for ax, name in zip(axes, members, strict=True):
            j = names.index(name)
            ax.plot(t, main.references[:, j], color="black", linewidth=1.2,
                    label=f"truth {main.reference}.{name}")
            if observation is not None and observation.estimates is not None \
                    and name in observation.muscles:
                ax.plot(t, observation.estimates[:, list(observation.muscles).index(name)],
                        color="0.65", linewidth=0.8, label=f"{observation.estimate}.{name}")
            ax.plot(t, main.estimates[:, j], color="tab:red", linewidth=1.0,
                    label=f"{main.estimate}.{name}")
            for start, stop in failure_runs(report.valid):
                ax.axvspan(t[start], t[min(stop, t.size - 1)], color="tab:orange", alpha=0.15,
                           linewidth=0)
            m = main.muscles[name]
            ax.set_title(f"{name}: r {_fmt(m.r, '.3f')}, RMSE {_fmt(m.rmse, '.4f')}, "
                         f"lag {_fmt(m.lag_frames, '.2f')} frames", fontsize=9, loc="left")
            ax.legend(loc="upper right", fontsize=7, frameon=False)
            ax.tick_params(labelsize=8)
        axes[-1].set_xlabel("time (s)")
        target = directory / f"{group}.png"
        save_figure(figure, target)
        written.append(target)

    lagged = [c for c in report.comparisons.values() if c.reference == main.reference]
    figure = Figure(figsize=(9.0, 1.0 + 0.28 * len(names) * len(lagged)), layout="constrained")
    ax = figure.subplots()
    height = 0.8 / len(lagged)
    rows = np.arange(len(names))
    for i, c in enumerate(lagged):
        lags = [c.muscles[n].lag_frames if n in c.muscles else math.nan for n in names]
        ax.barh(rows + i * height, np.nan_to_num(lags, nan=0.0), height=height,
                label=f"{c.estimate} ({MEANING.get(c.estimate, c.estimate)})")
    ax.set_yticks(rows + height * (len(lagged) - 1) / 2,
                  [n + (" *" if n in main.static else "") for n in names], fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="black", linewidth=0.8)
    ax.set_xlabel(f"lag behind truth {main.reference} (frames; positive = estimate trails)")
    ax.legend(fontsize=8, frameon=False)
    target = directory / "lag.png"
    save_figure(figure, target)
    written.append(target)
    return written


def template_sheet(templates: Sequence[np.ndarray], names: Sequence[str], path: str | Path,
                   columns: int = 8) -> None:
    """A contact sheet of the templates: one grey tile per template, titled by name.

    ``path`` is written as PNG (deterministic bytes, like :func:`write_plots`).
    """
    from matplotlib.figure import Figure

    rows = max(1, math.ceil(len(templates) / columns))
    figure = Figure(figsize=(1.6 * columns, 1.5 * rows), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for ax in axes:
        ax.set_axis_off()
    for ax, template, name in zip(axes, templates, names, strict=False):
        ax.imshow(template, cmap="gray", interpolation="nearest")
        ax.set_title(name, fontsize=7)
    figure.savefig(path, format="png", dpi=100, metadata=_PNG_METADATA)


def _cell(value: Any, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _take_cells(take: Mapping[str, Any]) -> list[str]:
    s, c = take["summary"], take["coverage"]
    frames = (f"{c['frames_evaluated']} of {c['frames_states']} / {c['frames_truth']}"
              + (" (partial)" if c["partial"] else ""))
    return [_cell(s["mean_r"], ".3f"), _cell(s["mean_ccc"], ".3f"), _cell(s["mean_rmse"], ".4f"),
            _cell(s["median_lag_frames"], ".2f"), _cell(100 * s["success_rate"], ".1f") + " %",
            frames]


def format_corpus_table(corpus: Mapping[str, Any]) -> str:
    """The terminal table of a corpus (``Corpus.to_dict()``): a line per take, the
    overall line, unpaired names."""
    takes = corpus["takes"]
    width = max([len(name) for name in takes] + [4]) + 1
    lines = [f"{'take':<{width}} {'status':<7} {'mean r':>7} {'CCC':>7} {'RMSE':>8} "
             f"{'lag/fr':>7} {'success':>8}  frames scored of states / truth"]
    for name, t in takes.items():
        if t["status"] == "ok":
            r, ccc, rmse, lag, success, frames = _take_cells(t)
            lines.append(f"{name:<{width}} {'ok':<7} {r:>7} {ccc:>7} {rmse:>8} {lag:>7} "
                         f"{success:>8}  {frames}")
        else:
            lines.append(f"{name:<{width}} {'failed':<7} {t['error']}")
    o = corpus["overall"]
    lines += ["", f"overall ({o['takes_scored']} takes scored, {o['takes_failed']} failed): "
              f"mean r {_cell(o['mean_r'], '.3f')} | mean CCC {_cell(o['mean_ccc'], '.3f')} | "
              f"mean RMSE {_cell(o['mean_rmse'], '.4f')} | median lag "
              f"{_cell(o['median_lag_frames'], '.2f')} frames | success "
              f"{_cell(100 * o['success_rate'] if o['success_rate'] is not None else None, '.1f')}"
              f" % | {o['frames']} frames"]
    for side, label in (("states", "state files without a take"),
                        ("takes", "takes without a state file")):
        if corpus["unpaired"][side]:
            lines.append(f"unpaired {label}: {', '.join(corpus['unpaired'][side])}")
    return "\n".join(lines) + "\n"


def format_corpus_markdown(corpus: Mapping[str, Any]) -> str:
    """A corpus (``Corpus.to_dict()``) as markdown: per take, per muscle and overall."""
    config = corpus["config"]
    out = ["# facetrack eval: corpus", "",
           f"States `{config['states_dir']}` against takes `{config['truth_dir']}` "
           f"({config['pairing']}).", "",
           "## Takes", "",
           "| take | status | mean r | mean CCC | mean RMSE | median lag (frames) | success | "
           "frames scored of states / truth |",
           "|---|---|---:|---:|---:|---:|---:|---|"]
    for name, t in corpus["takes"].items():
        if t["status"] == "ok":
            out.append(f"| {name} | ok | " + " | ".join(_take_cells(t)) + " |")
        else:
            error = t["error"].replace("|", "\\|")
            out.append(f"| {name} | failed | {error} | | | | | |")
    out += ["", "## Muscles across takes", "",
            "RMSE and MAE pooled over all scored frames; r and CCC the mean and the lag the "
            "median over the takes where the muscle's truth moves.", "",
            "| muscle | RMSE | MAE | r | CCC | lag (frames) | lag (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for name, m in corpus["muscles"].items():
        out.append(f"| {name} | {_cell(m['rmse'], '.4f')} | {_cell(m['mae'], '.4f')} | "
                   f"{_cell(m['r'], '.3f')} | {_cell(m['ccc'], '.3f')} | "
                   f"{_cell(m['lag_frames'], '.2f')} | {_cell(m['lag_ms'], '.1f')} |")
    o = corpus["overall"]
    rate = None if o["success_rate"] is None else 100 * o["success_rate"]
    out += ["", "## Overall", "",
            "| takes scored | takes failed | mean r | mean CCC | mean RMSE | median lag (frames) "
            "| success | frames |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|",
            f"| {o['takes_scored']} | {o['takes_failed']} | {_cell(o['mean_r'], '.3f')} | "
            f"{_cell(o['mean_ccc'], '.3f')} | {_cell(o['mean_rmse'], '.4f')} | "
            f"{_cell(o['median_lag_frames'], '.2f')} | {_cell(rate, '.1f')} % | {o['frames']} |"]
    unpaired = corpus["unpaired"]
    if unpaired["states"] or unpaired["takes"]:
        out += ["", "## Unpaired (not scored)", ""]
        out += [f"- state file without a take: `{n}`" for n in unpaired["states"]]
        out += [f"- take without a state file: `{n}`" for n in unpaired["takes"]]
    return "\n".join(out) + "\n"
