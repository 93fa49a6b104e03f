"""How fast is ``facetrack track`` next to merely decoding its input, and next to the same
pipeline with an OpenCV ``matchTemplate`` loop in place of the torch NCC? Does its memory
stay flat in video length, and how does its cost grow with templates and frame size?

Run from the repository root: ``.venv/bin/python benchmarks/bench_track.py [--quick]``.
Writes ``benchmarks/results/bench_track.{json,md}``. Inputs are made by facetrack's own
``synth`` and ``train`` and cached under ``benchmarks/.cache/`` (delete it to regenerate).

Side by side in one run, on the same mp4v files (320×240 and 640×480: a 6 s take looped
forwards and backwards to one minute), and for decode and track (torch) also on the same
frames in FFV1, synth's lossless format (10 s: it decodes 10–13× slower):

- decode: ``open_video(path).batches(16)`` alone;
- decode and track (torch) on 1280×720 H.264, what phones and webcams record: a synth take
  at that size looped to the same length, encoded by libx264 through PyAV (OpenCV cannot
  write H.264; default preset and CRF, yuv420p), tracked with a model trained on a 426×240
  take (16:9 as well);
- track (torch): load the bundle, ``track_video`` with the default filter, write the CSV;
- track (kornia): the same, with every pass's region search on kornia's ``filter2d``
  (``RegionSearch(method="kornia")``) in place of today's ``conv2d`` and real FFTs;
- track (opencv): the same, with the score maps of every pass's region search replaced by a
  loop of ``cv2.matchTemplate`` (TM_CCOEFF_NORMED) over every frame, template and window, the
  peaks refined by the same ``subpixel_peak``; acquisition stays on the torch full-frame NCC;
- matching only: ``FaceTracker.measure`` (every pass of the windowed search) on decoded grey
  frames at the similarities of a reference run, for banks of 10 and 20 templates (subsets
  and copies of the trained ones), the trained bank, and the trained bank through kornia and
  through OpenCV,
  with torch on the threads ``track_video`` uses, and the trained bank on 2 threads;
- parts of one run: bundle load, the filter (``estimate``) and CSV writing;
- acquisition: one full-frame multi-scale search (``FaceTracker.acquire``);
- peak RSS (VmHWM) and RSS at exit of ``facetrack track`` in a subprocess on a 1-minute and a
  10-minute video, made by looping the take forwards and backwards through ``VideoSink``.

Times are medians after a warm-up; the ``cpu_s`` column is process CPU time (all threads),
less sensitive than wall time to other load on a shared machine.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import hashlib
import operator
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import av
import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from common import interleaved, markdown_table, measure, write_results  # noqa: E402

from facetrack_cli.io.video import VideoSink, VideoSource, open_video  # noqa: E402
from facetrack_cli.match import tracker as tracker_module  # noqa: E402
from facetrack_cli.match.bank import TemplateBank  # noqa: E402
from facetrack_cli.match.regions import RegionSearch  # noqa: E402
from facetrack_cli.match.tracker import GROUP, FaceTracker  # noqa: E402
from facetrack_cli.pipeline.synth import SynthOptions, synthesize  # noqa: E402
from facetrack_cli.pipeline.track import (  # noqa: E402
    TrackModel,
    TrackOptions,
    estimate,
    load_model,
    track_video,
    write_outputs,
)
from facetrack_cli.pipeline.train import save, train  # noqa: E402

THREADS = 2
CACHE = Path(__file__).resolve().parent / ".cache"
SIZES = ((320, 240), (640, 480))
#: The H.264 input (issue 14): what phones and webcams record, and the training size of its
#: model (16:9 like it), the height of the others.
H264_SIZE = (1280, 720)
H264_MODEL_SIZE = (426, 240)
SEED = 0
#: Sources whose changes make a cached model stale.
TRAIN_SOURCES = ("facetrack_cli/pipeline/train.py", "facetrack_cli/match/*.py",
                 "facetrack_cli/interp/*.py", "facetrack_cli/io/bundle.py",
                 "facetrack_cli/io/labels.py")
#: Shortest "short" memory run (s of video): the allocators take a few hundred frames to
#: settle, so shorter runs overstate the growth per frame.
MIN_SHORT_S = 10.0
#: Frames of the end-to-end runs (decode vs track): 60 s at 30 frames/s.
E2E_FRAMES = 1800
#: Frames of the end-to-end runs on FFV1, synth's lossless format: 10 s, as it decodes
#: 10–13× slower than mp4v.
FFV1_FRAMES = 300
#: Templates per region of the two banks compared for the cost of the template count.
BANKS = {
    10: {"brows": 2, "eye_l": 2, "eye_r": 2, "mouth": 3, "face": 1},
    20: {"brows": 4, "eye_l": 4, "eye_r": 4, "mouth": 6, "face": 2},
}
COMPARE = {">=": operator.ge, "<=": operator.le, "<": operator.lt}
TARGETS = {
    "track / decode speed, 1280x720 H.264": (">=", 0.9),
    "track / decode speed": (">=", 0.5),
    "torch / opencv speed (track)": (">=", 1.0),
    "kornia / torch time": ("<=", 1.0),
    "RSS long / short": ("<=", 1.1),
    "time 20 / 10 templates": ("<", 1.5),
    "time 640x480 / 320x240": ("<=", 2.5),
}


class OpenCVRegionSearch(RegionSearch):
    """A :class:`RegionSearch` whose score maps come from a loop of ``cv2.matchTemplate``.

    The windows are the torch search's own and the peaks are refined by the same
    :func:`~facetrack_cli.match.peaks.subpixel_peak`, so only the NCC engine differs.
    """

    def __init__(self, bank: TemplateBank, centres: np.ndarray, search: int,
                 canvas: tuple[int, int], method: str = "auto") -> None:
        super().__init__(bank, centres, search, canvas, method)
        self._templates = [[bank.templates[t] for t in self.order[w.start:w.start + len(w.weights)]]
                           for w in self.windows]

    def maps(self, images: np.ndarray) -> torch.Tensor:
        f = np.ascontiguousarray(images, dtype=np.float32)
        s = self.search
        out = np.empty((f.shape[0], len(self), 2 * s + 1, 2 * s + 1), np.float32)
        for win, templates in zip(self.windows, self._templates, strict=True):
            (x0, y0), (h, w) = win.origin, win.template_size
            for b in range(f.shape[0]):
                window = f[b, y0:y0 + h + 2 * s, x0:x0 + w + 2 * s]
                for j, template in enumerate(templates):
                    out[b, win.start + j] = cv2.matchTemplate(window, template,
                                                              cv2.TM_CCOEFF_NORMED)
        return torch.from_numpy(out)


class KorniaRegionSearch(RegionSearch):
    """A :class:`RegionSearch` on kornia's ``filter2d``, whatever engine it is asked for."""

    def __init__(self, bank: TemplateBank, centres: np.ndarray, search: int,
                 canvas: tuple[int, int], method: str = "auto") -> None:
        super().__init__(bank, centres, search, canvas, "kornia")


