"""``pipeline.synth``'s second process and thread: the FEM integrated in a process of its own
(``FemProcess``) changes no byte of a take, and its failures surface here with nothing written
and no process left behind; the encoder thread writes every frame in order and passes its
errors on.

Takes use the coarse mesh and 64×48 frames, as in ``test_synth.py``.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import facetrack_cli.pipeline.synth as synth_pipeline
from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.model import FaceModel, build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.video import open_video
from facetrack_cli.pipeline.synth import EncoderThread, FemProcess, SynthOptions, synthesize

OPTIONS = SynthOptions(seed=2, duration=0.5, size=(64, 48), labels_per_expression=1,
                       label_mixtures=3, mesh_resolution=0.5, label_views=())  # fmt: skip


def decoded(video: Path) -> np.ndarray:
    """Every frame of a take's video, (N, H, W, 3) uint8."""
    return np.concatenate([frames.copy() for frames, _ in open_video(video).batches(64)])


def test_a_take_is_the_same_whichever_process_integrates_its_fem(tmp_path: Path) -> None:
    takes = {}
    for fem_process in (True, False):
        out = tmp_path / f"fem_process_{fem_process}"
        synthesize(out, OPTIONS, quiet=True, fem_process=fem_process)
        takes[fem_process] = out
    ours, theirs = takes[True], takes[False]
    files = sorted(p.relative_to(ours) for p in ours.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(theirs) for p in theirs.rglob("*") if p.is_file())
    for name in files:
        assert (ours / name).read_bytes() == (theirs / name).read_bytes(), name
    video = decoded(ours / "video.mkv")
    assert video.shape == (15, 48, 64, 3)
    np.testing.assert_array_equal(video, decoded(theirs / "video.mkv"))


@pytest.mark.parametrize("frames", [synth_pipeline.FEM_HERE_FRAMES,
                                    synth_pipeline.FEM_HERE_FRAMES + 1])
def test_by_default_only_a_longer_take_integrates_in_a_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, frames: int
) -> None:
    started = []

    class Recorded(FemProcess):
        def __enter__(self) -> FemProcess:
            started.append(self)
            return super().__enter__()

    monkeypatch.setattr(synth_pipeline, "FemProcess", Recorded)
    options = dataclasses.replace(OPTIONS, duration=frames / OPTIONS.fps, label_mixtures=0)
    synthesize(tmp_path / "take", options, quiet=True)
    assert len(pd.read_csv(tmp_path / "take" / "truth.csv")) == frames
    assert len(started) == (frames > synth_pipeline.FEM_HERE_FRAMES)


def test_the_fem_process_yields_simulate_iters_frames() -> None:
    model = build_face_model(resolution=0.5)
    rng = np.random.default_rng(0)
    activations = np.clip(rng.uniform(-0.2, 1.0, (6, len(MUSCLE_NAMES))), 0.0, 1.0)
    here = list(synth_pipeline.simulate_iter(model, activations, 1 / 30, substeps=2))
    with FemProcess(model, activations, 1 / 30, substeps=2) as fem:
        there = list(fem)
    assert [f.index for f in there] == list(range(6))
    for a, b in zip(here, there, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.displacement, b.displacement)
        assert a.gaze == b.gaze
    assert multiprocessing.active_children() == []


def test_an_error_in_the_fem_process_is_raised_here_and_nothing_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = build_face_model

    def broken(resolution: float = 1.0) -> FaceModel:
        model = real(resolution=resolution)
        return dataclasses.replace(model, basis=model.basis[:, :-1])

    monkeypatch.setattr(synth_pipeline, "build_face_model", broken)
    with pytest.raises(ValueError, match="one column per load muscle") as caught:
        synthesize(tmp_path / "take", OPTIONS, quiet=True, fem_process=True)
    assert "simulate_iter" in str(caught.value.__cause__)  # the FEM process's traceback
    assert list(tmp_path.iterdir()) == []
    assert multiprocessing.active_children() == []


class _Fatal:
    """Kills the process that unpickles it, as a crash of the FEM process would."""

    def __reduce__(self) -> tuple[Any, ...]:
        return os._exit, (3,)


def test_a_fem_process_that_dies_raises_a_facetrack_error() -> None:
    fem = FemProcess(_Fatal(), np.zeros((2, len(MUSCLE_NAMES))), 1 / 30, 1)  # type: ignore[arg-type]
    with pytest.raises(FacetrackError, match=r"ended unexpectedly \(exit code 3\)"), fem:
        list(fem)
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("error", [RuntimeError("renderer crashed"), KeyboardInterrupt()])
def test_a_failure_here_ends_the_fem_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: BaseException
) -> None:
    def failing(*args: Any, **kwargs: Any) -> np.ndarray:
        raise error

    monkeypatch.setattr(synth_pipeline, "render", failing)
    with pytest.raises(type(error)):
        synthesize(tmp_path / "take", dataclasses.replace(OPTIONS, duration=20.0), quiet=True)
    assert list(tmp_path.iterdir()) == []
    assert multiprocessing.active_children() == []


class _Sink:
    """Records the frames written to it; fails at frame ``fail_at``."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.frames: list[np.ndarray] = []
        self.fail_at = fail_at

    def write(self, frame: np.ndarray) -> None:
        if len(self.frames) == self.fail_at:
            raise OSError("disk full")
        self.frames.append(frame)


def test_the_encoder_thread_writes_every_frame_in_order() -> None:
    frames = [np.full((4, 6, 3), k, np.uint8) for k in range(50)]
    sink = _Sink()
    with EncoderThread(sink) as encoder:  # type: ignore[arg-type]
        for frame in frames:
            encoder.write(frame)
    assert [int(f[0, 0, 0]) for f in sink.frames] == list(range(50))


def test_an_error_of_the_encoder_thread_is_raised_here() -> None:
    sink = _Sink(fail_at=3)
    with pytest.raises(OSError, match="disk full"), EncoderThread(sink) as encoder:  # type: ignore[arg-type]
        for k in range(50):
            encoder.write(np.full((4, 6, 3), k, np.uint8))
    assert len(sink.frames) == 3


ORPHAN = """
import multiprocessing, os
import numpy as np
from facetrack_cli.fem.model import build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.pipeline.synth import FemProcess
if __name__ == "__main__":
    fem = FemProcess(build_face_model(resolution=0.5), np.zeros((10000, len(MUSCLE_NAMES))),
                     1 / 30, 1).__enter__()
    if {first_frame}:
        next(iter(fem))
    print(multiprocessing.active_children()[0].pid, flush=True)
    os._exit(0)  # dies as a killed parent does: no clean-up at all
"""


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("first_frame", [False, True], ids=["at-once", "after-a-frame"])
def test_the_fem_process_ends_when_its_parent_dies(first_frame: bool) -> None:
    script = ORPHAN.replace("{first_frame}", str(first_frame))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, check=True)  # fmt: skip
    pid = int(done.stdout.split()[-1])
    deadline = time.monotonic() + 30
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _running(pid)
