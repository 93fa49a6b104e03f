"""``facetrack plot``: PNGs of a state file's curves, with the data drawn being the file's."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from facetrack_cli.io.states import write_states
from facetrack_cli.pipeline.plot import read_state_table, state_figures
from tests.cli.conftest import BAD, CLIP, Facetrack


@pytest.fixture
def states_csv(tmp_path: Path) -> Path:
    """A small state table as track writes it: 50 frames, frames 20–24 lost."""
    rng = np.random.default_rng(3)
    n = 50
    t = np.arange(n) / 25.0
    success = np.ones(n, dtype=np.int64)
    success[20:25] = 0
    table = pd.DataFrame({"frame": np.arange(n), "timestamp": t, "success": success,
                          "confidence": np.where(success, 0.9, 0.0)})
    for m in ("frontalis_inner_l", "orbicularis_oculi_l", "jaw_open", "gaze_x"):
        x = rng.uniform(0, 1, n)
        x[20:25] = np.nan
        table[f"x.{m}"] = x
        table[f"y.{m}"] = x + rng.normal(0, 0.05, n)
    for p, v in (("scale", 1.0), ("roll", 0.0), ("tx", 3.0), ("ty", -2.0), ("yaw", 0.1)):
        table[f"pose.{p}"] = v + rng.normal(0, 0.01, n)
    path = tmp_path / "states.csv"
    write_states(path, table)
    return path


def test_pngs_are_written_and_readable(
    facetrack: Facetrack, tmp_path: Path, states_csv: Path
) -> None:
    out = tmp_path / "plots"
    outcome = facetrack("plot", states_csv, "-o", out)
    assert outcome.code == 0, outcome.stderr
    names = ["brows", "eyes", "jaw_gaze", "confidence", "pose"]
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{n}.png" for n in names)
    heights = {}
    for name in names:
        image = cv2.imread(str(out / f"{name}.png"))
        assert image is not None, name
        heights[name], width = image.shape[:2]
        assert width == 900 and 200 <= heights[name] <= 1000, (name, image.shape)  # 9 in, 100 dpi
        assert image.std() > 10  # not blank
    assert heights["jaw_gaze"] > heights["eyes"]  # a panel per muscle: two against one
    assert outcome.stdout.count("wrote") == 5


def test_plotted_curves_are_the_files_columns(states_csv: Path) -> None:
    expected = pd.read_csv(states_csv)  # read independently of facetrack's reader
    figures = state_figures(read_state_table(states_csv))
    lines = {line.get_label().split(" ")[0]: line
             for figure in figures.values() for ax in figure.axes for line in ax.get_lines()}
    for column in ("x.jaw_open", "y.jaw_open", "x.gaze_x", "y.orbicularis_oculi_l",
                   "pose.tx", "pose.yaw", "confidence", "success"):
        x, y = lines[column].get_data()
        np.testing.assert_allclose(np.asarray(x, float), expected["timestamp"])
        np.testing.assert_allclose(np.asarray(y, float), expected[column], equal_nan=True)
    assert [ax.get_title(loc="left") for ax in figures["jaw_gaze"].axes] == ["jaw_open", "gaze_x"]
    # the lost frames 20–24 are shaded on every panel
    (shaded,) = figures["eyes"].axes[0].patches
    x0, x1 = shaded.get_x(), shaded.get_x() + shaded.get_width()  # axvspan's Rectangle
    assert (x0, x1) == (pytest.approx(20 / 25), pytest.approx(25 / 25))


@pytest.mark.parametrize(
    ("states", "words"),
    [
        (CLIP / "truth.csv", ["not a state file", "success, confidence"]),
        (BAD / "states_no_frame.csv", ["no 'frame' column"]),
        (BAD / "states_corrupt.exr", ["not a readable EXR"]),
        (CLIP / "meta.json", ["must end in .csv or .exr"]),
    ],
)
def test_bad_input_is_refused(
    facetrack: Facetrack, tmp_path: Path, states: Path, words: list[str]
) -> None:
    out = tmp_path / "plots"
    outcome = facetrack("plot", states, "-o", out)
    outcome.assert_refused(str(states), *words)
    assert not out.exists()
