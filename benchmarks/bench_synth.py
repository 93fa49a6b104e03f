"""How many frames per second does ``facetrack synth`` render, and how is each frame's time
shared between FEM integration, rasterization, degradation, video encoding and the truth
row? How long does a 60 s, 30 fps, 320×240 take take?

Run from the repository root: ``.venv/bin/python benchmarks/bench_synth.py [--quick]``.
Writes ``benchmarks/results/bench_synth.{json,md}``. Nothing is cached or downloaded.

The parts: the per-frame loop of ``pipeline.synth.synthesize`` is run in one thread, one step
after the other, with a timer around each step — ``simulate_iter`` (full FEM, Newmark, 4
substeps per frame), ``render`` (supersample 2), ``degrade``, ``VideoSink.write`` (synth's
default codec, which the results record: HuffYUV, FFV1 before it) and the truth row
(``truth_row``: ``project_rois`` and the columns) — at 320×240 and 640×480, default options
(default timeline, still evenly lit head). Each size runs the loop several times after a
warm-up run; a step's figure is the median over runs of its mean time per frame. The one-off
costs of a take (face model, texture and scene, the label renders, the Newmark factorization
before frame 0) are timed too. Their sum is the cost of a take made in turn.

The whole: ``synthesize`` itself overlaps the steps — the FEM runs ahead in a process of its
own (``FemProcess``) and frames are encoded in a thread (``EncoderThread``) while the next is
rendered — so it is timed as a whole: on a short take with the FEM in its own process and in
this one (the same bytes either way), and, unless ``--quick``, on the 60 s take itself.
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
from facetrack_cli.io.video import VideoSink  # noqa: E402
from facetrack_cli.pipeline.synth import (  # noqa: E402
    VIDEO_NAMES,
    SynthOptions,
    frame_conditions,
    load_texture,
    read_photo,
    resolve_timeline,
    synthesize,
    truth_row,
    write_labels,
)
from facetrack_cli.render.camera import Camera  # noqa: E402
from facetrack_cli.render.conditions import condition_track  # noqa: E402
from facetrack_cli.render.degrade import degrade  # noqa: E402
from facetrack_cli.render.scene import FaceScene, render  # noqa: E402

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
            pose, light = frame_conditions(track, i)
            image = render(scene, state.displacement, state.gaze, pose, light, camera)
            t2 = clock()
            image = degrade(image, options.conditions.noise, options.conditions.blur, rng_noise)
            t3 = clock()
            sink.write(image)
            t4 = clock()
            truth_row(i, times[i], activations[i], state, track, scene, pose, camera)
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
        # the whole: a short take, FEM in its own process and in this one; the target take
        check = SynthOptions(duration=check_s)
        whole = {fem_process: measure(
            lambda fem_process=fem_process: synthesize(tmp / "take", check, force=True,
                                                       quiet=True, fem_process=fem_process),
            repeats=repeats, warmup=0) for fem_process in (True, False)}  # fmt: skip
        target_options = SynthOptions(duration=TARGET_SECONDS, fps=TARGET_FPS, size=TARGET_SIZE)
        target = None if args.quick else measure(
            lambda: synthesize(tmp / "take", target_options, force=True, quiet=True),
            repeats=1, warmup=0)  # fmt: skip
    fixed = sum(t["median"] for t in setup.values())
    size = TARGET_SIZE
    in_turn = steps[size]["total"]["median"]
    n_check = round(check_s * check.fps)
    n_target = round(TARGET_SECONDS * TARGET_FPS)
    where = {True: "FEM in its own process", False: "FEM in this process"}
    for fem_process, t in whole.items():
        rows.append({"size": "320x240", "part": f"synthesize, {check_s:g} s take ({n_check} "
                     f"frames), {where[fem_process]}", "seconds": t["median"], "q1_s": t["q1"],
                     "q3_s": t["q3"], "predicted_s": "" if fem_process else
                     fixed + n_check * in_turn})  # fmt: skip
    predicted = fixed + n_target * in_turn
    rows.append({"size": "320x240", "part": f"extrapolated: {TARGET_SECONDS:g} s take "
                 f"({n_target} frames), the parts in turn", "predicted_s": predicted})
    overlapped = None
    if target is not None:
        taken = target["median"]
        overlapped = (taken - whole[True]["median"]) / (n_target - n_check)
        rows.append({"size": "320x240", "part": f"synthesize, {TARGET_SECONDS:g} s take "
                     f"({n_target} frames), {where[True]}", "seconds": taken})
        rows.append({"size": "320x240", "part": f"per frame of synthesize's loop, from the "
                     f"{check_s:g} s and {TARGET_SECONDS:g} s takes", "ms_per_frame":
                     1e3 * overlapped, "frames_per_s": 1.0 / overlapped})  # fmt: skip
        verdict = f"{taken:.3g} s measured"
    else:  # an upper bound: the short take plus the frames it lacks at the in-turn cost
        taken = whole[True]["median"] + (n_target - n_check) * in_turn
        rows.append({"size": "320x240", "part": f"extrapolated: {TARGET_SECONDS:g} s take "
                     f"({n_target} frames), from the {check_s:g} s take", "predicted_s": taken})
        verdict = f"at most {taken:.3g} s (not measured with --quick)"

    summary = []
    for s in SIZES:
        st = steps[s]
        summary.append({"size": f"{s[0]}x{s[1]}", "frames/s": fps[s],
                        **{f"{k} %": 100 * st[k]["median"] / st["total"]["median"]
                           for k in STEPS}})
    ratio_640 = steps[SIZES[1]]["total"]["median"] / steps[SIZES[0]]["total"]["median"]
    notes = [
        markdown_table(summary, ["size", "frames/s", *(f"{k} %" for k in STEPS)]), "",
        f"60 s, 30 fps, 320x240 take: {verdict}; {predicted:.3g} s if its parts ran in "
        f"turn (one-off {fixed:.3g} s + {n_target} × {1e3 * in_turn:.3g} ms); goal well under "
        f"{BUDGET_S:g} s on 2 cores → {'met' if taken < BUDGET_S else 'NOT met'} "
        f"(×{taken / BUDGET_S:.2f} of the budget).",
        f"synthesize on a {check_s:g} s take: {whole[True]['median']:.3g} s with the FEM in "
        f"its own process, {whole[False]['median']:.3g} s with it in this one, "
        f"{fixed + n_check * in_turn:.3g} s from the parts in turn.",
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
        extra={"summary": summary, "fixed_s": fixed, "predicted_60s_take_in_turn_s": predicted,
               "take_60s_s": taken, "take_60s_measured": target is not None,
               "overlapped_s_per_frame": overlapped,
               "target": {"seconds": TARGET_SECONDS, "fps": TARGET_FPS, "size": TARGET_SIZE,
                          "budget_s": BUDGET_S},
               "ratio_640_over_320": ratio_640,
               "settings": {"quick": args.quick, "frames": frames, "runs": runs,
                            "repeats": repeats, "codec": base.codec,
                            "substeps": base.substeps, "torch_threads": torch.get_num_threads(),
                            "cv2_threads": cv2.getNumThreads()}})


if __name__ == "__main__":
    main()
