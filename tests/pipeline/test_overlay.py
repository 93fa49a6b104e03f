"""``track --overlay``: the preview read back with OpenCV and checked against the tracking CSV.

One short synthetic take is rendered, trained on and tracked once (module fixture); the
preview is decoded frame by frame and checked against the CSV written beside it.
"""

from __future__ import annotations

import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import MUSCLE_NAMES
from facetrack_cli.io.states import read_states
from facetrack_cli.io.video import VideoSink
from facetrack_cli.match.tracker import ROI_REGIONS
from facetrack_cli.pipeline.overlay import (
    GAUGES,
    REGION_COLOURS,
    Style,
    best_templates,
    draw_gauges,
    face_scene,
    write_overlay,
)
from facetrack_cli.pipeline.synth import SynthOptions, synthesize
from facetrack_cli.pipeline.track import TrackModel, TrackOptions, load_model, track_one
from facetrack_cli.pipeline.train import save, train
from facetrack_cli.render.camera import Camera, Pose
from facetrack_cli.render.scene import Light, project_rois, render

SIZE = (160, 120)


@dataclass(frozen=True)
class Tracked:
    root: Path
    video: Path
    model: TrackModel
    states: pd.DataFrame  # the CSV as written
    table: pd.DataFrame  # the EXR as written: the tracked float32 values
    preview: Path


def decode(path: Path) -> np.ndarray:
    """Every frame of a video file, (N, H, W, 3) uint8 BGR, by OpenCV alone."""
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return np.stack(frames)


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> Tracked:
    root = tmp_path_factory.mktemp("overlay")
    options = SynthOptions(duration=1.0, size=SIZE, labels_per_expression=1, label_mixtures=0,
                           label_views=())
    take = synthesize(root / "take", options, quiet=True)
    model_path = root / "model.ftm"
    save(train(take.labels, quiet=True), model_path)
    track_one(
        take.video,
        model_path,
        TrackOptions(quiet=True),
        csv=root / "states.csv",
        exr=root / "states.exr",
        overlay=root / "preview.mp4",
    )
    return Tracked(
        root=root,
        video=take.video,
        model=load_model(model_path),
        states=pd.read_csv(root / "states.csv"),
        table=read_states(root / "states.exr"),
        preview=root / "preview.mp4",
    )


@pytest.fixture(scope="module")
def preview(tracked: Tracked) -> np.ndarray:
    return decode(tracked.preview)


@pytest.fixture(scope="module")
def source(tracked: Tracked) -> np.ndarray:
    return decode(tracked.video)