#: The region search of each pipeline engine: today's (torch: GEMMs and real FFTs), kornia's
#: filter2d, and a cv2.matchTemplate loop.
SEARCHES = {"torch": RegionSearch, "kornia": KorniaRegionSearch, "opencv": OpenCVRegionSearch}


# -- inputs ---------------------------------------------------------------------------------
def cached_take(size: tuple[int, int], duration: float) -> Path:
    """A synth take (mp4v, default timeline, one label per action) under benchmarks/.cache."""
    out = CACHE / f"take-{size[0]}x{size[1]}-{duration:g}s-mp4v-seed{SEED}"
    if not (out / "video.mp4").is_file():
        CACHE.mkdir(exist_ok=True)
        print(f"synth {out.name} ...", flush=True)
        synthesize(out, SynthOptions(seed=SEED, duration=duration, size=size, codec="mp4v",
                                     labels_per_expression=1), force=True, quiet=True)
    return out


def source_hash(patterns: tuple[str, ...]) -> str:
    """A short hash of the facetrack sources matching ``patterns`` (relative to the root)."""
    digest = hashlib.sha256()
    for pattern in patterns:
        for path in sorted(ROOT.glob(pattern)):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:10]


def cached_model(take: Path) -> Path:
    """The bundle trained on the take's labels (default options), retrained whenever the
    training, matching or bundle code changes."""
    path = CACHE / f"{take.name}-{source_hash(TRAIN_SOURCES)}.ftm"
    if not path.is_file():
        for stale in CACHE.glob(f"{take.name}-*.ftm"):
            stale.unlink()
        print(f"train {path.name} ...", flush=True)
        save(train(take / "labels", quiet=True), path)
    return path


