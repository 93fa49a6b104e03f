"""Inputs and subprocess runs shared by bench_peers and bench_real.

Both sides run as child processes, each in its own virtual environment: ``facetrack track``
with this interpreter (facetrack's venv), MediaPipe's worker with the peer venv's python
(``benchmarks/.peers-venv``, made by ``make peers-venv``). Each child is timed whole (wall
clock from spawn to exit, interpreter start and imports included) and by its CPU time
(``RUSAGE_CHILDREN`` user + system; not its peak RSS, which that call mixes up with ours).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from bench_sweep import ASTRONAUT_LANDMARKS  # noqa: F401  (re-exported for both benchmarks)

ROOT = Path(__file__).resolve().parents[2]
CACHE = ROOT / "benchmarks" / ".cache" / "peers"
PEER_VENV = ROOT / "benchmarks" / ".peers-venv"
PEER_PYTHON = PEER_VENV / "bin" / "python"
WORKER = Path(__file__).resolve().parent / "mediapipe_worker.py"


def astronaut() -> Path:
    """scikit-image's astronaut photo as a PNG in the cache (a real photographed face)."""
    from skimage import data

    path = CACHE / "astronaut.png"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))
    return path


def check_peer_venv() -> None:
    """Stop with a one-line message when the peer venv is missing."""
    if not PEER_PYTHON.exists():
        sys.exit(f"{sys.argv[0]}: error: {PEER_PYTHON}: no peer venv; run `make peers-venv`")


def _network_free() -> list[str]:
    """``unshare -n`` when it works here (root, Linux): the worker then runs with no network
    at all, which proves MediaPipe loads its models from the wheel."""
    unshare = shutil.which("unshare")
    if unshare and subprocess.run([unshare, "-n", "true"], capture_output=True).returncode == 0:
        return [unshare, "-n"]
    return []


def _timed(command: list[str], env: dict[str, str] | None = None) -> tuple[str, float, float]:
    """Run ``command``; (stdout, wall s, child CPU s). A failure stops the benchmark with the
    child's stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return done.stdout, wall, cpu


def run_mediapipe(video: Path, out: Path) -> dict[str, Any]:
    """The MediaPipe worker on ``video`` → ``out`` (.npz); its timings plus ``wall_s``,
    ``cpu_s`` and ``network`` (how the child was cut off from the network)."""
    check_peer_venv()
    prefix = _network_free()
    stdout, wall, cpu = _timed([*prefix, str(PEER_PYTHON), str(WORKER), str(video), str(out)])
    report = json.loads(stdout.strip().splitlines()[-1])
    report.update(wall_s=wall, cpu_s=cpu, network="none (unshare -n)" if prefix else "host's")
    return report


def run_facetrack(video: Path, model: Path, states: Path, *extra: str) -> dict[str, Any]:
    """``facetrack track VIDEO -m MODEL -o STATES`` in a child of facetrack's venv (this
    interpreter, with this checkout first on PYTHONPATH); ``frames``, ``wall_s``, ``cpu_s``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    command = [sys.executable, "-m", "facetrack_cli", "track", str(video), "-m", str(model),
               "-o", str(states), "--force", "--quiet", *extra]
    _, wall, cpu = _timed(command, env)
    frames = len(pd.read_csv(states, usecols=["frame"]))
    return {"frames": frames, "wall_s": wall, "cpu_s": cpu}


def synth_take(name: str, **options: Any) -> Path:
    """``CACHE/name``: a take made by facetrack's own ``synth`` (through its Python API),
    rendered only when missing (takes are deterministic)."""
    from facetrack_cli import api

    out = CACHE / name
    if not (out / "truth.csv").exists():
        print(f"  synth {name} ...", flush=True)
        api.synth(out, force=True, quiet=True, **options)
    return out


def video_of(take: Path) -> Path:
    return next(take.glob("video.*"))


def write_video(path: Path, frames: Any, fps: float, size: tuple[int, int]) -> Path:
    """BGR ``frames`` (an iterable) to an mp4v file through facetrack's VideoSink."""
    from facetrack_cli.io.video import VideoSink

    path.parent.mkdir(parents=True, exist_ok=True)
    with VideoSink(path, fps, size, codec="mp4v") as sink:
        for frame in frames:
            sink.write(frame)
    return path


def read_frames(video: Path, size: tuple[int, int] | None = None) -> list[np.ndarray]:
    """Every BGR frame of ``video`` (resized to ``size`` by area if given)."""
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        if size is not None and frame.shape[1::-1] != size:
            frame = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
        frames.append(frame)
    return frames


def apex_frames(truth: pd.DataFrame, expressions: tuple[str, ...]) -> dict[int, str]:
    """For each named expression, the frame of ``truth`` whose activations are nearest the
    library's (the apex of that action in a ``default`` timeline): frame → expression."""
    from facetrack_cli.fem.expressions import LIBRARY, activation_vector
    from facetrack_cli.fem.muscles import MUSCLE_NAMES

    A = truth[[f"a.{m}" for m in MUSCLE_NAMES]].to_numpy()
    chosen: dict[int, str] = {}
    for name in expressions:
        distance = np.abs(A - activation_vector(LIBRARY[name])).max(axis=1)
        frame = int(truth["frame"].iloc[int(np.argmin(distance))])
        if distance.min() > 0.02:
            raise ValueError(f"no apex of {name} in the take (nearest {distance.min():.3f})")
        chosen[frame] = name
    return chosen


def facetrack_cli(*args: str) -> None:
    """Run one facetrack command in a child process (like a user would); stop on failure."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    _timed([sys.executable, "-m", "facetrack_cli", *args], env)
