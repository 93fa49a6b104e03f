"""``pipeline.track``: chunking changes no row; other resolutions and frame shapes; videos
without a face."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
import pytest
from support.accuracy import mean_r
from support.video import first_frames, placed, write_video

from facetrack_cli.fem.muscles import MUSCLE_NAMES, activation_bounds
from facetrack_cli.io.video import VideoSink, open_video
from facetrack_cli.match import align
from facetrack_cli.match.tracker import SEARCH_EVERY, FaceTracker, Measurement
from facetrack_cli.pipeline import track as track_module
from facetrack_cli.pipeline.scaling import FrameScale
from facetrack_cli.pipeline.synth import SynthOptions, synthesize
from facetrack_cli.pipeline.track import (
    TrackOptions,
    estimate,
    load_model,
    measure_video,
    prefetch,
    regroup,
    track_video,
    video_scale,
    with_estimates,
)
from facetrack_cli.pipeline.train import save, train

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
CLIP = FIXTURES / "clip"
VIDEO = CLIP / "video.mp4"
REGIONS = ("brows", "eye_l", "eye_r", "mouth", "face")


def centre_errors(states: pd.DataFrame, truth: pd.DataFrame, region: str) -> np.ndarray:
    """Mean |tracked − true| ROI centre, (x, y) pixels."""
    errors = []
    for pos, size in (("x", "w"), ("y", "h")):
        tracked = states[f"roi.{region}.{pos}"] + states[f"roi.{region}.{size}"] / 2
        true = truth[f"roi.{region}.{pos}"] + truth[f"roi.{region}.{size}"] / 2
        errors.append(float(np.abs(tracked - true).mean()))
    return np.array(errors)


def numbered_batches(sizes: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Batches of (n, 2, 3) frames whose pixels hold their frame number, and timestamps."""
    out, start = [], 0
    for n in sizes:
        idx = np.arange(start, start + n)
        out.append((np.broadcast_to(idx[:, None, None], (n, 2, 3)).copy(), idx / 30.0))
        start += n
    return out


