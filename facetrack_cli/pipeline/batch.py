"""Many videos in one run: parallel processes, skip what is done, keep going on failure."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from facetrack_cli.errors import FacetrackError
from facetrack_cli.pipeline.track import TrackOptions


@dataclass(frozen=True)
class VideoResult:
    video: Path
    status: str  # "ok", "skipped" or "failed"
    message: str


def outputs_for(video: Path, out_dir: Path) -> tuple[Path, Path]:
    """``DIR/<video-stem>.csv`` and ``.exr`` (a folder of images is named by the folder)."""
    stem = video.name if video.is_dir() else video.stem
    return out_dir / f"{stem}.csv", out_dir / f"{stem}.exr"


def _run(
    video: Path, model_path: Path, out_dir: Path, options: TrackOptions, threads: int
) -> VideoResult:
    import torch

    from facetrack_cli.pipeline.track import track_one

    torch.set_num_threads(threads)
    csv, exr = outputs_for(video, out_dir)
    try:
        table = track_one(video, model_path, options, csv=csv, exr=exr)
    except FacetrackError as exc:
        return VideoResult(video, "failed", str(exc))
    rate = float(table["success"].mean()) if len(table) else 0.0
    return VideoResult(video, "ok", f"{len(table)} frames, success {100 * rate:.1f} %")


def track_many(
    videos: list[Path],
    model_path: Path,
    out_dir: Path,
    options: TrackOptions,
    jobs: int = 1,
    force: bool = False,
) -> list[VideoResult]:
    """Track each video into ``out_dir``; complete outputs are skipped unless ``force``."""
    stems = [outputs_for(v, out_dir)[0].stem for v in videos]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise FacetrackError(
            f"--out-dir: videos share the file stem '{repeated[0]}'; their outputs would collide"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    todo, results = [], {}
    for v in videos:
        csv, exr = outputs_for(v, out_dir)
        if csv.exists() and exr.exists() and not force:
            results[v] = VideoResult(v, "skipped", f"{csv.name} and {exr.name} exist")
        else:
            todo.append(v)
    quiet = dataclasses.replace(options, quiet=True)
    if jobs == 1 or len(todo) <= 1:
        for v in todo:
            results[v] = _run(
                v, model_path, out_dir, options if len(todo) == 1 else quiet, os.cpu_count() or 1
            )
    else:
        threads = max(1, (os.cpu_count() or 1) // jobs)
        # spawn, not fork: a forked torch runtime can deadlock in its thread pool
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            futures = {v: pool.submit(_run, v, model_path, out_dir, quiet, threads) for v in todo}
            for v, f in futures.items():
                try:
                    results[v] = f.result()
                except Exception as exc:  # a worker that died still gets a row
                    results[v] = VideoResult(v, "failed", f"{type(exc).__name__}: {exc}")
    return [results[v] for v in videos]
