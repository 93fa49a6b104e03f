"""``--engine`` of ``facetrack track`` and ``facetrack train``: every correlation engine
reaches every template search, is recorded where the outputs say how they were made, and
reads the fixture clip as the default does.

The oracle of each engine's maps is the float64 definition of the NCC
(``tests/match/test_regions.py``); here the command path is held to the default's states
within float32 rounding carried through the networks and the filter.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.cli import ENGINES
from facetrack_cli.io.bundle import load_bundle
from facetrack_cli.io.states import read_exr_attributes
from facetrack_cli.match import tracker as tracker_module
from facetrack_cli.match.regions import COMMAND_ENGINES, RegionSearch
from tests.cli.conftest import CLIP, Facetrack

VIDEO = CLIP / "video.mp4"
#: Engines other than the default, by their command names.
OTHERS = [e for e in COMMAND_ENGINES if e != "auto"]
#: How far an engine's states may lie from the default's: the maps agree within float32
#: rounding (≤ 2e-5 on the clip's windows), which the networks and the filter carry into
#: the activations and the peaks.
SCORE_TOLERANCE = 2e-5
STATE_TOLERANCE = 1e-3
PEAK_TOLERANCE = 2e-3


def test_the_commands_offer_every_engine() -> None:
    assert tuple(COMMAND_ENGINES) == ENGINES


@pytest.fixture
def searches(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """The method of every :class:`RegionSearch` the trackers build while the test runs."""
    made: list[str] = []

    class Recorded(RegionSearch):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            made.append(kwargs.get("method", args[4] if len(args) > 4 else "auto"))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(tracker_module, "RegionSearch", Recorded)
    yield made


@pytest.fixture(scope="module")
def default(tmp_path_factory: pytest.TempPathFactory, facetrack: Facetrack,
            clip_model: Path) -> tuple[Path, Path]:
    """The clip tracked without ``--engine``: (CSV, EXR)."""
    out = tmp_path_factory.mktemp("default")
    csv, exr = out / "states.csv", out / "states.exr"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--exr", exr, "--quiet")
    assert outcome.code == 0, outcome.stderr
    return csv, exr


def test_the_default_is_auto_and_says_so(default: tuple[Path, Path], facetrack: Facetrack,
                                         clip_model: Path, tmp_path: Path) -> None:
    csv, exr = default
    assert read_exr_attributes(exr)["engine"] == "auto"
    again = tmp_path / "auto.csv"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", again, "--engine", "auto",
                        "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert again.read_bytes() == csv.read_bytes()


@pytest.mark.parametrize("engine", OTHERS)
def test_each_engine_tracks_the_clip_as_the_default_does(
    engine: str, default: tuple[Path, Path], facetrack: Facetrack, clip_model: Path,
    tmp_path: Path, searches: list[str],
) -> None:
    csv, exr = tmp_path / "states.csv", tmp_path / "states.exr"
    outcome = facetrack("track", VIDEO, "-m", clip_model, "-o", csv, "--exr", exr,
                        "--engine", engine, "--quiet")
    assert outcome.code == 0, outcome.stderr
    # every search of every tracker (the face-size probe's too) ran the engine asked for
    assert searches and set(searches) == {COMMAND_ENGINES[engine]}
    assert read_exr_attributes(exr)["engine"] == engine
    ours, theirs = pd.read_csv(csv), pd.read_csv(default[0])
    assert list(ours.columns) == list(theirs.columns)
    np.testing.assert_array_equal(ours["success"], theirs["success"])
    for prefix, tolerance in (("score.", SCORE_TOLERANCE), ("x.", STATE_TOLERANCE),
                              ("y.", STATE_TOLERANCE), ("peak.", PEAK_TOLERANCE)):
        columns = [c for c in theirs.columns if c.startswith(prefix)]
        np.testing.assert_allclose(ours[columns], theirs[columns], atol=tolerance, rtol=0,
                                   err_msg=prefix)


def test_the_report_names_the_engine_of_an_exr(default: tuple[Path, Path],
                                               facetrack: Facetrack, tmp_path: Path) -> None:
    csv, exr = default
    for states, engine in ((exr, "auto"), (csv, None)):  # a CSV has no header to tell
        report = tmp_path / f"{states.suffix[1:]}.json"
        outcome = facetrack("eval", states, "--truth", CLIP / "truth.csv", "--json", report,
                            "--quiet")
        assert outcome.code == 0, outcome.stderr
        assert json.loads(report.read_text())["config"].get("engine") == engine


def test_train_scores_its_frames_with_the_engine_and_records_it(
        facetrack: Facetrack, clip_model: Path, tmp_path: Path, searches: list[str]) -> None:
    bundle = tmp_path / "kornia.ftm"
    outcome = facetrack("train", CLIP / "labels", "-o", bundle, "--engine", "kornia", "--quiet")
    assert outcome.code == 0, outcome.stderr
    assert searches and set(searches) == {"kornia"}
    (manifest, arrays), (base, base_arrays) = load_bundle(bundle), load_bundle(clip_model)
    assert (manifest["engine"], base["engine"]) == ("kornia", "auto")
    np.testing.assert_allclose(arrays["train.scores"], base_arrays["train.scores"],
                               atol=SCORE_TOLERANCE, rtol=0)
    assert manifest["templates"] == base["templates"]


@pytest.mark.parametrize("command", ["track", "train"])
def test_an_unknown_engine_is_a_usage_error(command: str, facetrack: Facetrack,
                                            clip_model: Path, tmp_path: Path) -> None:
    args = ([VIDEO, "-m", clip_model, "-o", tmp_path / "s.csv"] if command == "track"
            else [CLIP / "labels", "-o", tmp_path / "m.ftm"])
    outcome = facetrack(command, *args, "--engine", "direct", "--quiet")
    assert outcome.code == 2, outcome.stderr
    outcome.assert_refused("facetrack: error:", "--engine", "'direct'")
    assert list(tmp_path.iterdir()) == []
