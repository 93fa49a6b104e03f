"""Frame shapes: the same take padded or scaled into other frames tracks as the original.

A model trained as the README says (a 60 s still ``random`` take, and the frames of a second
one turning yaw ±20° and pitch ±10°: ``train take1 --take take2``, 320×240) tracks one
held-out ``random`` take (seed 3, still) in other frames, with the factor ``track``
chooses (:mod:`facetrack_cli.pipeline.scaling`) and the causal ``predictive`` filter:

- **goals**: centre-padded (black) to 16:9, 9:16 and 8:3, and scaled ×2 and ×0.75 (area
  averaging / bilinear) and then padded to 16:9; mean r against the truth next to the
  original's, and how far ``roi.face`` is from the original's plus the padding offset;
- **face size**: the same take rendered at 640×480, tracked at fixed factors that leave the
  face 0.7–1.4 times its trained size (calibrates ``scaling.KEEP``);
- **not enlarged**: the take shrunk ×0.5 and ×0.4 into a 320×240 frame (a face smaller than
  the model's), tracked at its own pixels as ``track`` does and enlarged to the trained size.

    .venv/bin/python benchmarks/bench_shapes.py [--duration 20]

Takes and the model are made by facetrack into ``benchmarks/.cache/shapes`` (kept between
runs; the model is trained again unless ``--keep-model``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from common import cached_take, write_results

from facetrack_cli import api
from facetrack_cli.io.video import VideoSink, open_video
from facetrack_cli.pipeline.evaluate import evaluate
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.synth import SynthOptions
from facetrack_cli.pipeline.track import (
    TrackModel,
    TrackOptions,
    estimate,
    load_model,
    measure_video,
    video_scale,
    with_estimates,
)
from facetrack_cli.render.conditions import Conditions

CACHE = Path(__file__).resolve().parent / ".cache" / "shapes"
#: The README's training takes ("The training to run").
TRAIN_STILL = SynthOptions(duration=60.0, timeline="random")
TRAIN_TURNS = SynthOptions(duration=60.0, timeline="random", seed=2,
                           conditions=Conditions(pose_yaw=20.0, pose_pitch=10.0))
#: Shapes the original frame (W, H) is centre-padded to, as (width, height) from (W, H).
PADDED = {
    "16:9": lambda w, h: (_even(h * 16 / 9), h),
    "9:16": lambda w, h: (w, _even(w * 16 / 9)),
    "8:3": lambda w, h: (_even(h * 8 / 3), h),
}
#: Scales of the take, each then padded to 16:9.
SCALED = (2.0, 0.75)
#: Sizes of the face after the factor, relative to its trained size (the "face size" rows).
FACE_SIZES = (0.7, 0.8, 0.9, 1.0, 1.12, 1.25, 1.4)
#: Shrinks of the take inside a frame of its own size (the "not enlarged" rows).
SMALL = (0.5, 0.4)


def _even(x: float) -> int:
    return 2 * int(round(x / 2))


def _converted(video: Path, path: Path, convert: Callable[[np.ndarray], np.ndarray]) -> Path:
    """``path``: every frame of ``video`` converted (lossless FFV1), written once."""
    if not path.exists():
        sink = None
        with contextlib.ExitStack() as stack:
            for batch, _ in open_video(video).batches(32):
                for frame in batch:
                    out = convert(frame)
                    if sink is None:
                        sink = stack.enter_context(VideoSink(
                            path, 30.0, (out.shape[1], out.shape[0]), codec="ffv1"))
                    sink.write(out)
    return path


def _padded(frame: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """``frame`` centred on black of ``size`` (W, H), and its offset (x, y)."""
    h, w = frame.shape[:2]
    W, H = size
    x, y = (W - w) // 2, (H - h) // 2
    out = np.zeros((H, W, 3), np.uint8)
    out[y:y + h, x:x + w] = frame
    return out, (x, y)


def _scaled(frame: np.ndarray, k: float) -> np.ndarray:
    if k == 1:
        return frame
    interpolation = cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR
    return cv2.resize(frame, None, fx=k, fy=k, interpolation=interpolation)


def _track(video: Path, model: TrackModel, truth: pd.DataFrame,
           scale: FrameScale | None = None) -> tuple[pd.DataFrame, dict[str, float]]:
    """States and their summary: mean r, RMSE, success, the factor, the factor's search (s)."""
    start = time.perf_counter()
    chosen = video_scale(open_video(video), model) if scale is None else scale
    searched = time.perf_counter() - start
    table, fps, _ = measure_video(video, model, TrackOptions(quiet=True), chosen)
    states = with_estimates(table, estimate(table, model, "predictive", fps), model.muscles)
    s = evaluate(states, truth, fps=fps).to_dict()["summary"]
    return states, {"mean_r": s["mean_r"], "mean_rmse": s["mean_rmse"],
                    "success_rate": s["success_rate"], "factor": chosen.factor,
                    "face_scale": chosen.face_scale,
                    "search_s": searched if scale is None else None}


