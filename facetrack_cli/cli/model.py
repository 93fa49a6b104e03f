"""``facetrack model info|verify``: the finite-element face model, described and checked."""

from __future__ import annotations

import click


@click.group("model")
def model() -> None:
    """Inspect and verify the finite-element face model."""


@model.command("info")
@click.option(
    "--resolution",
    type=click.FloatRange(min=0.2, max=3.0),
    default=1.0,
    show_default=True,
    help="Mesh resolution (1.0 is the model synth uses).",
)
def info(resolution: float) -> None:
    """Nodes, elements, DOF, muscles, lowest natural frequencies and regions.

    \b
    Example:
      facetrack model info
    """
    from facetrack_cli.pipeline.model import model_summary

    click.echo(model_summary(resolution))


@model.command("verify")
@click.option("--quick", is_flag=True, help="Skip the finest plate meshes.")
def verify(quick: bool) -> None:
    """Run the element verification table (patch tests, plates, frequency, static gain).

    Exits with status 1 if any case fails.

    \b
    Example:
      facetrack model verify
    """
    from facetrack_cli.errors import FacetrackError
    from facetrack_cli.pipeline.model import verification_table

    table, passed = verification_table(quick=quick)
    click.echo(table)
    if not passed:
        raise FacetrackError("model verification failed (see the table above)")
