"""How many frames per second does ``facetrack synth`` render, and how is each frame's time
shared between FEM integration, rasterization, degradation, video encoding and the truth
row? How long would a 60 s, 30 fps, 320×240 take be?

Run from the repository root: ``.venv/bin/python benchmarks/bench_synth.py [--quick]``.
Writes ``benchmarks/results/bench_synth.{json,md}``. Nothing is cached or downloaded.

The per-frame loop of ``pipeline.synth.synthesize`` is run with a timer around each step —
``simulate_iter`` (full FEM, Newmark, 4 substeps per frame), ``render`` (supersample 2),
``degrade``, ``VideoSink.write`` (FFV1, synth's default) and ``project_rois`` plus the truth
row — at 320×240 and 640×480, default options (default timeline, still evenly lit head).
Each size runs the loop several times after a warm-up run; a step's figure is the median
over runs of its mean time per frame. The one-off costs of a take (face model, texture and
scene, the label renders, the Newmark factorization before frame 0) are timed too, and
``synthesize`` itself on a short take checks the sum of the parts. A 60 s take is
extrapolated two ways: one-off costs + 1800 × the per-frame cost, and the short take's
measured time + the per-frame cost of the frames it lacks.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import markdown_table, measure, write_results  # noqa: E402

from facetrack_cli.fem.dynamics import simulate_iter  # noqa: E402
from facetrack_cli.fem.model import FaceModel, build_face_model  # noqa: E402
from facetrack_cli.fem.muscles import MUSCLE_NAMES  # noqa: E402
from facetrack_cli.io.video import VideoSink  # noqa: E402
from facetrack_cli.pipeline.synth import (  # noqa: E402
    VIDEO_NAMES,
    SynthOptions,
    _roi_columns,
    load_texture,
    read_photo,
    resolve_timeline,
    synthesize,
    write_labels,
)
from facetrack_cli.render.camera import Camera, Pose  # noqa: E402
from facetrack_cli.render.conditions import condition_track  # noqa: E402
from facetrack_cli.render.degrade import degrade  # noqa: E402
from facetrack_cli.render.scene import FaceScene, Light, project_rois, render  # noqa: E402

THREADS = 2
SIZES = ((320, 240), (640, 480))
STEPS = ("fem", "render", "degrade", "encode", "truth")
#: The take the issue asks about (60 s, 30 fps, 320×240) and its time budget (s).
TARGET_SECONDS, TARGET_FPS, TARGET_SIZE, BUDGET_S = 60.0, 30.0, (320, 240), 60.0


def timed_loop(model: FaceModel, scene: FaceScene, options: SynthOptions, frames: int,
               out: Path, count: int | None = None) -> dict[str, float]:
    """One pass of synthesize's per-frame loop for a take of ``frames`` frames, stopped after
    ``count`` of them (default all): mean seconds per frame of each step, and ``fem_setup``,
    the one-off cost of the integrator (factorization, initial state) before frame 0."""
    count = frames if count is None else count
    seeds = np.random.SeedSequence(options.seed).spawn(4)  # as synthesize spawns them
    rng_timeline, rng_conditions, rng_noise, _ = (np.random.default_rng(s) for s in seeds)
    duration = frames / options.fps
    times = np.arange(frames) / options.fps
    activations = resolve_timeline(options.timeline, duration, rng_timeline).activations(times)
    track = condition_track(options.conditions, times, rng_conditions)
    camera = Camera(*options.size)
    spent = dict.fromkeys(STEPS, 0.0)
    clock = time.perf_counter
    with VideoSink(out, options.fps, options.size, codec=options.codec) as sink:
        states = simulate_iter(model, activations, 1.0 / options.fps, substeps=options.substeps)
        start = clock()
        first = next(states)  # builds and factorizes the Newmark integrator: once per take
        fem_setup = clock() - start
        for i in range(count):
            t0 = clock()
            state = first if i == 0 else next(states)
            t1 = clock()
            pose = Pose(scale=track.scale[i], roll=track.roll[i], yaw=track.yaw[i],
                        pitch=track.pitch[i], tx=track.tx[i], ty=track.ty[i])
            light = Light(gain=track.gain[i], bias=track.bias[i], azimuth_deg=track.azimuth[i])
            image = render(scene, state.displacement, state.gaze, pose, light, camera)
            t2 = clock()
            image = degrade(image, options.conditions.noise, options.conditions.blur, rng_noise)
            t3 = clock()
            sink.write(image)
            t4 = clock()
            row: dict[str, float] = {"frame": i, "timestamp": times[i]}
            row.update({f"a.{m}": v for m, v in zip(MUSCLE_NAMES, activations[i], strict=True)})
            row.update({f"q.{m}": v for m, v in zip(MUSCLE_NAMES, state.q, strict=True)})
            row.update({k: float(v[i]) for k, v in track.columns().items()})
            row.update(_roi_columns(project_rois(scene, state.displacement, state.gaze, pose,
                                                 camera)))
            t5 = clock()
            for step, seconds in zip(STEPS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4),
                                     strict=True):
                spent[step] += seconds
    # frame 0 is the rest state (no time step): the FEM's cost per frame is over the others
    per_frame = {step: seconds / (max(count - 1, 1) if step == "fem" else count)
                 for step, seconds in spent.items()}
    return {**per_frame, "fem_setup": fem_setup}


def per_frame(model: FaceModel, scene: FaceScene, sizes: tuple[tuple[int, int], ...],
              frames: int, runs: int, tmp: Path) -> dict[tuple[int, int], dict[str, Any]]:
    """Per size, median and quartiles over ``runs`` passes of each step's s/frame.

    The sizes take turns pass by pass (after one warm-up pass each) so that the load of
    this shared machine, which drifts, weighs on every size alike.
    """
    passes: dict[tuple[int, int], list[dict[str, float]]] = {size: [] for size in sizes}
    for r in range(runs + 1):
        for size in sizes:
            options = SynthOptions(size=size)
            video = tmp / VIDEO_NAMES[options.codec]
            result = timed_loop(model, scene, options, frames, video,
                                count=frames if r else max(4, frames // 4))
            if r:
                passes[size].append(result)
    out: dict[tuple[int, int], dict[str, Any]] = {}
    for size, results in passes.items():
        out[size] = {}
        for step in (*STEPS, "total", "fem_setup"):
            values = [sum(p[k] for k in STEPS) if step == "total" else p[step] for p in results]
            q = statistics.quantiles(values, n=4) if len(values) >= 2 else [values[0]] * 3
            out[size][step] = {"median": statistics.median(values), "q1": q[0], "q3": q[2]}
    return out


def one_off(options: SynthOptions, repeats: int, tmp: Path
            ) -> tuple[dict[str, dict[str, float]], FaceModel, FaceScene]:
    """Times of the per-take setup: face model, texture + scene, label renders."""
    model = build_face_model(resolution=options.mesh_resolution)
    seeds = np.random.SeedSequence(options.seed).spawn(4)

    def texture_and_scene() -> FaceScene:
        texture = load_texture(read_photo(options), model, np.random.default_rng(options.face))
        return FaceScene.from_mesh(model.mesh, texture, seed=options.face)

    scene = texture_and_scene()
    camera = Camera(*options.size)
    count = [0]

    def labels() -> None:
        count[0] += 1
        write_labels(tmp / f"labels{count[0]}", model, scene, camera, options,
                     np.random.default_rng(seeds[3]), quiet=True)

    parts: dict[str, Callable[[], object]] = {
        "face model (build_face_model)": lambda: build_face_model(options.mesh_resolution),
        "texture + scene": texture_and_scene,
        f"labels ({options.labels_per_expression} per action)": labels,
    }
    return ({name: measure(fn, repeats=repeats, warmup=0) for name, fn in parts.items()},
            model, scene)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    args = parser.parse_args()
    torch.set_num_threads(THREADS)
    frames = 16 if args.quick else 60
    runs = 3 if args.quick else 5
    repeats = 1 if args.quick else 3
    check_s = 1.0 if args.quick else 2.0
    rows: list[dict[str, Any]] = []
    fps: dict[tuple[int, int], float] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        base = SynthOptions()
        setup, model, scene = one_off(base, repeats, tmp)
        steps = per_frame(model, scene, SIZES, frames, runs, tmp)
        setup["FEM integrator (factorization)"] = steps[TARGET_SIZE]["fem_setup"]
        for size in SIZES:
            total = steps[size]["total"]["median"]
            fps[size] = 1.0 / total
            for step in (*STEPS, "total"):
                t = steps[size][step]
                rows.append({"size": f"{size[0]}x{size[1]}", "part": step,
                             "ms_per_frame": 1e3 * t["median"], "q1_ms": 1e3 * t["q1"],
                             "q3_ms": 1e3 * t["q3"], "share": t["median"] / total,
                             "frames_per_s": 1.0 / t["median"] if step == "total" else ""})
        for name, t in setup.items():
            rows.append({"size": "320x240", "part": f"per take: {name}",
                         "ms_per_frame": "", "q1_ms": "", "q3_ms": "",
                         "seconds": t["median"], "q1_s": t["q1"], "q3_s": t["q3"]})
        # the parts against the whole, on a short take
        check = SynthOptions(duration=check_s)
        whole = measure(lambda: synthesize(tmp / "take", check, force=True, quiet=True),
                        repeats=repeats, warmup=0)
    fixed = sum(t["median"] for t in setup.values())
    size = TARGET_SIZE
    n_check = round(check_s * check.fps)
    predicted_check = fixed + n_check * steps[size]["total"]["median"]
    rows.append({"size": "320x240", "part": f"synthesize, {check_s:g} s take ({n_check} frames)",
                 "seconds": whole["median"], "q1_s": whole["q1"], "q3_s": whole["q3"],
                 "predicted_s": predicted_check})
    n_target = round(TARGET_SECONDS * TARGET_FPS)
    predicted = fixed + n_target * steps[size]["total"]["median"]
    from_take = whole["median"] + (n_target - n_check) * steps[size]["total"]["median"]
    rows.append({"size": "320x240", "part": f"extrapolated: {TARGET_SECONDS:g} s take "
                 f"({n_target} frames), from the parts", "predicted_s": predicted})
    rows.append({"size": "320x240", "part": f"extrapolated: {TARGET_SECONDS:g} s take "
                 f"({n_target} frames), from the {check_s:g} s take", "predicted_s": from_take})

    summary = []
    for s in SIZES:
        st = steps[s]
        summary.append({"size": f"{s[0]}x{s[1]}", "frames/s": fps[s],
                        **{f"{k} %": 100 * st[k]["median"] / st["total"]["median"]
                           for k in STEPS}})
    ratio_640 = steps[SIZES[1]]["total"]["median"] / steps[SIZES[0]]["total"]["median"]
    notes = [
        markdown_table(summary, ["size", "frames/s", *(f"{k} %" for k in STEPS)]), "",
        f"60 s, 30 fps, 320x240 take: {predicted:.3g} s predicted from the parts (one-off "
        f"{fixed:.3g} s + {n_target} × {1e3 * steps[size]['total']['median']:.3g} ms), "
        f"{from_take:.3g} s from the {check_s:g} s take; goal well under {BUDGET_S:g} s on "
        f"2 cores → {'met' if max(predicted, from_take) < BUDGET_S else 'NOT met'} "
        f"(×{max(predicted, from_take) / BUDGET_S:.2f} of the budget).",
        f"synthesize on a {check_s:g} s take: {whole['median']:.3g} s measured vs "
        f"{predicted_check:.3g} s from the parts (the rest is truth.csv, meta.json and the "
        "atomic folder).",
        f"Per-frame time 640x480 / 320x240: ×{ratio_640:.2f}.",
        f"torch threads {torch.get_num_threads()}, OpenCV threads {cv2.getNumThreads()}; "
        f"per-frame figures are medians of {runs} passes of {frames} frames after a warm-up; "
        f"per-take figures medians of {repeats}.",
    ]
    write_results(
        "bench_synth", "facetrack synth: frames per second and where a frame's time goes",
        rows, ["size", "part", "ms_per_frame", "q1_ms", "q3_ms", "share", "frames_per_s",
               "seconds", "q1_s", "q3_s", "predicted_s"],
        notes="\n".join(notes),
        extra={"summary": summary, "fixed_s": fixed, "predicted_60s_take_s": predicted,
               "predicted_60s_take_from_short_take_s": from_take,
               "target": {"seconds": TARGET_SECONDS, "fps": TARGET_FPS, "size": TARGET_SIZE,
                          "budget_s": BUDGET_S},
               "ratio_640_over_320": ratio_640,
               "settings": {"quick": args.quick, "frames": frames, "runs": runs,
                            "repeats": repeats, "codec": base.codec,
                            "substeps": base.substeps, "torch_threads": torch.get_num_threads(),
                            "cv2_threads": cv2.getNumThreads()}})


if __name__ == "__main__":
    main()