def _roi_error(states: pd.DataFrame, original: pd.DataFrame, offset: tuple[int, int]) -> float:
    """Largest |roi.face − (original's + offset)| over x, y, w, h and frames (pixels)."""
    shift = {"x": offset[0], "y": offset[1], "w": 0, "h": 0}
    return float(max(np.abs(states[f"roi.face.{c}"] - original[f"roi.face.{c}"] - d).max()
                     for c, d in shift.items()))


def _model(keep: bool) -> TrackModel:
    still = cached_take(CACHE, "train-still", TRAIN_STILL)
    turns = cached_take(CACHE, "train-turns", TRAIN_TURNS)
    path = CACHE / "model.ftm"
    if not (keep and path.exists()):
        print("  training ...", flush=True)
        api.train(still, takes=[turns], output=path, force=True)
    return load_model(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="test take length, s")
    parser.add_argument("--keep-model", action="store_true",
                        help="reuse the model in the cache (when only tracking changed)")
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    model = _model(args.keep_model)
    test = SynthOptions(seed=3, duration=args.duration, timeline="random",
                        labels_per_expression=1, label_mixtures=0, label_views=())
    take = cached_take(CACHE, f"test-{int(args.duration)}", test)
    truth = pd.read_csv(take / "truth.csv")
    video = next(take.glob("video.*"))
    w, h = open_video(video).size
    rows: list[dict[str, object]] = []

    original, summary = _track(video, model, truth)
    base = summary["mean_r"]
    rows.append({"section": "goals", "input": f"original {w}x{h}", **summary})
    cases = [(f"padded {name}", 1.0) for name in PADDED]
    cases += [(f"x{k:g}, padded 16:9", k) for k in SCALED]
    for name, k in cases:
        sw, sh = round(w * k), round(h * k)  # the size cv2.resize gives
        size = PADDED[name.split()[-1]](sw, sh)
        offset = ((size[0] - sw) // 2, (size[1] - sh) // 2)
        path = _converted(video, CACHE / f"{take.name}-{name.replace(' ', '').replace(':', 'x')}"
                          ".mkv", lambda f, k=k, size=size: _padded(_scaled(f, k), size)[0])
        states, summary = _track(path, model, truth)
        rows.append({"section": "goals", "input": f"{name} {size[0]}x{size[1]}", **summary,
                     "delta_r": summary["mean_r"] - base,
                     "roi_error_px": _roi_error(states, original, offset) if k == 1 else None})
        print(rows[-1], flush=True)

    large = cached_take(CACHE, f"test-{int(args.duration)}-640", replace(test, size=(640, 480)))
    large_video = next(large.glob("video.*"))
    for size in FACE_SIZES:  # the face of the 640x480 take is twice its trained size
        _, summary = _track(large_video, model, truth, FrameScale(size / 2))
        rows.append({"section": "face size", "input": f"640x480 take, face at {size:g}",
                     **summary, "delta_r": summary["mean_r"] - base})
        print(rows[-1], flush=True)

    for k in SMALL:
        path = _converted(video, CACHE / f"{take.name}-small{k:g}.mkv",
                          lambda f, k=k: _padded(_scaled(f, k), (w, h))[0])
        for how, scale in (("own pixels", None), ("enlarged", FrameScale(1 / k))):
            _, summary = _track(path, model, truth, scale)
            rows.append({"section": "not enlarged", "input": f"x{k:g} in {w}x{h}, {how}",
                         **summary, "delta_r": summary["mean_r"] - base})
            print(rows[-1], flush=True)

    notes = (
        f"One held-out `random` take (seed 3, {args.duration:.0f} s, still), causal "
        "`predictive`; the model trained as the README says (`train take1 --take take2`, "
        "320×240). `delta_r`: mean r minus the original's. `roi_error_px`: the largest "
        "difference of `roi.face` x, y, w, h from the original's plus the padding offset, "
        "over all frames. `factor`: what `track` resized the frames by (`face size` and "
        "`enlarged` rows: fixed); `search_s`: the time choosing it took (first frames, one "
        "thread). `face size`: the take rendered at 640×480 (its face twice the trained "
        "size) at factors that leave the face 0.7–1.4 times its trained size. `not "
        "enlarged`: the take shrunk into a frame of its own size, tracked at its own pixels "
        "(`track`: frames are not enlarged, the tracker told the face's size) or enlarged "
        "to bring the face to its trained size."
    )
    write_results("shapes", "Frame shapes: padded, scaled and small faces", rows,
                  ["section", "input", "factor", "face_scale", "mean_r", "delta_r",
                   "roi_error_px", "success_rate", "mean_rmse", "search_s"], notes=notes,
                  extra={"duration": args.duration})


if __name__ == "__main__":
    sys.exit(main())
