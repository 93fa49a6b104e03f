"""``facetrack label``: labels folders that train reads, boxes near the truth, refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from support.video import first_frames

from facetrack_cli.fem.expressions import LIBRARY
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.labels import read_labels
from facetrack_cli.io.video import VideoSink
from tests.cli.conftest import CLIP, FIXTURES, Facetrack

LABEL = FIXTURES / "label"
VIDEO = CLIP / "video.mp4"


def _centre(frame: pd.Series, region: str) -> np.ndarray:
    return np.array([frame[f"roi.{region}.x"] + frame[f"roi.{region}.w"] / 2,
                     frame[f"roi.{region}.y"] + frame[f"roi.{region}.h"] / 2])


def test_keyframes_give_a_labels_folder_train_reads(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", VIDEO, "-o", out, "--keyframes", LABEL / "keys.csv", "--quiet")
    assert outcome.code == 0, outcome.stderr
    labels = read_labels(out, MUSCLE_NAMES, LIBRARY)
    assert labels.expressions == ["neutral", "mouth_open", "surprise"]
    jaw = MUSCLE_NAMES.index("jaw_open")
    assert labels.activations[1, jaw] == pytest.approx(0.7)  # mouth_open (1.0) at 0.7
    assert labels.activations[2, jaw] == pytest.approx(0.6)  # surprise's own 0.6
    truth = pd.read_csv(CLIP / "truth.csv")
    # the frames are the video's: frame 46 decoded independently equals the written PNG
    capture = cv2.VideoCapture(str(VIDEO))
    capture.set(cv2.CAP_PROP_POS_FRAMES, 46)
    ok, frame46 = capture.read()
    assert ok
    np.testing.assert_array_equal(cv2.imread(str(labels.images[1])), frame46)
    # measured on these frames: eye centres within 1.8 px of the render's (whole-pixel) boxes;
    # the face centre within 0.1 px across and 4.7 px down (frame 46: the true face box
    # grows as the jaw drops, ours stays with the eyes)
    for i, frame in enumerate((0, 46, 7)):
        for region, tolerance in (("eye_l", (4.0, 4.0)), ("eye_r", (4.0, 4.0)),
                                  ("face", (3.0, 7.0))):
            found = labels.rois[region][i]
            centre = found[:2] + found[2:] / 2
            assert (np.abs(centre - _centre(truth.iloc[frame], region)) < tolerance).all()
    # every frame's boxes have the same shape relative to its eyes
    eye_distance = labels.rois["eye_l"][:, 0] - labels.rois["eye_r"][:, 0]
    np.testing.assert_allclose(labels.rois["mouth"][:, 2] / eye_distance,
                               labels.rois["mouth"][0, 2] / eye_distance[0], rtol=0.02)


def _moved(k: int) -> np.ndarray:
    """(2, 3) similarity of frame k of the moving-photo take: 3 % larger, 1° more roll and
    (3, -2) px further per frame."""
    M = cv2.getRotationMatrix2D((128.0, 128.0), 1.0 * k, 1.0 + 0.03 * k)
    M[:, 2] += [3.0 * k, -2.0 * k]
    return M


def test_boxes_follow_a_real_face_moved_by_a_known_similarity(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    photo = cv2.imread(str(LABEL / "photos" / "astronaut.jpg"))
    video = tmp_path / "moving.mkv"
    with VideoSink(video, 25.0, (256, 256)) as sink:  # HuffYUV: lossless
        for k in range(9):
            sink.write(cv2.warpAffine(photo, _moved(k), (256, 256),
                                      borderMode=cv2.BORDER_REFLECT))
    out = tmp_path / "labels"
    outcome = facetrack("label", video, "-o", out, "--frame", "0=neutral", "--frame", "4=smile",
                        "--frame", "8=surprise", "--quiet")
    assert outcome.code == 0, outcome.stderr
    rois = read_labels(out, MUSCLE_NAMES, LIBRARY).rois
    for region in ("eye_l", "eye_r"):
        first = rois[region][0, :2] + rois[region][0, 2:] / 2
        for i, k in ((1, 4), (2, 8)):
            found = rois[region][i, :2] + rois[region][i, 2:] / 2
            # measured: within 0.9 px of where the similarity takes frame 0's eye centre
            np.testing.assert_allclose(found, _moved(k) @ [*first, 1.0], atol=2.0)
    # the boxes grow with the face: frame 8 is 1.24 times frame 0
    assert rois["face"][2, 2] / rois["face"][0, 2] == pytest.approx(1.24, rel=0.03)


def test_time_picks_the_nearest_frame(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", VIDEO, "-o", out, "--keyframes", LABEL / "keys_time.csv",
                        "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert "frame 46" in outcome.stdout  # 1.54 s at 30 frames/s: frame 46 is at 1.533 s


def test_photos_and_contact_sheet(facetrack: Facetrack, tmp_path: Path) -> None:
    out, sheet = tmp_path / "me" / "labels", tmp_path / "me" / "labels.png"  # me/ is made
    outcome = facetrack("label", LABEL / "photos", "-o", out, "--image", "astronaut.jpg=neutral",
                        "--sheet", sheet, "--quiet")
    assert outcome.code == 0, outcome.stderr
    labels = read_labels(out, MUSCLE_NAMES, LIBRARY)
    assert labels.sizes == [(256, 256)]
    assert labels.rois["eye_l"][0, 0] > labels.rois["eye_r"][0, 0]
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape == (256 * 320 // 256, 320, 3)
    # the eye_l box is drawn in green on the sheet, around where the CSV puts it
    x, y, w, h = labels.rois["eye_l"][0] * 320 / 256
    edge = image[int(round(y)), int(x + w / 2)]
    assert edge[1] > 150 and edge[0] < 100 and edge[2] < 100


def test_roi_override_replaces_one_box(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", LABEL / "photos", "-o", out, "--image", "astronaut.jpg=neutral",
                        "--roi", "mouth=80,140,70,40@astronaut.jpg", "--quiet")
    assert outcome.code == 0, outcome.stderr
    labels = read_labels(out, MUSCLE_NAMES, LIBRARY)
    np.testing.assert_array_equal(labels.rois["mouth"][0], [80, 140, 70, 40])


def test_roi_eyes_label_a_frame_whose_eyes_are_not_found(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", LABEL / "photos", "-o", out, "--image", "no_eyes.jpg=neutral",
                        "--roi", "eye_l=122,92,30,22@no_eyes.jpg",
                        "--roi", "eye_r=77,90,30,22@no_eyes.jpg", "--quiet")
    assert outcome.code == 0, outcome.stderr
    rois = read_labels(out, MUSCLE_NAMES, LIBRARY).rois
    np.testing.assert_array_equal(rois["eye_l"][0], [122, 92, 30, 22])
    # the mouth is placed below the given eyes (centres 137,103 and 92,101), on the
    # perpendicular to the eye line through their midpoint
    mouth = rois["mouth"][0, :2] + rois["mouth"][0, 2:] / 2
    eye_line, down = np.array([137 - 92, 103 - 101]), mouth - [(137 + 92) / 2, (103 + 101) / 2]
    assert abs(eye_line @ down) / (np.hypot(*eye_line) * np.hypot(*down)) < 0.01
    assert down[1] > 40


def test_a_truncated_video_says_where_decoding_stopped(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    outcome = facetrack("label", FIXTURES / "bad" / "truncated.mkv", "-o", tmp_path / "labels",
                        "--frame", "0=neutral", "--frame", "12=smile", "--quiet")
    outcome.assert_refused("truncated.mkv", "frame 12 is past the end",
                           "decoding stopped at frame 7 of 16")


def test_labels_train_and_track(facetrack: Facetrack, tmp_path: Path) -> None:
    out, model, states = tmp_path / "labels", tmp_path / "me.ftm", tmp_path / "states.csv"
    # apexes of each action in fixtures/clip/truth.csv (activations equal the library's there)
    frames = {0: "neutral", 2: "smile", 7: "surprise", 31: "eyes_closed", 46: "mouth_open",
              51: "lip_purse"}
    args = [a for f, e in frames.items() for a in ("--frame", f"{f}={e}")]
    assert facetrack("label", VIDEO, "-o", out, *args, "--quiet").code == 0
    trained = facetrack("train", out, "-o", model, "--quiet")
    assert trained.code == 0, trained.stderr
    tracked = facetrack("track", VIDEO, "-m", model, "-o", states, "--quiet")
    assert tracked.code == 0, tracked.stderr
    table = pd.read_csv(states)
    assert len(table) == 120
    assert table["success"].mean() >= 0.9

    # labeled at 4:3, tracked at 16:9: the clip pillar-boxed to 428x240 (54 px each side)
    wide, wide_states = tmp_path / "wide.mkv", tmp_path / "wide.csv"
    with VideoSink(wide, 30.0, (428, 240), codec="ffv1") as sink:
        for frame in first_frames(VIDEO, 120):
            sink.write(cv2.copyMakeBorder(frame, 0, 0, 54, 54, cv2.BORDER_CONSTANT))
    tracked = facetrack("track", wide, "-m", model, "-o", wide_states, "--quiet")
    assert tracked.code == 0, tracked.stderr
    padded = pd.read_csv(wide_states)
    assert padded["success"].mean() >= 0.9
    both = (table["success"] == 1) & (padded["success"] == 1)
    moved = padded.loc[both, "roi.face.x"] - table.loc[both, "roi.face.x"]
    assert np.abs(np.median(moved) - 54) < 1.0


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ((VIDEO, "--frame", "0=neutral", "--frame", "500=smile"),
         ("video.mp4", "frame 500", "past the end", "120 frames")),
        ((VIDEO, "--frame", "0=neutral", "--time", "9=smile"),
         ("video.mp4", "--time 9=smile", "past the end")),
        ((VIDEO, "--keyframes", LABEL / "keys_past_end.csv"),
         ("video.mp4", "keys_past_end.csv line 3", "frame 500")),
        ((VIDEO, "--frame", "0=neutral", "--frame", "3=grimace"),
         ("--frame 3=grimace", "unknown expression 'grimace'", "neutral, smile")),
        ((VIDEO, "--keyframes", LABEL / "keys_unknown_expression.csv"),
         ("keys_unknown_expression.csv line 3", "grimace", "known:")),
        ((VIDEO, "--keyframes", LABEL / "keys_twice.csv"),
         ("video.mp4", "frame 7 is labeled twice", "line 3", "line 4")),
        ((VIDEO, "--frame", "0=neutral", "--frame", "7=smile", "--time", "0.23=surprise"),
         ("frame 7 is labeled twice", "--frame 7=smile", "--time 0.23=surprise")),
        ((VIDEO, "--keyframes", LABEL / "keys_malformed.csv"),
         ("keys_malformed.csv line 3", "'seven' is not a frame number")),
        ((VIDEO, "--keyframes", LABEL / "keys_no_expression.csv"),
         ("keys_no_expression.csv line 1", "expression")),
        ((VIDEO, "--frame", "7=smile"), ("video.mp4", "no neutral frame")),
        ((LABEL / "photos", "--image", "no_face.png=neutral"),
         ("photos", "image no_face.png", "no face found", "--roi")),
        ((LABEL / "photos", "--image", "no_eyes.jpg=neutral"),
         ("photos", "image no_eyes.jpg", "no eyes found", "--roi")),
        ((LABEL / "photos", "--image", "missing.jpg=neutral"), ("photos", "missing.jpg")),
        ((VIDEO, "--frame", "0=neutral", "--roi", "mouth=1,2,3@0"), ("--roi", "four numbers")),
        ((VIDEO, "--frame", "0=neutral", "--sheet", "sheet.jpg"), ("--sheet", ".png")),
    ],
)
def test_bad_input_is_refused_and_nothing_written(
    facetrack: Facetrack, tmp_path: Path, args: tuple[object, ...], words: tuple[str, ...]
) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", args[0], "-o", out, *args[1:], "--quiet")
    outcome.assert_refused(*words)
    assert not out.exists()
    assert not list(tmp_path.iterdir())  # no temporary folder left either


def test_output_not_empty_needs_force(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    out.mkdir()
    (out / "mine.txt").write_text("keep me\n")
    args = ("label", LABEL / "photos", "-o", out, "--image", "astronaut.jpg=neutral", "--quiet")
    facetrack(*args).assert_refused(str(out), "not empty", "--force")
    assert (out / "mine.txt").read_text() == "keep me\n"
    assert facetrack(*args, "--force").code == 0
    assert sorted(p.name for p in out.iterdir()) == ["00_neutral.png", "labels.csv"]


def test_frames_without_an_expression_are_measured(facetrack: Facetrack, tmp_path: Path) -> None:
    """``--frame N`` alone: the frame's activations measured against the neutral frame, near
    what the clip's renderer says it shows (truth q.*)."""
    out = tmp_path / "labels"
    outcome = facetrack("label", VIDEO, "-o", out, "--frame", "20=neutral", "--frame", "46",
                        "--frame", "8", "--frame", "90=smile", "--quiet")
    assert outcome.code == 0, outcome.stderr
    labels = read_labels(out, MUSCLE_NAMES, LIBRARY)
    assert labels.expressions == ["neutral", None, None, "smile"]
    truth = pd.read_csv(CLIP / "truth.csv").set_index("frame")
    for row, frame in ((1, 46), (2, 8)):
        shown = truth.loc[frame, [f"q.{m}" for m in MUSCLE_NAMES]].to_numpy(dtype=float)
        assert np.abs(labels.activations[row] - shown).max() < 0.3, (frame, shown)
        assert np.abs(labels.activations[row] - shown).mean() < 0.05, frame
    np.testing.assert_allclose(labels.activations[3], [LIBRARY["smile"].get(m, 0.0)
                                                       for m in MUSCLE_NAMES])


