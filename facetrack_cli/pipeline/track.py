"""``facetrack track``: video → V(t) → Y(t) → X̂(t), then the state files (paper §3–4).

The orchestration of one video: the model (:mod:`~facetrack_cli.pipeline.trackmodel`),
its frames measured (:mod:`~facetrack_cli.pipeline.measure`, in parallel
:mod:`~facetrack_cli.pipeline.segments` for a long video), the chosen filter over the
observations, and the CSV/EXR (and overlay) written. Imports run one way: this module
calls those; none of them calls back.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from facetrack_cli import __version__, heap
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.atomic import scratch_dir
from facetrack_cli.io.states import StateColumns, write_state_files
from facetrack_cli.io.video import TruncatedVideo, open_video
from facetrack_cli.kalman.filters import make_filter
from facetrack_cli.kalman.model import MIN_NOISE, rate_intensity
from facetrack_cli.match.tracker import TRUSTED_CONFIDENCE
from facetrack_cli.pipeline import segments
from facetrack_cli.pipeline.measure import (
    Rows,
    TrackOptions,
    measure_rows,
    measure_stored,
    measure_video,
    prefetch,
    regroup,
    rows_table,
    value_columns,
)
from facetrack_cli.pipeline.people import Person, measure_people, person_names, person_path
from facetrack_cli.pipeline.rowstore import StoredTable, block_of
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.trackmodel import (
    TrackModel,
    ViewModel,
    check_engine,
    load_model,
    model_from_bytes,
    video_scale,
)

#: The names other modules and benchmarks import from here, the pipeline's front door.
__all__ = [
    "EstimatedTable", "FILTERS", "MIN_NOISE", "Rows", "TrackModel", "TrackOptions", "ViewModel",
    "check_engine", "estimate", "load_model", "measure_rows", "measure_stored", "measure_video",
    "model_from_bytes", "partial_name", "prefetch", "regroup", "rows_table", "track_one",
    "track_people", "track_several", "track_video", "tracked", "value_columns", "video_scale",
    "with_estimates", "write_files", "write_outputs", "write_tracked",
]

FILTERS = ("none", "ctkf", "predictive", "smooth")
#: Share of the leave-one-out error the filters take as white measurement noise. The
#: leave-one-out error measures interpolation between labeled expressions, much of it
#: slow bias that filtering cannot remove; taken whole it made the filters smooth too
#: much (docs/design.md, "The filters' prior": how it was chosen, and what measures the
#: filters now).
NOISE_FRACTION = 0.5
#: Frames below this confidence do not update the filters (they are predicted).
MIN_CONFIDENCE = TRUSTED_CONFIDENCE
#: Frames the filter takes at a time (:func:`estimate`).
ESTIMATE_ROWS = 4096


def estimate(table: pd.DataFrame | StoredTable, model: TrackModel, kind: str,
             fps: float) -> np.ndarray:
    """X̂(t): the chosen filter over the observations Y(t) of ``table`` (paper §4), within
    the controls' bounds (:func:`~facetrack_cli.fem.muscles.activation_bounds`); float32
    as the observations are, (len(table), len(model.muscles)), NaN where a frame failed.

    The filter takes :data:`ESTIMATE_ROWS` frames at a time (it carries its state across;
    ``smooth`` returns the whole take's at the end), so an hour's observations are never
    held in float64 at once."""
    if kind not in FILTERS:
        raise FacetrackError(f"--filter: unknown filter '{kind}'", 2)
    rows = _rows(table)
    n = len(table)
    # Frames the tracker itself doubts are predicted through rather than taken in: a
    # momentary mislocation (confidence well under the usual 0.7–1) would otherwise
    # pass straight into the estimate.
    success = rows("success", 0, n).astype(bool)
    valid = success & (rows("confidence", 0, n) >= MIN_CONFIDENCE)
    update = success if kind == "none" else valid
    # the leave-one-out error is the measurement noise; a perfect fit must not make the
    # filter trust Y(t) blindly
    noise = np.maximum(np.nan_to_num(NOISE_FRACTION * model.loo, nan=MIN_NOISE), MIN_NOISE)
    estimator = make_filter(kind, model.dynamics, noise, 1.0 / fps, q_intensity=rate_intensity())
    # The controls are bounded; a filter that predicts through a stretch of doubtful frames
    # can carry past a bound. Holding X̂ to the range only brings it nearer the truth.
    bounds = activation_bounds(model.muscles)
    X = np.empty((n, len(model.muscles)), np.float32)
    for a in range(0, n, ESTIMATE_ROWS):
        b = min(a + ESTIMATE_ROWS, n)
        Y = np.stack([rows(f"y.{m}", a, b) for m in model.muscles], axis=1).astype(np.float64)
        X[a:b] = np.clip(np.asarray(estimator.update(Y, update[a:b]), np.float32), *bounds)
    if kind == "smooth":
        X[:] = np.clip(np.asarray(estimator.finish(), dtype=np.float32), *bounds)
    X[~success] = np.nan
    return X


def _rows(table: pd.DataFrame | StoredTable) -> Callable[[str, int, int], np.ndarray]:
    """Rows ``start`` to ``stop`` of a column of either kind of table."""
    if isinstance(table, pd.DataFrame):
        return lambda name, start, stop: table[name].to_numpy()[start:stop]
    return table.values


def with_estimates(table: pd.DataFrame, X: np.ndarray, muscles: list[str]) -> pd.DataFrame:
    """The state table with the ``x.*`` columns placed after ``confidence``."""
    x = pd.DataFrame({f"x.{m}": X[:, j] for j, m in enumerate(muscles)}, index=table.index)
    head = table[["frame", "timestamp", "success", "confidence"]]
    return pd.concat([head, x, table.drop(columns=head.columns)], axis=1)


class EstimatedTable:
    """A stored table with its estimates, as :func:`with_estimates` places them: the
    state file's table (:class:`~facetrack_cli.io.states.StateColumns`), read from disk a
    block or a column at a time. ``attrs`` as a DataFrame's (``truncated``)."""

    def __init__(self, table: StoredTable, X: np.ndarray, muscles: list[str]) -> None:
        self.table, self.X, self.muscles = table, X, muscles
        self._x = {f"x.{m}": j for j, m in enumerate(muscles)}
        head = ["frame", "timestamp", "success", "confidence"]
        self.columns = [*head, *self._x, *(c for c in table.columns if c not in head)]
        self.attrs: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self.table)

    def dtype(self, name: str) -> np.dtype[Any]:
        return self.X.dtype if name in self._x else self.table.dtype(name)

    def values(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        if name in self._x:
            return self.X[start:stop, self._x[name]]
        return self.table.values(name, start, stop)

    def block(self, start: int, stop: int) -> pd.DataFrame:
        return block_of(self, start, stop)

    def frame(self) -> pd.DataFrame:
        """The whole table in memory: :func:`with_estimates` of the stored one's."""
        out = with_estimates(self.table.frame(), self.X, self.muscles)
        out.attrs.update(self.attrs)
        return out


def _check_options(options: TrackOptions) -> None:
    """Refuse an unknown ``--filter`` or ``--engine`` (usage errors) before any work."""
    if options.filter not in FILTERS:
        raise FacetrackError(f"--filter: unknown filter '{options.filter}'", 2)
    check_engine(options.engine)


def track_video(
    video_path: Path, model: TrackModel, options: TrackOptions
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Track one video; the per-frame table and the attributes for the state file (with
    ``frame_scale``, the factor its frames were resized by (:func:`video_scale`), and
    ``truncated``, the one-line message, when decoding stopped early) and ``engine``, the
    correlation engine of its searches (``options.engine``). The table in memory, as
    :func:`tracked` keeps it on disk."""
    with tracked(video_path, model, options) as (table, attrs):
        return table.frame(), attrs


@contextlib.contextmanager
def tracked(
    video_path: Path, model: TrackModel, options: TrackOptions
) -> Iterator[tuple[EstimatedTable, dict[str, Any]]]:
    """:func:`track_video`'s table and attributes, the table on disk (in a temporary
    folder, removed on leaving the block): what tracking an hour holds in memory is its
    estimates X̂(t), not its rows."""
    _check_options(options)
    scale = video_scale(open_video(video_path), model, options.engine)
    with scratch_dir("rows") as tmp:
        table, fps, shortfall = _measure_all(video_path, model, options, scale, tmp)
        heap.trim()  # what measuring freed, before the filter and the state files
        yield _estimated(table, video_path, model, options, fps, scale, shortfall)


def _estimated(
    table: StoredTable, video_path: Path, model: TrackModel, options: TrackOptions,
    fps: float, scale: FrameScale, shortfall: TruncatedVideo | None,
) -> tuple[EstimatedTable, dict[str, Any]]:
    """A measured table with its estimates X̂(t), and its state file's attributes."""
    X = estimate(table, model, options.filter, fps)
    return EstimatedTable(table, X, model.muscles), _attributes(
        video_path, model, options, fps, scale, shortfall)


def _attributes(video_path: Path, model: TrackModel, options: TrackOptions, fps: float,
                scale: FrameScale, shortfall: TruncatedVideo | None) -> dict[str, Any]:
    """A tracked video's state-file attributes."""
    attrs = {
        "fps": fps,
        "source": str(video_path),
        "model_hash": model.hash,
        "facetrack_version": __version__,
        "muscles": model.muscles,
        "filter": options.filter,
        "frame_scale": scale.factor,
        "engine": options.engine,
    }
    if shortfall is not None:
        attrs["truncated"] = str(shortfall)
    return attrs


def track_people(
    video_path: Path, models: dict[str, TrackModel], options: TrackOptions
) -> dict[str, tuple[pd.DataFrame, dict[str, Any]]]:
    """Track several people in one video, one model each (by person name, see
    :func:`~facetrack_cli.pipeline.people.person_names`): each one's table and state-file
    attributes as :func:`track_video` gives them, plus ``person``, their name. One pass
    over the frames; no face is held by two people (:mod:`~facetrack_cli.pipeline.people`).
    """
    _check_options(options)
    video = open_video(video_path)
    people = [Person(name, model, video_scale(video, model, options.engine))
              for name, model in models.items()]
    tables, fps, shortfall = measure_people(video_path, people, options)
    heap.trim()
    out = {}
    for p in people:
        table = tables[p.name]
        X = estimate(table, p.model, options.filter, fps)
        attrs = _attributes(video_path, p.model, options, fps, p.scale, shortfall)
        out[p.name] = with_estimates(table, X, p.model.muscles), {**attrs, "person": p.name}
    return out


def _measure_all(
    video_path: Path, model: TrackModel, options: TrackOptions, scale: FrameScale,
    directory: Path,
) -> tuple[StoredTable, float, TruncatedVideo | None]:
    """:func:`measure_stored`, in parallel segments when ``options.jobs`` asks for them;
    the rows kept in ``directory``."""
    if options.jobs == 1:
        return measure_stored(video_path, model, options, directory, scale)
    frame_count = open_video(video_path).frame_count
    count = segments.segment_count(frame_count, options.jobs)
    if count == 1 or frame_count is None:
        return measure_stored(video_path, model, options, directory, scale)
    return segments.measure_segments(
        video_path, model, options, segments.plan(frame_count, count), scale, directory)


def write_files(files: list[tuple[pd.DataFrame | StateColumns, dict[str, Any], Path]]) -> None:
    """Write state files, each (table, attributes, path): all land, or none does
    (:func:`~facetrack_cli.io.states.write_state_files`)."""
    write_state_files([(target, table, attrs) for table, attrs, target in files])


def write_outputs(
    table: pd.DataFrame | StateColumns, attrs: dict[str, Any], csv: Path | None,
    exr: Path | None,
) -> None:
    """Write the CSV and/or EXR state files: both land, or neither does."""
    write_files([(table, attrs, target) for target in (csv, exr) if target is not None])


def partial_name(target: Path) -> Path:
    """``states.csv`` → ``states.partial.csv``: where a truncated video's states go."""
    return target.with_name(f"{target.stem}.partial{target.suffix}")


def write_tracked(
    table: pd.DataFrame | EstimatedTable,
    attrs: dict[str, Any],
    options: TrackOptions,
    csv: Path | None,
    exr: Path | None,
) -> None:
    """Write a tracked video's state files; a truncated video's only under names that say so.

    If decoding stopped before the container's frame count (``attrs["truncated"]``), the
    states of the frames decoded are written as ``states.partial.csv`` for ``states.csv``
    and :class:`FacetrackError` says so — unless ``options.allow_truncated``, which writes
    them under the names asked (``table.attrs["truncated"]`` then holds the message).
    """
    if "truncated" in attrs and not options.allow_truncated:
        partial = [partial_name(t) for t in (csv, exr) if t is not None]
        write_outputs(table, attrs, *(partial_name(t) if t else None for t in (csv, exr)))
        raise FacetrackError(
            f"{attrs['truncated']}; the states of the {len(table)} frames decoded are in "
            f"{' and '.join(str(p) for p in partial)} (--allow-truncated writes them as asked)")
    table.attrs["truncated"] = attrs.get("truncated")
    write_outputs(table, attrs, csv, exr)


def track_one(
    video: Path,
    model_path: Path,
    options: TrackOptions,
    csv: Path | None = None,
    exr: Path | None = None,
    overlay: Path | None = None,
) -> dict[str, Any]:
    """Track ``video`` with the bundle at ``model_path`` and write the requested files
    (:func:`write_tracked`: a truncated video's under names that say so, and no overlay);
    the state files' attributes (``truncated`` among them, when the video was). The table
    goes from disk to the files (:func:`tracked`), held whole only for an overlay."""
    model = load_model(model_path)
    with tracked(video, model, options) as (table, attrs):
        write_tracked(table, attrs, options, csv, exr)
        if overlay is not None:  # the renderer is imported only for an overlay
            from facetrack_cli.pipeline.overlay import write_overlay

            write_overlay(video, table.frame(), model, overlay, quiet=options.quiet)
    return attrs


def track_several(
    video: Path,
    model_paths: list[Path],
    options: TrackOptions,
    csv: Path | None = None,
    exr: Path | None = None,
    overlay: Path | None = None,
) -> dict[str, pd.DataFrame]:
    """Track the people of ``model_paths`` (one bundle each) in ``video``; write each one's
    state files under the names asked with the person's name inserted (``states.csv`` →
    ``states.host.csv``, :func:`~facetrack_cli.pipeline.people.person_path`), all of them or
    none, and the overlay with every person's box and name. A truncated video's go under
    ``.partial`` names as :func:`write_tracked` says. Returns the tables by person."""
    names = person_names(model_paths)
    models = {name: load_model(path) for name, path in zip(names, model_paths, strict=True)}
    tracked = track_people(video, models, options)
    truncated = next(iter(tracked.values()))[1].get("truncated")
    held_back = truncated is not None and not options.allow_truncated
    files = [(table, attrs, partial_name(path) if held_back else path)
             for name, (table, attrs) in tracked.items()
             for path in (person_path(t, name) for t in (csv, exr) if t is not None)]
    if held_back:
        write_files(files)
        raise FacetrackError(
            f"{truncated}; the states of the frames decoded are in "
            f"{', '.join(str(f[2]) for f in files)} (--allow-truncated writes them as asked)")
    for table, _ in tracked.values():
        table.attrs["truncated"] = truncated
    write_files(files)
    tables = {name: table for name, (table, _) in tracked.items()}
    if overlay is not None:
        from facetrack_cli.pipeline.overlay import write_people_overlay

        write_people_overlay(video, tables, models, overlay, quiet=options.quiet)
    return tables
