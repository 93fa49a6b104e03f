"""``facetrack plot``: parse, call :func:`facetrack_cli.pipeline.plot.plot_states`, report."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("plot")
@click.argument("states", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Folder (created) for the PNGs.",
)
@click.option("--quiet", is_flag=True, help="Print nothing; only write the PNGs.")
def plot(states: Path, out_dir: Path, quiet: bool) -> None:
    """Plot tracked states over time: muscles per region, confidence, pose.

    \b
    Example:
      facetrack plot states.csv -o plots/
    """
    from facetrack_cli.io.atomic import check_target
    from facetrack_cli.pipeline.plot import plot_states

    check_target(out_dir)
    written = plot_states(states, out_dir)
    if not quiet:
        for path in written:
            click.echo(f"wrote {path}")
