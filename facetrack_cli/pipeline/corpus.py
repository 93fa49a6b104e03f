"""``facetrack eval`` over folders: pair state files with takes by name, score each, one table.

Pairing rule: ``STATES/<name>.csv`` (or ``STATES/<name>.exr`` when there is no CSV of
that name — ``track --out-dir`` writes both, with the same numbers) goes with
``TAKES/<name>/truth.csv``, the layout of a folder of ``facetrack synth`` outputs.
``batch.csv`` and hidden files in ``STATES`` are not state files. A name on one side only
is *unpaired*: refused, unless ``allow_partial``, in which case it is listed and the
pairs are scored.

Each pair is scored by :func:`~facetrack_cli.pipeline.evaluate.evaluate_files` with the
same rules as one take (frames and timestamps must agree, ...); a take it refuses is a
failed row of the table, and the others are still scored. The tasks run in this process
or on a Dask cluster (:mod:`facetrack_cli.pipeline.cluster`).

Across takes, per muscle: RMSE and MAE pooled over every scored frame of every take
(RMSE = sqrt(Σ nᵢ RMSEᵢ² / Σ nᵢ)), r and CCC the mean, and the lag the median, over the
takes where the muscle's truth moves. Overall: those muscles' means, as for one take
(:func:`~facetrack_cli.metrics.summarize`), the success rate over all scored frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facetrack_cli.errors import FacetrackError
from facetrack_cli.metrics import MuscleMetrics, Summary, summarize
from facetrack_cli.pipeline.batch import BATCH_CSV
from facetrack_cli.pipeline.cluster import connect, run_tasks
from facetrack_cli.pipeline.evaluate import evaluate_files

TRUTH_NAME = "truth.csv"


@dataclass(frozen=True)
class TakeScore:
    """One take's row: ``status`` "ok" or "failed" (``error`` says why)."""

    name: str
    states: str
    truth: str
    status: str
    error: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    coverage: dict[str, Any] = field(default_factory=dict)
    muscles: dict[str, dict[str, Any]] = field(default_factory=dict)  # metrics + frames
    static: tuple[str, ...] = ()