def looped(take: Path, frames: int) -> tuple[Iterator[np.ndarray], VideoSource]:
    """``frames`` BGR frames of the take played forwards then backwards (no jumps), and the
    take's video."""
    video = open_video(take / "video.mp4")
    clip = np.concatenate([f.copy() for f, _ in video.batches(64)])
    order = np.concatenate([np.arange(len(clip)), np.arange(len(clip) - 2, 0, -1)])
    return (clip[order[i % len(order)]] for i in range(frames)), video


def cached_loop(take: Path, frames: int, codec: str = "mp4v") -> Path:
    """The take looped to ``frames`` frames (:func:`looped`), in ``codec`` (mp4v, or
    lossless FFV1 in .mkv)."""
    suffix = ".mkv" if codec == "ffv1" else ".mp4"
    path = CACHE / f"{take.name}-loop{frames}{suffix}"
    if path.is_file():
        return path
    loop, video = looped(take, frames)
    print(f"write {path.name} ...", flush=True)
    with VideoSink(path, video.fps, video.size, codec=codec) as sink:
        for frame in loop:
            sink.write(frame)
    return path


def cached_h264_loop(take: Path, frames: int) -> Path:
    """The take looped to ``frames`` frames (:func:`looped`), in H.264 by libx264 through
    PyAV (its default preset and CRF; yuv420p, as cameras write it)."""
    path = CACHE / f"{take.name}-loop{frames}-h264.mp4"
    if path.is_file():
        return path
    loop, video = looped(take, frames)
    print(f"write {path.name} ...", flush=True)
    part = path.with_suffix(".part.mp4")
    with av.open(str(part), "w") as out:
        stream = out.add_stream("libx264", rate=round(video.fps))
        stream.width, stream.height = video.size
        stream.pix_fmt = "yuv420p"
        for frame in loop:
            out.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="bgr24")))
        out.mux(stream.encode())
    part.rename(path)
    return path


# -- timing helpers ---------------------------------------------------------------------------
def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict[str, float]:
    """:func:`common.measure` plus the median process CPU time of the timed calls (s)."""
    cpu: list[float] = []

    def call() -> None:
        start = time.process_time()
        fn()
        cpu.append(time.process_time() - start)

    result = measure(call, repeats=repeats, warmup=warmup)
    result["cpu_median"] = statistics.median(cpu[warmup:])
    return result


def row(case: str, video: str, frames: int, t: dict[str, float], **more: Any) -> dict[str, Any]:
    return {"case": case, "input": video, "frames": frames, "median_s": t["median"],
            "q1_s": t["q1"], "q3_s": t["q3"], "min_s": t.get("min", ""), "cpu_s": t["cpu_median"],
            "fps": frames / t["median"], **more}


def decode(path: Path) -> int:
    n = 0
    for frames, _ in open_video(path).batches(TrackOptions().batch):
        n += len(frames)
    return n


def banks_of(model: TrackModel) -> dict[str, TemplateBank]:
    """The model's template banks by field name, in field order (their templates, concatenated,
    are the ones ``model.layout`` indexes)."""
    fields = (f.name for f in dataclasses.fields(model))
    return {name: getattr(model, name) for name in fields
            if isinstance(getattr(model, name), TemplateBank)}


def engine_trackers(engine: str) -> contextlib.AbstractContextManager[object]:
    """While active, the searches a FaceTracker builds (every pass's) are ``engine``'s
    (:data:`SEARCHES`), so that no windowed search of that pipeline uses another engine."""
    if engine == "torch":
        return contextlib.nullcontext()
    return mock.patch.object(tracker_module, "RegionSearch", SEARCHES[engine])


def tracker_for(model: TrackModel, engine: str = "torch") -> FaceTracker:
    banks: list[Any] = list(banks_of(model).values())
    with engine_trackers(engine):
        return FaceTracker(*banks, model.layout)


def track_file(path: Path, model_path: Path, csv: Path, engine: str) -> Any:
    """``facetrack track VIDEO -m MODEL -o CSV`` as the CLI runs it, minus the interpreter start."""
    model = load_model(model_path)
    with engine_trackers(engine):
        table, attrs = track_video(path, model, TrackOptions(quiet=True))
    write_outputs(table, attrs, csv, None)
    return table


