"""``facetrack synth`` end to end: what it writes, read back with OpenCV and pandas; refusals.

Takes are tiny (0.6 s at 160×120, one label per facial action) and shared per module. Runs
that only need *a* face model reuse one built per module (``fast_model``); the determinism
pair builds its own, as two separate invocations of the command would.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
import skimage.data

import facetrack_cli.pipeline.synth as synth_pipeline
from facetrack_cli.fem.expressions import LIBRARY, activation_vector
from facetrack_cli.fem.model import FaceModel, build_face_model
from facetrack_cli.fem.muscles import MUSCLE_NAMES

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py
SYNTH_FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "synth"
REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")
ROI_COLUMNS = [f"roi.{r}.{k}" for r in REGIONS for k in "xywh"]
#: A tiny take; the head rolls a little so that the seed shows in every frame.
TINY = ("--duration", "0.6", "--size", "160x120", "--labels-per-expression", "1",
        "--label-mixtures", "4", "--label-views", "none", "--pose-roll", "3",
        "--quiet")  # fmt: skip
TINY_FRAMES = 18  # round(0.6 s × 30 frames/s)
#: Pixel centres of the image-left eye, image-right eye and mouth of skimage.data.astronaut(),
#: read off the photo (irises at (204, 101) and (246, 103), the middle of the lips' parting).
ASTRONAUT_LANDMARKS = ((204.0, 101.0), (246.0, 103.0), (223.0, 143.0))


def decode(video: Path) -> np.ndarray:
    """Every frame OpenCV's FFmpeg backend decodes, (N, H, W, 3) uint8 BGR."""
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    frames = []
    ok, frame = capture.read()
    while ok:
        frames.append(frame)
        ok, frame = capture.read()
    capture.release()
    return np.stack(frames)


def read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """An image OpenCV reads, as float64."""
    image = cv2.imread(str(path), flags)
    assert image is not None, f"{path}: not readable"
    return image.astype(np.float64)


def box(row: pd.Series, region: str) -> tuple[int, int, int, int]:
    """ROI ``region`` of a truth/labels row as integer pixels (x, y, w, h)."""
    x, y, w, h = (row[f"roi.{region}.{k}"] for k in "xywh")
    return int(np.floor(x)), int(np.floor(y)), int(np.ceil(w)), int(np.ceil(h))


def inside(point: tuple[float, float], b: tuple[int, int, int, int]) -> bool:
    x, y = point
    return b[0] <= x <= b[0] + b[2] and b[1] <= y <= b[1] + b[3]


@pytest.fixture(scope="module")
def face_model() -> FaceModel:
    return build_face_model()


@pytest.fixture(scope="module")
def fast_model(face_model: FaceModel) -> Iterator[None]:
    """``synth`` reuses one face model (building it takes seconds; it is a pure function)."""

    def cached(resolution: float = 1.0) -> FaceModel:
        assert resolution == 1.0
        return face_model

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(synth_pipeline, "build_face_model", cached)
        yield


@pytest.fixture(scope="module")
def take_pair(
    tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack
) -> tuple[Path, Path]:
    """The same tiny take rendered twice (seed 3), each run building its own model."""
    base = tmp_path_factory.mktemp("pair")
    outs = (base / "first", base / "second")
    for out in outs:
        outcome = facetrack("synth", "--out", out, "--seed", "3", *TINY)
        assert outcome.code == 0, outcome.stderr
    return outs


@pytest.fixture(scope="module")
def take(take_pair: tuple[Path, Path]) -> Path:
    return take_pair[0]


@pytest.fixture(scope="module")
def other_seed(
    tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack, fast_model: None
) -> Path:
    """Seed 4, rendered with --force over a folder that already holds a file."""
    out = tmp_path_factory.mktemp("seed4")
    (out / "stale.txt").write_text("from an earlier run\n")
    outcome = facetrack("synth", "--out", out, "--seed", "4", "--force", *TINY)
    assert outcome.code == 0, outcome.stderr
    return out


@pytest.fixture(scope="module")
def other_face(
    tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack, fast_model: None
) -> Path:
    """The seed of ``take`` with another procedural face."""
    out = tmp_path_factory.mktemp("face1") / "take"
    outcome = facetrack("synth", "--out", out, "--seed", "3", "--face", "1", *TINY)
    assert outcome.code == 0, outcome.stderr
    return out


