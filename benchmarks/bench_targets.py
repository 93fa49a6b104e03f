"""The speed targets of issues 14 and 29 (issue 29's goals), each measured in one run, whole
process included.

Run from the repository root: ``.venv/bin/python benchmarks/bench_targets.py [--quick]``.
Writes ``benchmarks/results/bench_targets.{json,md}``; ``summary.py`` puts its table at the
top of ``SUMMARY.md`` (with the MediaPipe rows when ``results/peers-600s.json`` exists:
``bench_peers.py --seconds 600``).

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
  1-minute video (``--quick``: 60 s and 6 s), as the process itself reports it (VmHWM);
- decoding a synth take (issue 29): the same rendered frames of two 320×240 takes (10 s,
  ``--quick``: 2 s; the ``random`` timeline, still and evenly lit, and with the head turning
  yaw ±20°, pitch ±10° and sensor noise σ 2) in synth's lossless HuffYUV, in FFV1 (synth's
  codec before it) and in mp4v, decoded to grey as tracking reads them
  (``open_video(path).batches(16, grey=True)``), round-robin, process CPU per frame; the
  lossless files must give the same luma bytes (and the same BGR frames), and so they are
  checked before they are timed. Beside it: the CPU per frame of writing each file
  (``VideoSink.write``) and its size.

- views (issue 29): the tracking CPU per frame of ``facetrack track --jobs 1`` with the
  still take's views model against a front-only model of the same labels, and with the views
  model on a take turning yaw ±20° and pitch ±10° against the still take; each the CPU of a
  2 s loop's process taken from a 60 s loop's (start-up removed), the least of
  ``VIEWS_REPEATS`` runs (``--quick``: one), round-robin; each run's own difference beside
  it (``cpu_ms_per_frame_runs``), so that a reader sees how far the machine's noise goes.

``--parts`` runs some of these (``track`` for the track / decode ratios and the ``--jobs 1``
run, ``startup``, ``memory``, ``matching``, ``decode``, ``views``); a run of only some writes
``results/bench_targets-<parts>.{json,md}`` and leaves the whole run's results as they are.

The machine's load average is recorded beside the results: on a shared machine every wall
time is inflated, the ratios less so.
"""

from __future__ import annotations

import argparse
import functools
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_track import (  # noqa: E402
    CACHE,
    H264_MODEL_SIZE,
    H264_SIZE,
    SEED,
    TRAIN_SOURCES,
    cached_h264_loop,
    cached_loop,
    cached_model,
    cached_take,
    decode,
    grey_frames,
    measure_all,
    reference_similarities,
    source_hash,
    timed,
    track_memory,
    tracker_for,
    with_threads,
)
from common import cached_take as cached_synth  # noqa: E402
from common import interleaved, write_results  # noqa: E402

from facetrack_cli.io.video import VideoSink, open_video  # noqa: E402
from facetrack_cli.match.tracker import GROUP  # noqa: E402
from facetrack_cli.pipeline.synth import SynthOptions  # noqa: E402
from facetrack_cli.pipeline.track import TrackOptions, load_model  # noqa: E402
from facetrack_cli.pipeline.train import save, train  # noqa: E402
from facetrack_cli.render.conditions import Conditions  # noqa: E402

