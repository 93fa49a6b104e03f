"""How does ``facetrack train`` time grow with the number of labeled frames, and where does
it go: reading labels, canonical views and templates, augmented copies, training scores,
RBF fit, leave-one-out, the face model's reduced dynamics?

Run from the repository root: ``.venv/bin/python benchmarks/bench_train.py [--quick]``.
Writes ``benchmarks/results/bench_train.{json,md}``.

One synth label set with 8 renders per facial action (17 actions → 136 frames) is made
once and cached under ``benchmarks/.cache/``; the sets of 1, 2 and 4 labels per action are
its first renders of each action (the first one is the canonical, unposed view), copied into
folders of their own. ``train`` (default options) is timed on each set, median of several
calls after a warm-up, the sets taking turns. One extra call per set runs under ``cProfile``
for the split into phases: the cumulative time of each phase's function when called by
``train`` (the label images are read by a comprehension inside ``train``, so ``load_image``
counts from any caller); what no phase covers is "other".
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common import write_results  # noqa: E402

from facetrack_cli.pipeline.synth import SynthOptions, synthesize  # noqa: E402
from facetrack_cli.pipeline.train import train  # noqa: E402

THREADS = 2
CACHE = Path(__file__).resolve().parent / ".cache"
SEED = 0
LABELS_PER_EXPRESSION = (1, 2, 4, 8)
#: Phase → functions (file suffix, name) whose time, when called by ``train``, it counts.
PHASES: dict[str, tuple[tuple[str, str], ...]] = {
    "labels": (("io/labels.py", "read_labels"), ("io/labels.py", "load_image")),
    "templates": (("match/align.py", "warp_to_canonical"), ("pipeline/train.py", "_region_boxes"),
                  ("pipeline/train.py", "build_templates")),
    "augment": (("pipeline/train.py", "degrade_grey"),),
    "scores": (("match/tracker.py", "measure"),),
    "rbf_fit": (("interp/rbf.py", "fit"),),
    "loo": (("interp/rbf.py", "loo_error"),),
    "face_model": (("fem/model.py", "build_face_model"),),
}
#: Functions counted whoever calls them (they run inside a comprehension of ``train``).
ANY_CALLER = {("io/labels.py", "load_image")}


def label_sets(quick: bool) -> dict[int, Path]:
    """Folders with K labels per facial action, made from one cached synth label set."""
    top = max(LABELS_PER_EXPRESSION)
    source = CACHE / f"labels-320x240-k{top}-seed{SEED}"
    if not (source / "labels" / "labels.csv").is_file():
        CACHE.mkdir(exist_ok=True)
        print(f"synth {source.name} ...", flush=True)
        synthesize(source, SynthOptions(seed=SEED, duration=0.1, labels_per_expression=top),
                   force=True, quiet=True)
    table = pd.read_csv(source / "labels" / "labels.csv")
    sets = {}
    for k in LABELS_PER_EXPRESSION[:2] if quick else LABELS_PER_EXPRESSION:
        folder = source / f"k{k}"
        if not (folder / "labels.csv").is_file():
            tmp = source / f".k{k}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            subset = table.groupby("expression", sort=False).head(k)
            for image in subset["image"]:
                shutil.copyfile(source / "labels" / image, tmp / image)
            subset.to_csv(tmp / "labels.csv", index=False, float_format="%.6f")
            tmp.rename(folder)
        sets[k] = folder
    return sets


def _phase_of(key: tuple[str, int, str]) -> tuple[str, tuple[str, str]] | None:
    """The phase and (file suffix, name) entry of a profiled function, if it is a phase's."""
    filename, _, name = key
    for phase, functions in PHASES.items():
        for entry in functions:
            if name == entry[1] and filename.replace("\\", "/").endswith(entry[0]):
                return phase, entry
    return None


