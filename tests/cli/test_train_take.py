"""``train`` with the frames of a take (``--take``, or a take folder as LABELS_DIR): the
frames and truth it reads, checked against OpenCV and pandas; what the bundle holds; refusals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.fem.muscles import MUSCLE_NAMES, activation_bounds
from facetrack_cli.io.bundle import load_bundle
from facetrack_cli.io.labels import REGIONS
from facetrack_cli.io.takes import read_take_frames
from tests.support.video import opencv_frames

Facetrack = Any  # the `facetrack` fixture of conftest.py
ROOT = Path(__file__).resolve().parents[2]
CLIP = ROOT / "fixtures" / "clip"
BAD = ROOT / "fixtures" / "bad"


def test_take_frames_are_the_videos_frames_with_their_truth() -> None:
    got = read_take_frames(CLIP, MUSCLE_NAMES, REGIONS, 7, (320, 240))
    truth = pd.read_csv(CLIP / "truth.csv")
    assert got.frames.tolist() == list(range(0, 120, 7))
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)
                     for f in opencv_frames(CLIP / "video.mp4")]).astype(np.float32)
    # the video's luma against OpenCV's BGR → grey of its decoded 4:2:0 colour frames
    # (rounding through the chroma planes moves a pixel by a few levels) ...
    diff = np.abs(got.images - grey[got.frames])
    assert diff.mean() < 1.5 and diff.max() <= 4.0
    # ... and each is its own frame, not a neighbour
    inner = got.frames < len(grey) - 1
    later = np.abs(got.images[inner] - grey[got.frames[inner] + 1]).mean(axis=(1, 2))
    assert (diff[inner].mean(axis=(1, 2)) < later).all()
    low, high = activation_bounds(list(MUSCLE_NAMES))
    q = truth[[f"q.{m}" for m in MUSCLE_NAMES]].to_numpy()[got.frames]
    np.testing.assert_array_equal(got.activations, np.clip(q, low, high))
    assert (q < low).any()  # the deformation dips just below rest: clipped to the range
    for region in REGIONS:
        cols = [f"roi.{region}.{c}" for c in "xywh"]
        np.testing.assert_array_equal(got.rois[region], truth[cols].to_numpy()[got.frames])
    turns = truth[["pose.yaw", "pose.pitch"]].to_numpy()
    np.testing.assert_array_equal(got.poses, turns[got.frames])


def _manifest(path: Path) -> tuple[dict[str, Any], np.ndarray]:
    manifest, arrays = load_bundle(path)
    return manifest, arrays["train.scores"]


@pytest.fixture(scope="module")
def take_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """``train fixtures/clip``: the take folder's labels, and every 6th frame of its video."""
    from tests.cli.conftest import run_facetrack

    out = tmp_path_factory.mktemp("take") / "take.ftm"
    outcome = run_facetrack("train", CLIP, "-o", out, "--take-every", "6", "--quiet")
    assert outcome.code == 0, outcome.stderr
    return out, outcome.stdout


def test_a_take_folder_trains_on_its_labels_and_its_frames(
    take_model: tuple[Path, str], clip_model: Path
) -> None:
    path, stdout = take_model
    assert "take frames 20 of clip (every 6), training the networks only" in stdout
    manifest, scores = _manifest(path)
    base, base_scores = _manifest(clip_model)
    assert manifest["takes"] == [{"folder": "clip", "frames": 20, "every": 6}]
    assert manifest["labels"]["frames"] == base["labels"]["frames"] == 34
    # the take's frames join the networks' rows, not the templates
    assert manifest["templates"] == base["templates"]
    assert scores.shape == (34 + 20, base_scores.shape[1])
    np.testing.assert_allclose(scores[:34], base_scores, atol=1e-6)


def test_take_frames_fit_the_networks(take_model: tuple[Path, str], clip_model: Path) -> None:
    """In-sample: networks trained on the take's frames read them better than networks that
    never saw them (the truth of a frame is what it shows, q.*)."""
    from facetrack_cli.match.views import Readings
    from facetrack_cli.pipeline.track import load_model

    take = read_take_frames(CLIP, MUSCLE_NAMES, REGIONS, 6, (320, 240))
    scores = _manifest(take_model[0])[1][34:]  # the take frames' scores, as both models score
    errors = []
    for path in (clip_model, take_model[0]):
        front = Readings(view=np.zeros(len(scores), dtype=int),
                         weights=np.ones((len(scores), 1)), scores={0: scores})
        Y = load_model(path).observe(front)
        errors.append(float(np.sqrt(np.mean((Y - take.activations) ** 2))))
    assert errors[1] < 0.7 * errors[0], errors


@pytest.mark.parametrize(
    ("take", "code", "message"),
    [
        ("take_other_size", 1, "frames are 32x24, the labeled images 320x240"),
        ("take_no_q", 1, "a training take needs column(s) q.frontalis_inner_l"),
        ("take_short", 1, "3 frames, but truth.csv has 5 rows"),
        ("take_no_video", 2, "no take video (video.mkv or video.mp4) beside truth.csv"),
    ],
)
def test_bad_takes_are_refused_naming_the_file(
    facetrack: Facetrack, tmp_path: Path, take: str, code: int, message: str
) -> None:
    out = tmp_path / "m.ftm"
    outcome = facetrack("train", CLIP / "labels", "--take", BAD / take, "-o", out, "--quiet")
    assert outcome.code == code, outcome.stderr
    outcome.assert_refused(message, str(BAD / take))
    assert not out.exists()


def test_frames_already_in_are_left_out() -> None:
    """A take frame equal to a labeled image, or to an earlier take frame, joins nothing."""
    from dataclasses import replace

    from facetrack_cli.fem.expressions import LIBRARY
    from facetrack_cli.io.labels import read_labels
    from facetrack_cli.pipeline.train import with_takes

    labels = read_labels(CLIP / "labels", list(MUSCLE_NAMES), LIBRARY)
    images = [labels.load_image(i) for i in range(len(labels.images))]
    take = read_take_frames(CLIP, MUSCLE_NAMES, REGIONS, 30, (320, 240))  # frames 0, 30, 60, 90
    copies = take.images.copy()
    copies[1] = images[5]  # a labeled image
    copies[3] = copies[2]  # a frame seen just before
    merged, joined, counts = with_takes(labels, images, [replace(take, images=copies)])
    assert counts == [2]
    assert [str(p) for p in merged.images[-2:]] == [f"{CLIP}/frame 0", f"{CLIP}/frame 60"]
    np.testing.assert_array_equal(merged.activations[-2:], take.activations[[0, 2]])
    assert len(joined) == len(images) + 2 and not merged.templates[-2:].any()
