"""Speed against a peer: MediaPipe FaceMesh vs ``facetrack track`` on the same 640×480 video.

Issue 14's goal: facetrack ≥ 10× MediaPipe FaceMesh's frames/s on the same 640×480 video in
the same run. The video: a ``facetrack synth`` take with scikit-image's astronaut photo as
the face texture (so MediaPipe finds a real-looking face), ``random`` timeline, mp4v, looped
forwards and backwards to 60 s (10 s with ``--quick``). facetrack tracks it with a model
trained on synth's default labels of the same photo face at 320×240 (``track`` works at the
model's scale whatever the video's size).

Both run as child processes, each in its own venv (facetrack's, and ``benchmarks/.peers-venv``
for MediaPipe 0.10.21: ``make peers-venv``), taking turns, ``--repeats`` times each:

- **whole process**: frames / wall time from spawn to exit (interpreter, imports, model
  load, decoding, writing the output all included): the headline ratio;
- **per frame**: the marginal cost of a frame, (wall of the full video − wall of its first
  sixth) / (frames − frames of the sixth), which removes every fixed cost alike for both;
  and MediaPipe's own ``FaceMesh.process`` time per frame (decoding excluded), from the
  worker.

    .venv/bin/python benchmarks/bench_peers.py [--quick] [--repeats 3] [--seconds 600]

``--seconds`` sets the video's length (default 60 s): a run of another length writes
``results/peers-<seconds>s.{json,md}`` and leaves the 60 s results as they are. Issue 29's
goals: per frame (marginal) ≥ 5×, and whole process over a 10-minute video ≥ 4×.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from common import write_results
from peers.runs import (
    ASTRONAUT_LANDMARKS,
    CACHE,
    astronaut,
    check_peer_venv,
    read_frames,
    run_facetrack,
    run_mediapipe,
    synth_take,
    video_of,
    write_video,
)

SIZE = (640, 480)


def load() -> str:
    """``uptime``'s load averages (the machine is shared)."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def looped(take: Path, frames: int, name: str) -> Path:
    """The take's video played forwards then backwards (no jumps) to ``frames`` frames."""
    path = CACHE / name
    if not path.exists():
        clip = read_frames(video_of(take))
        order = [*range(len(clip)), *range(len(clip) - 2, 0, -1)]
        write_video(path, (clip[order[i % len(order)]] for i in range(frames)), 30.0, SIZE)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s video, one repeat")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--seconds", type=int, default=None,
                        help="the video's length (default 60, --quick 10)")
    args = parser.parse_args()
    if args.seconds is not None and args.seconds < 6:
        parser.error("--seconds: at least 6 (its first sixth is timed too)")
    check_peer_venv()
    repeats = args.repeats or (1 if args.quick else 3)
    seconds = args.seconds or (10 if args.quick else 60)
    photo = dict(texture=str(astronaut()), texture_landmarks=ASTRONAUT_LANDMARKS)
    take = synth_take("speed-640x480-random-4s", duration=4.0, size=SIZE, seed=7,
                      timeline="random", codec="mp4v", labels_per_expression=1,
                      label_mixtures=0, **photo)  # fmt: skip
    labels = synth_take("train-320x240-photo", duration=0.2, seed=1, **photo) / "labels"
    frames = int(seconds * 30)
    long_video = looped(take, frames, f"speed-640x480-loop{frames}.mp4")
    short_video = looped(take, frames // 6, f"speed-640x480-loop{frames // 6}.mp4")
    load_before = load()
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in
                                             ("facetrack", "mediapipe", "facetrack short",
                                              "mediapipe short")}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        from facetrack_cli import api

        print("  train the photo face's model ...", flush=True)
        model = tmp / "photo.ftm"
        api.train(labels, output=model)
        for r in range(repeats):
            for name, video in (("", long_video), (" short", short_video)):
                runs["facetrack" + name].append(run_facetrack(video, model, tmp / "s.csv"))
                runs["mediapipe" + name].append(run_mediapipe(video, tmp / "m.npz"))
            print(f"  round {r + 1}/{repeats}: facetrack {runs['facetrack'][-1]['wall_s']:.2f}"
                  f" s, mediapipe {runs['mediapipe'][-1]['wall_s']:.2f} s", flush=True)
    load_after = load()

    def med(name: str, key: str) -> float:
        return statistics.median(run[key] for run in runs[name])

    rows = []
    fps: dict[str, float] = {}
    for peer in ("facetrack", "mediapipe"):
        n_long, n_short = runs[peer][0]["frames"], runs[peer + " short"][0]["frames"]
        whole = n_long / med(peer, "wall_s")
        marginal = (med(peer, "wall_s") - med(peer + " short", "wall_s")) / (n_long - n_short)
        fps[peer] = whole
        row = {"peer": peer, "frames": n_long, "wall_s": med(peer, "wall_s"),
               "cpu_s": med(peer, "cpu_s"), "fps_whole_process": whole,
               "ms_per_frame_marginal": 1e3 * marginal,
               "fixed_s": med(peer, "wall_s") - n_long * marginal}
        if peer == "mediapipe":
            row["ms_per_frame_process_call"] = 1e3 * med(peer, "process_s") / n_long
            row["found"] = runs[peer][0]["found"] / n_long
        rows.append(row)
    ratio = fps["facetrack"] / fps["mediapipe"]
    ratio_marginal = rows[1]["ms_per_frame_marginal"] / rows[0]["ms_per_frame_marginal"]
    ratio_cpu = rows[1]["cpu_s"] / rows[0]["cpu_s"]
    worker = runs["mediapipe"][0]
    notes = (
        f"Same 640×480 mp4v video ({frames} frames, astronaut photo face), both as child "
        f"processes taking turns, median of {repeats}. **facetrack / MediaPipe frames/s, whole "
        f"process: {ratio:.2f}×** (goal ≥ 4× over 10 minutes); per frame (marginal): "
        f"{ratio_marginal:.2f}× (goal ≥ 5×); "
        f"by CPU time of the whole process: {ratio_cpu:.2f}×. "
        f"MediaPipe {worker['mediapipe']} (legacy `solutions.face_mesh`, video mode, one face; "
        f"numpy {worker['numpy']}, OpenCV {worker['opencv']}) ran with network: "
        f"{worker['network']}; it found a face in {100 * rows[1]['found']:.1f} % of frames. "
        f"`cpu_s` is the child's user + system time (MediaPipe's graph runs threads of its "
        f"own). Load before: `{load_before}`; after: `{load_after}`."
    )
    write_results(
        "peers" if seconds == 60 else f"peers-{seconds}s",
        f"Speed against MediaPipe FaceMesh (640×480, {seconds} s)", rows,
        ["peer", "frames", "wall_s", "cpu_s", "fps_whole_process", "ms_per_frame_marginal",
         "fixed_s", "ms_per_frame_process_call", "found"],
        notes=notes,
        extra={"mediapipe_fps_640x480": fps["mediapipe"],
               "facetrack_fps_640x480": fps["facetrack"],
               "ratio_facetrack_over_mediapipe": ratio,
               "ratio_marginal_per_frame": ratio_marginal, "ratio_cpu_time": ratio_cpu,
               "goal_ratio_whole_process_10min": 4.0, "goal_ratio_marginal": 5.0,
               "video": {"size": list(SIZE), "frames": frames, "codec": "mp4v",
                         "source": "facetrack synth, astronaut texture, random timeline"},
               "mediapipe": {k: worker[k] for k in ("mediapipe", "numpy", "opencv",
                                                    "network")},
               "load": {"before": load_before, "after": load_after},
               "runs": runs})  # fmt: skip


if __name__ == "__main__":
    main()
