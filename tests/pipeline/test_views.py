"""View-based models: templates and networks per head view, chosen by the estimated head turn.

The oracle is the renderer: a synthetic take's ``truth.csv`` holds the head's true yaw and
pitch, which the tracker never sees. The blending weights are checked in closed form.
"""

from __future__ import annotations

import functools
import itertools
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.fem.muscles import activation_bounds
from facetrack_cli.io.bundle import load_bundle
from facetrack_cli.io.video import open_video
from facetrack_cli.match import views as views_module
from facetrack_cli.match.tracker import GROUP, FaceTracker, one_thread
from facetrack_cli.match.views import BLEND_BAND, MIN_BLEND_WEIGHT, blend_weights, grid_of
from facetrack_cli.pipeline import trackmodel as trackmodel_module
from facetrack_cli.pipeline.synth import SynthOptions, synthesize, view_name
from facetrack_cli.pipeline.track import TrackOptions, load_model, measure_video
from facetrack_cli.pipeline.train import save, train
from facetrack_cli.render.conditions import Conditions

VIEWS = ((-15.0, 0.0), (15.0, 0.0))


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Labels at the front and yaw ±15° views, a model trained on them, and a test take
    whose head turns ±15° (another seed)."""
    root = tmp_path_factory.mktemp("views")
    labels = SynthOptions(seed=3, duration=0.2, labels_per_expression=1, label_mixtures=0,
                          label_views=VIEWS, labels_per_view=1, view_mixtures=4)
    synthesize(root / "train", labels, quiet=True)
    test = SynthOptions(seed=5, duration=3.0, timeline="random", labels_per_expression=1,
                        label_mixtures=0, label_views=(),
                        conditions=Conditions(pose_yaw=15.0))
    synthesize(root / "test", test, quiet=True)
    save(train(root / "train" / "labels", quiet=True), root / "views.ftm")
    return root


def test_synth_labels_every_view_with_its_head_turn(takes: Path) -> None:
    table = pd.read_csv(takes / "train" / "labels" / "labels.csv")
    assert list(dict.fromkeys(table["view"])) == ["front", "yaw-15", "yaw+15"]
    for (yaw, pitch), group in zip(VIEWS, (table[table["view"] == view_name(*v)]
                                           for v in VIEWS), strict=True):
        first = group.iloc[0]  # the view's own pose: its neutral defines its templates
        assert (first["pose.yaw"], first["pose.pitch"]) == (yaw, pitch)
        # the rest lie within the view's spread (yaw ±5°, pitch ±5°)
        assert np.all(np.abs(group["pose.yaw"] - yaw) <= 5.0)
        assert np.all(np.abs(group["pose.pitch"] - pitch) <= 5.0)
        assert (group["template"] == 0).sum() == 4  # its mixtures
    front = table[table["view"] == "front"]
    assert front.iloc[0]["pose.yaw"] == 0.0 and front.iloc[0]["pose.pitch"] == 0.0


def test_model_holds_a_tracker_per_view_with_the_same_templates(takes: Path) -> None:
    manifest, arrays = load_bundle(takes / "views.ftm")
    assert [v["name"] for v in manifest["views"]] == ["front", "yaw-15", "yaw+15"]
    assert [(v["yaw"], v["pitch"]) for v in manifest["views"]] == [(0, 0), *VIEWS]
    pose = [n for n, r in zip(manifest["templates"], manifest["template_regions"], strict=True)
            if r == "pose"]
    assert pose == ["pose.front", "pose.yaw-15", "pose.yaw+15"]
    assert not set(pose) & set(manifest["feature_templates"])  # no network reads them
    model = load_model(takes / "views.ftm")
    assert len(model.views) == 3 and model.pose is not None
    for view in model.views[1:]:
        assert view.local.names == model.local.names and view.face.names == model.face.names
        # another view's templates are other pixels (the face seen turned)
        assert any(not np.array_equal(a, b)
                   for a, b in zip(view.local.templates, model.local.templates, strict=True))
    # the pose templates are the same in every view's bank
    k = model.face.names.index("pose.yaw+15")
    for view in model.views:
        np.testing.assert_array_equal(view.face.templates[k], model.face.templates[k])


@pytest.fixture(scope="module")
def tracked(takes: Path) -> pd.DataFrame:
    """The test take's states by the view model (the default blend)."""
    model = load_model(takes / "views.ftm")
    table, _, _ = measure_video(next((takes / "test").glob("video.*")), model,
                                TrackOptions(quiet=True))
    return table


