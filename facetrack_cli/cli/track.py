"""``facetrack track``: parse, call :mod:`facetrack_cli.pipeline.track`, write CSV/EXR."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import click

from facetrack_cli.cli import engine_option


@click.command("track")
@click.argument("videos", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option(
    "-m",
    "--model",
    "model_paths",
    required=True,
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Model bundle from facetrack train (.ftm). Several -m: one person each, each "
    "person's files named after its model (states.csv -> states.host.csv).",
)
@click.option(
    "-o",
    "--output",
    "output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="State CSV for one video.",
)
@click.option(
    "--exr",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the states as OpenEXR (one video).",
)
@click.option(
    "--out-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder for <video-stem>.csv and .exr (many videos).",
)
@click.option(
    "--filter",
    "filter_",
    type=click.Choice(["none", "ctkf", "predictive", "smooth"]),
    default="predictive",
    show_default=True,
    help="Raw Y(t), the paper's CTKF, lag-free prediction, or offline smoothing.",
)
@engine_option(
    "Correlation engine of the template searches: GEMMs or FFTs per window by cost (auto), "
    "Toeplitz GEMMs, FFTs, conv2d or kornia's filter2d; the EXR header records it."
)
@click.option(
    "--overlay",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Preview video: input with ROIs and scores beside the tracked face model.",
)
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=None,
    help="Processes. One video: segments of it tracked in parallel (default: every core "
    "for a video of 3000 frames or more). --out-dir: videos tracked at once by a local "
    "Dask cluster of this many workers (default 1).",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Run on an existing Dask cluster, e.g. tcp://host:8786 (with --out-dir; the "
    "workers must see the videos and --out-dir at the same paths).",
)
@click.option(
    "--allow-truncated",
    is_flag=True,
    help="A truncated video's states under the names asked (else NAME.partial.csv, exit 1).",
)
@click.option("--force", is_flag=True, help="Overwrite outputs (and redo complete ones).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def track(
    videos: tuple[Path, ...],
    model_paths: tuple[Path, ...],
    output: Path | None,
    exr: Path | None,
    out_dir: Path | None,
    filter_: str,
    engine: str,
    overlay: Path | None,
    jobs: int | None,
    scheduler: str | None,
    allow_truncated: bool,
    force: bool,
    quiet: bool,
) -> None:
    """Track muscle states in video: CSV and EXR out.

    \b
    Examples:
      facetrack track take2/video.mkv -m face.ftm -o states.csv --exr states.exr
      facetrack track videos/*.mkv -m face.ftm --out-dir states/ --jobs 2
      facetrack track videos/*.mkv -m face.ftm --out-dir states/ --scheduler tcp://host:8786
      facetrack track talk.mp4 -m host.ftm -m guest.ftm -o states.csv   # states.host.csv, ...
    """
    from facetrack_cli.errors import FacetrackError, UsageProblem
    from facetrack_cli.io.atomic import check_target
    from facetrack_cli.io.bundle import check_bundle

    for model_path in model_paths:  # before the pipeline's imports, which a hostile bundle
        check_bundle(model_path)  # never needs
    early: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
    if out_dir is None and len(videos) == 1 and len(model_paths) == 1:
        from facetrack_cli.pipeline.segment_pool import started_early

        early = started_early(videos[0], model_paths[0], jobs)  # beside the imports below
    with early:
        from facetrack_cli.pipeline.people import person_names, person_path
        from facetrack_cli.pipeline.track import TrackOptions, track_one, track_several

        names = person_names(model_paths)
        several = len(model_paths) > 1

        options = TrackOptions(filter=filter_, quiet=quiet, allow_truncated=allow_truncated,
                               engine=engine)
        if out_dir is None:
            options = dataclasses.replace(options, jobs=jobs)
            if scheduler is not None:
                raise UsageProblem("--scheduler runs many videos: give --out-dir DIR")
            if len(videos) != 1:
                raise UsageProblem("several videos need --out-dir DIR (one CSV per video)")
            if output is None and exr is None:
                raise UsageProblem("give -o STATES.csv and/or --exr STATES.exr, or --out-dir DIR")
            if several and jobs is not None and jobs > 1:
                raise UsageProblem("--jobs: several people (-m) are tracked in one process")
            kinds = ((output, (".csv", ".exr")), (exr, (".exr",)), (overlay, (".mp4",)))
            for target, suffixes in kinds:
                if target is None:
                    continue
                named = [target] if not several or target is overlay else [
                    person_path(target, n) for n in names]
                for path in named:
                    if path.exists() and not force:
                        raise UsageProblem(f"{path} exists (use --force to overwrite)")
                check_target(target, suffixes)
            if not several:
                attrs = track_one(videos[0], model_paths[0], options, csv=output, exr=exr,
                                  overlay=overlay)
                if attrs.get("truncated"):  # written as asked (--allow-truncated)
                    click.echo(f"facetrack: warning: {attrs['truncated']}", err=True)
                for target in (output, exr, overlay):
                    if target is not None:
                        click.echo(f"wrote {target}")
                return
            tables = track_several(videos[0], list(model_paths), options, csv=output, exr=exr,
                                   overlay=overlay)
            truncated = next(iter(tables.values())).attrs.get("truncated")
            if truncated:
                click.echo(f"facetrack: warning: {truncated}", err=True)
            for name, table in tables.items():
                if not table["success"].any():
                    click.echo(f"facetrack: warning: {name} was not found in {videos[0]} "
                               "(every frame success 0)", err=True)
                for target in (output, exr):
                    if target is not None:
                        click.echo(f"wrote {person_path(target, name)}")
            if overlay is not None:
                click.echo(f"wrote {overlay}")
            return
        if output is not None or exr is not None or overlay is not None:
            raise UsageProblem(
                "--out-dir writes <video-stem>.csv/.exr; do not combine it with -o, --exr or "
                "--overlay"
            )
        from facetrack_cli.pipeline.batch import BATCH_CSV, track_many  # Dask: many videos only

        results = track_many(
            list(videos), list(model_paths), out_dir, options, jobs=jobs or 1, scheduler=scheduler,
            force=force,
        )
        failed = 0
        for r in results:
            click.echo(f"{r.status:<8} {r.video}  {r.message}")
            failed += r.status == "failed"
        click.echo(f"{len(results)} videos: {len(results) - failed} ok, {failed} failed")
        click.echo(f"wrote {out_dir / BATCH_CSV}")
        if failed:
            raise FacetrackError(f"{failed} of {len(results)} videos failed")
