"""``pipeline.synth``: the truth is the timeline and the full FEM response; failures leave nothing.

Takes here use the coarse mesh (``mesh_resolution=0.5``) and 64×48 frames: the subject is the
ground truth, not the pictures.
"""

from __future__ import annotations

import json
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.signal import lsim

import facetrack_cli.pipeline.synth as synth_pipeline
from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.fem.expressions import BUILTIN_TIMELINES, load_timeline
from facetrack_cli.fem.model import build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.video import VideoSink, open_video
from facetrack_cli.pipeline.synth import SynthOptions, resolve_timeline, synthesize
from facetrack_cli.render.conditions import Conditions

A = [f"a.{m}" for m in MUSCLE_NAMES]
Q = [f"q.{m}" for m in MUSCLE_NAMES]
#: The jaw opens in 0.2 s and holds; then a left smile rises in 0.4 s and holds.
TIMELINE = """time,a.jaw_open,a.zygomatic_major_l
0,0,0
0.2,1,0
0.6,1,0.8
1.2,1,0.8
"""


def small(timeline: str, duration: float = 1.2) -> SynthOptions:
    return SynthOptions(
        seed=1, duration=duration, size=(64, 48), timeline=timeline, labels_per_expression=1,
        label_mixtures=3, mesh_resolution=0.5, label_views=(),
    )  # fmt: skip


@pytest.fixture(scope="module")
def timeline_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("timeline") / "jaw_then_smile.csv"
    path.write_text(TIMELINE)
    return path


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory, timeline_file: Path) -> Path:
    out = tmp_path_factory.mktemp("take") / "take"
    result = synthesize(out, small(str(timeline_file)), quiet=True)
    assert result.frames == 36 and result.video == out / "video.mkv"
    return out


def test_truth_activations_are_the_timeline_files(take: Path, timeline_file: Path) -> None:
    truth = pd.read_csv(take / "truth.csv")
    expected = load_timeline(timeline_file).activations(truth["timestamp"].to_numpy())
    np.testing.assert_allclose(truth[A].to_numpy(), expected, atol=1e-8)
    moving = {c for c in A if truth[c].max() > 0}
    assert moving == {"a.jaw_open", "a.zygomatic_major_l"}


def test_truth_q_is_the_full_fem_response(take: Path) -> None:
    truth = pd.read_csv(take / "truth.csv")
    a, q = truth[A].to_numpy(), truth[Q].to_numpy()
    jaw = MUSCLE_NAMES.index("jaw_open")
    np.testing.assert_allclose(q[0], 0.0, atol=1e-9)  # from rest
    assert q[3, jaw] < a[3, jaw]  # the skin lags its load while the jaw opens
    np.testing.assert_allclose(q[-1], a[-1], atol=5e-3)  # and settles: static gain I

    # Oracle: the reduced model M_r q̈ + D_r q̇ + K_r q = B_r a(t) with a(t) linear between
    # frames, solved exactly by scipy.signal.lsim. The truth comes from the full FEM, so it
    # stays close to that but is not it.
    reduced = build_face_model(resolution=0.5).reduced
    k = len(MUSCLE_NAMES)
    M_inv = np.linalg.inv(reduced.M_r)
    state = np.block([[np.zeros((k, k)), np.eye(k)], [-M_inv @ reduced.K_r, -M_inv @ reduced.D_r]])
    gain = np.vstack([np.zeros((k, k)), M_inv @ reduced.B_r])
    output = np.hstack([np.eye(k), np.zeros((k, k))])
    _, q_reduced, _ = lsim((state, gain, output, np.zeros((k, k))), a, truth["timestamp"])
    gap = np.abs(q - q_reduced).max()
    assert 1e-3 < gap < 0.1, gap