TWO = FIXTURES / "bad" / "two_faces"  # two people side by side, each 160×120


def test_a_frame_with_two_faces_is_refused_saying_how_to_choose(
        facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", TWO, "-o", out, "--image", "two.png=neutral", "--quiet")
    outcome.assert_refused("two.png", "2 faces", "--face N")
    assert not out.exists()


@pytest.mark.parametrize(("face", "left"), [(1, True), (2, False)])
def test_face_n_labels_the_nth_face_from_the_left(facetrack: Facetrack, tmp_path: Path,
                                                   face: int, left: bool) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", TWO, "-o", out, "--image", "two.png=neutral",
                        "--face", face, "--quiet")
    assert outcome.code == 0, outcome.stderr
    labels = read_labels(out, MUSCLE_NAMES, LIBRARY)
    for region in ("eye_l", "eye_r", "mouth", "face"):
        x, _, w, _ = labels.rois[region][0]
        assert (x + w <= 160) if left else (x >= 160), (region, x, w)


def test_face_n_beyond_the_faces_found_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    out = tmp_path / "labels"
    outcome = facetrack("label", TWO, "-o", out, "--image", "two.png=neutral", "--face", 3,
                        "--quiet")
    outcome.assert_refused("--face 3", "2 face(s)")
    assert not out.exists()
