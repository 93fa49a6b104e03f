"""Face and eye finding on a real photo and on a render whose true boxes are known."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.match.detect import Eyes, FaceFinder, band_score, match_eyes, region_boxes

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
#: Pupil centres read by eye off fixtures/label/photos/astronaut.jpg shown at 2× (±1 px):
#: her right eye on the image left, her left eye on the image right.
ASTRONAUT_RIGHT_EYE = (91.5, 101.0)
ASTRONAUT_LEFT_EYE = (136.5, 103.5)


def _centre(box: tuple[float, float, float, float]) -> np.ndarray:
    x, y, w, h = box
    return np.array([x + w / 2, y + h / 2])


def _inside(inner: tuple[float, ...], outer: tuple[float, ...]) -> bool:
    return (inner[0] >= outer[0] and inner[1] >= outer[1]
            and inner[0] + inner[2] <= outer[0] + outer[2]
            and inner[1] + inner[3] <= outer[1] + outer[3])


@pytest.fixture(scope="module")
def finder() -> FaceFinder:
    return FaceFinder()


@pytest.fixture(scope="module")
def clip() -> tuple[list[np.ndarray], pd.DataFrame]:
    capture = cv2.VideoCapture(str(FIXTURES / "clip" / "video.mp4"))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok or len(frames) > 80:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
    capture.release()
    return frames, pd.read_csv(FIXTURES / "clip" / "truth.csv")


def test_real_photo_face_and_eyes(finder: FaceFinder) -> None:
    grey = cv2.imread(str(FIXTURES / "label" / "photos" / "astronaut.jpg"), cv2.IMREAD_GRAYSCALE)
    faces, found = finder.find(grey)
    assert found is not None
    face, eyes = found
    # measured: right (91.8, 100.9), left (136.7, 103.6): within 0.5 px of the reading
    assert np.abs(eyes.right - ASTRONAUT_RIGHT_EYE).max() < 3.0
    assert np.abs(eyes.left - ASTRONAUT_LEFT_EYE).max() < 3.0
    boxes = region_boxes(eyes)
    assert boxes["eye_l"][0] > boxes["eye_r"][0]  # the subject's left eye is on the image right
    for region in ("eye_l", "eye_r"):
        assert _inside(boxes[region], face)
        assert _inside(boxes[region], boxes["face"])
    assert boxes["brows"][1] < boxes["eye_l"][1] < boxes["mouth"][1]
    assert _inside(boxes["mouth"], boxes["face"])
    # an independent detector agrees on where the face is: OpenCV's Haar frontal face
    haar = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    (hx, hy, hw, hh), = haar.detectMultiScale(grey, 1.1, 5, minSize=(60, 60))
    assert np.abs(_centre(boxes["face"])[0] - (hx + hw / 2)) < 0.1 * hw


def test_no_face_in_a_gradient(finder: FaceFinder) -> None:
    grey = cv2.imread(str(FIXTURES / "label" / "photos" / "no_face.png"), cv2.IMREAD_GRAYSCALE)
    assert finder.find(grey) == ([], None)


@pytest.mark.parametrize("frame", [0, 10, 45, 60, 75])
def test_render_eyes_and_face_near_truth(
    finder: FaceFinder, clip: tuple[list[np.ndarray], pd.DataFrame], frame: int
) -> None:
    frames, truth = clip
    _, found = finder.find(frames[frame])
    assert found is not None
    boxes = region_boxes(found[1])
    row = truth.iloc[frame]
    # measured over 30 frames (0, 4, ..., 116): eye centres within 2.8 px of the renderer's
    # boxes, the face centre within 1.4 px across and 4.2 px down (the true face box grows
    # as the jaw drops; ours stays with the eyes)
    for region, tolerance in (("eye_l", (4.0, 4.0)), ("eye_r", (4.0, 4.0)), ("face", (3.0, 6.0))):
        true = _centre(tuple(row[f"roi.{region}.{c}"] for c in "xywh"))
        assert (np.abs(_centre(boxes[region]) - true) < tolerance).all(), region


def test_closed_eyes_matched_from_the_neutral_band(
    finder: FaceFinder, clip: tuple[list[np.ndarray], pd.DataFrame]
) -> None:
    frames, truth = clip
    _, (_, neutral) = finder.find(frames[0])
    faces, _ = finder.find(frames[31])  # eyes_closed at its apex
    matched = match_eyes(frames[31], faces, frames[0], neutral)
    assert matched is not None
    eyes, score = matched
    row = truth.iloc[31]
    true_left = _centre(tuple(row[f"roi.eye_l.{c}"] for c in "xywh"))
    assert np.abs(eyes.left - true_left).max() < 4.0
    assert score == pytest.approx(band_score(frames[31], eyes, frames[0], neutral), abs=0.02)


def test_band_score_is_one_on_the_reference_and_follows_a_shift() -> None:
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (5, 5), 0)
    eyes = Eyes(left=np.array([100.0, 60.0]), right=np.array([60.0, 60.0]))
    assert band_score(image, eyes, image, eyes) == pytest.approx(1.0, abs=1e-5)
    shifted = np.roll(image, (3, 5), axis=(0, 1))
    moved = Eyes(eyes.left + [5, 3], eyes.right + [5, 3])
    assert band_score(shifted, moved, image, eyes) == pytest.approx(1.0, abs=1e-5)
    assert band_score(shifted, eyes, image, eyes) < 0.5


def test_region_boxes_turn_with_the_eye_line() -> None:
    level = region_boxes(Eyes(left=np.array([150.0, 100.0]), right=np.array([100.0, 100.0])))
    # the same eyes turned by 90° about their midpoint: the mouth moves to the side
    turned = region_boxes(Eyes(left=np.array([125.0, 125.0]), right=np.array([125.0, 75.0])))
    mouth_level, mouth_turned = _centre(level["mouth"]), _centre(turned["mouth"])
    assert mouth_level[0] == pytest.approx(125.0)
    assert mouth_turned[1] == pytest.approx(100.0)
    assert mouth_turned[0] == pytest.approx(125.0 - (mouth_level[1] - 100.0))
