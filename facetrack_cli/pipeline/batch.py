"""Many videos in one run: one Dask task per video, skip what is done, keep going on failure.

The model bundle's bytes go to every worker once (in a worker plugin, see
:func:`~facetrack_cli.pipeline.cluster.run_tasks`); each task tracks one video with
:func:`~facetrack_cli.pipeline.track.track_video` and writes ``<stem>.csv`` and
``<stem>.exr`` into the shared output folder atomically (the workers see the same files, as
on a cluster with a shared disk), then returns a small :class:`VideoResult`. A run writes
``batch.csv`` beside the outputs at the end.

Each task runs exactly the code of a sequential run, on the same absolute paths (a worker's
working folder is not the client's), so the files have the same bytes wherever they ran.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.atomic import remove_partials, write_text
from facetrack_cli.io.states import StateColumns, read_exr_attributes
from facetrack_cli.pipeline.cluster import Interrupted, connect, run_tasks

if TYPE_CHECKING:  # the tracker (torch, OpenCV) is imported where a video is tracked:
    # eval over a corpus reads BATCH_CSV from here without it
    from facetrack_cli.pipeline.track import TrackOptions

BATCH_CSV = "batch.csv"
BATCH_COLUMNS = ("video", "frames", "success_rate", "mean_confidence", "frame_scale", "seconds",
                 "status", "error")  # fmt: skip


@dataclass(frozen=True)
class VideoResult:
    """One row of ``batch.csv``.

    Attributes
    ----------
    video : str
        The video as the user named it.
    status : str
        ``"ok"``, ``"skipped"`` (complete outputs were there) or ``"failed"``.
    frames : int or None
        Rows of the state table (None when failed).
    success_rate, mean_confidence : float
        Mean of ``success`` and of ``confidence`` over all frames (NaN when failed).
    frame_scale : float
        The factor the frames were resized by for tracking (the state EXR's
        ``frame_scale``; NaN when failed, or skipped without it).
    seconds : float
        Wall time of the task on its worker (NaN unless tracked in this run).
    error : str
        The one-line reason of a failure, else empty.
    person : str
        The person of the row's state files, when several were tracked; else empty.
    """

    video: str
    status: str
    frames: int | None = None
    success_rate: float = math.nan
    mean_confidence: float = math.nan
    frame_scale: float = math.nan
    seconds: float = math.nan
    error: str = ""
    #: The person, with several models (:mod:`~facetrack_cli.pipeline.people`); else "".
    person: str = ""

    @property
    def message(self) -> str:
        """What the command prints after the status and the video."""
        if self.status == "failed":
            return self.error
        text = f"{self.frames} frames, success {100 * self.success_rate:.1f} %"
        if self.person:
            text = f"{self.person}: {text}"
        return text if self.status == "ok" else f"{text} (outputs exist)"


def outputs_for(video: Path, out_dir: Path, person: str = "") -> tuple[Path, Path]:
    """``DIR/<video-stem>.csv`` and ``.exr`` (a folder of images is named by the folder);
    a ``person``'s of several, ``DIR/<video-stem>.<person>.csv`` and ``.exr``."""
    stem = video.name if video.is_dir() else video.stem
    if person:
        stem = f"{stem}.{person}"
    return out_dir / f"{stem}.csv", out_dir / f"{stem}.exr"


def _summary(video: str, status: str, table: pd.DataFrame | StateColumns, frame_scale: float,
             seconds: float, person: str = "") -> VideoResult:
    n = len(table)
    success, confidence = (table[c] if isinstance(table, pd.DataFrame)
                           else pd.Series(table.values(c)) for c in ("success", "confidence"))
    return VideoResult(
        video,
        status,
        frames=n,
        success_rate=float(success.mean()) if n else 0.0,
        mean_confidence=float(confidence.mean()) if n else 0.0,
        frame_scale=frame_scale,
        seconds=seconds,
        person=person,
    )


