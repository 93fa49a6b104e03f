"""Does ``facetrack eval`` hold as much for an hour-long take as for a minute's, on CSV and
EXR states alike?

Run from the repository root: ``.venv/bin/python benchmarks/bench_eval_memory.py
[--minutes M] [--repeats R] [--take DIR --states FILE] [--inputs DIR]`` (M = 60 by default, as
``bench_soak.py``; R = 3). Writes ``benchmarks/results/bench_eval_memory.{json,md}``.
Not part of CI.

``bench_soak.py`` measures eval on states that ``track`` wrote for a looped video, which
takes the better part of an hour to make; here no video is tracked. The soak's 10 s take and
views model (cached under ``benchmarks/.cache/``) are tracked once, or ``--take`` (a synth
take) and ``--states`` (its tracked states) are used, and the states and truth rows are
played forwards and backwards to 1 minute and to M minutes as ``bench_soak.looped`` plays
the video, renumbered, with timestamps frame / fps. On each length and format the real
command runs in its own process, as the soak runs it (``bench_soak.run``: peak RSS from the
process's own VmHWM as it exits):

    facetrack eval states.{csv,exr} --truth truth.csv --json report.json --markdown report.md

Recorded per format: the median over R runs of each length's peak RSS, their ratio (the
soak's figure of merit) and wall time.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_soak import CACHE, SEED, run, views_model  # noqa: E402
from common import cached_take, write_results  # noqa: E402

from facetrack_cli.io.states import read_states, write_states  # noqa: E402
from facetrack_cli.pipeline.synth import SynthOptions  # noqa: E402


def tracked(take: Path, model: Path) -> Path:
    """The take's video tracked once with ``model`` (cached beside it)."""
    path = CACHE / f"{take.name}-states.csv"
    if not path.is_file():
        print(f"  tracking {take.name} ...", flush=True)
        subprocess.run([str(Path(sys.executable).parent / "facetrack"), "track",
                        str(take / "video.mp4"), "-m", str(model), "-o", str(path),
                        "--quiet"], check=True)
    return path


def looped_tables(take: Path, states: Path, minutes: float, out: Path) -> dict[str, Path]:
    """``states`` and the take's truth played forwards and backwards to ``minutes``:
    ``states.csv``, ``states.exr`` and ``truth.csv`` in ``out``."""
    table = read_states(states)
    truth = pd.read_csv(take / "truth.csv")
    fps = float(np.round(1.0 / np.median(np.diff(truth["timestamp"])), 6))
    n = min(len(table), len(truth))
    cycle = np.concatenate([np.arange(n), np.arange(n - 2, 0, -1)])
    frames = round(minutes * 60 * fps)
    order = cycle[np.arange(frames) % len(cycle)]
    out.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out / "states.csv", "exr": out / "states.exr", "truth": out / "truth.csv"}
    if all(path.is_file() for path in paths.values()):
        return paths

    def looped(rows: pd.DataFrame) -> pd.DataFrame:
        rows = rows.iloc[order].reset_index(drop=True)
        rows["frame"] = np.arange(frames)
        rows["timestamp"] = np.arange(frames) / fps
        return rows

    looped(truth).to_csv(paths["truth"], index=False)
    states_table = looped(table)
    write_states(paths["csv"], states_table)
    write_states(paths["exr"], states_table, {"fps": fps})
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--take", type=Path, default=None,
                        help="a synth take (default: bench_soak's cached 10 s take)")
    parser.add_argument("--states", type=Path, default=None,
                        help="the take's tracked states (with --take)")
    parser.add_argument("--inputs", type=Path, default=None,
                        help="folder to write (or reuse) the looped inputs in (default: a "
                        "temporary one)")
    args = parser.parse_args()
    CACHE.mkdir(exist_ok=True)
    if args.take is None:
        take = cached_take(CACHE, f"soak-320x240-10s-seed{SEED}",
                           SynthOptions(seed=SEED, duration=10.0, size=(320, 240), codec="mp4v"))
        states = tracked(take, views_model(take))
    else:
        take, states = args.take, args.states
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        folder = args.inputs or Path(tmp)
        status = Path(tmp) / "status.txt"
        inputs = {length: looped_tables(take, states, length, folder / f"{length:g}min")
                  for length in (1.0, args.minutes)}
        for kind in ("csv", "exr"):
            measured: dict[float, list[dict[str, float]]] = {}
            for length, paths in inputs.items():
                out = paths["truth"].parent
                command = ["eval", str(paths[kind]), "--truth", str(paths["truth"]),
                           "--json", str(out / f"report-{kind}.json"),
                           "--markdown", str(out / f"report-{kind}.md"), "--quiet"]
                print(f"  eval {kind} on {length:g} min x{args.repeats} ...", flush=True)
                measured[length] = [run(command, status) for _ in range(args.repeats)]
            short, long = ({key: statistics.median(m[key] for m in measured[length])
                            for key in ("peak_rss_mib", "wall_s")}
                           for length in (1.0, args.minutes))
            rows.append({"states": kind, "minutes": args.minutes,
                         "peak_rss_1min_mib": short["peak_rss_mib"],
                         "peak_rss_long_mib": long["peak_rss_mib"],
                         "rss_ratio": long["peak_rss_mib"] / short["peak_rss_mib"],
                         "wall_1min_s": short["wall_s"], "wall_long_s": long["wall_s"]})
    notes = (f"States {states.name} of take {take.name} and its truth played forwards and "
             f"backwards to 1 and {args.minutes:g} min; medians of {args.repeats} runs each.")
    write_results("bench_eval_memory", f"eval: a {args.minutes:g}-minute take against a "
                  "1-minute one", rows,
                  ["states", "minutes", "peak_rss_1min_mib", "peak_rss_long_mib", "rss_ratio",
                   "wall_1min_s", "wall_long_s"], notes=notes,
                  extra={"seed": SEED, "repeats": args.repeats})


if __name__ == "__main__":
    main()
