"""``facetrack eval``: read states and truth, call :mod:`facetrack_cli.pipeline.evaluate`, write."""

from __future__ import annotations

import os
from pathlib import Path

import click


@click.command("eval")
@click.argument("states", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--truth",
    "truth_path",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="truth.csv of the same take, from facetrack synth.",
)
@click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the report as JSON.",
)
@click.option(
    "--markdown",
    "markdown_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the report as markdown (embedding --plots if given).",
)
@click.option(
    "--plots",
    "plots_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder (created) for estimate-vs-truth and lag PNGs.",
)
@click.option(
    "--reference",
    type=click.Choice(["a", "q"]),
    default="a",
    show_default=True,
    help="Truth to score x.* against: a = activations (the paper's state), "
    "q = deformation state. Every pair found is in the JSON either way.",
)
@click.option(
    "--max-lag",
    "max_lag",
    type=click.IntRange(min=1),
    default=30,
    show_default=True,
    help="Lag search range, in frames either way.",
)
@click.option("--quiet", is_flag=True, help="Print nothing; only write the files asked for.")
def eval_(
    states: Path,
    truth_path: Path,
    json_path: Path | None,
    markdown_path: Path | None,
    plots_dir: Path | None,
    reference: str,
    max_lag: int,
    quiet: bool,
) -> None:
    """Score tracked states against ground truth: accuracy and lag per muscle.

    Compares the filtered estimate x.* (and the RBF observations y.* when present) with the
    truth's activations a.* and deformation state q.*, frame by frame; frames with
    success = 0 are left out and counted in the success rate. Prints a table per muscle
    and a summary.

    \b
    Examples:
      facetrack eval states.csv --truth take2/truth.csv
      facetrack eval states.exr --truth truth.csv --json report.json --plots plots/
    """
    import json

    from facetrack_cli.io.atomic import write_text
    from facetrack_cli.io.states import read_exr_attributes, read_states
    from facetrack_cli.io.truth import read_truth
    from facetrack_cli.pipeline.evaluate import evaluate
    from facetrack_cli.report import format_markdown, format_table, write_plots

    for target in (json_path, markdown_path, plots_dir):
        if target is not None:
            _check_parent(target)
    fps = None
    if states.suffix.lower() == ".exr":
        stored = read_exr_attributes(states).get("fps")
        fps = float(stored[0]) if stored is not None else None
    report = evaluate(
        read_states(states),
        read_truth(truth_path),
        reference=reference,
        max_lag_frames=max_lag,
        fps=fps,
        states_name=str(states),
        truth_name=str(truth_path),
    )
    document = json.dumps(report.to_dict(), indent=2, allow_nan=False) + "\n"

    written: list[Path] = []
    if plots_dir is not None:
        plots_dir.mkdir(exist_ok=True)
        written += write_plots(report, plots_dir)
    plots = written.copy()
    if json_path is not None:
        write_text(json_path, document)
        written.append(json_path)
    if markdown_path is not None:
        links = [Path(os.path.relpath(p, markdown_path.parent)).as_posix() for p in plots]
        write_text(markdown_path, format_markdown(report, links))
        written.append(markdown_path)
    if not quiet:
        click.echo(format_table(report), nl=False)
        for path in written:
            click.echo(f"wrote {path}")


def _check_parent(target: Path) -> None:
    """Refuse, before anything is written, an output whose folder is missing."""
    from facetrack_cli.errors import FacetrackError

    parent = target.parent
    if not parent.is_dir():
        raise FacetrackError(f"{target}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise FacetrackError(f"{target}: directory {parent} is not writable")
