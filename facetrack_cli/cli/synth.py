"""``facetrack synth``: parse options, call :func:`facetrack_cli.api.synth`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

FC = TypeVar("FC", bound=Callable[..., Any])


def _parse_size(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, int]:
    try:
        w_text, h_text = value.lower().split("x")
        w, h = int(w_text), int(h_text)
    except ValueError:
        raise click.BadParameter(f"'{value}' is not WIDTHxHEIGHT (e.g. 320x240)") from None
    return w, h  # its limits: pipeline.synth.check_options, for the command and the API alike


def _parse_landmarks(
    ctx: click.Context, param: click.Parameter, value: str | None
) -> tuple[float, ...] | None:
    if value is None:
        return None
    try:
        numbers = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"'{value}' is not six numbers X1,Y1,X2,Y2,XM,YM") from None
    if len(numbers) != 6:
        raise click.BadParameter(
            f"'{value}' has {len(numbers)} numbers, expected 6 (X1,Y1,X2,Y2,XM,YM)"
        )
    return numbers


def _amplitude(name: str, help_text: str) -> Callable[[FC], FC]:
    return click.option(
        name, type=click.FloatRange(min=0.0), default=0.0, show_default=True, help=help_text
    )


@click.command("synth")
@click.option(
    "--out",
    "out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Output folder (video, truth.csv, labels/, meta.json).",
)
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Seed of the timeline, conditions, noise and label poses.",
)
@click.option(
    "--face",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Which procedural face (skin, brows, eyes, background).",
)
@click.option("--duration", type=float, default=20.0, show_default=True, help="Seconds of video.")
@click.option("--fps", type=float, default=30.0, show_default=True, help="Frames per second.")
@click.option(
    "--size",
    default="320x240",
    show_default=True,
    callback=_parse_size,
    help="Frame size WIDTHxHEIGHT.",
)
@click.option(
    "--timeline",
    default="default",
    show_default=True,
    help="default, speech, blinks, random, or a CSV/JSON keyframe file.",
)
@click.option(
    "--texture",
    default="procedural",
    show_default=True,
    help="'procedural' or a frontal portrait photo.",
)
@click.option(
    "--texture-landmarks",
    callback=_parse_landmarks,
    default=None,
    help="Photo pixels of the image-left eye, image-right eye and mouth: X1,Y1,X2,Y2,XM,YM "
    "(default: found in the photo, as label finds them).",
)
@_amplitude("--pose-scale", "Face size change, ± relative (0.1 = ±10 %).")
@_amplitude("--pose-roll", "Head roll, ± degrees.")
@_amplitude("--pose-yaw", "Head yaw, ± degrees.")
@_amplitude("--pose-pitch", "Head pitch, ± degrees.")
@_amplitude("--pose-shift", "Head translation, ± fraction of the frame size.")
@_amplitude("--light-gain", "Image gain change, ± relative.")
@_amplitude("--light-bias", "Image offset, ± grey levels.")
@_amplitude("--light-direction", "Light azimuth swing, ± degrees.")
@_amplitude("--noise", "Sensor noise sigma, grey levels.")
@_amplitude("--blur", "Gaussian blur sigma, pixels.")
@click.option(
    "--codec",
    type=click.Choice(["huffyuv", "ffv1", "mp4v"]),
    default="huffyuv",
    show_default=True,
    help="huffyuv or ffv1 (lossless .mkv; huffyuv decodes faster, ffv1 is smaller) or mp4v "
         "(.mp4).",
)
@click.option(
    "--labels-per-expression",
    type=click.IntRange(min=1),
    default=6,
    show_default=True,
    help="Training renders per facial action.",
)
@click.option(
    "--label-mixtures",
    type=click.IntRange(min=0),
    default=150,
    show_default=True,
    help="Training renders of random mixtures of actions under varied head turn and light "
    "(they train the networks, not the templates).",
)
@click.option(
    "--label-views",
    default="default",
    show_default=True,
    help="Head views labeled beside the front one, YAW:PITCH degrees, comma separated "
    "('default': -20:0,-10:0,10:0,20:0,0:-10,0:10; 'none': the front view only). Each view "
    "gets its own templates and networks.",
)
@click.option(
    "--labels-per-view",
    type=click.IntRange(min=0),
    default=2,
    show_default=True,
    help="Training renders per facial action at each extra view.",
)
@click.option(
    "--view-mixtures",
    type=click.IntRange(min=0),
    default=50,
    show_default=True,
    help="Mixture renders at each extra view.",
)
@click.option("--force", is_flag=True, help="Replace a non-empty --out folder.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def synth(out: Path, **options: Any) -> None:
    """Render video of the FEM face with exact ground truth.

    \b
    Example:
      facetrack synth --out take1 --duration 30 --pose-scale 0.1 --pose-roll 10 --noise 2
    """
    from facetrack_cli import api

    # every option is a keyword of api.synth under the same name
    take = api.synth(out, **options)
    click.echo(f"wrote {take.frames} frames: {take.video}")
    click.echo(f"truth: {take.truth}")
    click.echo(f"labels: {take.labels}")
