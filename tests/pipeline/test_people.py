"""Several people in one video (``track -m a.ftm -m b.ftm``), against each one's own truth.

Two procedural faces (0 and 3, alike enough that each model passes the other's face) are
rendered, each trained on its own labels, and their held-out takes put side by side into
videos: side by side throughout, swapping sides at a cut, and cut to one person at a time.
Each person's states are checked against their own take's truth and against the same
person tracked alone, and their face boxes against the side of the frame they are on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support.cache import made_once, run_folder
from support.people import FRAMES, SIZE, Pair, make_pair

from facetrack_cli.errors import FacetrackError
from facetrack_cli.io.truth import read_truth
from facetrack_cli.io.video import open_video
from facetrack_cli.pipeline.measure import measure_video
from facetrack_cli.pipeline.people import (
    Person,
    arbitrate,
    iou,
    measure_people,
    person_names,
    person_path,
)
from facetrack_cli.pipeline.track import (
    TrackOptions,
    load_model,
    track_people,
    track_video,
    video_scale,
)


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Pair:
    return Pair(made_once(run_folder(tmp_path_factory.getbasetemp()) / "pair", make_pair))


def people(pair: Pair, video: Path) -> dict[str, pd.DataFrame]:
    models = {name: load_model(path) for name, path in pair.models.items()}
    return {name: table for name, (table, _) in
            track_people(video, models, TrackOptions(quiet=True)).items()}


def accuracy(table: pd.DataFrame, take: Path) -> float:
    """Mean r of x.* against the take's true q.* over the muscles that move."""
    truth = read_truth(take / "truth.csv")
    rs = []
    for column in table.columns:
        if not column.startswith("x."):
            continue
        q = truth[f"q.{column[2:]}"].to_numpy()[:len(table)]
        x = table[column].to_numpy()
        ok = np.isfinite(x)
        if np.std(q[ok]) > 1e-3:
            rs.append(np.corrcoef(x[ok], q[ok])[0, 1])
    return float(np.mean(rs))


def left(table: pd.DataFrame) -> np.ndarray:
    """Frames whose face box centre lies in the left half of the frame."""
    return (table["roi.face.x"] + table["roi.face.w"] / 2).to_numpy() < SIZE[0]


# --- the parts ----------------------------------------------------------------------------

def test_iou_of_boxes_in_closed_form() -> None:
    a = np.array([0.0, 0.0, 10.0, 10.0])
    assert iou(a, a) == pytest.approx(1.0)
    assert iou(a, np.array([5.0, 0.0, 10.0, 10.0])) == pytest.approx(50 / 150)
    assert iou(a, np.array([10.0, 0.0, 10.0, 10.0])) == 0.0  # touching
    assert iou(a, np.zeros(4)) == 0.0


def test_the_higher_identity_keeps_a_shared_face() -> None:
    box = np.array([10.0, 10.0, 40.0, 40.0])
    boxes = np.stack([np.stack([box, box]), np.stack([box + [2, 0, 0, 0], box + [80, 0, 0, 0]])])
    success = np.ones((2, 2), bool)
    identity = np.array([[0.80, 0.95], [0.95, 0.90]])
    lost = arbitrate(success, boxes, identity)
    # frame 0: one face, person 1 scores it higher; frame 1: two faces apart, both keep theirs
    np.testing.assert_array_equal(lost, [[True, False], [False, False]])
    # a person who did not find a face claims nothing
    lost = arbitrate(np.array([[True, True], [False, True]]), boxes, identity)
    np.testing.assert_array_equal(lost, [[False, False], [False, False]])


def test_names_are_the_model_files_and_must_differ(tmp_path: Path) -> None:
    assert person_names([Path("a/host.ftm"), Path("guest.ftm")]) == ["host", "guest"]
    assert person_path(Path("out/states.csv"), "host") == Path("out/states.host.csv")
    with pytest.raises(FacetrackError, match="given twice") as twice:
        person_names([tmp_path / "a.ftm", tmp_path / "." / "a.ftm"])
    assert twice.value.exit_code == 2
    with pytest.raises(FacetrackError, match=r"a/face.ftm and b/face.ftm: two people named"):
        person_names([Path("a/face.ftm"), Path("b/face.ftm")])


