"""Does a long take run as a short one does: memory flat, the same bytes twice, nothing
left under a temporary name, and a run killed at a random point harmless to the next?

Run from the repository root: ``.venv/bin/python benchmarks/bench_soak.py [--minutes M]
[--kill-minutes K] [--quick]`` (M = 60 by default, the issue's hour; ``--quick``: 3; the
kills on a take of K minutes, M by default). Writes ``benchmarks/results/bench_soak.{json,md}``.
Not part of CI.

A 10 s 320×240 mp4v take rendered by ``synth`` with its default head views, and the views
model ``train`` makes of its labels, are cached under ``benchmarks/.cache/``. The take is
played forwards and backwards (no jumps) to 1 minute and to M minutes of video, its
``truth.csv`` rows in the same order, renumbered. On each length the pipeline runs as a
user runs it, one process per command:

    facetrack track video -m views.ftm -o states.csv --exr states.exr
    facetrack export states.exr --format live-link -o livelink.csv
    facetrack eval states.csv --truth truth.csv --json report.json --markdown report.md

Recorded: each command's peak RSS (its own VmHWM, read as it exits) and wall time; the
M-minute run's peaks against the 1-minute run's; the SHA-256 of every output of a second
M-minute run into the same folder against the first; the files in the folder after each
run against the expected names. Then five ``track`` runs of the K-minute video are sent
SIGKILL at a random point of a first run's duration (seeded; a run that finishes before
its point is discarded and a point drawn from a shorter span): the folder must hold no
file under a final name, and ``track`` run again there must write the first run's bytes
and leave only the final names (the killed run's temporaries removed).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common import cached_take, write_results  # noqa: E402

from facetrack_cli.io.bundle import load_bundle  # noqa: E402
from facetrack_cli.io.video import VideoSink, open_video  # noqa: E402
from facetrack_cli.pipeline.synth import SynthOptions  # noqa: E402

CACHE = ROOT / "benchmarks" / ".cache"
SEED = 26
THREADS = 2
KILLS = 5
OUTPUTS = ("livelink.csv", "report.json", "report.md", "states.csv", "states.exr")

#: Runs ``facetrack`` (argv after the status file name) and copies /proc/self/status, with
#: its peak RSS (VmHWM), to that file as the process exits. A child's ``ru_maxrss`` would
#: carry this process's high-water mark over its exec.
CHILD = """
import atexit, sys
from pathlib import Path
status = Path(sys.argv.pop(1))
atexit.register(lambda: status.write_text(Path("/proc/self/status").read_text()))
from facetrack_cli.cli.main import main
main()
"""


def views_model(take: Path) -> Path:
    """The model ``facetrack train`` makes of the take's labels (one per head view)."""
    path = CACHE / f"{take.name}-views.ftm"
    if not path.is_file():
        print(f"  training {path.name} ...", flush=True)
        subprocess.run([str(Path(sys.executable).parent / "facetrack"), "train",
                        str(take / "labels"), "-o", str(path), "--quiet"], check=True)
    views = load_bundle(path)[0].get("views", [])
    assert len(views) > 1, f"{path} is not a views model"
    return path


def looped(take: Path, minutes: float) -> tuple[Path, Path]:
    """The take's video and truth played forwards and backwards to ``minutes``."""
    video = open_video(take / "video.mp4")
    frames = round(minutes * 60 * video.fps)
    stem = CACHE / f"{take.name}-{minutes:g}min"
    path, truth_path = stem.with_suffix(".mp4"), stem.with_suffix(".truth.csv")
    if path.is_file() and truth_path.is_file():
        return path, truth_path
    clip = np.concatenate([f.copy() for f, _ in video.batches(64)])
    cycle = np.concatenate([np.arange(len(clip)), np.arange(len(clip) - 2, 0, -1)])
    order = cycle[np.arange(frames) % len(cycle)]
    print(f"  writing {path.name} ({frames} frames) ...", flush=True)
    with VideoSink(path, video.fps, video.size, codec="mp4v") as sink:
        for i in order:
            sink.write(clip[i])
    truth = pd.read_csv(take / "truth.csv").iloc[order].reset_index(drop=True)
    truth["frame"] = np.arange(frames)
    truth["timestamp"] = np.arange(frames) / video.fps
    truth.to_csv(truth_path, index=False)
    return path, truth_path


def commands(video: Path, truth: Path, model: Path, out: Path) -> dict[str, list[str]]:
    return {
        "track": ["track", str(video), "-m", str(model), "-o", str(out / "states.csv"),
                  "--exr", str(out / "states.exr"), "--quiet"],
        "export": ["export", str(out / "states.exr"), "--format", "live-link",
                   "-o", str(out / "livelink.csv"), "--quiet"],
        "eval": ["eval", str(out / "states.csv"), "--truth", str(truth), "--json",
                 str(out / "report.json"), "--markdown", str(out / "report.md"), "--quiet"],
    }


def child_command(args: list[str], status: Path) -> list[str]:
    return [sys.executable, "-c", CHILD, str(status), *args]


def run(args: list[str], status: Path) -> dict[str, float]:
    """Peak RSS (MiB) and wall time (s) of one command in its own process."""
    env = {**os.environ, "OMP_NUM_THREADS": str(THREADS)}
    start = time.perf_counter()
    done = subprocess.run(child_command(args, status), env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True, check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"facetrack {args[0]} failed: {done.stderr[-2000:]}")
    fields = dict(line.split(":", 1) for line in status.read_text().splitlines() if ":" in line)
    status.unlink()
    return {"peak_rss_mib": int(fields["VmHWM"].split()[0]) / 1024, "wall_s": wall}


