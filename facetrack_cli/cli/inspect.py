"""``facetrack inspect``: a model bundle's manifest, and a contact sheet of its templates."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("inspect")
@click.argument("model", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--sheet",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write a contact sheet of the templates (PNG).",
)
def inspect(model: Path, sheet: Path | None) -> None:
    """Print a model bundle's manifest; draw its templates.

    \b
    Example:
      facetrack inspect face.ftm --sheet templates.png
    """
    from facetrack_cli.io.atomic import check_target
    from facetrack_cli.io.bundle import check_bundle

    if sheet is not None:
        check_target(sheet, (".png",))
    check_bundle(model)  # before the pipeline's imports, which a hostile bundle never needs
    from facetrack_cli.pipeline.inspect import describe, write_sheet

    click.echo(describe(model))
    if sheet is not None:
        write_sheet(model, sheet)
        click.echo(f"wrote {sheet}")