def test_the_video_holds_the_rendered_frames_and_their_grey(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, timeline_file: Path
) -> None:
    """The frames given to the encoder (rendered, with sensor noise) come back from the
    take's HuffYUV video byte for byte; the grey frames tracking reads are OpenCV's
    ``COLOR_BGR2GRAY`` of them; the same options give the same bytes."""
    written: list[np.ndarray] = []

    class RecordingSink(VideoSink):
        def write(self, frame: np.ndarray) -> None:
            written.append(frame.copy())
            super().write(frame)

    monkeypatch.setattr(synth_pipeline, "VideoSink", RecordingSink)
    options = replace(small(str(timeline_file), duration=0.4), conditions=Conditions(noise=3.0))
    video = synthesize(tmp_path / "a", options, quiet=True).video
    with av.open(str(video)) as container:
        assert container.streams.video[0].codec_context.name == "huffyuv"
    rendered = np.stack(written)
    assert len(rendered) == 12 and rendered.std() > 10  # a face with sensor noise
    source = open_video(video)
    colour = np.concatenate([b.copy() for b, _ in source.batches(5)])
    grey = np.concatenate([b.copy() for b, _ in source.batches(5, grey=True)])
    np.testing.assert_array_equal(colour, rendered)
    np.testing.assert_array_equal(grey, [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in rendered])
    again = synthesize(tmp_path / "b", options, quiet=True).video
    assert again.read_bytes() == video.read_bytes()


def test_meta_holds_every_option(take: Path) -> None:
    meta = json.loads((take / "meta.json").read_text())
    options = meta["options"]
    assert set(options) == {f.name for f in fields(SynthOptions)}
    assert options["mesh_resolution"] == 0.5 and options["size"] == [64, 48]
    assert meta["frames"] == 36
    assert meta["mesh"]["nodes"] == build_face_model(resolution=0.5).mesh.nodes.shape[0]


@pytest.mark.parametrize("error", [RuntimeError("renderer crashed"), KeyboardInterrupt()])
def test_a_failure_mid_take_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, timeline_file: Path, error: BaseException
) -> None:
    real = synth_pipeline.render
    calls = 0

    def failing(*args: Any, **kwargs: Any) -> np.ndarray:
        nonlocal calls
        calls += 1
        if calls > 3:
            raise error
        return real(*args, **kwargs)

    monkeypatch.setattr(synth_pipeline, "render", failing)
    out = tmp_path / "take"
    with pytest.raises(type(error)):
        synthesize(out, small(str(timeline_file)), quiet=True)
    assert calls == 4
    assert list(tmp_path.iterdir()) == []


def test_a_failure_with_force_keeps_the_old_take(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, timeline_file: Path
) -> None:
    out = tmp_path / "take"
    out.mkdir()
    (out / "truth.csv").write_text("the previous take\n")

    def failing(*args: Any, **kwargs: Any) -> np.ndarray:
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(synth_pipeline, "render", failing)
    with pytest.raises(RuntimeError):
        synthesize(out, small(str(timeline_file)), force=True, quiet=True)
    assert [p.name for p in tmp_path.iterdir()] == ["take"]
    assert (out / "truth.csv").read_text() == "the previous take\n"


@pytest.mark.parametrize("name", BUILTIN_TIMELINES)
@pytest.mark.parametrize("duration", [1.0, 20.0])
def test_builtin_timelines_stay_in_range(name: str, duration: float) -> None:
    rng = np.random.default_rng(3)
    timeline = resolve_timeline(name, duration, rng)
    a = timeline.activations(np.arange(int(duration * 30)) / 30.0)
    assert a.shape == (int(duration * 30), len(MUSCLE_NAMES))
    assert np.isfinite(a).all()
    gaze = MUSCLE_NAMES.index("gaze_x")
    assert a[:, :gaze].min() >= 0 and a[:, :gaze].max() <= 1
    assert np.abs(a[:, gaze]).max() <= 1


def test_default_timeline_moves_every_control() -> None:
    """"Every facial action once": over 20 s each control is driven, gaze both ways."""
    timeline = resolve_timeline("default", 20.0, np.random.default_rng(0))
    a = timeline.activations(np.arange(600) / 30.0)
    gaze = MUSCLE_NAMES.index("gaze_x")
    for j, m in enumerate(MUSCLE_NAMES[:gaze]):
        assert a[:, j].max() > 0.2, m
    assert a[:, gaze].max() > 0.5 and a[:, gaze].min() < -0.5


def test_timeline_names_and_files_are_resolved_or_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(UsageProblem, match="unknown timeline 'yawn'"):
        resolve_timeline("yawn", 1.0, rng)
    with pytest.raises(UsageProblem, match="no such file"):
        resolve_timeline(str(tmp_path / "none.json"), 1.0, rng)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(FacetrackError, match="bad JSON") as caught:
        resolve_timeline(str(broken), 1.0, rng)
    assert caught.value.exit_code == 1
