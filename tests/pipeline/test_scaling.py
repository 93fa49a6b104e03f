"""``pipeline.scaling``: the factor a video's frames are resized by follows from the face.

The rule (:func:`choose_factor`) against its invariants; the search (:func:`frame_scale`) on
the fixture clip put into frames of other shapes and sizes, whose face size is known by
construction; and the refusals of what cannot work.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from support.video import first_frames, placed, write_video

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.video import open_video
from facetrack_cli.pipeline.scaling import KEEP, FrameScale, choose_factor
from facetrack_cli.pipeline.track import load_model, video_scale

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
VIDEO = FIXTURES / "clip" / "video.mp4"


def within_keep(size: float) -> bool:
    return abs(math.log(size)) <= math.log(KEEP) + 1e-12


@given(native=st.floats(0.05, 20.0), guess=st.floats(0.02, 5.0))
def test_the_factor_brings_the_face_near_its_trained_size_or_stops_at_the_limit(
    native: float, guess: float
) -> None:
    chosen = choose_factor(native, guess)
    face = native * chosen.factor  # the face's size in the resized frames
    limit = max(1.0, guess)
    assert 0 < chosen.factor <= limit * (1 + 1e-12)
    if chosen.face_scale == 1.0:
        assert within_keep(face)
    else:  # frames would have to be enlarged beyond their own pixels: not done
        assert chosen.factor == limit and chosen.face_scale == pytest.approx(face)
        assert face < 1 / KEEP
    if within_keep(native * guess):  # the guess already puts the face near its size
        assert chosen == FrameScale(guess)


@pytest.mark.parametrize(("native", "guess", "expected"), [
    (1.0, 240 / 568, 1.0),  # letter-boxed into 9:16: the video's own pixels
    (2.9, 240 / 400, 1 / 3),  # a 720-line video cropped to 400 lines: as the whole video
    (5.2, 240 / 2160, 1 / 5),  # the odd whole shrink nearest the face
    (1.8, 240 / 800, 1 / 1.8),  # no candidate within KEEP: exactly the trained size
    (0.5, 2.0, 2.0),  # a short video's guess (enlarged as the training frames) kept
])
def test_candidates_in_order(native: float, guess: float, expected: float) -> None:
    assert choose_factor(native, guess) == FrameScale(expected)


@pytest.mark.parametrize(("k", "size", "expected"), [
    (1.0, (320, 240), FrameScale(1.0)),  # the training frames' shape: the guess
    (1.0, (320, 568), FrameScale(1.0)),  # 9:16, the guess 0.42: the face sets it
    (1.0, (640, 240), FrameScale(1.0)),  # 8:3
    (2.0, (854, 480), FrameScale(0.5)),  # scaled x2, padded to 16:9
])
def test_the_face_sets_the_factor(tmp_path: Path, clip_model: Path, k: float,
                                  size: tuple[int, int], expected: FrameScale) -> None:
    frames = first_frames(VIDEO, 2)
    video = write_video(tmp_path / "v.mkv", placed(frames, k, size)[0])
    assert video_scale(open_video(video), load_model(clip_model)) == expected


def test_a_face_smaller_than_the_model_is_not_enlarged(tmp_path: Path, clip_model: Path) -> None:
    video = write_video(tmp_path / "v.mkv", placed(first_frames(VIDEO, 2), 0.5, (320, 240))[0])
    chosen = video_scale(open_video(video), load_model(clip_model))
    assert chosen.factor == 1.0
    assert chosen.face_scale == pytest.approx(0.5, abs=0.03)  # the clip's face: 0.98–1.02


def test_without_a_face_the_frame_height_decides(tmp_path: Path, clip_model: Path) -> None:
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (120, 400, 3), dtype=np.uint8) for _ in range(40)]
    video = write_video(tmp_path / "noise.mkv", frames)
    assert video_scale(open_video(video), load_model(clip_model)) == FrameScale(2.0)


@pytest.mark.parametrize(("name", "words"), [
    ("frame_too_small.mkv", ["frame size 24x12", "under 16 px"]),
    ("face_too_small.mkv", ["the face is 30x43 px after the factor 1",
                            "smallest template, 40x28 px"]),
])
def test_what_cannot_work_is_refused(clip_model: Path, name: str, words: list[str]) -> None:
    video = FIXTURES / "bad" / name
    with pytest.raises(FacetrackError) as caught:
        video_scale(open_video(video), load_model(clip_model))
    message = str(caught.value)
    assert message.startswith(f"{video}: ") and "\n" not in message
    for word in words:
        assert word in message
