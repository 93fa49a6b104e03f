"""View-based models: templates and networks per head view, chosen by the estimated head turn.

The oracle is the renderer: a synthetic take's ``truth.csv`` holds the head's true yaw and
pitch, which the tracker never sees.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.bundle import load_bundle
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


def test_head_turn_is_estimated_and_exported(takes: Path) -> None:
    model = load_model(takes / "views.ftm")
    video = next((takes / "test").glob("video.*"))
    table, _, _ = measure_video(video, model, TrackOptions(quiet=True))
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