def test_head_turn_is_estimated_and_exported(takes: Path, tracked: pd.DataFrame) -> None:
    table = tracked
    truth = pd.read_csv(takes / "test" / "truth.csv")
    assert table["success"].all()
    yaw, true_yaw = table["pose.yaw"].to_numpy(), truth["pose.yaw"].to_numpy()
    assert np.ptp(true_yaw) > 20.0  # the take does turn
    error = np.abs(yaw - true_yaw)
    assert np.median(error) < 2.0 and np.percentile(error, 95) < 5.0, np.percentile(error, 95)
    assert np.corrcoef(yaw, true_yaw)[0, 1] > 0.95
    assert np.all(np.abs(table["pose.pitch"]) < 5.0)  # the take does not nod


def test_views_track_turned_faces_better_than_the_front_view_alone(takes: Path) -> None:
    """Frames where the head is turned past 10°: the brow templates of the turned views
    match better than the front view's do."""
    video = next((takes / "test").glob("video.*"))
    views = load_model(takes / "views.ftm")
    truth = pd.read_csv(takes / "test" / "truth.csv")
    turned = np.abs(truth["pose.yaw"].to_numpy()) > 10.0
    assert turned.sum() > 10
    front_only = takes / "front"
    table = pd.read_csv(takes / "train" / "labels" / "labels.csv")
    shutil.copytree(takes / "train" / "labels", front_only)
    table[table["view"] == "front"].to_csv(front_only / "labels.csv", index=False)
    save(train(front_only, quiet=True), takes / "front.ftm")
    front = load_model(takes / "front.ftm")
    best = {}
    for name, model in (("views", views), ("front", front)):
        states, _, _ = measure_video(video, model, TrackOptions(quiet=True))
        brows = [c for c in states.columns if c.startswith("score.brows.")]
        best[name] = states[brows].max(axis=1).to_numpy()[turned]
    assert np.median(best["views"]) > np.median(best["front"]) + 0.1, {
        k: float(np.median(v)) for k, v in best.items()}


def test_several_views_need_the_head_turn_of_every_frame(takes: Path, tmp_path: Path) -> None:
    folder = tmp_path / "labels"
    shutil.copytree(takes / "train" / "labels", folder)
    table = pd.read_csv(folder / "labels.csv")
    table.drop(columns=["pose.yaw", "pose.pitch"]).to_csv(folder / "labels.csv", index=False)
    with pytest.raises(FacetrackError, match=r"labels.csv: 3 views need the head turn of "
                                             r"every frame \(pose.yaw, pose.pitch columns\)"):
        train(folder, quiet=True)


def test_a_view_without_an_action_of_the_reference_is_refused(takes: Path,
                                                               tmp_path: Path) -> None:
    folder = tmp_path / "labels"
    shutil.copytree(takes / "train" / "labels", folder)
    table = pd.read_csv(folder / "labels.csv")
    keep = ~((table["view"] == "yaw+15") & (table["expression"] == "smile"))
    table[keep].to_csv(folder / "labels.csv", index=False)
    with pytest.raises(FacetrackError, match=r"view 'yaw\+15' lacks the action\(s\) of "
                                             r"template\(s\) .*mouth.smile"):
        train(folder, quiet=True)


GRID_VIEWS = np.array([[y, p] for y in (0.0, -10.0, 10.0, -20.0, 20.0) for p in (0.0, -10.0, 10.0)])


def test_views_on_a_yaw_pitch_grid_are_indexed_by_it() -> None:
    grid = grid_of(GRID_VIEWS)
    assert grid is not None and grid.shape == (5, 3)
    for i, yaw in enumerate((-20, -10, 0, 10, 20)):
        for j, pitch in enumerate((-10, 0, 10)):
            assert tuple(GRID_VIEWS[grid[i, j]]) == (yaw, pitch)
    assert grid_of(GRID_VIEWS[1:]) is None  # a node missing
    assert grid_of(np.array([[0.0, 0.0], [10.0, 5.0]])) is None  # no grid: not blended


