"""Thin click commands: parse, load, call one pipeline function, write."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

#: ``--engine`` of ``track`` and ``train``: the names of
#: :data:`facetrack_cli.match.regions.COMMAND_ENGINES`, spelled out here because the
#: commands import torch only once they run.
ENGINES = ("auto", "gemm", "fft", "conv", "kornia")


def engine_option(help: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The ``--engine`` option (default ``auto``), with the command's own ``help``."""
    return click.option("--engine", type=click.Choice(ENGINES), default="auto",
                        show_default=True, help=help)
