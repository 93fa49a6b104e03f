"""``facetrack track VIDEO -m a.ftm -m b.ftm``: a state file per person, as a user runs it.

The two people of :mod:`support.people` (procedural faces 0 and 3); the states' accuracy is
tests/pipeline/test_people.py's, here the files, names, messages and refusals.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import pandas as pd
import pytest
from support.cache import made_once, run_folder
from support.people import FRAMES, SIZE, Pair, make_pair

from facetrack_cli.io.states import read_states

Facetrack = Callable[..., Any]  # the `facetrack` fixture of conftest.py


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Pair:
    return Pair(made_once(run_folder(tmp_path_factory.getbasetemp()) / "pair", make_pair))


@pytest.fixture(scope="module")
def side(pair: Pair, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return pair.compose(tmp_path_factory.mktemp("side") / "side.mkv", ["ab"])


def test_a_file_per_person_named_after_the_model(facetrack: Facetrack, pair: Pair, side: Path,
                                                  tmp_path: Path) -> None:
    out = facetrack("track", side, "-m", pair.models["f0"], "-m", pair.models["f3"],
                    "-o", tmp_path / "states.csv", "--exr", tmp_path / "states.exr",
                    "--overlay", tmp_path / "preview.mp4", "--quiet")
    assert out.code == 0, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "preview.mp4", "states.f0.csv", "states.f0.exr", "states.f3.csv", "states.f3.exr"]
    for name in ("f0", "f3"):
        csv = pd.read_csv(tmp_path / f"states.{name}.csv")
        exr = read_states(tmp_path / f"states.{name}.exr")
        assert len(csv) == FRAMES and csv["success"].all()
        pd.testing.assert_series_equal(csv["x.jaw_open"], exr["x.jaw_open"],
                                       check_dtype=False, atol=1e-6)
        assert f"wrote {tmp_path / f'states.{name}.csv'}" in out.stdout
    capture = cv2.VideoCapture(str(tmp_path / "preview.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)) == 3 * 2 * SIZE[0]  # input + a face each
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    capture.release()


def test_a_person_not_in_the_video_gets_failed_rows_and_a_warning(
        facetrack: Facetrack, pair: Pair, tmp_path: Path) -> None:
    out = facetrack("track", pair.video("f0"), "-m", pair.models["f0"], "-m", pair.models["f3"],
                    "-o", tmp_path / "states.csv", "--quiet")
    assert out.code == 0, out.stderr
    assert "f3 was not found" in out.stderr and "Traceback" not in out.stderr
    absent = pd.read_csv(tmp_path / "states.f3.csv")
    assert len(absent) == FRAMES and not absent["success"].any()
    assert pd.read_csv(tmp_path / "states.f0.csv")["success"].all()


def test_a_model_given_twice_is_refused(facetrack: Facetrack, pair: Pair, side: Path,
                                        tmp_path: Path) -> None:
    out = facetrack("track", side, "-m", pair.models["f0"], "-m", pair.models["f0"],
                    "-o", tmp_path / "states.csv", "--quiet")
    out.assert_refused(str(pair.models["f0"]), "given twice")
    assert out.code == 2 and not list(tmp_path.iterdir())


def test_people_of_one_name_are_refused_naming_both(facetrack: Facetrack, pair: Pair,
                                                    side: Path, tmp_path: Path) -> None:
    for folder, name in (("a", "f0"), ("b", "f3")):
        (tmp_path / folder).mkdir()
        shutil.copy(pair.models[name], tmp_path / folder / "face.ftm")
    out = facetrack("track", side, "-m", tmp_path / "a" / "face.ftm",
                    "-m", tmp_path / "b" / "face.ftm", "-o", tmp_path / "states.csv", "--quiet")
    out.assert_refused(str(tmp_path / "a" / "face.ftm"), str(tmp_path / "b" / "face.ftm"))
    assert out.code == 2 and not list(tmp_path.glob("states*"))


def test_existing_person_files_are_kept_without_force(facetrack: Facetrack, pair: Pair,
                                                      side: Path, tmp_path: Path) -> None:
    (tmp_path / "states.f3.csv").write_text("mine\n")
    out = facetrack("track", side, "-m", pair.models["f0"], "-m", pair.models["f3"],
                    "-o", tmp_path / "states.csv", "--quiet")
    out.assert_refused("states.f3.csv", "--force")
    assert (tmp_path / "states.f3.csv").read_text() == "mine\n"
    assert not (tmp_path / "states.f0.csv").exists()


def test_out_dir_a_file_per_video_and_person_and_a_batch_row_each(
        facetrack: Facetrack, pair: Pair, side: Path, tmp_path: Path) -> None:
    out = facetrack("track", side, pair.video("f0"), "-m", pair.models["f0"],
                    "-m", pair.models["f3"], "--out-dir", tmp_path / "states", "--quiet")
    assert out.code == 0, out.stderr
    names = sorted(p.name for p in (tmp_path / "states").iterdir())
    assert names == ["batch.csv", "side.f0.csv", "side.f0.exr", "side.f3.csv", "side.f3.exr",
                     "video.f0.csv", "video.f0.exr", "video.f3.csv", "video.f3.exr"]
    batch = pd.read_csv(tmp_path / "states" / "batch.csv")
    assert list(batch.columns[:2]) == ["video", "person"]
    assert list(batch["person"]) == ["f0", "f3", "f0", "f3"]
    assert list(batch["success_rate"].round(2)) == [1.0, 1.0, 1.0, 0.0]
    # the same states as the -o path gives
    one = facetrack("track", side, "-m", pair.models["f0"], "-m", pair.models["f3"],
                    "-o", tmp_path / "one.csv", "--quiet")
    assert one.code == 0, one.stderr
    for name in ("f0", "f3"):
        assert (tmp_path / f"one.{name}.csv").read_bytes() == (
            tmp_path / "states" / f"side.{name}.csv").read_bytes()


def test_jobs_with_several_people_is_refused(facetrack: Facetrack, pair: Pair, side: Path,
                                             tmp_path: Path) -> None:
    out = facetrack("track", side, "-m", pair.models["f0"], "-m", pair.models["f3"],
                    "-o", tmp_path / "states.csv", "--jobs", "2", "--quiet")
    out.assert_refused("--jobs")
    assert out.code == 2


def test_a_truncated_video_writes_each_persons_states_under_partial_names(
        facetrack: Facetrack, pair: Pair, tmp_path: Path) -> None:
    truncated = Path(__file__).resolve().parents[2] / "fixtures" / "bad" / "truncated.mkv"
    models = ["-m", pair.models["f0"], "-m", pair.models["f3"]]
    out = facetrack("track", truncated, *models, "-o", tmp_path / "states.csv", "--quiet")
    out.assert_refused("decoding stopped at frame 7 of 16", "states.f0.partial.csv",
                       "states.f3.partial.csv")
    assert out.code == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["states.f0.partial.csv",
                                                          "states.f3.partial.csv"]
    assert len(pd.read_csv(tmp_path / "states.f0.partial.csv")) == 7
    kept = facetrack("track", truncated, *models, "-o", tmp_path / "kept.csv",
                     "--allow-truncated", "--quiet")
    assert kept.code == 0 and "decoding stopped" in kept.stderr
    for name in ("f0", "f3"):
        assert (tmp_path / f"kept.{name}.csv").read_bytes() == (
            tmp_path / f"states.{name}.partial.csv").read_bytes()
