"""``facetrack export``: parse, call :mod:`facetrack_cli.pipeline.export`, report."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("export")
@click.argument("states", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="The CSV to write.",
)
@click.option(
    "--format",
    "format_",
    required=True,
    type=click.Choice(["live-link", "blendshapes"]),
    help="live-link: the CSV Live Link Face records (Unreal, Blender, Maya importers); "
    "blendshapes: frame, timestamp and the 52 ARKit curves by their camelCase names.",
)
@click.option(
    "--lost",
    type=click.Choice(["hold", "neutral"]),
    default="hold",
    show_default=True,
    help="Frames where the face was lost (success = 0): hold the last good values, "
    "or write the neutral face.",
)
@click.option(
    "--fps",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="The take's frame rate for the timecode [default: the EXR's fps, else the "
    "median frame interval of the timestamps].",
)
@click.option("--force", is_flag=True, help="Overwrite the output.")
@click.option("--quiet", is_flag=True, help="No progress bar, no summary.")
def export(
    states: Path,
    output: Path,
    format_: str,
    lost: str,
    fps: float | None,
    force: bool,
    quiet: bool,
) -> None:
    """Export tracked states as ARKit blendshape curves for animation tools.

    Maps the estimates x.* and the head pose of a state file from facetrack track to the
    52 ARKit blendshapes by one table (README: "facetrack export"); curves facetrack does
    not estimate are 0.

    \b
    Examples:
      facetrack export states.csv --format live-link -o take_livelink.csv
      facetrack export states.exr --format blendshapes -o take_arkit.csv --lost neutral
    """
    from facetrack_cli.errors import UsageProblem
    from facetrack_cli.io.atomic import check_target
    from facetrack_cli.pipeline.export import ExportOptions, export_states

    if output.exists() and output.resolve() == states.resolve():
        raise UsageProblem(f"{output}: is the state file being exported; choose another name")
    if output.exists() and not force:
        raise UsageProblem(f"{output} exists (use --force to overwrite)")
    check_target(output, (".csv",))
    options = ExportOptions(format=format_, lost=lost, fps=fps, quiet=quiet)
    summary = export_states(states, output, options)
    if not quiet:
        rate = "" if summary.fps is None else f" at {summary.fps:g} fps"
        treated = "held" if lost == "hold" else "neutral"
        click.echo(f"wrote {output} ({summary.frames} frames{rate}, {summary.lost} lost {treated})")
