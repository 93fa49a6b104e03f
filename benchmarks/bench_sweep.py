"""Robustness sweep: one model, trained on a still and evenly lit take, tracks takes that
vary one viewing condition at a time; accuracy and lag per condition and per filter.

This is the table that shows the paper's lag (``ctkf``) beside its removal
(``predictive``, ``smooth``) and the raw observations (``none``), under the paper's
range of head motion and lighting (±15 % distance, ±15° rotation) and beyond it.

    .venv/bin/python benchmarks/bench_sweep.py [--quick]

Takes are rendered by facetrack itself into ``benchmarks/.cache/sweep`` (kept between
runs: a take is re-rendered only when missing).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import pandas as pd
from common import cached_take, write_results
from skimage import data

from facetrack_cli.pipeline.evaluate import evaluate
from facetrack_cli.pipeline.synth import SynthOptions
from facetrack_cli.pipeline.track import (
    FILTERS,
    TrackOptions,
    estimate,
    load_model,
    measure_video,
    with_estimates,
)
from facetrack_cli.pipeline.train import save, train
from facetrack_cli.render.conditions import Conditions

CACHE = Path(__file__).resolve().parent / ".cache" / "sweep"
#: Pupils and mouth centre of skimage's astronaut photo (pixels).
ASTRONAUT_LANDMARKS = (203.0, 101.0, 245.0, 103.0, 224.0, 145.0)

#: name → (conditions, codec, photo texture?)
CONDITIONS: dict[str, tuple[Conditions, str, bool]] = {
    "still": (Conditions(), "ffv1", False),
    "scale ±15 %": (Conditions(pose_scale=0.15), "ffv1", False),
    "scale ±30 %": (Conditions(pose_scale=0.30), "ffv1", False),
    "roll ±15°": (Conditions(pose_roll=15.0), "ffv1", False),
    "roll ±30°": (Conditions(pose_roll=30.0), "ffv1", False),
    "yaw ±10°": (Conditions(pose_yaw=10.0), "ffv1", False),
    "yaw ±20°": (Conditions(pose_yaw=20.0), "ffv1", False),
    "shift ±10 %": (Conditions(pose_shift=0.10), "ffv1", False),
    "light gain ±30 %": (Conditions(light_gain=0.30), "ffv1", False),
    "light bias ±30": (Conditions(light_bias=30.0), "ffv1", False),
    "light direction ±45°": (Conditions(light_direction=45.0), "ffv1", False),
    "noise σ 4": (Conditions(noise=4.0), "ffv1", False),
    "blur σ 1.5": (Conditions(blur=1.5), "ffv1", False),
    "mp4v compression": (Conditions(), "mp4v", False),
    "combined (goal take)": (
        Conditions(
            pose_scale=0.10,
            pose_roll=10.0,
            pose_yaw=8.0,
            light_gain=0.2,
            light_bias=10.0,
            noise=2.0,
        ),
        "ffv1",
        False,
    ),
    "photo texture": (Conditions(pose_scale=0.10, pose_roll=10.0), "ffv1", True),
}
QUICK = (
    "still",
    "scale ±15 %",
    "roll ±15°",
    "yaw ±10°",
    "light gain ±30 %",
    "noise σ 4",
    "mp4v compression",
)


def _photo() -> Path:
    path = CACHE / "astronaut.png"
    if not path.exists():
        cv2.imwrite(str(path), cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))
    return path


def _take(name: str, options: SynthOptions) -> Path:
    return cached_take(CACHE, name, options)


def _model(name: str, options: SynthOptions) -> Path:
    path = CACHE / f"{name}.ftm"
    if not path.exists():
        take = _take(f"{name}-train", options)
        save(train(take / "labels", quiet=True), path)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer conditions, shorter takes")
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    duration = 10.0 if args.quick else 20.0
    base = SynthOptions(seed=1, duration=duration, timeline="default")
    photo = replace(base, texture=str(_photo()), texture_landmarks=ASTRONAUT_LANDMARKS)
    models = {False: _model("procedural", base), True: _model("photo", photo)}

    rows = []
    names = QUICK if args.quick else tuple(CONDITIONS)
    for name in names:
        conditions, codec, use_photo = CONDITIONS[name]
        options = replace(
            photo if use_photo else base,
            seed=2,
            conditions=conditions,
            codec=codec,
            labels_per_expression=1,
        )
        slug = "".join(c if c.isalnum() else "_" for c in name) + f"-{int(duration)}s"
        take = _take(slug, options)
        video = next(take.glob("video.*"))
        model = load_model(models[use_photo])
        start = time.perf_counter()
        table, fps, _ = measure_video(video, model, TrackOptions(quiet=True))
        seconds = time.perf_counter() - start
        truth = pd.read_csv(take / "truth.csv")
        for kind in FILTERS:
            states = with_estimates(table, estimate(table, model, kind, fps), model.muscles)
            summary = evaluate(states, truth, fps=fps).to_dict()["summary"]
            rows.append(
                {
                    "condition": name,
                    "filter": kind,
                    "mean_r": summary["mean_r"],
                    "mean_ccc": summary["mean_ccc"],
                    "mean_rmse": summary["mean_rmse"],
                    "median_lag_frames": summary["median_lag_frames"],
                    "success_rate": summary["success_rate"],
                    "track_fps": len(table) / seconds,
                }
            )
        best = [r for r in rows if r["condition"] == name]
        print(
            f"{name:<24} "
            + "  ".join(
                f"{r['filter']}: r {r['mean_r']:.3f} lag {r['median_lag_frames']:+.2f}"
                for r in best
            ),
            flush=True,
        )

    notes = (
        f"One model trained on the labels of a still, evenly lit {duration:.0f} s take "
        "(seed 1); each test take (seed 2, default timeline) varies one condition. "
        "The photo-texture row uses a model trained the same way on a still take of "
        "the same photo face. r, CCC and RMSE compare x̂ with the true activations; "
        "lag is in frames, positive when the estimate trails. track_fps is measurement "
        "only (decode, NCC, RBF), on this machine, in this run."
    )
    write_results(
        "sweep",
        "Robustness sweep: accuracy and lag per condition and filter",
        rows,
        [
            "condition",
            "filter",
            "mean_r",
            "mean_ccc",
            "mean_rmse",
            "median_lag_frames",
            "success_rate",
            "track_fps",
        ],
        notes=notes,
    )


if __name__ == "__main__":
    sys.exit(main())