@pytest.fixture(scope="module")
def astronaut(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("photo") / "astronaut.png"
    cv2.imwrite(str(path), cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2BGR))
    return path


def landmark_option(points: tuple[tuple[float, float], ...]) -> str:
    return ",".join(f"{v:g}" for p in points for v in p)


@pytest.fixture(scope="module")
def photo_take(
    tmp_path_factory: pytest.TempPathFactory,
    facetrack: Facetrack,
    astronaut: Path,
    fast_model: None,
) -> Path:
    out = tmp_path_factory.mktemp("photo-take") / "take"
    outcome = facetrack(
        "synth", "--out", out, "--seed", "1", "--duration", "0.2", "--size", "320x240",
        "--labels-per-expression", "1", "--label-mixtures", "0", "--label-views", "none",
        "--codec", "mp4v", "--quiet",
        "--texture", astronaut, "--texture-landmarks", landmark_option(ASTRONAUT_LANDMARKS),
    )  # fmt: skip
    assert outcome.code == 0, outcome.stderr
    return out


# --- what a take holds ---------------------------------------------------------------------


def test_video_has_exactly_round_duration_times_fps_frames(take: Path) -> None:
    frames = decode(take / "video.mkv")
    assert frames.shape == (TINY_FRAMES, 120, 160, 3)
    capture = cv2.VideoCapture(str(take / "video.mkv"))
    assert capture.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    assert int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").lower() == b"hfyu"
    assert sorted(p.name for p in take.iterdir()) == ["labels", "meta.json", "truth.csv",
                                                      "video.mkv"]  # fmt: skip


def test_truth_columns_and_values(take: Path) -> None:
    truth = pd.read_csv(take / "truth.csv")
    columns = list(truth.columns)
    a = [f"a.{m}" for m in MUSCLE_NAMES]
    q = [f"q.{m}" for m in MUSCLE_NAMES]
    assert columns[:2] == ["frame", "timestamp"]
    assert columns[2 : 2 + 2 * len(MUSCLE_NAMES)] == a + q
    middle = columns[2 + 2 * len(MUSCLE_NAMES) : -len(ROI_COLUMNS)]
    pose = [c for c in middle if c.startswith("pose.")]
    light = [c for c in middle if c.startswith("light.")]
    assert pose and light and middle == pose + light
    assert columns[-len(ROI_COLUMNS) :] == ROI_COLUMNS
    assert truth["frame"].tolist() == list(range(TINY_FRAMES))
    np.testing.assert_allclose(truth["timestamp"], np.arange(TINY_FRAMES) / 30.0, atol=1e-9)
    activations = truth[a].to_numpy()
    assert np.isfinite(truth.to_numpy()).all()
    assert activations[:, :-1].min() >= 0 and activations[:, :-1].max() <= 1
    assert np.abs(truth["a.gaze_x"]).max() <= 1
    # the face starts at rest: the deformation state equals the activations (static gain I)
    np.testing.assert_allclose(truth[q].iloc[0], truth[a].iloc[0], atol=1e-6)
    for region in REGIONS:
        x, y, w, h = (truth[f"roi.{region}.{k}"] for k in "xywh")
        assert (w > 0).all() and (h > 0).all()
        assert (x >= 0).all() and (y >= 0).all() and (x + w <= 160).all() and (y + h <= 120).all()


def test_labels_hold_an_apex_render_of_every_facial_action_and_mixtures(take: Path) -> None:
    labels = pd.read_csv(take / "labels" / "labels.csv", keep_default_na=False)
    a = [f"a.{m}" for m in MUSCLE_NAMES]
    assert list(labels.columns) == ["image", "expression", "template", "view", "pose.yaw",
                                    "pose.pitch", *a, *ROI_COLUMNS]
    assert (labels["view"] == "front").all()  # --label-views none
    apex, mixtures = labels[labels["template"] == 1], labels[labels["template"] == 0]
    assert sorted(apex["expression"]) == sorted(LIBRARY)
    assert len(mixtures) == 4 and (mixtures["expression"] == "").all()
    for _, row in labels.iterrows():
        image = cv2.imread(str(take / "labels" / row["image"]))
        assert image is not None and image.shape == (120, 160, 3), row["image"]
        values = row[a].to_numpy(float)
        if row["template"]:
            np.testing.assert_allclose(values, activation_vector(LIBRARY[row["expression"]]),
                                       atol=1e-6)
        else:  # a mixture of actions, within the controls' range
            assert values[:-1].min() >= 0 and values[:-1].max() <= 1 and abs(values[-1]) <= 1
            assert (row[ROI_COLUMNS].to_numpy(float)[2::4] > 0).all()