PARTS = ("track", "startup", "memory", "matching", "decode", "views")
#: The takes of the decode part: the still take synth makes by default, and one turning
#: (as issue 29's turning take) with sensor noise, which HuffYUV codes less tightly.
DECODE_TAKES = {
    "still": Conditions(),
    "turning, noise 2": Conditions(pose_yaw=20.0, pose_pitch=10.0, noise=2.0),
}
#: Each target: the ratio's name → (comparison, goal).
#: Issue 29 restated issue 14's goals for two cores (track / decode, matching alone).
TARGETS = {
    "track / decode, 1280x720 H.264": (">=", 0.9),
    "track / decode, 640x480 mp4v": (">=", 0.35),
    "track / decode, 320x240 mp4v": (">=", 0.2),
    "matching alone, ms per frame": ("<=", 0.6),
    "peak RSS 10 min / 1 min": ("<=", 1.1),
    "views model / front-only model, CPU per frame, still take": ("<=", 1.05),
    "views model, turning take / still take, CPU per frame": ("<=", 1.5),
    # issue 29: a lossless synth take decoded in ≤ 0.9 ms, at least 5× faster than FFV1
    **{f"decoding a synth take ({label}), 320x240, CPU ms per frame": ("<=", 0.9)
       for label in DECODE_TAKES},
    **{f"decoding a synth take ({label}), FFV1 / HuffYUV CPU": (">=", 5.0)
       for label in DECODE_TAKES},
}
#: The decode part's codecs: synth's, the one before it, and mp4v (lossy) for reference.
DECODE_CODECS = ("huffyuv", "ffv1", "mp4v")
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


def grey_pass(path: Path) -> list[np.ndarray]:
    """Every frame of ``path`` as tracking reads it: grey, in track's batches."""
    return [frames.copy() for frames, _ in
            open_video(path).batches(TrackOptions().batch, grey=True)]


def decode_pass(path: Path) -> None:
    for _ in open_video(path).batches(TrackOptions().batch, grey=True):
        pass


def written(frames: np.ndarray, path: Path, codec: str) -> float:
    """Write ``frames`` to ``path`` in ``codec``; the process CPU seconds it took."""
    start = time.process_time()
    with VideoSink(path, 30.0, (frames.shape[2], frames.shape[1]), codec=codec) as sink:
        for frame in frames:
            sink.write(frame)
    return time.process_time() - start


def decode_take(label: str, seconds: float) -> Path:
    """The decode part's take of :data:`DECODE_TAKES` ``label``, ``seconds`` long (320×240,
    the ``random`` timeline, synth's codec), rendered once into the cache."""
    name = "-".join(label.replace(",", "").split())
    return cached_synth(CACHE, f"decode-320x240-{seconds:g}s-{name}-seed0", SynthOptions(
        seed=0, duration=seconds, size=(320, 240), timeline="random",
        conditions=DECODE_TAKES[label], codec="huffyuv", labels_per_expression=1,
        label_mixtures=0, label_views=()))


def decode_targets(seconds: float, repeats: int, rows: list[dict[str, Any]],
                   ratios: dict[str, float]) -> dict[str, Any]:
    """The decode part (module docstring): a row per take and codec, and per take the
    targets' values in ``ratios`` (HuffYUV's CPU per frame, FFV1's over it); returns the
    checks made, by take.

    Raises SystemExit when the lossless files do not hold the same frames (nothing is timed)."""
    checks: dict[str, Any] = {}
    for label in DECODE_TAKES:
        take = decode_take(label, seconds)
        frames = np.concatenate([f.copy() for f, _ in open_video(take / "video.mkv").batches(64)])
        paths = {codec: CACHE / f"{take.name}-{codec}.{'mp4' if codec == 'mp4v' else 'mkv'}"
                 for codec in DECODE_CODECS}
        write_cpu = {codec: written(frames, path, codec) for codec, path in paths.items()}
        lumas = {codec: np.concatenate(grey_pass(path)) for codec, path in paths.items()}
        bgr2gray = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])
        held = {
            # synth's own file is the one VideoSink writes of its frames, byte for byte
            "HuffYUV file is synth's": paths["huffyuv"].read_bytes()
            == (take / "video.mkv").read_bytes(),
            "FFV1 holds the same BGR frames": np.array_equal(np.concatenate(
                [f.copy() for f, _ in open_video(paths["ffv1"]).batches(64)]), frames),
            "same luma bytes": np.array_equal(lumas["huffyuv"], lumas["ffv1"]),
            "luma is COLOR_BGR2GRAY of the frames": np.array_equal(lumas["huffyuv"], bgr2gray),
        }
        checks[label] = {"frames": len(frames), "held": held, "mp4v luma max error": int(
            np.abs(lumas["mp4v"].astype(np.int16) - bgr2gray).max())}
        if not all(held.values()):
            raise SystemExit(f"decode part, {label}: the lossless files differ: {held}")
        times = interleaved({codec: functools.partial(decode_pass, path)
                             for codec, path in paths.items()}, repeats=repeats)
        cpu_ms = {codec: 1e3 * times[codec]["cpu_median"] / len(frames) for codec in paths}
        for codec, path in paths.items():
            rows.append({"case": f"decode synth take 320x240 ({label}), {codec}",
                         "frames": len(frames), "wall_s": times[codec]["median"],
                         "fps": len(frames) / times[codec]["median"],
                         "cpu_ms_per_frame": cpu_ms[codec],
                         "write_cpu_ms_per_frame": 1e3 * write_cpu[codec] / len(frames),
                         "kb_per_frame": path.stat().st_size / len(frames) / 1e3})
        ratios[f"decoding a synth take ({label}), 320x240, CPU ms per frame"] = cpu_ms["huffyuv"]
        ratios[f"decoding a synth take ({label}), FFV1 / HuffYUV CPU"] = (
            cpu_ms["ffv1"] / cpu_ms["huffyuv"])
    return checks