def grey_frames(path: Path, model: TrackModel, count: int) -> np.ndarray:
    """The first ``count`` frames (a multiple of GROUP) as the tracker sees them."""
    video = open_video(path)
    scale = model.size[1] / video.size[1]
    out = []
    for frames, _ in video.batches(GROUP, grey=True, scale=scale):
        out.append(frames.astype(np.float32))
        if sum(len(g) for g in out) >= count:
            break
    return np.concatenate(out)[:count]


def sub_model(model: TrackModel, per_region: dict[str, int]) -> TrackModel:
    """The model with ``per_region[r]`` templates of each region r: the trained ones in order
    (neutral face first), repeated as renamed copies where a region has fewer."""
    banks = banks_of(model)
    offsets = np.cumsum([0] + [len(b) for b in banks.values()])
    new_banks: dict[str, Any] = {}
    centres: list[np.ndarray] = []
    face_template = -1
    for (key, bank), offset in zip(banks.items(), offsets, strict=False):
        names, regions, pixels = [], [], []
        for region, count in per_region.items():
            idx = [offset + i for i, r in enumerate(bank.regions) if r == region]
            if not idx:
                continue
            if model.layout.face_template in idx:
                idx.remove(model.layout.face_template)
                idx.insert(0, model.layout.face_template)
                face_template = len(centres)
            for k in range(count):
                i = idx[k % len(idx)]
                names.append(bank.names[i - offset] + ("" if k < len(idx) else f"#{k // len(idx)}"))
                regions.append(region)
                pixels.append(bank.templates[i - offset])
                centres.append(model.layout.centres[i])
        new_banks[key] = TemplateBank(names, regions, pixels)
    layout = dataclasses.replace(model.layout, centres=np.array(centres),
                                 face_template=face_template)
    return dataclasses.replace(model, layout=layout, **new_banks)


def reference_similarities(grey: np.ndarray, model: TrackModel) -> np.ndarray:
    """(N, 2, 3) similarities of a tracking run of the trained banks over ``grey``."""
    tracker = tracker_for(model)
    return np.concatenate([tracker.track(grey[i:i + GROUP]).S
                           for i in range(0, len(grey), GROUP)])


def with_threads(n: int, fn: Callable[[], object]) -> None:
    """``fn()`` with torch and OpenCV on ``n`` threads each (then back to THREADS and
    OpenCV's count), as :func:`~facetrack_cli.match.tracker.one_thread` runs matching."""
    cv2_threads = cv2.getNumThreads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    try:
        fn()
    finally:
        torch.set_num_threads(THREADS)
        cv2.setNumThreads(cv2_threads)


def measure_all(tracker: FaceTracker, grey: np.ndarray, S: np.ndarray) -> None:
    for i in range(0, len(grey), GROUP):
        tracker.measure(grey[i:i + GROUP], S[i:i + GROUP])


#: Runs ``facetrack`` (argv after the status file name) and copies /proc/self/status, with
#: the RSS at exit (VmRSS) and its peak (VmHWM), to that file as the process exits.
CHILD = """
import atexit, sys
from pathlib import Path
status = Path(sys.argv.pop(1))
atexit.register(lambda: status.write_text(Path("/proc/self/status").read_text()))
from facetrack_cli.cli.main import main
main()
"""


def track_memory(video: Path, model_path: Path, tmp: Path, *more: str) -> dict[str, float]:
    """Peak RSS and RSS at exit (MiB) and wall time (s) of
    ``facetrack track VIDEO -m MODEL -o CSV [MORE...]`` run in its own process.

    The peak is the child's own VmHWM, not ``ru_maxrss`` from ``wait4``/RUSAGE_CHILDREN:
    Linux carries the high-water mark of the forking process (this one, with its cached
    frames and models) over the child's exec, so ``ru_maxrss`` reads the parent's size.
    """
    env = {**os.environ, "OMP_NUM_THREADS": str(THREADS)}
    status = tmp / "status.txt"
    cmd = [sys.executable, "-c", CHILD, str(status), "track", str(video), "-m", str(model_path),
           "-o", str(tmp / "rss.csv"), "--force", "--quiet", *more]
    start = time.perf_counter()
    done = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          check=False)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"track failed on {video}: {done.stderr.decode()[-2000:]}")
    fields = dict(line.split(":", 1) for line in status.read_text().splitlines() if ":" in line)
    return {"peak_rss_mib": int(fields["VmHWM"].split()[0]) / 1024.0,
            "exit_rss_mib": int(fields["VmRSS"].split()[0]) / 1024.0, "wall_s": wall}