def phase_times(folder: Path) -> dict[str, float]:
    """Seconds per phase (and ``total``, ``other``) of one ``train`` call under cProfile."""
    profile = cProfile.Profile()
    profile.enable()
    train(folder, quiet=True)
    profile.disable()
    stats: dict[Any, Any] = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    train_key = next(k for k in stats if k[2] == "train" and k[0].endswith("pipeline/train.py"))
    out = dict.fromkeys(PHASES, 0.0)
    for key, (_, _, _, cumulative, callers) in stats.items():
        found = _phase_of(key)
        if found is None:
            continue
        phase, entry = found
        if entry in ANY_CALLER:
            out[phase] += cumulative
        elif train_key in callers:
            out[phase] += callers[train_key][3]
    out["total"] = float(stats[train_key][3])
    out["other"] = out["total"] - sum(out[p] for p in PHASES)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 and 2 labels per action only")
    args = parser.parse_args()
    torch.set_num_threads(THREADS)
    repeats = 3 if args.quick else 5
    sets = label_sets(args.quick)
    train(sets[min(sets)], quiet=True)  # warm-up: imports, caches
    # Each set with torch on THREADS threads (what `facetrack train` gets on this machine),
    # and the largest once more on 1 thread. The candidates take turns call by call so that
    # the drifting load of this shared machine weighs on every one alike.
    candidates = [(k, THREADS) for k in sets] + [(max(sets), 1)]
    wall: dict[tuple[int, int], list[float]] = {c: [] for c in candidates}
    cpu: dict[tuple[int, int], list[float]] = {c: [] for c in candidates}
    templates = {}
    for _ in range(repeats):
        for k, threads in candidates:
            torch.set_num_threads(threads)
            start, start_cpu = time.perf_counter(), time.process_time()
            result = train(sets[k], quiet=True)
            wall[k, threads].append(time.perf_counter() - start)
            cpu[k, threads].append(time.process_time() - start_cpu)
            templates[k] = len(result.manifest["templates"])
    rows = []
    for k, threads in candidates:
        torch.set_num_threads(threads)
        folder = sets[k]
        frames = len(pd.read_csv(folder / "labels.csv"))
        runs = wall[k, threads]
        q = statistics.quantiles(runs, n=4)
        phases = phase_times(folder)
        row: dict[str, Any] = {
            "labels_per_action": k, "frames": frames, "templates": templates[k],
            "torch_threads": threads, "median_s": statistics.median(runs), "q1_s": q[0],
            "q3_s": q[2], "min_s": min(runs), "cpu_s": statistics.median(cpu[k, threads]),
            "ms_per_frame": 1e3 * statistics.median(runs) / frames}
        row.update({f"{p}_s": v for p, v in phases.items() if p != "total"})
        row["profiled_s"] = phases["total"]
        rows.append(row)
    torch.set_num_threads(THREADS)
    one_thread = rows[-1]
    rows_at = rows[:-1]

    counts = np.array([r["frames"] for r in rows_at], dtype=float)
    growth = {}
    for statistic in ("median_s", "min_s"):
        times = np.array([r[statistic] for r in rows_at])
        slope, intercept = np.polyfit(counts, times, 1)
        growth[statistic] = {
            "time_ratio_max_over_min": times[-1] / times[0],
            "frame_ratio_max_over_min": counts[-1] / counts[0],
            "seconds_per_frame": float(slope), "fixed_seconds": float(intercept),
            "loglog_exponent": float(np.polyfit(np.log(counts), np.log(times), 1)[0])}
    fits = [f"Train time ({name}) ×{g['time_ratio_max_over_min']:.2f} for labeled frames "
            f"×{g['frame_ratio_max_over_min']:.0f}; a line through them gives "
            f"{g['fixed_seconds']:.3g} s fixed + {1e3 * g['seconds_per_frame']:.3g} ms per frame "
            f"(log-log exponent {g['loglog_exponent']:.2f}; 1 = linear)."
            for name, g in (("medians", growth["median_s"]), ("fastest calls", growth["min_s"]))]
    shares = []
    for r in rows:
        parts = ", ".join(f"{p} {100 * r[f'{p}_s'] / r['profiled_s']:.0f} %"
                          for p in (*PHASES, "other"))
        shares.append(f"- {r['frames']} frames, {r['torch_threads']} thread(s): {parts}")
    notes = [
        *fits, "",
        f"{one_thread['frames']} frames with torch on 1 thread: {one_thread['median_s']:.3g} s "
        f"vs {rows_at[-1]['median_s']:.3g} s on {THREADS} "
        f"(×{rows_at[-1]['median_s'] / one_thread['median_s']:.2f}).", "",
        "Share of a profiled call (cProfile; the `*_s` columns, whose sum is `profiled_s`):",
        *shares, "",
        "Phases: labels = read_labels + load_image; templates = canonical warp, region boxes, "
        "template crops; augment = the noisy and blurred copies of the labeled frames; "
        "scores = FaceTracker.measure on every labeled frame and copy; rbf_fit = "
        "LocalNetworks.fit; loo = leave-one-out refits (loo_error); face_model = "
        "build_face_model (for the reduced dynamics stored in the bundle).",
        f"torch threads {THREADS} unless the row says otherwise; medians of {repeats} calls "
        "after a warm-up.",
    ]
    write_results(
        "bench_train", "facetrack train: time vs labeled frames",
        rows, ["labels_per_action", "frames", "templates", "torch_threads", "median_s", "q1_s",
               "q3_s", "min_s", "cpu_s", "ms_per_frame", *(f"{p}_s" for p in (*PHASES, "other")),
               "profiled_s"],
        notes="\n".join(notes),
        extra={"growth": growth, "settings": {"quick": args.quick, "repeats": repeats,
                                              "torch_threads": torch.get_num_threads()}})


if __name__ == "__main__":
    main()
