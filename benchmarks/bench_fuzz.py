"""Do files from elsewhere stay harmless under a long fuzzing budget, and what does the
decompression bomb of the issue cost now?

Run from the repository root: ``.venv/bin/python benchmarks/bench_fuzz.py [--quick]
[--examples N] [--seed S]``. Writes ``benchmarks/results/bench_fuzz.{json,md}``.

Fuzzing: every parser of ``tests/support/fuzz.py`` (the CI test runs 500 fixed examples
of each) on ``--examples`` mutated files drawn from ``--seed``. Per parser: how many
results and one-line refusals, the slowest example and the median one (a hang shows as a
slow maximum), and the process's peak RSS after it. Any other exception stops the run with
its example, as in the test.

The bomb: a 3 MB bundle whose one listed array inflates to 3 GB (``support.bombs``),
given to ``facetrack inspect`` and ``facetrack track`` as a user would, five times each;
wall time and peak RSS of the process (GNU ``/usr/bin/time``), exit status and stderr lines.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from common import write_results  # noqa: E402
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402
from support.bombs import write_bomb  # noqa: E402
from support.fuzz import PARSERS  # noqa: E402

from facetrack_cli.errors import FacetrackError  # noqa: E402

FACETRACK = Path(sys.executable).parent / "facetrack"
VIDEO = ROOT / "fixtures" / "clip" / "video.mp4"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def fuzz(name: str, examples: int, at: int) -> dict[str, Any]:
    parser = PARSERS[name]
    times: list[float] = []
    seen = {"ok": 0, "refused": 0}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = folder / parser.target

        @seed(at)
        @settings(max_examples=examples, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(parser.setup(folder))
        def check(data: bytes) -> None:
            path.write_bytes(data)
            start = time.perf_counter()
            try:
                parser.run(path)
                seen["ok"] += 1
            except FacetrackError as e:
                message = str(e)
                assert len(message.splitlines()) == 1 and len(message) < 1000, repr(message)
                assert e.exit_code in (1, 2)
                seen["refused"] += 1
            finally:
                times.append(time.perf_counter() - start)

        wall = time.perf_counter()
        check()
        wall = time.perf_counter() - wall
    return {"parser": name, "examples": len(times), "results": seen["ok"],
            "refusals": seen["refused"], "wall_s": wall,
            "median_ms": 1000 * statistics.median(times), "max_ms": 1000 * max(times),
            "peak_rss_mb": peak_rss_mb()}


def child(*args: object) -> dict[str, Any]:
    """Wall time, peak RSS, exit status and stderr lines of one ``facetrack`` run, measured
    by GNU time (``/usr/bin/time``): a child forked from this process would count the
    pages it shared with it before ``exec`` in its own peak."""
    process = subprocess.run(["/usr/bin/time", "-f", "%e %M", str(FACETRACK), *map(str, args)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    *lines, timing = process.stderr.strip().splitlines()
    wall, rss_kb = timing.split()
    lines = [line for line in lines if not line.startswith("Command exited with")]
    return {"wall_s": float(wall), "rss_mb": int(rss_kb) / 1024, "exit": process.returncode,
            "stderr_lines": len(lines), "message": lines[-1] if lines else ""}


def bomb_rows(repeats: int) -> list[dict[str, Any]]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        bomb = Path(tmp) / "bomb.ftm"
        write_bomb(bomb, 3_000_000_000)
        commands = {"inspect": ("inspect", bomb),
                    "track": ("track", VIDEO, "-m", bomb, "-o", Path(tmp) / "s.csv", "--quiet")}
        for name, args in commands.items():
            runs = [child(*args) for _ in range(repeats)]
            rows.append({"command": name, "bundle_mb": bomb.stat().st_size / 1e6,
                         "inflates_gb": 3.0,
                         "wall_median_s": statistics.median(r["wall_s"] for r in runs),
                         "wall_max_s": max(r["wall_s"] for r in runs),
                         "rss_max_mb": max(r["rss_mb"] for r in runs),
                         "exit": sorted({r["exit"] for r in runs}),
                         "stderr_lines": sorted({r["stderr_lines"] for r in runs}),
                         "message": runs[0]["message"], "repeats": repeats})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=None,
                        help="mutated files per parser (default 20,000; --quick 2,000)")
    parser.add_argument("--seed", type=int, default=26)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    examples = args.examples or (2_000 if args.quick else 20_000)
    rows = []
    for name in sorted(PARSERS):
        row = fuzz(name, examples, args.seed)
        print(f"  {name}: {row['examples']} examples, {row['wall_s']:.1f} s", flush=True)
        rows.append(row)
    bombs = bomb_rows(5)
    write_results(
        "bench_fuzz", "Mutated files per parser, and the 3 GB decompression bomb",
        rows, ["parser", "examples", "results", "refusals", "wall_s", "median_ms", "max_ms",
               "peak_rss_mb"],
        notes="Every example ended in a checked result or a one-line refusal (exit 1 or 2); "
              f"seed {args.seed}. The bomb (3 MB inflating to 3 GB):\n\n"
              + "\n".join(f"- `facetrack {b['command']}`: median {b['wall_median_s']:.2f} s "
                          f"(max {b['wall_max_s']:.2f} s), peak RSS {b['rss_max_mb']:.0f} MB, "
                          f"exit {b['exit']}, {b['stderr_lines']} stderr line(s): "
                          f"{b['message']}" for b in bombs),
        extra={"bomb": bombs, "seed": args.seed, "examples_per_parser": examples})


if __name__ == "__main__":
    main()
