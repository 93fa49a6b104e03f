"""The speed targets of issue 14, each a ratio measured in one run, whole process included.

Run from the repository root: ``.venv/bin/python benchmarks/bench_targets.py [--quick]``.
Writes ``benchmarks/results/bench_targets.{json,md}``; ``summary.py`` puts its table at the
top of ``SUMMARY.md`` (with the MediaPipe row when ``results/peers.json`` exists).

- track / decode, per input (10-minute videos; ``--quick``: 20 s): the frames per second of
  the whole ``facetrack track VIDEO -m MODEL -o CSV`` process (interpreter start, imports,
  model load, tracking, filter, CSV; segments on every core, its default) over those of
  decoding the same file in this process (``open_video(path).batches(16)``). The inputs are
  the synthetic takes of ``bench_track.py`` looped forwards and backwards: 1280×720 H.264
  (libx264 through PyAV), 640×480 and 320×240 mp4v; models trained on a 426×240 and a
  320×240 take;
- start-up: the wall time of a process that imports the track pipeline and loads the model,
  and its parts (imports, model load, the trackers built before the first frame), wall and CPU;
- matching alone: ``FaceTracker.measure`` on decoded grey 320×240 frames at a reference
  run's similarities, torch on one thread, the trained bank;
- peak RSS of ``facetrack track --jobs 1`` (one process holds everything) on a 10- and a
  1-minute video (``--quick``: 60 s and 6 s), as the process itself reports it (VmHWM).

The machine's load average is recorded beside the results: on a shared machine every wall
time is inflated, the ratios less so.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_track import (  # noqa: E402
    H264_MODEL_SIZE,
    H264_SIZE,
    cached_h264_loop,
    cached_loop,
    cached_model,
    cached_take,
    decode,
    grey_frames,
    measure_all,
    reference_similarities,
    timed,
    track_memory,
    tracker_for,
    with_threads,
)
from common import write_results  # noqa: E402

from facetrack_cli.match.tracker import GROUP  # noqa: E402
from facetrack_cli.pipeline.track import load_model  # noqa: E402

#: Each target: the ratio's name → (comparison, goal).
TARGETS = {
    "track / decode, 1280x720 H.264": (">=", 0.9),
    "track / decode, 640x480 mp4v": (">=", 0.6),
    "track / decode, 320x240 mp4v": (">=", 0.3),
    "matching alone, ms per frame": ("<=", 0.4),
    "peak RSS 10 min / 1 min": ("<=", 1.1),
}
#: Start-up before the first frame, in parts: imports, model load, the trackers built
#: (wall s each, then CPU s each).
STARTUP = """
import sys, time
marks = [(time.perf_counter(), time.process_time())]
from facetrack_cli.pipeline.track import load_model, track_one
marks.append((time.perf_counter(), time.process_time()))
model = load_model(sys.argv[1])
marks.append((time.perf_counter(), time.process_time()))
model.tracker()
marks.append((time.perf_counter(), time.process_time()))
for clock in (0, 1):
    print(*(b[clock] - a[clock] for a, b in zip(marks, marks[1:])))