#: The views part's loops, seconds: the CPU of the short one's process, start-up and all,
#: is taken from the long one's, leaving the cost of the frames between.
VIEWS_SECONDS = (2, 60)
#: Runs of each (model, take, loop) of the views targets, round-robin; the least CPU of each
#: is taken. Five, not three: on a shared 2-core machine one command's CPU time was seen to
#: swing from 6.9 s to 10.4 s between runs, and three runs left a 1.8× views/front ratio
#: that profiles of the same processes (equal busy samples) did not show.
VIEWS_REPEATS = 5


def cached_front_model(take: Path) -> Path:
    """The bundle trained on the front view's rows of the take's labels alone (a front-only
    model of the same face, beside :func:`cached_model`'s views model)."""
    path = CACHE / f"{take.name}-front-{source_hash(TRAIN_SOURCES)}.ftm"
    if not path.is_file():
        import shutil

        import pandas as pd

        for stale in CACHE.glob(f"{take.name}-front-*.ftm"):
            stale.unlink()
        print(f"train {path.name} ...", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            labels = Path(tmp) / "labels"
            table = pd.read_csv(take / "labels" / "labels.csv")
            front = table[table["view"] == "front"]
            for image in front["image"]:
                (labels / image).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(take / "labels" / image, labels / image)
            front.to_csv(labels / "labels.csv", index=False)
            save(train(labels, quiet=True), path)
    return path


def child_cpu(args: list[str]) -> float:
    """User + system CPU seconds of ``facetrack ARGS`` run in a child process (its own
    children included), one thread for OpenMP."""
    import resource

    def used() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    before = used()
    subprocess.run([sys.executable, "-m", "facetrack_cli", *args], check=True,
                   stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1",
                                                   "PYTHONPATH": str(ROOT)})
    return used() - before