def track_task(
    video: str,
    source: str,
    csv_path: str,
    exr_path: str,
    options: TrackOptions,
    *,
    bundle: bytes,
    model_name: str,
) -> VideoResult:
    """One video on a worker: track ``source``, write the two state files, summarize.

    ``bundle`` holds the model's bytes (sent once per worker); a FacetrackError (a video
    that does not decode, ...) becomes a failed row, not an exception.
    """
    from facetrack_cli.pipeline.track import model_from_bytes, tracked, write_tracked

    start = time.perf_counter()
    try:
        model = model_from_bytes(bundle, Path(model_name))
        with tracked(Path(source), model, options) as (table, attrs):  # rows kept on disk
            write_tracked(table, attrs, options, Path(csv_path), Path(exr_path))
            return _summary(video, "ok", table, attrs["frame_scale"],
                            time.perf_counter() - start)
    except FacetrackError as exc:
        return VideoResult(video, "failed", error=str(exc))


def people_task(
    video: str,
    source: str,
    out_dir: str,
    options: TrackOptions,
    *,
    bundles: list[bytes],
    model_names: list[str],
) -> list[VideoResult]:
    """One video and several people on a worker (:func:`~facetrack_cli.pipeline.track.
    track_people`): each person's two state files in ``out_dir`` (all or none), a row each.
    A FacetrackError becomes a failed row for every person."""
    from facetrack_cli.pipeline.people import person_names
    from facetrack_cli.pipeline.track import model_from_bytes, track_people, write_files

    names = person_names([Path(n) for n in model_names])
    start = time.perf_counter()
    try:
        models = {name: model_from_bytes(b, Path(n))
                  for name, b, n in zip(names, bundles, model_names, strict=True)}
        tracked = track_people(Path(source), models, options)
        first = next(iter(tracked.values()))[1]
        if "truncated" in first and not options.allow_truncated:
            raise FacetrackError(f"{first['truncated']} (--allow-truncated keeps the frames "
                                 "decoded)")
        write_files([(table, attrs, target) for name, (table, attrs) in tracked.items()
                     for target in outputs_for(Path(video), Path(out_dir), name)])
    except FacetrackError as exc:
        return [VideoResult(video, "failed", error=str(exc), person=n) for n in names]
    seconds = time.perf_counter() - start
    return [_summary(video, "ok", table, attrs["frame_scale"], seconds, name)
            for name, (table, attrs) in tracked.items()]


def _skipped(video: str, csv_path: Path, exr_path: Path, person: str = "") -> VideoResult:
    try:
        table = pd.read_csv(csv_path, usecols=["success", "confidence"])
    except (OSError, ValueError, pd.errors.ParserError):
        return VideoResult(video, "skipped", person=person)
    try:
        stored = read_exr_attributes(exr_path).get("frame_scale")
    except FacetrackError:
        stored = None
    frame_scale = float(stored[0]) if stored is not None else math.nan
    return _summary(video, "skipped", table, frame_scale, math.nan, person)