"""
STARTUP_PARTS = ("imports", "model load", "trackers built")


def met(name: str, value: float) -> tuple[str, str]:
    rule = TARGETS.get(name)
    if rule is None:
        return "", ""
    op, goal = rule
    return f"{op} {goal}", ("yes" if (value >= goal if op == ">=" else value <= goal) else "NO")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="20 s inputs, 1 repeat")
    args = parser.parse_args()
    fps = 30
    seconds = 20 if args.quick else 600
    memory_seconds = (6, 60) if args.quick else (60, 600)
    take_s = 2.0 if args.quick else 6.0
    load_before = os.getloadavg()

    small, vga = cached_take((320, 240), take_s), cached_take((640, 480), take_s)
    model_path = cached_model(small)
    inputs = {
        "1280x720 H.264": (cached_h264_loop(cached_take(H264_SIZE, take_s), seconds * fps),
                           cached_model(cached_take(H264_MODEL_SIZE, take_s))),
        "640x480 mp4v": (cached_loop(vga, seconds * fps), model_path),
        "320x240 mp4v": (cached_loop(small, seconds * fps), model_path),
    }
    rows: list[dict[str, Any]] = []
    ratios: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, (video, model) in inputs.items():
            start = time.perf_counter()
            frames = decode(video)
            decode_s = time.perf_counter() - start
            run = track_memory(video, model, folder)
            ratios[f"track / decode, {name}"] = (frames / run["wall_s"]) / (frames / decode_s)
            rows.append({"case": f"decode, {name}", "frames": frames, "wall_s": decode_s,
                         "fps": frames / decode_s})
            rows.append({"case": f"facetrack track, {name}", "frames": frames,
                         "wall_s": run["wall_s"], "fps": frames / run["wall_s"]})
        video, model = inputs["320x240 mp4v"]
        one = track_memory(video, model, folder, "--jobs", "1")
        rows.append({"case": "facetrack track --jobs 1, 320x240 mp4v", "frames": frames,
                     "wall_s": one["wall_s"], "fps": frames / one["wall_s"]})
        startup = subprocess.run([sys.executable, "-c", STARTUP, str(model_path)], check=True,
                                 capture_output=True, text=True,
                                 env={**os.environ, "PYTHONPATH": str(ROOT)})
        wall, cpu = ([float(v) for v in line.split()] for line in startup.stdout.splitlines())
        rows.append({"case": "start-up: imports and model load", "wall_s": wall[0] + wall[1]})
        for part, w, c in zip(STARTUP_PARTS, wall, cpu, strict=True):
            rows.append({"case": f"start-up part: {part} (CPU {c:.2f} s)", "wall_s": w})
        peaks = []
        for s in memory_seconds:
            m = track_memory(cached_loop(small, s * fps), model_path, folder, "--jobs", "1")
            peaks.append(m["peak_rss_mib"])
            rows.append({"case": f"peak RSS, track --jobs 1, {s} s 320x240 mp4v",
                         "frames": s * fps, "wall_s": m["wall_s"],
                         "peak_rss_mib": m["peak_rss_mib"]})
        ratios["peak RSS 10 min / 1 min"] = peaks[1] / peaks[0]

    # matching alone, one core
    model = load_model(model_path)
    grey = grey_frames(small / "video.mp4", model, 8 * GROUP)
    S = reference_similarities(grey, model)
    tracker = tracker_for(model)
    t = timed(lambda: with_threads(1, lambda: measure_all(tracker, grey, S)), repeats=5)
    n_templates = len(model.local) + len(model.face)
    ratios["matching alone, ms per frame"] = 1e3 * t["median"] / len(grey)
    rows.append({"case": f"matching alone, {n_templates} templates, 1 torch and 1 OpenCV thread",
                 "frames": len(grey), "wall_s": t["median"], "fps": len(grey) / t["median"]})

    summary = [{"target": name, "value": value, "goal": met(name, value)[0],
                "met": met(name, value)[1]} for name, value in ratios.items()]
    load_after = os.getloadavg()
    notes = [
        "Targets (issue 14), whole `facetrack track` process included:", "",
        "| target | value | goal | met |", "|---|---|---|---|",
        *(f"| {r['target']} | {r['value']:.3g} | {r['goal']} | {r['met']} |" for r in summary),
        "",
        f"Load average (1, 5, 15 min) before: {', '.join(f'{v:.2f}' for v in load_before)}; "
        f"after: {', '.join(f'{v:.2f}' for v in load_after)}; torch threads "
        f"{torch.get_num_threads()}; inputs {seconds} s at {fps} frames/s; the RSS runs "
        f"{memory_seconds[1]} s / {memory_seconds[0]} s.",
    ]
    write_results("bench_targets", "Issue 14 targets: track / decode, matching, memory",
                  rows, ["case", "frames", "wall_s", "fps", "peak_rss_mib"],
                  notes="\n".join(notes),
                  extra={"ratios": ratios, "targets": summary, "n_templates": n_templates,
                         "load_average": {"before": load_before, "after": load_after},
                         "settings": {"quick": args.quick, "seconds": seconds,
                                      "memory_seconds": memory_seconds}})


if __name__ == "__main__":
    main()