# -- main -----------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter inputs, fewer repeats")
    parser.add_argument("--rss-seconds", default="60,600",
                        help="short,long video lengths for the RSS runs (s)")
    parser.add_argument("--rss-budget", type=float, default=None,
                        help="scale both RSS lengths down (keeping their ratio) so the two runs "
                             "take about this long at the measured speed (s; default 120, "
                             "30 with --quick)")
    args = parser.parse_args()
    torch.set_num_threads(THREADS)
    duration = 2.0 if args.quick else 6.0
    repeats = 3 if args.quick else 5
    match_frames = 4 * GROUP if args.quick else 8 * GROUP
    # a minute of video (the take looped), so that the fixed costs of a run (bundle load,
    # first acquisition, filter set-up) weigh as they do on real inputs
    e2e_frames = 10 * GROUP * 4 if args.quick else E2E_FRAMES
    ffv1_frames = 4 * GROUP if args.quick else FFV1_FRAMES
    short_s, long_s = (float(v) for v in args.rss_seconds.split(","))
    budget = args.rss_budget or (30.0 if args.quick else 120.0)

    takes = {size: cached_take(size, duration) for size in SIZES}
    model_path = cached_model(takes[SIZES[0]])
    model = load_model(model_path)
    rows: list[dict[str, Any]] = []
    tables: dict[tuple[int, str], Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "states.csv"

        # decode vs track (torch, kornia, opencv), both sizes, round-robin
        def run(path: Path, key: tuple[int, str], model: Path = model_path) -> None:
            tables[key] = track_file(path, model, csv, key[1].partition(" ")[0])

        e2e: dict[str, Callable[[], object]] = {}
        frames: dict[int | str, int] = {}
        for w, h in SIZES:
            path = cached_loop(takes[(w, h)], e2e_frames)
            frames[w] = decode(path)
            e2e[f"decode {w}"] = functools.partial(decode, path)
            for engine in SEARCHES:
                e2e[f"{engine} {w}"] = functools.partial(run, path, (w, engine))
            # synth's own lossless output, where decoding costs more than matching
            path = cached_loop(takes[(w, h)], ffv1_frames, codec="ffv1")
            frames[f"{w} ffv1"] = decode(path)
            e2e[f"decode {w} ffv1"] = functools.partial(decode, path)
            e2e[f"torch {w} ffv1"] = functools.partial(run, path, (w, "torch ffv1"))
        # what phones and webcams record, with a model trained on a 16:9 take
        path = cached_h264_loop(cached_take(H264_SIZE, duration), e2e_frames)
        model_h264 = cached_model(cached_take(H264_MODEL_SIZE, duration))
        frames["h264"] = decode(path)
        e2e["decode h264"] = functools.partial(decode, path)
        e2e["torch h264"] = functools.partial(run, path, (H264_SIZE[0], "torch h264"),
                                              model_h264)
        e2e_times = interleaved(e2e, repeats)
        for w, h in SIZES:
            for case in ("decode", *SEARCHES, "decode ffv1", "torch ffv1"):
                engine, _, codec = case.partition(" ")
                key: int | str = f"{w} {codec}" if codec else w
                t = e2e_times[f"{engine} {key}"]
                rows.append(row("decode" if engine == "decode" else f"track ({engine})",
                                f"{w}x{h} {codec or 'mp4v'}", frames[key], t,
                                per_frame_ms=1e3 * t["median"] / frames[key]))
        for engine in ("decode", "torch"):
            t = e2e_times[f"{engine} h264"]
            rows.append(row("decode" if engine == "decode" else "track (torch)",
                            "{}x{} H.264".format(*H264_SIZE), frames["h264"], t,
                            per_frame_ms=1e3 * t["median"] / frames["h264"]))

        # the fixed costs of one video, from the last tracking run's table
        model_run = load_model(model_path)
        table = tables[(SIZES[0][0], "torch")]
        fps_video = open_video(takes[SIZES[0]] / "video.mp4").fps
        parts: dict[str, Callable[[], object]] = {
            "part: load_model": functools.partial(load_model, model_path),
            "part: estimate (predictive filter)": functools.partial(
                estimate, table, model_run, TrackOptions().filter, fps_video),
            "part: write CSV": functools.partial(write_outputs, table, {}, csv, None)}
        for name, t in interleaved(parts, repeats).items():
            rows.append(row(name, "320x240 table", len(table), t,
                            per_frame_ms=1e3 * t["median"] / len(table)))

        # matching only: the template count, and the NCC engine without the rest, with torch
        # on as many threads as track_video gives it (and once on THREADS)
        grey = grey_frames(takes[SIZES[0]] / "video.mp4", model, match_frames)
        S = reference_similarities(grey, model)
        n_trained = sum(len(b) for b in banks_of(model).values())
        track_threads = 1  # measure_video matches under one_thread()
        variants = {f"{k} templates": (sub_model(model, BANKS[k]), "torch") for k in BANKS}
        variants[f"trained ({n_trained})"] = (model, "torch")
        for engine in ("kornia", "opencv"):
            variants[f"trained ({n_trained}), {engine}"] = (model, engine)
        matchers: dict[str, Callable[[], object]] = {
            name: functools.partial(with_threads, track_threads, functools.partial(
                measure_all, tracker_for(v, engine), grey, S))
            for name, (v, engine) in variants.items()}
        threads_case = f"trained ({n_trained}), torch {THREADS} threads"
        matchers[threads_case] = functools.partial(
            with_threads, THREADS, functools.partial(measure_all, tracker_for(model), grey, S))
        match_times = interleaved(matchers, repeats)
        for name, t in match_times.items():
            rows.append(row(f"match only: {name}", "320x240 grey", len(grey), t,
                            per_frame_ms=1e3 * t["median"] / len(grey)))
        tracker = tracker_for(model)
        t = timed(functools.partial(with_threads, track_threads,
                                    functools.partial(tracker.acquire, grey[0])), repeats=repeats)
        rows.append(row("acquire (1 frame)", "320x240 grey", 1, t, per_frame_ms=1e3 * t["median"]))

        # memory in video length
        w0 = SIZES[0][0]
        fps_track = frames[w0] / e2e_times[f"torch {w0}"]["median"]
        scale = min(1.0, budget * fps_track / (fps_video * (short_s + long_s)))
        scale = max(scale, MIN_SHORT_S / short_s) if not args.quick else scale
        lengths = [max(GROUP, int(round(fps_video * s * scale))) for s in (short_s, long_s)]
        memory = []
        for n in lengths:
            video = cached_loop(takes[SIZES[0]], n)
            m = track_memory(video, model_path, Path(tmp))
            memory.append(m)
            rows.append({"case": "memory: facetrack track (subprocess)",
                         "input": f"{n / fps_video:g} s 320x240 mp4v", "frames": n,
                         "median_s": m["wall_s"], "fps": n / m["wall_s"],
                         "peak_rss_mib": m["peak_rss_mib"], "exit_rss_mib": m["exit_rss_mib"]})

    # the same scores and states from every engine (a check that they compute the same thing)
    a = tables[(SIZES[0][0], "torch")]
    cols = {kind: [c for c in a.columns if c.startswith(kind)] for kind in ("score.", "x.")}
    diffs = {(engine, kind): float(np.nanmax(np.abs(
        a[c].to_numpy() - tables[(SIZES[0][0], engine)][c].to_numpy())))
        for engine in ("kornia", "opencv") for kind, c in cols.items()}
    score_diff = diffs[("opencv", "score.")]

    # RSS at exit holds everything that grows with the video (the per-frame table); the
    # peak may come earlier (acquisition, imports) and hide that growth in short runs.
    peak = [m["peak_rss_mib"] for m in memory]
    at_exit = [m["exit_rss_mib"] for m in memory]
    per_frame = (at_exit[1] - at_exit[0]) / (lengths[1] - lengths[0])
    peak_at = [p + per_frame * (fps_video * s - n)
               for p, s, n in zip(peak, (short_s, long_s), lengths, strict=True)]
    w1 = SIZES[1][0]
    med = {k: v["median"] for k, v in e2e_times.items()}
    trained, kornia, opencv = (match_times[k]["median"] for k in list(variants)[2:])
    ratios = {
        f"track / decode speed, {w0}": med[f"decode {w0}"] / med[f"torch {w0}"],
        f"track / decode speed, {w1}": med[f"decode {w1}"] / med[f"torch {w1}"],
        f"track / decode speed, {w0} FFV1": med[f"decode {w0} ffv1"] / med[f"torch {w0} ffv1"],
        f"track / decode speed, {w1} FFV1": med[f"decode {w1} ffv1"] / med[f"torch {w1} ffv1"],
        "track / decode speed, {}x{} H.264".format(*H264_SIZE):
            med["decode h264"] / med["torch h264"],
        f"torch / opencv speed (track), {w0}": med[f"opencv {w0}"] / med[f"torch {w0}"],
        f"torch / opencv speed (track), {w1}": med[f"opencv {w1}"] / med[f"torch {w1}"],
        "torch / opencv speed (match only)": opencv / trained,
        f"kornia / torch time (track), {w0}": med[f"kornia {w0}"] / med[f"torch {w0}"],
        f"kornia / torch time (track), {w1}": med[f"kornia {w1}"] / med[f"torch {w1}"],
        "kornia / torch time (match only)": kornia / trained,
        f"torch {THREADS} / {track_threads} threads speed (match only)":
            trained / match_times[threads_case]["median"],
        "time 20 / 10 templates":
            match_times["20 templates"]["median"] / match_times["10 templates"]["median"],
        "time 640x480 / 320x240": med[f"torch {w1}"] / med[f"torch {w0}"],
        f"RSS long / short, peak, measured ({lengths[1]} / {lengths[0]} frames)":
            peak[1] / peak[0],
        f"RSS long / short, at exit, measured ({lengths[1]} / {lengths[0]} frames)":
            at_exit[1] / at_exit[0],
    }
    if scale < 1:  # the runs were shortened: what the requested lengths would give
        ratios[f"RSS long / short, peak, extrapolated to {long_s:g} / {short_s:g} s"] = (
            peak_at[1] / peak_at[0])
    summary = []
    for name, value in ratios.items():
        target = next((v for k, v in TARGETS.items() if name.startswith(k)), None)
        met = "" if target is None else ("yes" if COMPARE[target[0]](value, target[1]) else "NO")
        summary.append({"ratio": name, "value": value,
                        "target": "" if target is None else f"{target[0]} {target[1]}",
                        "met": met})
    notes = [
        "Targets (DESIGN.md, issue 7):", "",
        markdown_table(summary, ["ratio", "value", "target", "met"]), "",
        f"Scores of the torch and OpenCV pipelines agree within {score_diff:.2g} "
        f"(max |Δ score|, {w0}x{SIZES[0][1]} take); the kornia pipeline's scores within "
        f"{diffs[('kornia', 'score.')]:.2g} of torch's and its states X̂ (x.*) within "
        f"{diffs[('kornia', 'x.')]:.2g}.",
        f"The RSS at exit grows by {1024 * per_frame:.3g} KiB per frame between the two memory "
        "runs (when the runs had to be shortened, each run's peak is extrapolated along that "
        "slope to the requested length).",
        f"torch threads {torch.get_num_threads()} (interop {torch.get_num_interop_threads()}; "
        f"matching in track_video runs on {track_threads}, decoding in a thread of its own), "
        f"OpenCV threads {cv2.getNumThreads()}, OMP_NUM_THREADS="
        f"{os.environ.get('OMP_NUM_THREADS')}; the RSS subprocesses run with "
        f"OMP_NUM_THREADS={THREADS}.",
    ]
    write_results(
        "bench_track",
        "facetrack track: decode vs track (torch / kornia / OpenCV), templates, memory",
        rows, ["case", "input", "frames", "median_s", "q1_s", "q3_s", "min_s", "cpu_s", "fps",
               "per_frame_ms", "peak_rss_mib", "exit_rss_mib"],
        notes="\n".join(notes),
        extra={"ratios": ratios, "targets": summary, "score_max_abs_diff": score_diff,
               "kornia_max_abs_diff": {kind: diffs[("kornia", kind)] for kind in cols},
               "memory": {"frames": lengths, "peak_rss_mib": peak, "exit_rss_mib": at_exit,
                          "exit_mib_per_frame": per_frame,
                       "requested_seconds": [short_s, long_s], "scaled_by": scale},
               "settings": {"quick": args.quick, "take_seconds": duration, "repeats": repeats,
                            "torch_threads": torch.get_num_threads(),
                            "torch_threads_in_track_video": track_threads,
                            "torch_interop_threads": torch.get_num_interop_threads(),
                            "cv2_threads": cv2.getNumThreads(),
                            "banks": BANKS}})


if __name__ == "__main__":
    main()