def track_many(
    videos: list[Path],
    model_paths: Path | list[Path],
    out_dir: Path,
    options: TrackOptions,
    jobs: int = 1,
    scheduler: str | None = None,
    force: bool = False,
) -> list[VideoResult]:
    """Track each video into ``out_dir``; complete outputs are skipped unless ``force``.

    Parameters
    ----------
    videos : list of Path
        Files (or folders of images) every worker can read; their stems name the outputs.
    model_paths : Path or list of Path
        The bundle, read here and sent to the workers; several: one person each
        (:mod:`~facetrack_cli.pipeline.people`), each person's outputs named
        ``<stem>.<person>.csv`` and ``.exr``, and a row each in :data:`BATCH_CSV`, which
        then has a ``person`` column.
    out_dir : Path
        Created if missing; gets ``<stem>.csv``, ``<stem>.exr`` and :data:`BATCH_CSV`.
    jobs, scheduler
        Where the tasks run (see :func:`~facetrack_cli.pipeline.cluster.connect`).
    force : bool
        Track again videos whose outputs all exist.

    Returns
    -------
    list of VideoResult
        In the order of ``videos`` (and of the people within a video); also written to
        ``out_dir/batch.csv``.

    Raises
    ------
    FacetrackError
        Outputs that would collide, an unreadable bundle, a cluster that cannot be reached;
        :class:`~facetrack_cli.pipeline.cluster.Interrupted` on Ctrl-C (the tasks are
        cancelled; finished videos keep their complete outputs, nothing else is left).
    """
    paths = [model_paths] if isinstance(model_paths, Path) else list(model_paths)
    from facetrack_cli.pipeline.people import person_names

    names = person_names(paths) if len(paths) > 1 else [""]
    stems = [outputs_for(v, out_dir)[0].stem for v in videos]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise FacetrackError(
            f"--out-dir: videos share the file stem '{repeated[0]}'; their outputs would collide"
        )
    if Path(BATCH_CSV).stem in stems:
        raise FacetrackError(
            f"--out-dir: a video named '{Path(BATCH_CSV).stem}' would overwrite {BATCH_CSV}"
        )
    bundles = []
    for path in paths:
        try:
            bundles.append(path.read_bytes())
        except OSError as exc:
            raise FacetrackError(f"{path}: cannot read ({exc.strerror or exc})") from None
    from facetrack_cli.pipeline.track import model_from_bytes

    for bundle, path in zip(bundles, paths, strict=True):
        model_from_bytes(bundle, path)  # a bad bundle is refused before any work

    def targets(i: int) -> list[Path]:
        return [p for n in names for p in outputs_for(videos[i], out_dir, n)]

    results: dict[int, list[VideoResult]] = {}
    todo: list[int] = []
    for i, v in enumerate(videos):
        if all(p.exists() for p in targets(i)) and not force:
            results[i] = [_skipped(str(v), *outputs_for(v, out_dir, n), person=n) for n in names]
        else:
            todo.append(i)
    quiet = replace(options, quiet=True)
    calls = []
    for i in todo:
        if len(paths) == 1:
            csv_path, exr_path = (p.resolve() for p in outputs_for(videos[i], out_dir))
            args: tuple[object, ...] = (str(videos[i]), str(videos[i].resolve()), str(csv_path),
                                        str(exr_path), quiet)
        else:
            args = (str(videos[i]), str(videos[i].resolve()), str(out_dir.resolve()), quiet)
        calls.append((f"track-{stems[i]}", args))

    def failed(k: int, exc: BaseException) -> list[VideoResult]:
        reason = " ".join(str(exc).split()) or "no message"
        return [VideoResult(str(videos[todo[k]]), "failed",
                            error=f"{type(exc).__name__}: {reason}", person=n) for n in names]

    function: Callable[..., VideoResult | list[VideoResult]] = track_task
    shared: dict[str, object] = {"bundle": bundles[0], "model_name": str(paths[0])}
    if len(paths) > 1:
        function = people_task
        shared = {"bundles": bundles, "model_names": [str(p) for p in paths]}
    try:
        # no cluster for nothing to do, nor more local workers than videos
        local_jobs = max(1, min(jobs, len(todo)))
        with connect(local_jobs, scheduler if todo else None) as client:
            out_dir.mkdir(parents=True, exist_ok=True)  # once a cluster is there to fill it
            done = run_tasks(
                client,
                function,
                calls,
                failed if len(paths) > 1 else (lambda k, exc: failed(k, exc)[0]),
                shared=shared,
                desc="videos",
                unit="video",
                quiet=options.quiet,
            )
    except Interrupted as exc:
        raise Interrupted(f"{exc}; finished videos keep their outputs in {out_dir}") from None
    finally:
        # a worker killed mid-write leaves its temporary files: the task ran again
        # elsewhere, or was cancelled
        for i in todo:
            for target in targets(i):
                remove_partials(target)
    for i, result in zip(todo, done, strict=True):
        results[i] = list(result) if isinstance(result, list) else [result]
    rows = [r for i in range(len(videos)) for r in results[i]]
    write_text(out_dir / BATCH_CSV, batch_table(rows))
    return rows


def batch_table(rows: list[VideoResult]) -> str:
    """``batch.csv``: :data:`BATCH_COLUMNS`, one row per video (several people: a row per
    video and person, ``person`` after ``video``); unknown numbers empty."""

    def number(value: float, spec: str) -> str:
        return format(value, spec) if math.isfinite(value) else ""

    people = any(r.person for r in rows)  # several people: a row per video and person
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([BATCH_COLUMNS[0], *(["person"] if people else []), *BATCH_COLUMNS[1:]])
    for r in rows:
        writer.writerow([
            r.video,
            *([r.person] if people else []),
            "" if r.frames is None else r.frames,
            number(r.success_rate, ".4f"),
            number(r.mean_confidence, ".4f"),
            number(r.frame_scale, ".6g"),
            number(r.seconds, ".2f"),
            r.status,
            r.error,
        ])
    return buffer.getvalue()