def views_targets(take_s: float, repeats: int, folder: Path, rows: list[dict[str, Any]],
                  ratios: dict[str, float]) -> None:
    """Issue 29's views targets: the tracking CPU per frame (``track --jobs 1``, the CPU of
    a 2 s loop's process taken from a 60 s loop's, the least of ``repeats`` runs each,
    round-robin) of the views model of the still 320×240 take against a front-only model
    of the same labels, and of the views model on a take turning yaw ±20° and pitch ±10°
    (the ``random`` timeline) against the still take."""
    still = cached_take((320, 240), take_s)
    turning = cached_synth(CACHE, f"turning-320x240-{take_s:g}s-mp4v-seed{SEED + 1}",
                           SynthOptions(seed=SEED + 1, duration=take_s, size=(320, 240),
                                        codec="mp4v", timeline="random",
                                        conditions=Conditions(pose_yaw=20.0, pose_pitch=10.0),
                                        labels_per_expression=1, label_mixtures=0,
                                        label_views=()))
    views, front = cached_model(still), cached_front_model(still)
    cases = {"views model, still take": (views, still),
             "front-only model, still take": (front, still),
             "views model, turning take": (views, turning)}
    frames = [s * 30 for s in VIEWS_SECONDS]
    cpu: dict[tuple[str, int], list[float]] = {}
    for _ in range(repeats):
        for name, (model, take) in cases.items():
            for n in frames:
                video = cached_loop(take, n)
                cpu.setdefault((name, n), []).append(child_cpu(
                    ["track", str(video), "-m", str(model), "-o", str(folder / "views.csv"),
                     "--jobs", "1", "--force", "--quiet"]))
    per_frame = {}
    for name in cases:
        short, long = (min(cpu[(name, n)]) for n in frames)
        per_frame[name] = (long - short) / (frames[1] - frames[0])
        # each repeat's own pair too: how far one run strays from the least (a loaded or
        # shared machine's CPU time swings by tens of percent between runs of one command)
        paired = 1e3 * (np.array(cpu[(name, frames[1])]) - np.array(cpu[(name, frames[0])])) \
            / (frames[1] - frames[0])
        rows.append({"case": f"track --jobs 1, {name}, 320x240 mp4v (the {VIEWS_SECONDS[1]} s "
                             f"loop's CPU less the {VIEWS_SECONDS[0]} s loop's)",
                     "frames": frames[1] - frames[0],
                     "cpu_ms_per_frame": 1e3 * per_frame[name],
                     "cpu_ms_per_frame_runs": ", ".join(f"{v:.2f}" for v in paired)})
    ratios["views model / front-only model, CPU per frame, still take"] = (
        per_frame["views model, still take"] / per_frame["front-only model, still take"])
    ratios["views model, turning take / still take, CPU per frame"] = (
        per_frame["views model, turning take"] / per_frame["views model, still take"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="20 s inputs (decode: 2 s takes), 1 repeat")
    parser.add_argument("--parts", default=",".join(PARTS),
                        help=f"comma-separated parts to run, of {', '.join(PARTS)} (all)")
    args = parser.parse_args()
    parts = [p for p in PARTS if p in args.parts.split(",")]
    if not parts or set(args.parts.split(",")) - set(PARTS):
        parser.error(f"--parts: a comma-separated list of {', '.join(PARTS)}")
    fps = 30
    seconds = 20 if args.quick else 600
    memory_seconds = (6, 60) if args.quick else (60, 600)
    take_s = 2.0 if args.quick else 6.0
    load_before = os.getloadavg()

    rows: list[dict[str, Any]] = []
    ratios: dict[str, float] = {}
    extra: dict[str, Any] = {}
    if {"track", "startup", "memory", "matching"} & set(parts):
        small = cached_take((320, 240), take_s)
        model_path = cached_model(small)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if "track" in parts:
            vga = cached_take((640, 480), take_s)
            inputs = {
                "1280x720 H.264": (cached_h264_loop(cached_take(H264_SIZE, take_s),
                                                    seconds * fps),
                                   cached_model(cached_take(H264_MODEL_SIZE, take_s))),
                "640x480 mp4v": (cached_loop(vga, seconds * fps), model_path),
                "320x240 mp4v": (cached_loop(small, seconds * fps), model_path),
            }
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
        if "startup" in parts:
            startup = subprocess.run([sys.executable, "-c", STARTUP, str(model_path)],
                                     check=True, capture_output=True, text=True,
                                     env={**os.environ, "PYTHONPATH": str(ROOT)})
            wall, cpu = ([float(v) for v in line.split()] for line in startup.stdout.splitlines())
            rows.append({"case": "start-up: imports and model load", "wall_s": wall[0] + wall[1]})
            for part, w, c in zip(STARTUP_PARTS, wall, cpu, strict=True):
                rows.append({"case": f"start-up part: {part} (CPU {c:.2f} s)", "wall_s": w})
        if "memory" in parts:
            peaks = []
            for s in memory_seconds:
                m = track_memory(cached_loop(small, s * fps), model_path, folder, "--jobs", "1")
                peaks.append(m["peak_rss_mib"])
                rows.append({"case": f"peak RSS, track --jobs 1, {s} s 320x240 mp4v",
                             "frames": s * fps, "wall_s": m["wall_s"],
                             "peak_rss_mib": m["peak_rss_mib"]})
            ratios["peak RSS 10 min / 1 min"] = peaks[1] / peaks[0]

    if "matching" in parts:  # one core
        model = load_model(model_path)
        grey = grey_frames(small / "video.mp4", model, 8 * GROUP)
        S = reference_similarities(grey, model)
        tracker = tracker_for(model)
        t = timed(lambda: with_threads(1, lambda: measure_all(tracker, grey, S)), repeats=5)
        n_templates = len(model.local) + len(model.face)
        extra["n_templates"] = n_templates
        ratios["matching alone, ms per frame"] = 1e3 * t["median"] / len(grey)
        rows.append({"case": f"matching alone, {n_templates} templates, 1 torch and 1 OpenCV "
                             "thread", "frames": len(grey), "wall_s": t["median"],
                     "fps": len(grey) / t["median"]})
    if "views" in parts:
        with tempfile.TemporaryDirectory() as tmp:
            views_targets(take_s, 1 if args.quick else VIEWS_REPEATS, Path(tmp), rows, ratios)
    if "decode" in parts:
        extra["decode_checks"] = decode_targets(2.0 if args.quick else 10.0,
                                                1 if args.quick else 5, rows, ratios)

    summary = [{"target": name, "value": value, "goal": met(name, value)[0],
                "met": met(name, value)[1]} for name, value in ratios.items()]
    load_after = os.getloadavg()
    notes = [
        "Targets (issues 14 and 29), whole `facetrack track` process included:", "",
        "| target | value | goal | met |", "|---|---|---|---|",
        *(f"| {r['target']} | {r['value']:.3g} | {r['goal']} | {r['met']} |" for r in summary),
        "",
        f"Load average (1, 5, 15 min) before: {', '.join(f'{v:.2f}' for v in load_before)}; "
        f"after: {', '.join(f'{v:.2f}' for v in load_after)}; torch threads "
        f"{torch.get_num_threads()}; parts {', '.join(parts)}"
        + (f"; inputs {seconds} s at {fps} frames/s" if "track" in parts else "")
        + (f"; the RSS runs {memory_seconds[1]} s / {memory_seconds[0]} s"
           if "memory" in parts else "") + ".",
    ]
    if "decode" in parts:
        notes += ["", "Decode part, checked before timing (each held, else no timing): "
                  + "; ".join(f"{label}, {c['frames']} frames: " + ", ".join(c["held"])
                              + f"; mp4v's luma off by up to {c['mp4v luma max error']} levels"
                              for label, c in extra["decode_checks"].items()) + "."]
    name = "bench_targets" if parts == list(PARTS) else "-".join(["bench_targets", *parts])
    write_results(name, "Issue 14 and 29 targets: track / decode, matching, memory, decoding",
                  rows, ["case", "frames", "wall_s", "fps", "cpu_ms_per_frame",
                         "cpu_ms_per_frame_runs", "write_cpu_ms_per_frame", "kb_per_frame",
                         "peak_rss_mib"],
                  notes="\n".join(notes),
                  extra={"ratios": ratios, "targets": summary, **extra,
                         "load_average": {"before": load_before, "after": load_after},
                         "settings": {"quick": args.quick, "seconds": seconds,
                                      "memory_seconds": memory_seconds, "parts": parts}})


if __name__ == "__main__":
    main()