def test_meta_records_the_options_and_seed(take: Path) -> None:
    meta = json.loads((take / "meta.json").read_text())
    options = meta["options"]
    assert options["seed"] == 3 and options["face"] == 0
    assert options["duration"] == 0.6 and options["fps"] == 30.0
    assert options["size"] == [160, 120]
    assert options["timeline"] == "default" and options["texture"] == "procedural"
    assert options["codec"] == "huffyuv" and options["labels_per_expression"] == 1
    assert meta["frames"] == TINY_FRAMES
    assert meta["muscles"] == list(MUSCLE_NAMES)


def test_same_options_and_seed_give_the_same_take(take_pair: tuple[Path, Path]) -> None:
    first, second = take_pair
    assert (first / "truth.csv").read_bytes() == (second / "truth.csv").read_bytes()
    assert (first / "labels" / "labels.csv").read_bytes() == (
        second / "labels" / "labels.csv"
    ).read_bytes()
    assert (first / "video.mkv").read_bytes() == (second / "video.mkv").read_bytes()


def test_another_seed_gives_another_take(take: Path, other_seed: Path) -> None:
    first, second = pd.read_csv(take / "truth.csv"), pd.read_csv(other_seed / "truth.csv")
    assert not np.allclose(first["pose.roll"], second["pose.roll"])
    assert np.abs(first["pose.roll"]).max() <= 3.0
    a, b = decode(take / "video.mkv"), decode(other_seed / "video.mkv")
    assert a.shape == b.shape and not np.array_equal(a, b)


def test_another_face_changes_the_pixels_not_the_truth(take: Path, other_face: Path) -> None:
    first, second = pd.read_csv(take / "truth.csv"), pd.read_csv(other_face / "truth.csv")
    same = [c for c in first.columns if not c.startswith("q.")]
    pd.testing.assert_frame_equal(first[same], second[same], check_exact=True)
    q = [c for c in first.columns if c.startswith("q.")]
    np.testing.assert_allclose(first[q], second[q], atol=1e-7)
    a, b = decode(take / "video.mkv"), decode(other_face / "video.mkv")
    assert np.abs(a.astype(np.int16) - b).mean() > 2.0
    assert json.loads((other_face / "meta.json").read_text())["options"]["face"] == 1


def test_force_replaces_a_non_empty_out(other_seed: Path) -> None:
    assert sorted(p.name for p in other_seed.iterdir()) == ["labels", "meta.json", "truth.csv",
                                                            "video.mkv"]  # fmt: skip
    assert json.loads((other_seed / "meta.json").read_text())["options"]["seed"] == 4


def test_a_photos_landmarks_are_found_when_not_given(
    facetrack: Facetrack, tmp_path: Path, astronaut: Path, fast_model: None
) -> None:
    """Without --texture-landmarks the eyes and mouth are found as label finds them: within
    a few pixels of the ones given by hand (bench_sweep's), on a 512x512 photo."""
    out = tmp_path / "take"
    outcome = facetrack("synth", "--out", out, "--texture", astronaut, *TINY)
    assert outcome.code == 0, outcome.stderr
    found = np.array(json.loads((out / "meta.json").read_text())["texture_landmarks"])
    np.testing.assert_allclose(found, np.reshape(ASTRONAUT_LANDMARKS, (3, 2)), atol=5.0)