def perimeter(box: np.ndarray, inset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the one-pixel outline of box (x, y, w, h), shrunk by ``inset``."""
    x0, y0 = round(box[0]) + inset, round(box[1]) + inset
    x1, y1 = round(box[0] + box[2] - 1) - inset, round(box[1] + box[3] - 1) - inset
    xs, ys = np.arange(x0, x1 + 1), np.arange(y0, y1 + 1)
    cols = np.concatenate([xs, xs, np.full(len(ys), x0), np.full(len(ys), x1)])
    rows = np.concatenate([np.full(len(xs), y0), np.full(len(xs), y1), ys, ys])
    return rows, cols


def colour_distance(image: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                    colour: tuple[int, int, int]) -> float:
    """Median Euclidean BGR distance of the pixels at (rows, cols) from ``colour``."""
    pixels = image[rows, cols].astype(np.float64)
    return float(np.median(np.linalg.norm(pixels - np.asarray(colour, float), axis=1)))


def test_one_preview_frame_per_input_frame_side_by_side(
    tracked: Tracked, preview: np.ndarray, source: np.ndarray
) -> None:
    w, h = SIZE
    assert len(preview) == len(source) == len(tracked.states)
    assert preview.shape[1:] == (h, 2 * w, 3)
    # the left panel is the input frame (apart from what is drawn on it)
    diff = np.abs(preview[:, :, :w].astype(int) - source.astype(int))
    assert np.median(diff) < 6


def test_roi_boxes_in_their_colours_at_the_tracked_positions(
    tracked: Tracked, preview: np.ndarray, source: np.ndarray
) -> None:
    w = SIZE[0]
    for i in range(0, len(preview), 5):
        left = preview[i, :, :w]
        for region in ROI_REGIONS:
            box = tracked.states.loc[i, [f"roi.{region}.{c}" for c in "xywh"]].to_numpy(float)
            colour = REGION_COLOURS[region]
            rows, cols = perimeter(box)
            drawn = colour_distance(left, rows, cols, colour)
            under = colour_distance(source[i], rows, cols, colour)
            elsewhere = colour_distance(left, *perimeter(box, inset=4), colour)
            # lossy mp4v with 4:2:0 chroma smears the saturated lines, but they stay far
            # closer to their colour than the input there or a box 4 px inside
            assert drawn < 0.5 * under, (i, region, drawn, under)
            assert drawn < 0.5 * elsewhere, (i, region, drawn, elsewhere)


def test_face_panel_shows_the_model_and_follows_jaw_open(
    tracked: Tracked, preview: np.ndarray
) -> None:
    w, h = SIZE
    jaw = tracked.states["x.jaw_open"].to_numpy()
    closed, opened = int(np.nanargmin(jaw)), int(np.nanargmax(jaw))
    assert jaw[opened] - jaw[closed] > 0.3  # the take opens the mouth
    face, scene = face_scene()
    mx, my, mw, mh = (round(v) for v in project_rois(
        scene, np.zeros((face.mesh.n_nodes, 3)), 0.0, Pose(), Camera(w, h))["mouth"])
    right = preview[:, :, w:].astype(np.float64)
    face_area = right[:, :, w // 3:]  # clear of the gauges
    assert face_area.std(axis=(1, 2, 3)).min() > 15  # not flat
    mouth = right[:, my:my + mh, mx:mx + mw]
    change = np.abs(mouth[opened] - mouth[closed]).mean()
    still = np.abs(right[opened, :my // 2, w // 3:] - right[closed, :my // 2, w // 3:]).mean()
    # the mouth changes by several grey levels, far more than the forehead (codec noise)
    assert change > 3 and change > 10 * still, (change, still)
    # an open jaw shows the dark mouth cavity
    def dark(i: int) -> int:
        return int((mouth[i].mean(axis=2) < 70).sum())

    assert dark(opened) > dark(closed) + 10


def test_lost_frames_get_a_red_border_and_the_neutral_face(tracked: Tracked) -> None:
    w, h = SIZE
    table = tracked.table.copy()
    lost = np.arange(10, 15)
    table.loc[lost, "success"] = 0
    table.loc[lost, "confidence"] = 0.05
    table.loc[lost, [f"x.{m}" for m in tracked.model.muscles]] = np.nan
    out = tracked.root / "lost.mp4"
    write_overlay(tracked.video, table, tracked.model, out, quiet=True)
    frames = decode(out).astype(np.float64)

    ring = np.zeros((h, w), bool)
    ring[:3], ring[-3:], ring[:, :3], ring[:, -3:] = True, True, True, True
    border = frames[:, :, :w][:, ring]  # (N, ring pixels, 3)
    red = (border[..., 2] > 180) & (border[..., 0] < 90) & (border[..., 1] < 90)
    is_lost = np.isin(np.arange(len(frames)), lost)
    assert np.all(red.mean(axis=1)[is_lost] > 0.9)
    assert np.all(red.mean(axis=1)[~is_lost] < 0.1)

    face, scene = face_scene()
    neutral = render(scene, np.zeros((face.mesh.n_nodes, 3)), 0.0, Pose(), Light(),
                     Camera(w, h), supersample=1).astype(np.float64)
    area = np.s_[:, w // 3:]
    for i in lost:
        assert np.abs(frames[i, :, w:][area] - neutral[area]).mean() < 6


def test_best_template_per_region_is_the_highest_score(tracked: Tracked) -> None:
    names = tracked.model.manifest["templates"]
    regions = tracked.model.manifest["template_regions"]
    scores = tracked.states[[f"score.{t}" for t in names]]
    best, value = best_templates(scores.to_numpy(), regions, names)
    for k, region in enumerate(ROI_REGIONS):
        columns = [f"score.{t}" for t, r in zip(names, regions, strict=True) if r == region]
        winners = tracked.states[columns].idxmax(axis=1)
        expected = [c.split(".", 2)[2] for c in winners]
        assert best[:, k].tolist() == expected
        np.testing.assert_allclose(value[:, k], tracked.states[columns].max(axis=1))


def test_gauges_cover_every_muscle() -> None:
    shown = {m for g in GAUGES for m in (*g.left, *g.right)}
    assert shown | {"gaze_x"} == set(MUSCLE_NAMES)
    for g in GAUGES:
        # image-left bars are the subject's right muscles, as they appear in the image
        assert all(not m.endswith("_l") for m in g.left)
        assert all(not m.endswith("_r") for m in g.right)


def _repeat(tracked: Tracked, times: int) -> tuple[Path, pd.DataFrame]:
    """The take's video played ``times`` times over (lossless), and its table likewise."""
    frames = decode(tracked.video)
    path = tracked.root / f"take_x{times}.mkv"
    with VideoSink(path, 30.0, SIZE) as sink:
        for _ in range(times):
            for f in frames:
                sink.write(f)
    table = pd.concat([tracked.table] * times, ignore_index=True)
    table["frame"] = np.arange(len(table))
    return path, table


def test_memory_does_not_grow_with_the_video(tracked: Tracked) -> None:
    face_scene()  # built already; keep its one-off cost out of the measurement
    peaks = []
    for times in (1, 4):
        video, table = _repeat(tracked, times)
        tracemalloc.start()
        write_overlay(video, table, tracked.model, tracked.root / f"mem{times}.mp4", quiet=True)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    extra_frames = 3 * len(tracked.table)
    one_frame = SIZE[0] * SIZE[1] * 3
    # keeping even a tenth of the extra frames would cost more than this
    assert peaks[1] - peaks[0] < extra_frames * one_frame / 10, peaks


@pytest.mark.parametrize("rows", [-1, 1])
def test_a_table_that_does_not_fit_the_video_is_refused(tracked: Tracked, rows: int) -> None:
    table = tracked.table
    table = table.iloc[:rows] if rows < 0 else pd.concat([table, table.iloc[-rows:]])
    out = tracked.root / f"mismatch{rows}.mp4"
    with pytest.raises(FacetrackError, match="frames"):
        write_overlay(tracked.video, table, tracked.model, out, quiet=True)
    assert not out.exists()
    assert not list(tracked.root.glob(f".mismatch{rows}*"))


def _gauge_pixels(x: np.ndarray, colour: tuple[int, int, int]) -> tuple[int, int]:
    """Pixels of ``colour`` left and right of the gauges' centre line, on a black panel."""
    image = np.zeros((240, 320, 3), np.uint8)
    draw_gauges(image, x, Style(240))
    hit = np.all(image == colour, axis=2)
    grey = np.all(image == (160, 160, 160), axis=2)  # the centre line
    centre = int(np.argmax(grey.sum(axis=0)))
    return int(hit[:, :centre].sum()), int(hit[:, centre + 1:].sum())


def test_gauge_bars_grow_with_the_estimate_on_the_muscle_side() -> None:
    x = np.zeros(len(MUSCLE_NAMES))
    jaw = MUSCLE_NAMES.index("jaw_open")
    lengths = []
    for value in (0.25, 0.75):
        x[jaw] = value
        left, right = _gauge_pixels(x, REGION_COLOURS["mouth"])
        assert left == right  # unpaired: symmetric
        lengths.append(left)
    assert lengths[1] == pytest.approx(3 * lengths[0], rel=0.2)
    # the subject's left lid is on the image right
    x[:] = 0.0
    x[MUSCLE_NAMES.index("orbicularis_oculi_l")] = 1.0
    left, right = _gauge_pixels(x, REGION_COLOURS["eye_l"])
    assert left == 0 and right > 0
    x[:] = np.nan  # lost: no bars at all
    assert _gauge_pixels(x, REGION_COLOURS["mouth"]) == (0, 0)