@dataclass(frozen=True)
class Corpus:
    """Every take's score, the per-muscle table across takes and the overall line."""

    takes: list[TakeScore]
    muscles: dict[str, dict[str, float | int]]
    overall: dict[str, float | int]
    unpaired_states: list[str]
    unpaired_takes: list[str]
    config: dict[str, Any]

    @property
    def failed(self) -> list[TakeScore]:
        return [t for t in self.takes if t.status == "failed"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN → null): takes, muscles, overall, unpaired, config."""
        return _json({
            "takes": {t.name: {
                "states": t.states, "truth": t.truth, "status": t.status, "error": t.error,
                "summary": t.summary, "coverage": t.coverage,
                "muscles": {m: {k: v for k, v in n.items() if k != "frames"}
                            for m, n in t.muscles.items()},
                "static_muscles": list(t.static)} for t in self.takes},
            "muscles": self.muscles,
            "overall": self.overall,
            "unpaired": {"states": self.unpaired_states, "takes": self.unpaired_takes},
            "config": self.config,
        })  # fmt: skip


def _json(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def pair_takes(
    states_dir: Path, truth_dir: Path
) -> tuple[list[tuple[str, Path, Path]], list[str], list[str]]:
    """(name, states file, truth file) for each name on both sides, sorted by name; the
    state-file names without a take; the takes without a state file (see the module)."""
    states: dict[str, Path] = {}
    for path in sorted(states_dir.iterdir()):
        if path.name.startswith(".") or path.name == BATCH_CSV or not path.is_file():
            continue
        if path.suffix.lower() == ".csv" or (
            path.suffix.lower() == ".exr" and path.stem not in states
        ):
            states[path.stem] = path
    takes = {p.parent.name: p for p in sorted(truth_dir.glob(f"*/{TRUTH_NAME}"))}
    pairs = [(name, states[name], takes[name]) for name in sorted(states) if name in takes]
    return pairs, sorted(set(states) - set(takes)), sorted(set(takes) - set(states))


def score_take(name: str, states: str, truth: str, options: dict[str, Any]) -> TakeScore:
    """Score one pair (a task on a worker); a refusal becomes a failed row."""
    try:
        report = evaluate_files(Path(states), Path(truth), **options)
    except FacetrackError as exc:
        return TakeScore(name, states, truth, "failed", error=str(exc))
    main = report.main
    return TakeScore(
        name,
        states,
        truth,
        "ok",
        summary=main.summary.as_dict(),
        coverage=report.coverage,
        muscles={m: {**v.as_dict(), "frames": v.frames} for m, v in main.muscles.items()},
        static=main.static,
    )


def _across(takes: list[TakeScore]) -> tuple[dict[str, MuscleMetrics], set[str]]:
    """Per muscle across the scored takes (see the module); and the muscles that move."""
    names = list(dict.fromkeys(m for t in takes for m in t.muscles))
    muscles, moving = {}, set()
    for m in names:
        rows = [(t.muscles[m], m not in t.static) for t in takes if m in t.muscles]
        n = np.array([r["frames"] for r, _ in rows], dtype=np.float64)
        total = float(n.sum())

        def pooled(key: str, power: float, rows: list[Any] = rows, n: np.ndarray = n,
                   total: float = total) -> float:
            values = np.array([r[key] for r, _ in rows], dtype=np.float64)
            ok = np.isfinite(values) & (n > 0)
            if not ok.any():
                return math.nan
            return float((np.sum(n[ok] * values[ok] ** power) / n[ok].sum()) ** (1 / power))

        def over_moving(key: str, how: Any, rows: list[Any] = rows) -> float:
            values = [r[key] for r, moves in rows if moves and math.isfinite(r[key])]
            return float(how(values)) if values else math.nan

        if any(moves for _, moves in rows):
            moving.add(m)
        muscles[m] = MuscleMetrics(
            rmse=pooled("rmse", 2.0),
            mae=pooled("mae", 1.0),
            r=over_moving("r", np.mean),
            ccc=over_moving("ccc", np.mean),
            lag_frames=over_moving("lag_frames", np.median),
            lag_ms=over_moving("lag_ms", np.median),
            frames=int(total),
        )
    return muscles, moving


def evaluate_corpus(
    states_dir: Path,
    truth_dir: Path,
    *,
    options: dict[str, Any],
    jobs: int = 1,
    scheduler: str | None = None,
    quiet: bool = False,
) -> Corpus:
    """Score every take of a corpus (see the module for the pairing and the table).

    Parameters
    ----------
    states_dir, truth_dir : Path
        ``STATES/<name>.csv|.exr`` and ``TAKES/<name>/truth.csv``.
    options : dict
        Keywords of :func:`~facetrack_cli.pipeline.evaluate.evaluate` (``reference``,
        ``max_lag_frames``, ``allow_partial``, ``align``); ``allow_partial`` also lets
        unpaired names through.
    jobs, scheduler
        Where the takes are scored (:func:`~facetrack_cli.pipeline.cluster.connect`).

    Raises
    ------
    FacetrackError
        No pairs at all, or unpaired names without ``allow_partial``.
    """
    pairs, lone_states, lone_takes = pair_takes(states_dir, truth_dir)
    rule = f"{states_dir}/<name>.csv|.exr pairs with {truth_dir}/<name>/{TRUTH_NAME}"
    if not pairs:
        raise FacetrackError(f"{states_dir}: no state file has a take in {truth_dir} ({rule})")
    if (lone_states or lone_takes) and not options.get("allow_partial"):
        raise FacetrackError(
            f"{states_dir}: {_unpaired(lone_states, lone_takes)} ({rule}; --allow-partial "
            "scores the pairs)"
        )
    calls = [(f"eval-{name}", (name, str(s), str(t), options)) for name, s, t in pairs]

    def failed(i: int, exc: BaseException) -> TakeScore:
        name, s, t = pairs[i]
        reason = " ".join(str(exc).split()) or "no message"
        return TakeScore(name, str(s), str(t), "failed", error=f"{type(exc).__name__}: {reason}")

    with connect(max(1, min(jobs, len(pairs))), scheduler) as client:
        takes = run_tasks(client, score_take, calls, failed, desc="takes", unit="take",
                          quiet=quiet)  # fmt: skip
    scored = [t for t in takes if t.status == "ok"]
    muscles, moving = _across(scored)
    frames = sum(int(t.summary["frames"]) for t in scored)
    success = (sum(t.summary["success_rate"] * t.summary["frames"] for t in scored) / frames
               if frames else math.nan)  # fmt: skip
    overall: Summary = summarize(muscles, moving, success, frames)
    return Corpus(
        takes=takes,
        muscles={m: v.as_dict() for m, v in muscles.items()},
        overall={**overall.as_dict(), "takes_scored": len(scored), "takes_failed":
                 len(takes) - len(scored)},  # fmt: skip
        unpaired_states=lone_states,
        unpaired_takes=lone_takes,
        config={"states_dir": str(states_dir), "truth_dir": str(truth_dir),
                "pairing": rule, **options},  # fmt: skip
    )


def _unpaired(states: list[str], takes: list[str]) -> str:
    parts = []
    if states:
        parts.append(f"{len(states)} state file(s) without a take ({', '.join(states[:5])}"
                     f"{', ...' if len(states) > 5 else ''})")  # fmt: skip
    if takes:
        parts.append(f"{len(takes)} take(s) without a state file ({', '.join(takes[:5])}"
                     f"{', ...' if len(takes) > 5 else ''})")  # fmt: skip
    return " and ".join(parts)
