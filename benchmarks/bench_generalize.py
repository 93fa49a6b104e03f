"""Generalization: a model trained as the README says tracks takes that no training saw.

For each face (procedural faces 0 and 3; the astronaut photo of scikit-image, whose fringe
hides the brows; and the portrait of Grace Hopper that matplotlib ships, brows and glasses in
view), the models are trained from the labels of a still take, side by side in one run:

- ``apex``: apex renders of every facial action only, at the front view
  (``--label-mixtures 0 --label-views none``), the training facetrack had first;
- ``mixtures``: apexes and mixtures of actions at the front view (``--label-views none``);
- ``default``: ``facetrack synth``'s default labels, which add the head views (a grid of
  yaw 0/±10/±20° by pitch 0/±10°, each with its own templates and networks);
- ``take``: the default labels, and every 3rd frame of a 60 s still ``random`` training
  take (another seed; ``facetrack train TAKE_DIR``);
- ``turns``: the same, the training take turning the head (``--pose-yaw 20 --pose-pitch 10``);
- ``both``: the still take's frames, and a second take's (another seed) with head motion,
  light and noise, turning yaw ±20° and pitch ±10°;
- ``still+turns``: the same, the second take only turning, as the README trains.

Each tracks held-out takes of the same face (another seed) with the causal ``predictive``
filter: a ``random`` timeline (mixtures of actions), still and with head motion, light and
noise; a ``random`` timeline turning yaw ±20° and pitch ±10°; the default timeline, still.

    .venv/bin/python benchmarks/bench_generalize.py [--faces 0,3,photo,hopper] [--duration 20]

Takes are rendered by facetrack into ``benchmarks/.cache/generalize`` (kept between runs).
A run of some faces keeps the other faces' rows of the results it replaces, each with the
date it was measured (``measured`` in the JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import matplotlib.cbook
import numpy as np
import pandas as pd
from bench_sweep import ASTRONAUT_LANDMARKS
from common import RESULTS, cached_take, write_results
from skimage import data

from facetrack_cli.pipeline.evaluate import evaluate
from facetrack_cli.pipeline.synth import SynthOptions
from facetrack_cli.pipeline.track import (
    TrackOptions,
    estimate,
    load_model,
    measure_video,
    with_estimates,
)
from facetrack_cli.pipeline.train import save, train
from facetrack_cli.render.conditions import Conditions

CACHE = Path(__file__).resolve().parent / ".cache" / "generalize"
FACES = ("0", "3", "photo", "hopper")
#: Eye centres (the image's left, then right) and mouth centre in matplotlib's
#: ``grace_hopper.jpg`` (512×600), read off the photo.
HOPPER_LANDMARKS = (220.0, 188.0, 305.0, 185.0, 265.0, 274.0)
#: The conditions of the accuracy goal's second row.
MOTION = Conditions(pose_scale=0.10, pose_roll=10.0, pose_yaw=8.0, pose_shift=0.05,
                    light_gain=0.3, light_bias=15.0, noise=3.0)  # fmt: skip
TESTS = {
    "random, still": ("random", Conditions()),
    "random + motion, light, noise": ("random", MOTION),
    "random, yaw ±20° pitch ±10°": ("random", Conditions(pose_yaw=20.0, pose_pitch=10.0)),
    "default, still": ("default", Conditions()),
}
#: Each model's label options, as changes to synth's defaults.
MODELS: dict[str, dict[str, object]] = {
    "apex": {"label_mixtures": 0, "label_views": ()},
    "mixtures": {"label_views": ()},
    "default": {},
    "take": {},  # the default labels, and the frames of TRAINING_TAKES["take"]
    "turns": {},  # the default labels, and the frames of TRAINING_TAKES["turns"]
    "both": {},  # the default labels, and the frames of TRAINING_TAKES["both"]
    "still+turns": {},  # the default labels, and the frames of TRAINING_TAKES["still+turns"]
}
#: The training take of the ``take`` model (``synth --timeline random --duration 60``,
#: then ``train`` on its folder): every 3rd frame also trains the networks.
TRAINING_TAKE = {"seed": 11, "duration": 60.0, "timeline": "random",
                 "labels_per_expression": 1, "label_mixtures": 0, "label_views": ()}
#: The training takes of each model that has them, by cache name. ``turns``: the same take
#: turning the head (``--pose-yaw 20 --pose-pitch 10``); ``both``: the still take and a
#: second one (another seed) moving and relit as the test takes are, turning as far as the
#: turning test; ``still+turns`` (the README's training): the second take only turning.
TRAINING_TAKES: dict[str, dict[str, dict[str, object]]] = {
    "take": {"random60": TRAINING_TAKE},
    "turns": {"random60-turns": {**TRAINING_TAKE, "conditions": Conditions(
        pose_yaw=20.0, pose_pitch=10.0)}},
    "both": {"random60": TRAINING_TAKE, "random60-moving": {
        **TRAINING_TAKE, "seed": 12, "conditions": replace(MOTION, pose_yaw=20.0,
                                                           pose_pitch=10.0)}},
    "still+turns": {"random60": TRAINING_TAKE, "random60-s12-turns": {
        **TRAINING_TAKE, "seed": 12, "conditions": Conditions(pose_yaw=20.0, pose_pitch=10.0)}},
}


def _face(face: str) -> SynthOptions:
    if face == "hopper":
        path = matplotlib.cbook.get_sample_data("grace_hopper.jpg", asfileobj=False)
        return SynthOptions(texture=str(path), texture_landmarks=HOPPER_LANDMARKS)
    if face != "photo":
        return SynthOptions(face=int(face))
    path = CACHE / "astronaut.png"
    if not path.exists():
        cv2.imwrite(str(path), cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))
    return SynthOptions(texture=str(path), texture_landmarks=ASTRONAUT_LANDMARKS)


def _take(name: str, options: SynthOptions) -> Path:
    return cached_take(CACHE, name, options)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faces", default=",".join(FACES))
    parser.add_argument("--models", default=",".join(MODELS),
                        help="models to measure; the other models' rows are kept")
    parser.add_argument("--duration", type=float, default=20.0, help="test take length, s")
    parser.add_argument("--keep-models", action="store_true",
                        help="reuse model files already in the cache (when only tracking "
                        "changed since they were trained)")
    args = parser.parse_args()
    kinds = args.models.split(",")
    CACHE.mkdir(parents=True, exist_ok=True)
    rows = []
    for face in args.faces.split(","):
        base = _face(face)
        models = {}
        for kind in kinds:
            changes = MODELS[kind]
            # only the labels of the training take are used: its video can be short
            cached = "views" if kind in ("default", *TRAINING_TAKES) else kind  # a new name
            labels = _take(f"train-f{face}-{cached}", replace(
                base, seed=1, duration=0.2, **changes)) / "labels"  # type: ignore[arg-type]
            takes = [_take(f"train-f{face}-{name}", replace(base, **options))  # type: ignore[arg-type]
                     for name, options in TRAINING_TAKES.get(kind, {}).items()]
            start = time.perf_counter()
            path = CACHE / f"model-f{face}-{kind}.ftm"
            reuse = args.keep_models and path.exists()
            if not reuse:
                save(train(labels, quiet=True, takes=takes), path)
            models[kind] = (load_model(path), None if reuse else time.perf_counter() - start)
        for test, (timeline, conditions) in TESTS.items():
            take = _take(f"test-f{face}-{_slug(test)}-{int(args.duration)}", replace(
                base, seed=7, duration=args.duration, timeline=timeline, conditions=conditions,
                labels_per_expression=1, label_mixtures=0, label_views=()))  # fmt: skip
            truth = pd.read_csv(take / "truth.csv")
            for kind, (model, seconds) in models.items():
                table, fps, _ = measure_video(next(take.glob("video.*")), model,
                                              TrackOptions(quiet=True))
                states = with_estimates(table, estimate(table, model, "predictive", fps),
                                        model.muscles)
                report = evaluate(states, truth, fps=fps).to_dict()
                s = report["summary"]
                per_muscle = {name: m["r"] for name, m in report["muscles"].items()
                              if m.get("r") is not None and np.isfinite(m["r"])}
                weakest = sorted(per_muscle.items(), key=lambda item: item[1])[:3]
                rows.append({
                    "face": face, "test": test, "model": kind, "mean_r": s["mean_r"],
                    "mean_rmse": s["mean_rmse"], "median_lag_frames": s["median_lag_frames"],
                    "success_rate": s["success_rate"],
                    "weakest": ", ".join(f"{m} {r:.2f}" for m, r in weakest),
                    "train_s": seconds, "muscle_r": per_muscle,
                })  # fmt: skip
                print(f"{face:>5} {kind:<8} {test:<30} r {s['mean_r']:.3f} "
                      f"RMSE {s['mean_rmse']:.4f} | {rows[-1]['weakest']}", flush=True)
    faces = args.faces.split(",")
    earlier = RESULTS / "generalize.json"
    last = json.loads(earlier.read_text()) if earlier.exists() else {"rows": []}
    if last.get("duration", 20.0) == args.duration:  # older results: 20 s takes
        kept = [row for row in last["rows"]
                if row["face"] not in faces or row["model"] not in kinds]
        for row in kept:
            row.setdefault("measured", last["machine"]["date"])
        order = [*FACES, *faces]
        tests, names = list(TESTS), list(MODELS)
        rows = sorted(rows + kept, key=lambda row: (order.index(row["face"]),
                                                     tests.index(row["test"]),
                                                     names.index(row["model"])))
    dates = sorted({row["measured"] for row in rows if "measured" in row})
    notes = (
        "Causal `predictive` filter; r, RMSE and lag compare x̂ with the true activations "
        f"over {args.duration:.0f} s test takes (seed 7) that no training saw. `apex`: the "
        "labels' apex renders only (`--label-mixtures 0 --label-views none`); `mixtures`: "
        "apexes and mixtures at the front view (`--label-views none`); `default`: synth's "
        "default labels, with the head views; `take`: the same labels and every 3rd frame of a "
        "60 s `random` training take (seed 11; `train TAKE_DIR`); `turns`: the same, the "
        "training take turning the head (`--pose-yaw 20 --pose-pitch 10`); `both`: the "
        "still take's frames and those of a second one (seed 12) with the motion, light and "
        "noise of the test takes, turning yaw ±20° and pitch ±10° (`train take1 --take take2`); "
        "`still+turns`: the same, the second take only turning (no motion, light or noise). "
        "Per-muscle r of every row is in the JSON (`muscle_r`)."
        + (f" Faces {', '.join(faces)} with models {', '.join(kinds)} were measured in this "
           f"run; the other rows are those of the run of {', '.join(dates)}." if dates else "")
    )
    write_results("generalize", "Generalization: held-out takes, mixtures and head turns",
                  rows, ["face", "test", "model", "mean_r", "mean_rmse", "median_lag_frames",
                         "success_rate", "weakest", "train_s"], notes=notes,
                  extra={"duration": args.duration})  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
