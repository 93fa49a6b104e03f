"""Shared benchmark plumbing: timing by median of repeats, machine metadata, JSON + markdown.

Every benchmark script compares candidates side by side in one run (ratios), times
each as the median of several repeats after a warm-up, and writes
``benchmarks/results/<name>.json`` and ``<name>.md`` with the machine metadata.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
LIBRARIES = ("facetrack", "numpy", "scipy", "torch", "kornia", "opencv-contrib-python-headless",
             "scikit-image", "pandas", "openexr")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_metadata() -> dict[str, Any]:
    """CPU, cores, Python, library versions and thread settings of this run."""
    libs: dict[str, str | None] = {}
    for lib in LIBRARIES:
        try:
            libs[lib] = version(lib)
        except PackageNotFoundError:
            libs[lib] = None
    threads: dict[str, Any] = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    if "torch" in sys.modules:
        threads["torch"] = sys.modules["torch"].get_num_threads()
    if "cv2" in sys.modules:
        threads["cv2"] = sys.modules["cv2"].getNumThreads()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "libraries": libs,
        "threads": threads,
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def measure(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> dict[str, float]:
    """Median and interquartile range of ``repeats`` calls of ``fn`` after ``warmup`` calls (s)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    q = statistics.quantiles(times, n=4) if len(times) >= 2 else [times[0]] * 3
    return {"median": statistics.median(times), "q1": q[0], "q3": q[2], "repeats": repeats}


def interleaved(candidates: dict[str, Callable[[], object]], repeats: int,
                warmup: int = 1) -> dict[str, dict[str, float]]:
    """Time each candidate ``repeats`` times after ``warmup`` rounds, round-robin.

    Round-robin rather than one candidate after the other because this machine is shared:
    its load drifts, and every candidate should see the same drift. Per candidate: the wall
    median and quartiles as :func:`measure` reports them, and the median process CPU
    time (all threads) of the timed calls (s).
    """
    wall: dict[str, list[float]] = {name: [] for name in candidates}
    cpu: dict[str, list[float]] = {name: [] for name in candidates}
    for r in range(warmup + repeats):
        for name, fn in candidates.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            if r >= warmup:
                wall[name].append(time.perf_counter() - start)
                cpu[name].append(time.process_time() - start_cpu)
    out = {}
    for name, times in wall.items():
        q = statistics.quantiles(times, n=4) if len(times) >= 2 else [times[0]] * 3
        out[name] = {"median": statistics.median(times), "q1": q[0], "q3": q[2],
                     "min": min(times), "repeats": repeats,
                     "cpu_median": statistics.median(cpu[name])}
    return out


def markdown_table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    """A GitHub markdown table of ``rows`` over ``columns`` (floats to 4 significant digits)."""

    def cell(v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_results(name: str, title: str, rows: list[dict[str, Any]], columns: list[str],
                  notes: str = "", extra: dict[str, Any] | None = None,
                  write: bool = True) -> Path:
    """Write ``results/<name>.json`` and ``results/<name>.md``; return the JSON path. Not
    ``write`` (a run of some of a benchmark's parts): print both, write neither."""
    meta = machine_metadata()
    payload = {"name": name, "title": title, "machine": meta, "rows": rows, **(extra or {})}
    json_path = RESULTS / f"{name}.json"
    md = [f"## {title}", "", markdown_table(rows, columns), ""]
    if notes:
        md += [notes, ""]
    md += [f"_{meta['cpu']}, {meta['cores']} cores, Python {meta['python']}, {meta['date']}_", ""]
    if write:
        RESULTS.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(payload, indent=2, default=float) + "\n")
        (RESULTS / f"{name}.md").write_text("\n".join(md))
    else:
        print(json.dumps(payload, indent=2, default=float))
    print("\n".join(md))
    return json_path


def cached_take(cache: Path, name: str, options: Any) -> Path:
    """``cache/name``: a take rendered by ``facetrack synth`` with ``options`` (a
    ``SynthOptions``), rendered only when it is missing (takes are deterministic)."""
    from facetrack_cli.pipeline.synth import synthesize

    out = cache / name
    if not (out / "truth.csv").exists():
        print(f"  rendering {name} ...", flush=True)
        synthesize(out, options, force=True, quiet=True)
    return out
