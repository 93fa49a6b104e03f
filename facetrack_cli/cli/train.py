"""``facetrack train``: parse, call :func:`facetrack_cli.api.train` (which writes the bundle)."""

from __future__ import annotations

from pathlib import Path

import click

from facetrack_cli.cli import engine_option


def _finite(value: float) -> float:
    if value != value:  # NaN passes FloatRange's comparisons
        raise click.BadParameter("must be a number, got nan")
    return value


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
    type=click.FloatRange(min=0.0, max=1e6),
    default=None,
    callback=lambda ctx, param, value: None if value is None else _finite(value),
    help="RBF smoothing (0 interpolates the training frames exactly); by default each "
    "network chooses its own by leave-one-out error.",
)
@click.option(
    "--region-map",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="JSON {region: [muscles]} (default: brows, eyes, mouth).",
)
@click.option(
    "--take",
    "takes",
    multiple=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="A take synth wrote (video and truth.csv) or analyze wrote (analysis.csv) whose "
    "frames also train the networks (repeatable).",
)
@click.option(
    "--take-every",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Of each take, every k-th frame.",
)
@engine_option(
    "Correlation engine of the searches that score the training frames (as track's "
    "--engine); the bundle's manifest records it."
)
@click.option("--force", is_flag=True, help="Overwrite an existing bundle.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def train(
    labels_dir: Path,
    output: Path,
    templates: str,
    smoothing: float | None,
    region_map: Path | None,
    takes: tuple[Path, ...],
    take_every: int,
    engine: str,
    force: bool,
    quiet: bool,
) -> None:
    """Learn templates and RBF networks from labeled frames.

    LABELS_DIR is a labels folder, or a take synth wrote: its labels, and every
    --take-every-th frame of its video with the truth of what it shows (networks only).

    \b
    Examples:
      facetrack train take1/labels -o face.ftm --templates both
      facetrack train take1 -o face.ftm --take take2
    """
    from facetrack_cli import api

    model = api.train(
        labels_dir,
        output=output,
        force=force,
        templates=templates,
        smoothing=smoothing,
        region_map=region_map,
        takes=takes,
        take_every=take_every,
        engine=engine,
        quiet=quiet,
    )
    click.echo(model.summary)
    click.echo(f"wrote {output}")
