"""``facetrack label``: parse, call :func:`facetrack_cli.pipeline.label.label`, report."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("label")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option(
    "-o",
    "--output",
    "output",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Labels folder to write (PNGs and labels.csv, as train reads it).",
)
@click.option("--frame", "frames", multiple=True, metavar="N[=EXPR[:I]]",
              help="Frame N shows EXPR at intensity I (default 1); without EXPR its "
              "activations are measured against the neutral frame (as analyze does). "
              "Repeatable.")
@click.option("--time", "times", multiple=True, metavar="T[=EXPR[:I]]",
              help="The frame nearest T seconds shows EXPR (or is measured). Repeatable.")
@click.option("--image", "images", multiple=True, metavar="NAME[=EXPR[:I]]",
              help="Photo NAME of the SOURCE folder shows EXPR (or is measured). Repeatable.")
@click.option("--keyframes", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="CSV with columns frame|time, expression[, intensity].")
@click.option("--roi", "rois", multiple=True, metavar="REGION=x,y,w,h@FRAME",
              help="Override one box of one labeled frame (or image name). Repeatable.")
@click.option("--face", type=int, default=None, metavar="N",
              help="Frames with several people: label the N-th face from the left (1 = "
              "leftmost); without it such a frame is refused.")
@click.option("--sheet", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Contact sheet PNG: every labeled frame with its boxes.")
@click.option("--force", is_flag=True, help="Replace a non-empty output folder.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def label(
    source: Path,
    output: Path,
    frames: tuple[str, ...],
    times: tuple[str, ...],
    images: tuple[str, ...],
    keyframes: Path | None,
    rois: tuple[str, ...],
    face: int | None,
    sheet: Path | None,
    force: bool,
    quiet: bool,
) -> None:
    """Label frames of a video (or photos) for facetrack train; boxes found automatically.

    \b
    Examples:
      facetrack label take.mp4 -o me/labels --frame 43=neutral --frame 7=surprise \\
          --time 0.8=smile --frame 55=mouth_open:0.7 --sheet me/labels.png
      facetrack label take.mp4 -o me/labels --frame 43=neutral --frame 80 --frame 95
      facetrack label take.mp4 -o me/labels --keyframes keys.csv
      facetrack label photos/ -o me/labels --image neutral.jpg=neutral --image grin.jpg=smile
      facetrack label talk.mp4 -o guest/labels --face 2 --frame 10=neutral --frame 90
    """
    from facetrack_cli.pipeline.label import label as run
    from facetrack_cli.pipeline.label import parse_roi, parse_spec, read_keyframes

    specs = [parse_spec(kind, text)
             for kind, texts in (("frame", frames), ("time", times), ("image", images))
             for text in texts]
    if keyframes is not None:
        specs += read_keyframes(keyframes)
    result = run(source, output, specs, [parse_roi(r) for r in rois], sheet=sheet, force=force,
                 quiet=quiet, face=face)
    click.echo(result.summary)
    click.echo(f"wrote {output} ({len(result.frames)} labeled frames)")
    if sheet is not None:
        click.echo(f"wrote {sheet}")