def test_mp4v_writes_video_mp4(photo_take: Path) -> None:
    assert not (photo_take / "video.mkv").exists()
    capture = cv2.VideoCapture(str(photo_take / "video.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").lower() in (
        b"mp4v", b"fmp4")  # fmt: skip
    assert decode(photo_take / "video.mp4").shape == (6, 240, 320, 3)


@pytest.mark.usefixtures("fast_model")
def test_default_timeline_fits_a_half_second_take(facetrack: Facetrack, tmp_path: Path) -> None:
    outcome = facetrack("synth", "--out", tmp_path / "take", "--duration", "0.5",
                        "--size", "160x120", "--labels-per-expression", "1",
                        "--label-mixtures", "0", "--label-views", "none", "--quiet")  # fmt: skip
    assert outcome.code == 0, outcome.stderr
    assert len(decode(tmp_path / "take" / "video.mkv")) == 15


# --- where things are drawn ----------------------------------------------------------------


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_photo_texture_puts_the_face_where_the_landmarks_say(
    photo_take: Path, astronaut: Path
) -> None:
    labels = pd.read_csv(photo_take / "labels" / "labels.csv").set_index("image")
    row = labels.loc["neutral_00.png"]  # canonical pose and light
    render = read_image(photo_take / "labels" / "neutral_00.png", cv2.IMREAD_GRAYSCALE)
    eye_l, eye_r, face = box(row, "eye_l"), box(row, "eye_r"), box(row, "face")

    # The pupils are the darkest blobs (minima of a difference of Gaussians at pupil scale) of
    # the face's eye band, one each side of its middle; the subject's right eye is image left.
    blobs = cv2.GaussianBlur(render, (0, 0), 1.5) - cv2.GaussianBlur(render, (0, 0), 6.0)
    x0, y0, w, h = face
    band = (slice(y0 + h // 5, y0 + 3 * h // 5), slice(x0, x0 + w))
    for half, eye in ((slice(0, w // 2), eye_r), (slice(w // 2, w), eye_l)):
        part = blobs[band][:, half]
        iy, ix = np.unravel_index(np.argmin(part), part.shape)
        assert inside((float(x0 + half.start + ix), float(y0 + h // 5 + iy)), eye)

    # The photo warped by the affine map sending its landmarks to the rendered eye and mouth
    # ROI centres matches the render best unshifted: the photo lies where its landmarks put it.
    photo = read_image(astronaut, cv2.IMREAD_GRAYSCALE).astype(np.float32)
    centres = np.array([[b[0] + (b[2] - 1) / 2, b[1] + (b[3] - 1) / 2]
                        for b in (eye_r, eye_l, box(row, "mouth"))], np.float32)  # fmt: skip
    landmarks = np.array(ASTRONAUT_LANDMARKS, np.float32)
    mask = np.zeros(render.shape, bool)
    mask[y0 : y0 + h, x0 : x0 + w] = True
    for ex, ey, ew, eh in (eye_l, eye_r):  # the eyeballs are the renderer's own
        mask[ey : ey + eh, ex : ex + ew] = False
    shifts = [(dx, dy) for dx in range(-10, 11, 2) for dy in range(-10, 11, 2)]
    scores = {}
    for dx, dy in shifts:
        A = cv2.getAffineTransform(landmarks, centres + np.array([dx, dy], np.float32))
        warped = cv2.warpAffine(photo, A, render.shape[::-1], flags=cv2.INTER_LINEAR)
        scores[dx, dy] = _ncc(render[mask], warped[mask].astype(np.float64))
    best = max(scores, key=scores.__getitem__)
    assert scores[0, 0] > 0.5
    assert abs(best[0]) <= 4 and abs(best[1]) <= 4, (best, scores[best], scores[0, 0])


@pytest.mark.parametrize(
    ("action", "regions"),
    [
        ("brow_raise", ["brows"]),
        ("blink_l", ["eye_l"]),
        ("blink_r", ["eye_r"]),
        ("gaze_left", ["eye_l", "eye_r"]),
        ("mouth_open", ["mouth"]),
        ("smile", ["mouth"]),
        ("lip_purse", ["mouth"]),
    ],
)
def test_each_facial_action_changes_the_image_mostly_inside_its_roi(
    take: Path, action: str, regions: list[str]
) -> None:
    labels = pd.read_csv(take / "labels" / "labels.csv").set_index("image")
    neutral = read_image(take / "labels" / "neutral_00.png")
    apex = read_image(take / "labels" / f"{action}_00.png")
    change = np.abs(apex - neutral).sum(axis=2)
    assert change.sum() > 0, f"{action} does not change the image"
    mask = np.zeros(change.shape, bool)
    for region in regions:  # the region where the action's apex puts it
        x, y, w, h = box(labels.loc[f"{action}_00.png"], region)
        mask[y : y + h, x : x + w] = True
    share = change[mask].sum() / change.sum()
    assert share > 0.5, f"{action}: only {share:.0%} of the change inside {regions}"


# --- refusals ------------------------------------------------------------------------------


def assert_nothing_written(parent: Path, allowed: set[str] | None = None) -> None:
    """No output (nor leftover temporary folder) beside the target."""
    assert {p.name for p in parent.iterdir()} <= (allowed or set())


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--size", "320by240"], "--size"),
        (["--size", "320x"], "--size"),
        (["--texture-landmarks", "1,2,3"], "--texture-landmarks"),
        (["--codec", "h264"], "--codec"),
        (["--labels-per-expression", "0"], "--labels-per-expression"),
    ],
)
def test_unparsable_options_are_usage_errors(
    facetrack: Facetrack, tmp_path: Path, args: list[str], option: str
) -> None:
    outcome = facetrack("synth", "--out", tmp_path / "take", *args, "--quiet")
    # click's own usage errors, as one line like facetrack's (with the help's hint)
    assert outcome.code == 2, outcome.stderr
    outcome.assert_refused("facetrack: error:", option, "'facetrack synth --help'")
    assert_nothing_written(tmp_path)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--duration", "0"], ["--duration", "positive"]),
        (["--duration", "-1"], ["--duration", "positive"]),
        (["--fps", "0"], ["--fps", "positive"]),
        (["--fps", "-30"], ["--fps", "positive"]),
        (["--duration", "0.001"], ["no frame"]),
        (["--timeline", "yawn"], ["--timeline", "yawn"]),
        (["--timeline", "missing.csv"], ["--timeline", "missing.csv"]),
        (["--label-views", "20"], ["--label-views", "'20' is not YAW:PITCH"]),
        (["--label-views", "0:0"], ["--label-views", "other than the front view"]),
        (["--label-views", "60:0"], ["--label-views", "at most ±45°"]),
        (["--label-views", "10:0,10:0"], ["--label-views", "listed twice"]),
    ],
)
def test_bad_values_are_refused_in_one_line(
    facetrack: Facetrack, tmp_path: Path, args: list[str], words: list[str]
) -> None:
    outcome = facetrack("synth", "--out", tmp_path / "take", *args, "--quiet")
    outcome.assert_refused(*words)
    assert_nothing_written(tmp_path)


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--duration", "nan"], "--duration"),
        (["--duration", "inf"], "--duration"),
        (["--fps", "nan"], "--fps"),
        (["--pose-roll", "nan"], "--pose-roll"),
        (["--noise", "inf"], "--noise"),
        (["--seed", "-1"], "--seed"),
    ],
)
@pytest.mark.usefixtures("fast_model")
def test_non_finite_and_negative_numbers_are_refused(
    facetrack: Facetrack, tmp_path: Path, args: list[str], option: str
) -> None:
    tiny = ["--duration", "0.2", "--size", "64x48", "--labels-per-expression", "1",
            "--label-views", "none", "--quiet"]
    outcome = facetrack("synth", "--out", tmp_path / "take", *tiny, *args)
    outcome.assert_refused("facetrack: error:", option)
    assert_nothing_written(tmp_path)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("timeline_unknown_action.csv", "grimace"),
        ("timeline_time_decreasing.csv", "row 3"),
        ("timeline_non_numeric.csv", "strong"),
        ("timeline_out_of_range.csv", "1.5"),
        ("timeline_unknown_muscle.csv", "nose_wrinkle"),
        ("timeline_no_time.csv", "time"),
        ("timeline_ragged.csv", "row 2"),
        ("timeline_empty.csv", "empty"),
        ("timeline_truncated.json", "JSON"),
        ("timeline_not_an_object.json", "keyframes"),
        ("timeline_bad_keys.json", "keyframe 1"),
        ("timeline_nan.json", "nan"),
        ("timeline_no_keyframes.json", "no keyframes"),
        ("timeline.txt", ".txt"),
    ],
)
def test_malformed_timeline_files_are_refused(
    facetrack: Facetrack, tmp_path: Path, name: str, problem: str
) -> None:
    path = SYNTH_FIXTURES / name
    outcome = facetrack("synth", "--out", tmp_path / "take", "--timeline", path, *TINY)
    outcome.assert_refused(str(path), problem)
    assert_nothing_written(tmp_path)


@pytest.mark.usefixtures("fast_model")
@pytest.mark.parametrize(
    ("texture", "landmarks", "words"),
    [
        ("missing.png", ASTRONAUT_LANDMARKS, ["missing.png", "no such file"]),
        (SYNTH_FIXTURES / "texture_not_an_image.png", ASTRONAUT_LANDMARKS,
         ["texture_not_an_image.png", "not a readable image"]),
        (SYNTH_FIXTURES / "texture_empty.png", ASTRONAUT_LANDMARKS,
         ["texture_empty.png", "not a readable image"]),
        (SYNTH_FIXTURES / "texture_no_face.png", None,
         ["texture_no_face.png", "no face with both eyes", "--texture-landmarks"]),
        ("astronaut", ((204.0, 101.0), (246.0, 103.0), (223.0, 600.0)),
         ["--texture-landmarks", "outside", "512x512"]),
        ("astronaut", ((-3.0, 101.0), (246.0, 103.0), (223.0, 143.0)),
         ["--texture-landmarks", "outside"]),
    ],
)  # fmt: skip
def test_bad_textures_are_refused(
    facetrack: Facetrack,
    tmp_path: Path,
    astronaut: Path,
    texture: str | Path,
    landmarks: tuple[tuple[float, float], ...] | None,
    words: list[str],
) -> None:
    if texture == "astronaut":
        texture = astronaut
    elif texture == "missing.png":
        texture = tmp_path / "missing.png"
    args = ["--texture", texture]
    if landmarks is not None:
        args += ["--texture-landmarks", landmark_option(landmarks)]
    out = tmp_path / "out"
    out.mkdir()
    outcome = facetrack("synth", "--out", out / "take", *args, *TINY)
    outcome.assert_refused(*words)
    assert_nothing_written(out)


def test_out_whose_parent_is_missing_is_refused(facetrack: Facetrack, tmp_path: Path) -> None:
    outcome = facetrack("synth", "--out", tmp_path / "no" / "take", *TINY)
    outcome.assert_refused(str(tmp_path / "no"))
    assert_nothing_written(tmp_path)


def test_non_empty_out_without_force_is_refused_and_kept(
    facetrack: Facetrack, tmp_path: Path
) -> None:
    out = tmp_path / "take"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    outcome = facetrack("synth", "--out", out, *TINY)
    outcome.assert_refused(str(out), "--force")
    assert_nothing_written(tmp_path, {"take"})
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "mine\n"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--size", "99998x99998"], ["--size 99998x99998", "at most 4096x4096"]),
        (["--size", "99999x99999"], ["--size 99999x99999", "at most 4096x4096"]),
        (["--size", "4098x240"], ["--size 4098x240", "at most 4096x4096"]),
        (["--size", "14x320"], ["--size 14x320", "at least 16x16"]),
        (["--size", "0x0"], ["--size 0x0", "at least 16x16"]),
        (["--size", "321x240"], ["--size 321x240", "even"]),
        (["--duration", "3601"], ["--duration 3601", "at most 3600 s"]),
        (["--fps", "241"], ["--fps 241", "from 1 to 240"]),
        (["--fps", "0.5"], ["--fps 0.5", "from 1 to 240"]),
        (["--duration", "1000", "--fps", "240"], ["240000 frames", "at most 216000"]),
    ],
)
def test_limits_are_refused_up_front_naming_the_limit(
    facetrack: Facetrack, tmp_path: Path, args: list[str], words: list[str]
) -> None:
    """Refused before the face model is built (the test has no model to build), nothing made."""
    outcome = facetrack("synth", "--out", tmp_path / "take", *args, "--quiet")
    outcome.assert_refused(*words)
    assert outcome.code == 2
    assert_nothing_written(tmp_path)


@pytest.mark.usefixtures("fast_model")
def test_an_encoder_failure_names_the_output_not_a_temporary_folder(
    facetrack: Facetrack, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A VideoSink that cannot open (here: a fourcc FFmpeg does not know) is reported by the
    video's final name; the temporary folder it was written in is gone."""
    import facetrack_cli.io.video as video

    monkeypatch.setitem(video.CODECS, "huffyuv", "ZZZZ")
    out = tmp_path / "take"
    outcome = facetrack("synth", "--out", out, *TINY)
    # FFmpeg prints its own notice about the tag before facetrack's one line
    errors = [line for line in outcome.stderr.splitlines() if line.startswith("facetrack:")]
    assert outcome.code == 1 and len(errors) == 1, outcome.stderr
    assert errors[0].startswith(f"facetrack: error: {out / 'video.mkv'}: "), errors[0]
    assert ".part" not in outcome.stderr
    assert_nothing_written(tmp_path)