def pipeline(video: Path, truth: Path, model: Path, out: Path, status: Path) -> dict[str, Any]:
    out.mkdir()
    measured = {name: run(args, status)
                for name, args in commands(video, truth, model, out).items()}
    return {"measured": measured, "files": sorted(p.name for p in out.iterdir())}


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def kill_at_random(video: Path, truth: Path, model: Path, out: Path, status: Path,
                   duration: float, rng: np.random.Generator,
                   reference: dict[str, str]) -> dict[str, Any]:
    """``track`` sent SIGKILL at a random point of ``duration`` while it still runs (a
    point it outlived is drawn again from a shorter span); what it left; a rerun."""
    out.mkdir()
    args = commands(video, truth, model, out)["track"]
    env = {**os.environ, "OMP_NUM_THREADS": str(THREADS)}
    missed = []
    while True:
        at = float(rng.uniform(0.02, 0.98)) * duration
        process = subprocess.Popen(child_command(args, status), env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            process.wait(timeout=at)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGKILL)
            process.wait()
            break
        missed.append(at)  # it finished first: its outputs are whole; start afresh
        duration = 0.8 * at
        for path in out.iterdir():
            path.unlink()
    status.unlink(missing_ok=True)
    left = sorted(p.name for p in out.iterdir())
    final = [name for name in left if name in OUTPUTS]
    run(args, status)
    again = digests(out)
    same = all(again[name] == reference[name] for name in ("states.csv", "states.exr"))
    shutil.rmtree(out)
    return {"killed_after_s": at, "finished_before_drawn_s": missed, "left_after_kill": left,
            "under_final_names": final, "rerun_files": sorted(again), "rerun_same_bytes": same,
            "rerun_only_final_names": sorted(again) == ["states.csv", "states.exr"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=None,
                        help="length of the long take (default 60; --quick 3)")
    parser.add_argument("--kill-minutes", type=float, default=None,
                        help="length of the take track is killed on (default: --minutes)")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    minutes = args.minutes or (3.0 if args.quick else 60.0)
    kill_minutes = args.kill_minutes or minutes
    CACHE.mkdir(exist_ok=True)
    take = cached_take(CACHE, f"soak-320x240-10s-seed{SEED}",
                       SynthOptions(seed=SEED, duration=10.0, size=(320, 240), codec="mp4v"))
    model = views_model(take)
    rng = np.random.default_rng(SEED)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        folder = Path(tmp)
        status = folder / "status.txt"
        runs = {}
        for length in (1.0, minutes):
            video, truth = looped(take, length)
            out = folder / "run"
            print(f"  pipeline on {length:g} min ...", flush=True)
            runs[length] = pipeline(video, truth, model, out, status)
            runs[length]["digests"] = digests(out)
            out.rename(folder / f"first-{length:g}")
        video, truth = looped(take, minutes)
        print(f"  second run on {minutes:g} min ...", flush=True)
        second = pipeline(video, truth, model, folder / "run", status)
        second_digests = digests(folder / "run")
        shutil.rmtree(folder / "run")
        reference = runs[minutes]["digests"]
        if kill_minutes not in runs:
            video, truth = looped(take, kill_minutes)
            print(f"  pipeline on {kill_minutes:g} min (the take to kill) ...", flush=True)
            runs[kill_minutes] = pipeline(video, truth, model, folder / "run", status)
            runs[kill_minutes]["digests"] = digests(folder / "run")
            shutil.rmtree(folder / "run")
        video, truth = looped(take, kill_minutes)
        kills = []
        for i in range(KILLS):
            print(f"  SIGKILL {i + 1}/{KILLS} ...", flush=True)
            kills.append(kill_at_random(video, truth, model, folder / "run", status,
                                        runs[kill_minutes]["measured"]["track"]["wall_s"], rng,
                                        runs[kill_minutes]["digests"]))
    for command in ("track", "export", "eval"):
        short, long = (runs[length]["measured"][command] for length in (1.0, minutes))
        rows.append({"command": command, "minutes": minutes,
                     "peak_rss_1min_mib": short["peak_rss_mib"],
                     "peak_rss_long_mib": long["peak_rss_mib"],
                     "rss_ratio": long["peak_rss_mib"] / short["peak_rss_mib"],
                     "wall_1min_s": short["wall_s"], "wall_long_s": long["wall_s"],
                     "wall_second_s": second["measured"][command]["wall_s"]})
    same = second_digests == reference
    clean = all(runs[length]["files"] == list(OUTPUTS) for length in runs) \
        and second["files"] == list(OUTPUTS)
    notes = (f"Long take: {minutes:g} min of 320x240 mp4v at the take's frame rate, views "
             f"model ({model.name}). Second run, same bytes in every output: {same}. "
             f"Only the final names after every run: {clean}. SIGKILL x{KILLS} during "
             f"track of the {kill_minutes:g}-minute take: " + "; ".join(
                 f"after {k['killed_after_s']:.1f} s, left {k['left_after_kill'] or 'nothing'},"
                 f" under final names {k['under_final_names'] or 'none'}, rerun same bytes "
                 f"{k['rerun_same_bytes']}, only final names after the rerun "
                 f"{k['rerun_only_final_names']}" for k in kills))
    write_results("bench_soak", f"Soak: a {minutes:g}-minute take against a 1-minute one",
                  rows, ["command", "minutes", "peak_rss_1min_mib", "peak_rss_long_mib",
                         "rss_ratio", "wall_1min_s", "wall_long_s", "wall_second_s"],
                  notes=notes,
                  extra={"second_run_same_bytes": same, "only_final_names": clean,
                         "kills": kills, "kill_minutes": kill_minutes,
                         "digests": reference, "seed": SEED,
                         "files": {f"{k:g}": v["files"] for k, v in runs.items()}})


if __name__ == "__main__":
    main()
