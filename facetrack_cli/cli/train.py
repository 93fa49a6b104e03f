"""``facetrack train``: parse, call :func:`facetrack_cli.pipeline.train.train`, write the bundle."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("train")
@click.argument("labels_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    "output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Model bundle to write (.ftm).",
)
@click.option(
    "--templates",
    type=click.Choice(["local", "full", "both"]),
    default="local",
    show_default=True,
    help="Local (brows, eyes, mouth) and/or full-face templates.",
)
@click.option(
    "--smoothing",
    type=click.FloatRange(min=0.0),
    default=0.0,
    show_default=True,
    help="RBF smoothing (0 interpolates the training frames exactly).",
)
@click.option(
    "--region-map",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="JSON {region: [muscles]} (default: brows, eyes, mouth).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def train(
    labels_dir: Path,
    output: Path,
    templates: str,
    smoothing: float,
    region_map: Path | None,
    quiet: bool,
) -> None:
    """Learn templates and RBF networks from labeled frames.

    \b
    Example:
      facetrack train take1/labels -o face.ftm --templates both
    """
    from facetrack_cli.pipeline.train import save
    from facetrack_cli.pipeline.train import train as run

    result = run(
        labels_dir,
        templates=templates,
        smoothing=smoothing,
        region_map_path=region_map,
        quiet=quiet,
    )
    save(result, output)
    click.echo(result.summary)
    click.echo(f"wrote {output}")