@pytest.mark.parametrize("sizes", [[8, 8, 8], [3, 5, 1, 15, 2], [20], [1] * 11, [16, 4]])
def test_regroup_gives_groups_of_exactly_the_size_in_order(sizes: list[int]) -> None:
    groups = list(regroup(numbered_batches(sizes), 8))
    total = sum(sizes)
    assert [len(f) for f, _ in groups] == [8] * (total // 8) + ([total % 8] if total % 8 else [])
    frames = np.concatenate([f for f, _ in groups])
    stamps = np.concatenate([t for _, t in groups])
    np.testing.assert_array_equal(frames[:, 0, 0], np.arange(total))
    np.testing.assert_array_equal(stamps, np.arange(total) / 30.0)


def test_prefetch_converts_in_order_and_hands_errors_over() -> None:
    batches = numbered_batches([4, 4, 2])
    got = list(prefetch(iter(batches), lambda f: f.astype(np.float32) * 2))
    assert [g.dtype for g, _ in got] == [np.float32] * 3
    np.testing.assert_array_equal(np.concatenate([g for g, _ in got])[:, 0, 0],
                                  2 * np.arange(10))

    def failing() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        yield batches[0]
        raise OSError("disk gone")

    stream = prefetch(failing(), lambda f: f.copy())
    next(stream)
    with pytest.raises(OSError, match="disk gone"):
        next(stream)


def test_chunk_size_does_not_change_the_rows(clip_model: Path) -> None:
    model = load_model(clip_model)
    one, fps_one, _ = measure_video(VIDEO, model, TrackOptions(batch=1, quiet=True))
    many, fps_many, _ = measure_video(VIDEO, model, TrackOptions(batch=32, quiet=True))
    assert fps_one == fps_many == 30.0
    assert len(one) == 120
    pd.testing.assert_frame_equal(one, many, check_exact=True)
    for kind in ("ctkf", "smooth"):
        a, attrs = track_video(VIDEO, model, TrackOptions(filter=kind, batch=1, quiet=True))
        b, _ = track_video(VIDEO, model, TrackOptions(filter=kind, batch=32, quiet=True))
        pd.testing.assert_frame_equal(a, b, check_exact=True)
        assert attrs["filter"] == kind and attrs["fps"] == 30.0


@pytest.mark.parametrize("kind", ["ctkf", "predictive", "smooth"])
def test_estimates_are_held_to_the_controls_bounds(
    clip_model: Path, kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = load_model(clip_model)
    n, k = 90, len(model.muscles)
    jaw = model.muscles.index("jaw_open")
    Y = np.zeros((n, k))
    Y[:, model.muscles.index("gaze_x")] = np.linspace(-1.0, 1.0, n)
    Y[20:40, jaw] = np.linspace(0.0, 1.0, 20)  # a fast opening, then doubt: predicted through
    Y[40:, jaw] = 1.0
    confidence = np.where((np.arange(n) >= 40) & (np.arange(n) < 60), 0.1, 1.0)
    table = pd.DataFrame({"frame": np.arange(n), "timestamp": np.arange(n) / 30.0,
                          "success": np.ones(n, np.int64), "confidence": confidence,
                          **{f"y.{m}": Y[:, j] for j, m in enumerate(model.muscles)}})
    X = estimate(table, model, kind, 30.0)
    low, high = activation_bounds(model.muscles)
    monkeypatch.setattr(track_module, "activation_bounds",
                        lambda names: (np.full(len(names), -np.inf), np.full(len(names), np.inf)))
    free = estimate(table, model, kind, 30.0)
    assert (free > high).any() or (free < low).any()  # the filter alone leaves the range
    np.testing.assert_array_equal(X, np.clip(free, low, high).astype(np.float32))


# --- another resolution --------------------------------------------------------------------


@pytest.fixture(scope="module")
def vga_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("vga") / "take"
    options = SynthOptions(seed=7, duration=0.6, size=(640, 480), labels_per_expression=1,
                           label_mixtures=0, label_views=())
    synthesize(out, options, quiet=True)
    return out


@pytest.fixture(scope="module")
def half_size_model(tmp_path_factory: pytest.TempPathFactory, vga_take: Path) -> Path:
    """A model trained at 320×240: the take's 640×480 labels halved (INTER_AREA, ROIs / 2)."""
    folder = tmp_path_factory.mktemp("labels320")
    labels = pd.read_csv(vga_take / "labels" / "labels.csv")
    for name in labels["image"]:
        image = cv2.imread(str(vga_take / "labels" / name))
        assert image is not None
        cv2.imwrite(str(folder / name), cv2.resize(image, (320, 240), interpolation=cv2.INTER_AREA))
    roi = [c for c in labels.columns if c.startswith("roi.")]
    labels[roi] = labels[roi] / 2
    labels.to_csv(folder / "labels.csv", index=False)
    path = folder.parent / "model320.ftm"
    save(train(folder, quiet=True), path)
    return path


def test_a_model_trained_at_half_the_size_tracks_the_full_size_video(
    vga_take: Path, half_size_model: Path
) -> None:
    model = load_model(half_size_model)
    assert model.size == (320, 240)
    states, _ = track_video(vga_take / "video.mkv", model, TrackOptions(filter="none", quiet=True))
    truth = pd.read_csv(vga_take / "truth.csv")
    assert len(states) == len(truth) == 18
    assert states["success"].mean() >= 0.9
    for region in REGIONS:  # ROIs come back in the video's own pixels
        assert (centre_errors(states, truth, region) < 6.0).all(), region
        ratio = (states[f"roi.{region}.w"] / truth[f"roi.{region}.w"]).mean()
        assert 0.7 < ratio < 1.5, (region, ratio)
    jaw = np.corrcoef(states["y.jaw_open"], truth["a.jaw_open"])[0, 1]
    assert jaw > 0.8


def test_a_4_3_video_is_resized_as_before(
    vga_take: Path, half_size_model: Path, clip_model: Path
) -> None:
    """A video of the training frames' shape whose face has its trained size is resized by
    the training height over its own, as it always was, by the same tracker: the same rows
    to the bit (the fixture clip at its model's 320x240, and a 640x480 take halved)."""
    for video, bundle in ((VIDEO, clip_model), (vga_take / "video.mkv", half_size_model)):
        model = load_model(bundle)
        states, attrs = track_video(video, model, TrackOptions(quiet=True))
        before = FrameScale(model.size[1] / open_video(video).size[1])
        table, fps, _ = measure_video(video, model, TrackOptions(quiet=True), before)
        X = estimate(table, model, "predictive", fps)
        pd.testing.assert_frame_equal(states, with_estimates(table, X, model.muscles),
                                      check_exact=True)
        assert attrs["frame_scale"] == before.factor


# --- other frame shapes: the same take padded, scaled, shrunk -------------------------------


@pytest.fixture(scope="module")
def clip_frames() -> list[np.ndarray]:
    return first_frames(VIDEO, 120)


@pytest.fixture(scope="module")
def clip_states(tmp_path_factory: pytest.TempPathFactory, clip_model: Path,
                clip_frames: list[np.ndarray]) -> pd.DataFrame:
    """The fixture clip's frames (as HuffYUV, like the padded copies) tracked."""
    video = write_video(tmp_path_factory.mktemp("original") / "clip.mkv", clip_frames)
    return track_video(video, load_model(clip_model), TrackOptions(quiet=True))[0]


@pytest.mark.parametrize("size", [(428, 240), (320, 568), (640, 240)], ids=["16:9", "9:16", "8:3"])
def test_a_padded_take_tracks_as_the_original(
    tmp_path: Path, clip_model: Path, clip_frames: list[np.ndarray], clip_states: pd.DataFrame,
    size: tuple[int, int],
) -> None:
    """Pillar- and letter-boxed: the face, and so the factor, are the original's; its boxes
    are the original's moved by the padding, its accuracy the original's."""
    frames, (x, y) = placed(clip_frames, 1.0, size)
    states, attrs = track_video(write_video(tmp_path / "padded.mkv", frames),
                                load_model(clip_model), TrackOptions(quiet=True))
    assert attrs["frame_scale"] == 1.0 and states["success"].all()
    truth = pd.read_csv(CLIP / "truth.csv")
    assert abs(mean_r(states, truth) - mean_r(clip_states, truth)) < 0.005
    for c, offset in (("x", x), ("y", y), ("w", 0), ("h", 0)):
        moved = states[f"roi.face.{c}"] - clip_states[f"roi.face.{c}"] - offset
        assert np.abs(moved).max() < 1.0, (c, np.abs(moved).max())


@pytest.mark.parametrize(("k", "size"), [(2.0, (854, 480)), (0.75, (320, 180))])
def test_a_scaled_take_padded_to_16_9_tracks_as_the_original(
    tmp_path: Path, clip_model: Path, clip_frames: list[np.ndarray], clip_states: pd.DataFrame,
    k: float, size: tuple[int, int],
) -> None:
    frames, _ = placed(clip_frames, k, size)
    states, attrs = track_video(write_video(tmp_path / "scaled.mkv", frames),
                                load_model(clip_model), TrackOptions(quiet=True))
    assert attrs["frame_scale"] == pytest.approx(1 / k)
    truth = pd.read_csv(CLIP / "truth.csv")
    assert abs(mean_r(states, truth) - mean_r(clip_states, truth)) < 0.01


def test_a_face_smaller_than_the_model_is_tracked_at_its_own_pixels(
    tmp_path: Path, clip_model: Path, clip_frames: list[np.ndarray], clip_states: pd.DataFrame,
) -> None:
    """The clip at half size inside a frame of its own size: not enlarged (the factor 1),
    its face box the original's halved and moved (the centre within a pixel, the size
    within 2.5 %), tracked nearly as well."""
    frames, (x, y) = placed(clip_frames, 0.5, (320, 240))
    states, attrs = track_video(write_video(tmp_path / "small.mkv", frames),
                                load_model(clip_model), TrackOptions(quiet=True))
    assert attrs["frame_scale"] == 1.0 and states["success"].all()
    for c, size, offset in (("x", "w", x), ("y", "h", y)):
        centre, original = (t[f"roi.face.{c}"] + t[f"roi.face.{size}"] / 2
                            for t in (states, clip_states))
        assert np.abs(centre - original / 2 - offset).max() < 1.0, c
        ratio = 2 * states[f"roi.face.{size}"] / clip_states[f"roi.face.{size}"]
        assert np.abs(ratio - 1).max() < 0.025, size
    truth = pd.read_csv(CLIP / "truth.csv")
    assert mean_r(states, truth) > mean_r(clip_states, truth) - 0.02


# --- no face -------------------------------------------------------------------------------


@pytest.mark.parametrize("content", ["grey", "noise"])
@pytest.mark.parametrize("kind", ["none", "predictive", "smooth"])
def test_a_video_without_a_face_gives_failed_rows(
    tmp_path: Path, clip_model: Path, content: str, kind: str
) -> None:
    rng = np.random.default_rng(5)
    frames = [
        np.full((240, 320, 3), 128, np.uint8)
        if content == "grey"
        else rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
        for _ in range(12)
    ]
    video = write_video(tmp_path / f"{content}.mkv", frames)
    states, _ = track_video(video, load_model(clip_model), TrackOptions(filter=kind, quiet=True))
    assert len(states) == 12
    assert (states["success"] == 0).all()
    assert (states["confidence"] < 0.3).all()
    for prefix in ("x", "y"):
        assert states[[f"{prefix}.{m}" for m in MUSCLE_NAMES]].isna().all().all()


def test_a_face_that_leaves_and_returns_is_found_again(tmp_path: Path, clip_model: Path) -> None:
    face = first_frames(VIDEO, 60)
    grey = [np.full((240, 320, 3), 128, np.uint8)] * 15
    video = write_video(tmp_path / "gap.mkv", face[:30] + grey + face[30:])
    states, _ = track_video(video, load_model(clip_model), TrackOptions(quiet=True))
    success = states["success"].to_numpy()
    assert success[:30].all() and not success[30:45].any() and success[45:].all()
    x = states[[f"x.{m}" for m in MUSCLE_NAMES]].to_numpy()
    assert np.isnan(x[30:45]).all() and np.isfinite(x[:30]).all() and np.isfinite(x[45:]).all()
    assert states["confidence"][30:45].max() < states["confidence"][45:].min()


def test_a_brief_loss_is_recovered_near_the_last_pose(
    tmp_path: Path, clip_model: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    face = first_frames(VIDEO, 40)
    grey = [np.full((240, 320, 3), 128, np.uint8)] * 2
    video = write_video(tmp_path / "blink.mkv", face[:20] + grey + face[20:])
    model = load_model(clip_model)
    scale = video_scale(open_video(video), model)  # its own search for the face not counted
    monkeypatch.setattr(track_module, "video_scale", lambda video, model, engine: scale)
    searched: list[int] = []  # scales tried by each of the tracker's acquisitions
    acquire = FaceTracker.acquire

    def counting(self: FaceTracker, frame: np.ndarray, scales: np.ndarray | None = None,
                 **kw: Any) -> tuple[np.ndarray, float]:
        searched.append(11 if scales is None else len(scales))
        return acquire(self, frame, scales, **kw)

    monkeypatch.setattr(FaceTracker, "acquire", counting)
    states, _ = track_video(video, model, TrackOptions(quiet=True))
    success = states["success"].to_numpy()
    assert success[:20].all() and not success[20:22].any() and success[22:].all()
    # the first acquisition searches everywhere; the first lost frame tries near the last
    # pose, fails, and searches everywhere; the frames after it (within SEARCH_EVERY) are
    # measured where the face was last, which finds its return with no search at all
    assert searched == [11, 3, 11]
    # and tracked as well as without the loss (ROI centres within 0.5 px of it)
    plain, _ = track_video(VIDEO, load_model(clip_model), TrackOptions(quiet=True))
    after = states.iloc[22:].reset_index(drop=True)
    unbroken = plain.iloc[20:40].reset_index(drop=True)
    for region in REGIONS:
        assert (centre_errors(after, unbroken, region) < 0.5).all(), region


@pytest.mark.parametrize("doubted", [[7], list(range(8))])
def test_the_next_group_is_predicted_from_trusted_frames(
    clip_model: Path, monkeypatch: pytest.MonkeyPatch, doubted: list[int]
) -> None:
    model = load_model(clip_model)
    tracker = FaceTracker(model.local, model.face, model.layout)
    T = len(model.local) + len(model.face)
    tx = np.arange(8.0)
    tx[7] = 30.0  # the last frame's pose jumps
    confidence = np.ones(8)
    confidence[doubted] = 0.3  # success, but under TRUSTED_CONFIDENCE
    starts: list[np.ndarray] = []

    def measured(frames: np.ndarray, S0: np.ndarray) -> Measurement:
        starts.append(S0.copy())
        S = np.stack([align.similarity(1.0, 0.0, x, 0.0) for x in tx[:len(frames)]])
        return Measurement(np.ones((len(frames), T)), np.zeros((len(frames), T, 2)), S,
                           np.ones(len(frames), bool), confidence[:len(frames)].copy())

    monkeypatch.setattr(tracker, "acquire", lambda frame: (align.similarity(1, 0, 0, 0), 1.0))
    monkeypatch.setattr(tracker, "measure", measured)
    frames = np.zeros((8, 240, 320), np.float32)
    tracker.track(frames)
    tracker.track(frames)
    predicted = starts[1][:, 0, 2]
    if doubted == [7]:  # from frames 5 and 6: held at 6 (they do not end the group)
        np.testing.assert_allclose(predicted, 6.0)
    else:  # none trusted: the frames that succeeded, 6 and 7, step 24 px a frame
        np.testing.assert_allclose(predicted, 30.0 + 24.0 * np.arange(1, 9))


def test_an_image_folder_tracks_like_the_video(tmp_path: Path, clip_model: Path) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    frames = first_frames(VIDEO, 20)
    for i, frame in enumerate(frames):  # numbered naturally: 1, 2, ..., 10, 11 ...
        cv2.imwrite(str(folder / f"frame{i + 1}.png"), frame)
    model = load_model(clip_model)
    from_folder, fps, _ = measure_video(folder, model, TrackOptions(quiet=True))
    video = write_video(tmp_path / "same.mkv", frames)  # lossless: the same pixels
    from_video, _, _ = measure_video(video, model, TrackOptions(quiet=True))
    assert fps == 30.0
    columns = [c for c in from_video.columns if c != "timestamp"]
    pd.testing.assert_frame_equal(from_folder[columns], from_video[columns], check_exact=True)


def test_another_face_is_not_tracked_and_the_trained_one_is_reacquired(
    clip_model: Path, tmp_path: Path
) -> None:
    """The fixture clip's face (face 0), another procedural face, then the clip again at
    another place: rows of the other face say success 0, and the trained face is found
    again within the frames between two searches for it (``SEARCH_EVERY``)."""
    other = synthesize(tmp_path / "other", SynthOptions(
        face=5, seed=9, duration=1.0, timeline="random", labels_per_expression=1,
        label_mixtures=0, label_views=()), quiet=True)  # fmt: skip
    clip = first_frames(VIDEO, 30)
    stranger = first_frames(other.video, 30)
    moved = [np.roll(f, (12, -20), axis=(0, 1)) for f in clip]
    spliced = tmp_path / "spliced.mkv"
    with VideoSink(spliced, 30.0, (320, 240)) as sink:
        for frame in [*clip, *stranger, *moved]:
            sink.write(frame)
    table, _, _ = measure_video(spliced, load_model(clip_model), TrackOptions(quiet=True))
    success, confidence = table["success"].to_numpy(), table["confidence"].to_numpy()
    back = 60 + SEARCH_EVERY
    assert success[:30].all() and success[back:].all()
    assert not success[30:60].any() and (confidence[30:60] == 0).all()
    # where the trained face is back, its ROI follows it to the shifted place
    x = table["roi.face.x"].to_numpy()
    shift = x[back:] - x[back - 60:30]
    assert np.allclose(shift, -20, atol=2.0), shift
