"""The ``facetrack`` command group.

Subcommands are imported only when invoked, so ``facetrack --help`` answers without
loading torch, OpenCV or scipy.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from typing import NoReturn

import click

from facetrack_cli import __version__
from facetrack_cli.errors import FacetrackError

# Before torch is imported by any command: OpenMP threads that spin while waiting stall
# each other on a 2-core machine that is also decoding video (``docs/design.md``, "Threads").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# name -> ("module", "attribute", "one-line help"); the help is repeated here so the
# listing in ``facetrack --help`` needs no import.
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "model": (
        "facetrack_cli.cli.model",
        "model",
        "Inspect and verify the finite-element face model.",
    ),
    "synth": (
        "facetrack_cli.cli.synth",
        "synth",
        "Render video with exact ground truth from the face model.",
    ),
    "analyze": (
        "facetrack_cli.cli.analyze",
        "analyze",
        "Measure a video's muscle states by model-based optical flow.",
    ),
    "label": ("facetrack_cli.cli.label", "label", "Label frames of your own video for train."),
    "train": (
        "facetrack_cli.cli.train",
        "train",
        "Learn templates and RBF networks from labeled frames.",
    ),
    "inspect": (
        "facetrack_cli.cli.inspect",
        "inspect",
        "Print a model bundle's manifest; draw its templates.",
    ),
    "track": ("facetrack_cli.cli.track", "track", "Track muscle states in video: CSV and EXR out."),
    "eval": ("facetrack_cli.cli.eval", "eval_", "Score tracked states against ground truth."),
    "plot": ("facetrack_cli.cli.plot", "plot", "Plot tracked states: muscles, confidence, pose."),
    "export": ("facetrack_cli.cli.export", "export", "ARKit curves for animation tools."),
}


class LazyGroup(click.Group):
    """A click group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name in SUBCOMMANDS if self._available(name)]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in SUBCOMMANDS or not self._available(cmd_name):
            return None
        module_name, attribute, _ = SUBCOMMANDS[cmd_name]
        command: click.Command = getattr(importlib.import_module(module_name), attribute)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, SUBCOMMANDS[name][2]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    @staticmethod
    def _available(name: str) -> bool:
        return importlib.util.find_spec(SUBCOMMANDS[name][0]) is not None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="facetrack")
def cli() -> None:
    """Track facial motion in video after Essa, Darrell & Pentland (1994).

    Templates give normalized correlation scores V(t), radial-basis networks map them
    to muscle observations Y(t), and a Kalman filter over a finite-element face model
    estimates the muscle states X̂(t).
    """


def main() -> None:
    """Entry point: run the group, turning FacetrackError, and the command line's own errors
    (a missing argument, an unknown option, a path that does not exist), into a one-line
    message."""
    try:
        cli.main(standalone_mode=False, prog_name="facetrack")
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.exceptions.NoArgsIsHelpError as exc:  # ``facetrack`` alone: the help
        exc.show()
        sys.exit(exc.exit_code)
    except click.UsageError as exc:
        # Click's own block (usage, a hint, a blank line, the error) as one line, the hint kept
        message = " ".join(exc.format_message().split())
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
        click.echo(f"facetrack: error: {message}{hint}", err=True)
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except (click.Abort, KeyboardInterrupt):
        _exit_interrupted()
    except FacetrackError as exc:
        click.echo(f"facetrack: error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except Exception as exc:
        if not _interrupted(exc):
            raise
        _exit_interrupted()


def _exit_interrupted() -> NoReturn:
    # outputs are only renamed into place on success, so none is half-written
    click.echo("facetrack: interrupted; nothing was written", err=True)
    sys.exit(1)


def _interrupted(error: BaseException) -> bool:
    """Whether ``error`` is a Ctrl-C in disguise: raised because of a KeyboardInterrupt (its
    cause or context, at any depth). A Ctrl-C while a compiled module initialises, say,
    reaches the command as the ImportError "initialization failed" of that import."""
    seen: set[int] = set()
    link: BaseException | None = error
    while link is not None and id(link) not in seen:
        if isinstance(link, KeyboardInterrupt):
            return True
        seen.add(id(link))
        link = link.__cause__ or link.__context__
    return False


if __name__ == "__main__":
    main()
