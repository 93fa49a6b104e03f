"""``facetrack track``: video → V(t) → Y(t) → X̂(t), then the state files (paper §3–4).

The orchestration of one video: the model (:mod:`~facetrack_cli.pipeline.trackmodel`),
its frames measured (:mod:`~facetrack_cli.pipeline.measure`, in parallel
:mod:`~facetrack_cli.pipeline.segments` for a long video), the chosen filter over the
observations, and the CSV/EXR (and overlay) written. Imports run one way: this module
calls those; none of them calls back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from facetrack_cli import __version__, heap
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.states import write_state_files
from facetrack_cli.io.video import TruncatedVideo, open_video
from facetrack_cli.kalman.filters import make_filter
from facetrack_cli.kalman.model import MIN_NOISE, rate_intensity
from facetrack_cli.match.tracker import TRUSTED_CONFIDENCE
from facetrack_cli.pipeline import segments
from facetrack_cli.pipeline.measure import (
    Rows,
    TrackOptions,
    measure_rows,
    measure_video,
    prefetch,
    regroup,
    rows_table,
    value_columns,
)
from facetrack_cli.pipeline.people import Person, measure_people, person_names, person_path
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
    "FILTERS", "MIN_NOISE", "Rows", "TrackModel", "TrackOptions", "ViewModel", "check_engine",
    "estimate", "load_model", "measure_rows", "measure_video", "model_from_bytes",
    "partial_name", "prefetch", "regroup", "rows_table", "track_one", "track_people",
    "track_several", "track_video", "write_files",
    "value_columns", "video_scale", "with_estimates", "write_outputs", "write_tracked",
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


def estimate(table: pd.DataFrame, model: TrackModel, kind: str, fps: float) -> np.ndarray:
    """X̂(t): the chosen filter over the observations Y(t) of ``table`` (paper §4), within
    the controls' bounds (:func:`~facetrack_cli.fem.muscles.activation_bounds`)."""
    if kind not in FILTERS:
        raise FacetrackError(f"--filter: unknown filter '{kind}'", 2)
    Y = table[[f"y.{m}" for m in model.muscles]].to_numpy(np.float64)
    # Frames the tracker itself doubts are predicted through rather than taken in: a
    # momentary mislocation (confidence well under the usual 0.7–1) would otherwise
    # pass straight into the estimate.
    success = table["success"].to_numpy().astype(bool)
    valid = success & (table["confidence"].to_numpy() >= MIN_CONFIDENCE)
    # the leave-one-out error is the measurement noise; a perfect fit must not make the
    # filter trust Y(t) blindly
    noise = np.maximum(np.nan_to_num(NOISE_FRACTION * model.loo, nan=MIN_NOISE), MIN_NOISE)
    estimator = make_filter(kind, model.dynamics, noise, 1.0 / fps, q_intensity=rate_intensity())
    X = estimator.update(Y, success if kind == "none" else valid)
    if kind == "smooth":
        X = np.asarray(estimator.finish())
    # The controls are bounded; a filter that predicts through a stretch of doubtful frames
    # can carry past a bound. Holding X̂ to the range only brings it nearer the truth.
    X = np.clip(np.asarray(X, dtype=np.float32), *activation_bounds(model.muscles))
    return np.where(success[:, None], X, np.nan)


def with_estimates(table: pd.DataFrame, X: np.ndarray, muscles: list[str]) -> pd.DataFrame:
    """The state table with the ``x.*`` columns placed after ``confidence``."""
    x = pd.DataFrame({f"x.{m}": X[:, j] for j, m in enumerate(muscles)}, index=table.index)
    head = table[["frame", "timestamp", "success", "confidence"]]
    return pd.concat([head, x, table.drop(columns=head.columns)], axis=1)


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
    correlation engine of its searches (``options.engine``)."""
    _check_options(options)
    scale = video_scale(open_video(video_path), model, options.engine)
    table, fps, shortfall = _measure_all(video_path, model, options, scale)
    heap.trim()  # what measuring freed, before the filter and the state files
    return _estimated(table, video_path, model, options, fps, scale, shortfall)


def _estimated(
    table: pd.DataFrame, video_path: Path, model: TrackModel, options: TrackOptions,
    fps: float, scale: FrameScale, shortfall: TruncatedVideo | None,
) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A measured table with its estimates X̂(t), and its state file's attributes."""
    X = estimate(table, model, options.filter, fps)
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
    return with_estimates(table, X, model.muscles), attrs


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
        table, attrs = _estimated(tables[p.name], video_path, p.model, options, fps, p.scale,
                                  shortfall)
        out[p.name] = table, {**attrs, "person": p.name}
    return out


def _measure_all(
    video_path: Path, model: TrackModel, options: TrackOptions, scale: FrameScale
) -> tuple[pd.DataFrame, float, TruncatedVideo | None]:
    """:func:`measure_video`, in parallel segments when ``options.jobs`` asks for them."""
    if options.jobs == 1:
        return measure_video(video_path, model, options, scale)
    frame_count = open_video(video_path).frame_count
    count = segments.segment_count(frame_count, options.jobs)
    if count == 1 or frame_count is None:
        return measure_video(video_path, model, options, scale)
    return segments.measure_segments(
        video_path, model, options, segments.plan(frame_count, count), scale)



def write_files(files: list[tuple[pd.DataFrame, dict[str, Any], Path]]) -> None:
    """Write state files, each (table, attributes, path): all land, or none does
    (:func:`~facetrack_cli.io.states.write_state_files`)."""
    write_state_files([(target, table, attrs) for table, attrs, target in files])


def write_outputs(
    table: pd.DataFrame, attrs: dict[str, Any], csv: Path | None, exr: Path | None
) -> None:
    """Write the CSV and/or EXR state files: both land, or neither does."""
    write_files([(table, attrs, target) for target in (csv, exr) if target is not None])


def partial_name(target: Path) -> Path:
    """``states.csv`` → ``states.partial.csv``: where a truncated video's states go."""
    return target.with_name(f"{target.stem}.partial{target.suffix}")


def write_tracked(
    table: pd.DataFrame,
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
) -> pd.DataFrame:
    """Track ``video`` with the bundle at ``model_path`` and write the requested files
    (:func:`write_tracked`: a truncated video's under names that say so, and no overlay)."""
    model = load_model(model_path)
    table, attrs = track_video(video, model, options)
    write_tracked(table, attrs, options, csv, exr)
    if overlay is not None:  # the renderer is imported only for an overlay
        from facetrack_cli.pipeline.overlay import write_overlay

        write_overlay(video, table, model, overlay, quiet=options.quiet)
    return table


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
