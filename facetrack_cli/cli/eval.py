"""``facetrack eval``: read states and truth, call :mod:`facetrack_cli.pipeline.evaluate`, write."""

from __future__ import annotations

import os
from pathlib import Path

import click


@click.command("eval")
@click.argument("states", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--truth",
    "truth_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="truth.csv of the same take, from facetrack synth.",
)
@click.option(
    "--truth-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Corpus: STATES is a folder; STATES/<name>.csv (or .exr) is scored against "
    "TRUTH_DIR/<name>/truth.csv.",
)
@click.option(
    "--allow-partial",
    is_flag=True,
    help="Score the frames both files have when they cover different frames (and, for a "
    "corpus, the pairs when some names are on one side only); the report says how many.",
)
@click.option(
    "--align",
    type=click.Choice(["frame", "timestamp"]),
    default="frame",
    show_default=True,
    help="Pair states and truth rows by frame number (their timestamps must agree within "
    "half a frame) or by nearest timestamp (another frame rate or numbering).",
)
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Corpus: takes scored at once by a local Dask cluster of this many processes.",
)
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Corpus: score on an existing Dask cluster, e.g. tcp://host:8786.",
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
    truth_path: Path | None,
    truth_dir: Path | None,
    allow_partial: bool,
    align: str,
    jobs: int,
    scheduler: str | None,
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
    and a summary, and what was scored: states and truth that cover different frames are
    refused unless --allow-partial. With --truth-dir, scores a folder of state files
    against a folder of takes and writes one table (per take, per muscle, overall).

    \b
    Examples:
      facetrack eval states.csv --truth take2/truth.csv
      facetrack eval states.exr --truth truth.csv --json report.json --plots plots/
      facetrack eval states/ --truth-dir takes/ --json corpus.json --markdown corpus.md
    """
    import json

    from facetrack_cli.errors import FacetrackError, UsageProblem
    from facetrack_cli.io.atomic import write_text
    from facetrack_cli.pipeline.evaluate import evaluate_files
    from facetrack_cli.report import (
        format_corpus_markdown,
        format_corpus_table,
        format_markdown,
        format_table,
        write_plots,
    )

    if (truth_path is None) == (truth_dir is None):
        raise UsageProblem("give --truth TRUTH.csv (one take) or --truth-dir TAKES/ (a corpus)")
    if truth_dir is None and states.is_dir():
        raise UsageProblem(f"{states}: a folder of states needs --truth-dir TAKES/")
    if truth_dir is not None and not states.is_dir():
        raise UsageProblem(f"{states}: --truth-dir needs a folder of state files")
    if truth_dir is None and (jobs != 1 or scheduler is not None):
        raise UsageProblem("--jobs and --scheduler score a corpus (with --truth-dir)")
    if truth_dir is not None and plots_dir is not None:
        raise UsageProblem("--plots draws one take; leave it out with --truth-dir")
    for target in (json_path, markdown_path, plots_dir):
        if target is not None:
            _check_parent(target)
    options = {"reference": reference, "max_lag_frames": max_lag,
               "allow_partial": allow_partial, "align": align}  # fmt: skip
    if truth_dir is not None:
        from facetrack_cli.pipeline.corpus import evaluate_corpus  # Dask: a corpus only

        corpus = evaluate_corpus(states, truth_dir, options=options, jobs=jobs,
                                 scheduler=scheduler, quiet=quiet)  # fmt: skip
        table = corpus.to_dict()
        if json_path is not None:
            write_text(json_path, json.dumps(table, indent=2, allow_nan=False) + "\n")
        if markdown_path is not None:
            write_text(markdown_path, format_corpus_markdown(table))
        if not quiet:
            click.echo(format_corpus_table(table), nl=False)
            for path in (json_path, markdown_path):
                if path is not None:
                    click.echo(f"wrote {path}")
        if corpus.failed:
            raise FacetrackError(f"{len(corpus.failed)} of {len(corpus.takes)} takes failed")
        return
    assert truth_path is not None  # one of the two, checked above
    report = evaluate_files(states, truth_path, series=plots_dir is not None, **options)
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