# --- two people ----------------------------------------------------------------------------

def test_one_person_measures_as_a_single_person_pass(pair: Pair) -> None:
    video = pair.video("f0")
    model = load_model(pair.models["f0"])
    scale = video_scale(open_video(video), model)
    alone, _, _ = measure_video(video, model, TrackOptions(quiet=True), scale)
    tables, _, _ = measure_people(video, [Person("f0", model, scale)], TrackOptions(quiet=True))
    pd.testing.assert_frame_equal(tables["f0"], alone)


def test_side_by_side_each_person_as_alone_against_their_own_truth(pair: Pair,
                                                                  tmp_path: Path) -> None:
    tables = people(pair, pair.compose(tmp_path / "side.mkv", ["ab"]))
    for name, on_left in (("f0", True), ("f3", False)):
        table = tables[name]
        video = pair.video(name)
        alone, _ = track_video(video, load_model(pair.models[name]), TrackOptions(quiet=True))
        assert table["success"].all()
        np.testing.assert_array_equal(left(table), on_left)  # never the other face
        r, r_alone = accuracy(table, pair.takes[name]), accuracy(alone, pair.takes[name])
        assert r > 0.4  # it tracks (a model of one apex per action, at 160×120)
        assert abs(r - r_alone) <= 0.01


def test_each_file_follows_its_person_across_a_cut_that_swaps_them(pair: Pair,
                                                                   tmp_path: Path) -> None:
    tables = people(pair, pair.compose(tmp_path / "swap.mkv", ["ab", "ba"]))
    half = np.arange(FRAMES) >= FRAMES // 2
    for name, starts_left in (("f0", True), ("f3", False)):
        table = tables[name]
        assert table["success"].all()
        np.testing.assert_array_equal(left(table), starts_left != half)
        assert accuracy(table, pair.takes[name]) > 0.4


def test_success_only_where_the_person_is_in_view(pair: Pair, tmp_path: Path) -> None:
    # thirds: both; f3 alone where f0 was; f0 alone where f3 was
    tables = people(pair, pair.compose(tmp_path / "cuts.mkv", ["ab", "b-", "-a"]))
    third = np.arange(FRAMES) * 3 // FRAMES
    in_view = {"f0": third != 1, "f3": third != 2}
    for name, seen in in_view.items():
        success = tables[name]["success"].to_numpy().astype(bool)
        assert success[seen].mean() >= 0.95, name
        assert success[~seen].mean() <= 0.05, name
    f0, f3 = tables["f0"], tables["f3"]
    assert left(f0)[third == 0].all() and not left(f0)[third == 2].any()
    assert not left(f3)[third == 0].any() and left(f3)[third == 1].all()


def test_people_of_models_trained_at_other_sizes(pair: Pair, tmp_path: Path) -> None:
    """f3's model trained on frames twice the size: its frames are resized apart from f0's,
    and every box is its own model's; the two stay apart and on their sides."""
    video = pair.compose(tmp_path / "side.mkv", ["ab"])
    models = {"f0": load_model(pair.models["f0"]), "f3": load_model(pair.root / "f3-big.ftm")}
    tracked = track_people(video, models, TrackOptions(quiet=True))
    assert tracked["f0"][1]["frame_scale"] != tracked["f3"][1]["frame_scale"]
    alone, _ = track_video(pair.video("f3"), models["f3"], TrackOptions(quiet=True))
    for name, on_left in (("f0", True), ("f3", False)):
        table = tracked[name][0]
        assert table["success"].all()
        np.testing.assert_array_equal(left(table), on_left)
    # f3's face box is the one it has alone, moved by the left half's width
    boxes = tracked["f3"][0][["roi.face.x", "roi.face.y", "roi.face.w", "roi.face.h"]].to_numpy()
    np.testing.assert_allclose(boxes - [SIZE[0], 0, 0, 0], alone[
        ["roi.face.x", "roi.face.y", "roi.face.w", "roi.face.h"]].to_numpy(), atol=1.0)
