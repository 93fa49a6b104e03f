"""``facetrack analyze``: parse, call :func:`facetrack_cli.pipeline.analyze.analyze`, report."""

from __future__ import annotations

from pathlib import Path

import click


def _neutral(ctx: click.Context, param: click.Parameter, value: str) -> int | str:
    if value == "auto":
        return value
    try:
        frame = int(value)
    except ValueError:
        frame = -1
    if frame < 0:
        raise click.BadParameter(f"expected a frame number >= 0 or 'auto', got {value!r}")
    return frame


@click.command("analyze")
@click.argument("video", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--out", "out", type=click.Path(file_okay=False, path_type=Path),
              required=True,
              help="Take folder to write (analysis.csv, labels/, meta.json, a video link).")
@click.option("--neutral", default="auto", show_default=True, callback=_neutral,
              metavar="FRAME|auto",
              help="Frame number of a frontal, neutral face, or 'auto' to choose one.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Analyse every k-th frame.")
@click.option("--roi", "rois", multiple=True, metavar="REGION=x,y,w,h",
              help="A box of the neutral frame where detection fails: face (the eyes are "
              "searched in it), eye_l and eye_r (their centres), mouth. Repeatable.")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Processes measuring the video's units of frames (default: the cores); "
              "the output is the same for any number.")
@click.option("--force", is_flag=True, help="Replace a non-empty --out folder.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def analyze(video: Path, out: Path, neutral: int | str, every: int, rois: tuple[str, ...],
            jobs: int | None, force: bool, quiet: bool) -> None:
    """Measure a video's muscle states by model-based optical flow, as training states.

    The output is a take folder: `facetrack train OUT` learns from its measured frames as
    from a synthetic take's truth.

    \b
    Example:
      facetrack analyze me.mp4 -o me-take --neutral 0
      facetrack train me-take -o me.ftm
    """
    from facetrack_cli.pipeline.analyze import analyze as run
    from facetrack_cli.pipeline.analyze import parse_roi

    boxes = dict(parse_roi(text) for text in rois)
    result = run(video, out, neutral=neutral, every=every, force=force, quiet=quiet, rois=boxes,
                 jobs=jobs)
    click.echo(f"analysed {result.frames} frames ({result.succeeded} measured) against "
               f"neutral frame {result.neutral}")
    click.echo(f"labeled: {', '.join(result.labeled)}")
    click.echo(f"wrote {result.folder}")