@pytest.mark.parametrize("band", [0.25, BLEND_BAND, 0.75])
def test_blend_weights_are_a_partition_of_unity_and_one_view_inside_a_cell(band: float) -> None:
    grid = grid_of(GRID_VIEWS)
    assert grid is not None
    rng = np.random.default_rng(0)
    pose = rng.uniform([-25.0, -15.0], [25.0, 15.0], size=(2000, 2))
    W = blend_weights(pose, GRID_VIEWS, grid, band, floor=0.0)  # the ramps themselves
    assert np.all(W >= 0.0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    # only the views at the corners of the frame's grid cell share it
    far = np.abs(pose[:, None, :] - GRID_VIEWS[None]) >= 10.0
    assert np.all(W[far.any(axis=2)] == 0.0)
    assert np.all((W > 0).sum(axis=1) <= 4)
    # the weight of the nearest view; a frame further than band/2 of the spacing (10°)
    # from both its cell's borders (at ±5° from the node) is read by that view alone
    nearest = np.argmin(((pose[:, None, :] - GRID_VIEWS[None]) ** 2).sum(axis=2), axis=1)
    offset = np.abs(np.clip(pose, [-20.0, -10.0], [20.0, 10.0]) - GRID_VIEWS[nearest])
    inside = np.all(offset < 5.0 - 10.0 * band / 2, axis=1)
    assert inside.sum() > 20 and (~inside).sum() > 20
    np.testing.assert_array_equal(W[inside, nearest[inside]], 1.0)
    assert np.all(W[~inside].max(axis=1) < 1.0)
    # on the border of two cells (and away from the others) the two views share equally
    border = np.array([[5.0, 0.0], [-15.0, 0.0], [0.0, 5.0], [20.0, -5.0]])
    Wb = blend_weights(border, GRID_VIEWS, grid, band)
    assert np.all(np.sort(Wb, axis=1)[:, -2:] == 0.5)


@pytest.mark.parametrize("floor", [MIN_BLEND_WEIGHT, 0.1, 0.25])
def test_views_below_the_floor_leave_the_blend_to_the_others(floor: float) -> None:
    """A view that the ramps would give less than the floor drops out of the frame's blend:
    no weight lies between 0 and the floor, a frame's weights still sum to 1 and keep the
    others' proportions, and a frame that loses none keeps its weights bit for bit."""
    grid = grid_of(GRID_VIEWS)
    assert grid is not None
    pose = np.random.default_rng(2).uniform([-25.0, -15.0], [25.0, 15.0], size=(2000, 2))
    ramps = blend_weights(pose, GRID_VIEWS, grid, BLEND_BAND, floor=0.0)
    W = blend_weights(pose, GRID_VIEWS, grid, BLEND_BAND, floor=floor)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    assert not np.any((W > 0.0) & (floor > W))
    np.testing.assert_array_equal(W > 0.0, ramps >= floor)
    lost = ((ramps > 0.0) & (ramps < floor)).any(axis=1)
    assert 20 < lost.sum() < len(pose) - 20, lost.sum()
    np.testing.assert_array_equal(W[~lost], ramps[~lost])
    kept = np.where(ramps >= floor, ramps, 0.0)[lost]
    np.testing.assert_allclose(W[lost], kept / kept.sum(axis=1, keepdims=True), rtol=1e-12)
    with pytest.raises(ValueError, match="floor"):
        blend_weights(pose, GRID_VIEWS, grid, BLEND_BAND, floor=0.3)


def test_bilinear_band_interpolates_the_views_turns() -> None:
    """band 1 is bilinear interpolation: the weighted turns of the views are the frame's
    turn, and so is the weighted product yaw·pitch (exact for a bilinear function)."""
    grid = grid_of(GRID_VIEWS)
    assert grid is not None
    pose = np.random.default_rng(1).uniform([-20.0, -10.0], [20.0, 10.0], size=(500, 2))
    W = blend_weights(pose, GRID_VIEWS, grid, 1.0, floor=0.0)
    np.testing.assert_allclose(W @ GRID_VIEWS, pose, atol=1e-9)
    np.testing.assert_allclose(W @ (GRID_VIEWS[:, 0] * GRID_VIEWS[:, 1]), pose[:, 0] * pose[:, 1],
                               atol=1e-9)
    # past the outermost views, the nearest edge of the grid
    W = blend_weights(np.array([[30.0, 0.0], [0.0, -25.0]]), GRID_VIEWS, grid, 1.0)
    np.testing.assert_array_equal(W @ GRID_VIEWS, [[20.0, 0.0], [0.0, -10.0]])


def test_a_frame_inside_a_cell_is_read_by_its_views_networks_alone(
        takes: Path, tracked: pd.DataFrame) -> None:
    """Y(t) from the exported scores: a frame well inside a view's cell is that view's
    networks on them; near a border it blends views, whose scores the table does not hold."""
    model = load_model(takes / "views.ftm")
    views = np.array([[v.yaw, v.pitch] for v in model.views])
    grid = grid_of(views)
    assert grid is not None
    pose = tracked[["pose.yaw", "pose.pitch"]].to_numpy(np.float64)
    # well inside: one view even with a band a tenth of the spacing wider
    W = blend_weights(pose, views, grid, BLEND_BAND + 0.1)
    inside = W.max(axis=1) == 1.0
    assert 10 < inside.sum() < len(tracked) - 10, inside.sum()
    scores = tracked[[f"score.{n}" for n in model.manifest["templates"]]].to_numpy(np.float64)
    y = tracked[[f"y.{m}" for m in model.muscles]].to_numpy(np.float64)
    lo, hi = activation_bounds(model.muscles)
    alone = np.empty_like(y)
    for v in range(len(views)):
        rows = np.flatnonzero(W[:, v] == 1.0)
        alone[rows] = model.views[v].networks.predict(scores[rows][:, model.feature_index])
    np.testing.assert_allclose(y[inside], np.clip(alone[inside], lo, hi), atol=2e-3)
    # between views, the blend is no one view's reading of the exported scores
    shared = blend_weights(pose, views, grid, BLEND_BAND).max(axis=1) < 0.9
    assert shared.sum() > 10
    nearest = np.argmin(((pose[:, None, :] - views[None]) ** 2).sum(axis=2), axis=1)
    for v in range(len(views)):
        rows = np.flatnonzero(shared & (nearest == v))
        alone[rows] = model.views[v].networks.predict(scores[rows][:, model.feature_index])
    assert np.median(np.abs(y[shared] - np.clip(alone[shared], lo, hi)).max(axis=1)) > 0.01


def test_only_the_frames_turned_between_views_are_blended(
        takes: Path, tracked: pd.DataFrame, monkeypatch: pytest.MonkeyPatch) -> None:
    """Against the nearest view alone (band 0): the tracking, and so every exported score,
    is the same; Y(t) differs only on the frames that the renderer turned between two
    views (the views at 0 and ±15° share the frames near ±7.5°)."""
    model = load_model(takes / "views.ftm")
    monkeypatch.setattr(trackmodel_module, "ViewTracker",
                        functools.partial(views_module.ViewTracker, band=0.0))
    nearest, _, _ = measure_video(next((takes / "test").glob("video.*")), model,
                                  TrackOptions(quiet=True))
    kept = [c for c in tracked.columns if c.startswith(("score.", "peak.", "roi.", "pose."))]
    np.testing.assert_array_equal(tracked[kept].to_numpy(), nearest[kept].to_numpy())
    y = [f"y.{m}" for m in model.muscles]
    blended = np.abs(tracked[y].to_numpy() - nearest[y].to_numpy()).max(axis=1) > 1e-6
    truth = pd.read_csv(takes / "test" / "truth.csv")
    from_border = np.abs(np.abs(truth["pose.yaw"].to_numpy()) - 7.5)  # degrees
    half_band = 15.0 * BLEND_BAND / 2
    assert blended.sum() > 10 and (~blended).sum() > 10
    assert np.median(from_border[blended]) < half_band, np.median(from_border[blended])
    near_view = from_border > 7.5 - 1.5  # within 1.5° of a view's turn by the truth
    assert near_view.sum() > 10 and np.mean(blended[near_view]) < 0.1
    # the views are blended by the estimated turn, which is off the renderer's by up to
    # about 2° here (the frames 1–2.5° inside the band by the truth are blended or not by
    # the CPU's rounding): where the estimate puts a frame in the middle of the band (the
    # neighbour's weight at least 0.3), nearly every frame is blended, and outside the band
    # (within a degree of a view's turn, the band being wide) nearly none. Nearer the band's
    # outer edge the neighbour is turned 10° or more from its own view, and a frame that its
    # templates fail to match leaves the blend to the tracked view (ViewTracker._blend); how
    # many do there is the CPU's rounding again (a fifth to a quarter of them, seen).
    pose = tracked[["pose.yaw", "pose.pitch"]].to_numpy(np.float64)
    views = np.array([[v.yaw, v.pitch] for v in model.views])
    grid = grid_of(views)
    assert grid is not None
    neighbour = np.sort(blend_weights(pose, views, grid), axis=1)[:, -2]
    middle = neighbour >= 0.3
    assert middle.sum() > 10 and np.mean(blended[middle]) > 0.9
    estimated = np.abs(np.abs(pose[:, 0]) - 7.5)
    assert np.mean(blended[estimated > half_band + 1.0]) < 0.1
    # a blended frame's confidence is its views' (weighted as their outputs are)
    assert np.all(tracked["confidence"][~blended] == nearest["confidence"][~blended])


def test_a_view_below_the_floor_neither_measures_nor_reads_a_frame(
        takes: Path, tracked: pd.DataFrame, monkeypatch: pytest.MonkeyPatch) -> None:
    """A floor of 0.2 against none (and the default's tracking): the tracking, and so every
    exported score and turn, is the same; Y(t) differs only on frames where a view's weight
    falls below the floor (by the ramps of the exported turn), and those frames are measured
    fewer times: once fewer for each view that drops out, but for a view that measured the
    frame before the blend (it tracked the frame, which then went to its nearest view).
    (Where the view that drops out would have failed the frame, and so left its blend
    anyway, Y(t) stays as it was.)"""
    floor = 0.2
    model = load_model(takes / "views.ftm")
    video = next((takes / "test").glob("video.*"))
    measured: list[int] = []
    measure = FaceTracker.measure

    def counted(self: FaceTracker, frames: np.ndarray, S: np.ndarray) -> object:
        measured.append(len(frames))
        return measure(self, frames, S)

    monkeypatch.setattr(FaceTracker, "measure", counted)
    monkeypatch.setattr(trackmodel_module, "ViewTracker",
                        functools.partial(views_module.ViewTracker, floor=floor))
    again, _, _ = measure_video(video, model, TrackOptions(quiet=True))
    with_floor = sum(measured)
    measured.clear()
    monkeypatch.setattr(trackmodel_module, "ViewTracker",
                        functools.partial(views_module.ViewTracker, floor=0.0))
    nofloor, _, _ = measure_video(video, model, TrackOptions(quiet=True))
    kept = [c for c in tracked.columns if c.startswith(("score.", "peak.", "roi.", "pose."))]
    np.testing.assert_array_equal(again[kept].to_numpy(), tracked[kept].to_numpy())
    np.testing.assert_array_equal(nofloor[kept].to_numpy(), tracked[kept].to_numpy())
    views = np.array([[v.yaw, v.pitch] for v in model.views])
    grid = grid_of(views)
    assert grid is not None
    ramps = blend_weights(np.nan_to_num(tracked[["pose.yaw", "pose.pitch"]].to_numpy()),
                          views, grid, floor=0.0)
    below = (ramps > 0.0) & (floor > ramps) & tracked["success"].eq(1).to_numpy()[:, None]
    lost = below.any(axis=1)
    y = [f"y.{m}" for m in model.muscles]
    differs = (again[y].to_numpy() != nofloor[y].to_numpy()).any(axis=1)
    assert lost.sum() > 3, lost.sum()
    assert differs.any() and not np.any(differs & ~lost), (differs.sum(), lost.sum())
    saved = sum(measured) - with_floor
    assert lost.sum() / 2 <= saved <= below.sum(), (saved, lost.sum(), below.sum())


def test_every_view_measures_a_frame_alone_as_in_its_group(takes: Path) -> None:
    """On the tracker's one thread, a view measures a frame alone (a re-acquisition, a frame
    another view hands over, a blend) as it measures it among the frames of its group,
    within float32 rounding: MKL's sums of a product may depend on its number of rows (bit
    for bit the same on an Intel Xeon, up to 8e-7 apart on an AMD EPYC)."""
    model = load_model(takes / "views.ftm")
    video = open_video(next((takes / "test").glob("video.*")))
    tracker = model.tracker()
    with one_thread():
        for frames, _ in itertools.islice(video.batches(GROUP, grey=True), 4):
            frames = frames.astype(np.float32)
            S = tracker.track(frames)[0].S
            for view in tracker.trackers:
                group = view.measure(frames, S)
                for b in (0, 5):
                    alone = view.measure(frames[b:b + 1], S[b:b + 1])
                    for name, atol in (("scores", 1e-5), ("peaks", 1e-3), ("S", 1e-3),
                                       ("confidence", 1e-5)):
                        np.testing.assert_allclose(getattr(alone, name)[0],
                                                   getattr(group, name)[b], rtol=0,
                                                   atol=atol, err_msg=name)


def test_tracking_a_video_twice_gives_the_same_table(takes: Path, tracked: pd.DataFrame) -> None:
    """After the other tests' tracking in this process (other heap, other trackers built),
    the take tracks to the same table, bit for bit, as the first time (the views measure
    frames in other batches than in their groups: re-acquisitions, hand-overs, blends).
    tests/cli/test_track.py checks the CSV bytes of a fresh process."""
    again, _, _ = measure_video(next((takes / "test").glob("video.*")),
                                load_model(takes / "views.ftm"), TrackOptions(quiet=True))
    pd.testing.assert_frame_equal(again, tracked, check_exact=True)
