"""Ground-truth tables (facetrack_cli.io.truth)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.errors import FacetrackError, UsageProblem
from facetrack_cli.io.states import write_states
from facetrack_cli.io.truth import muscle_columns, read_truth


def truth_table(rng: np.random.Generator, n: int = 20) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "frame": np.arange(n),
            "timestamp": np.arange(n) / 30.0,
            "a.jaw_open": rng.random(n),
            "a.gaze_x": rng.uniform(-1, 1, n),
            "q.jaw_open": rng.random(n),
            "pose.roll": rng.standard_normal(n),
            "roi.mouth.x": rng.uniform(0, 100, n),
        }
    )


def test_reads_what_was_written(tmp_path: Path) -> None:
    table = truth_table(np.random.default_rng(0))
    path = tmp_path / "truth.csv"
    table.to_csv(path, index=False)  # as synth writes it, with pandas directly
    truth = read_truth(path)
    assert list(truth.columns) == list(table.columns)
    assert truth["frame"].dtype == np.int64
    for column in table.columns:
        np.testing.assert_array_equal(truth[column].to_numpy(), table[column].to_numpy())


def test_reads_an_exr_truth(tmp_path: Path) -> None:
    table = truth_table(np.random.default_rng(1))
    path = tmp_path / "truth.exr"
    write_states(path, table)
    truth = read_truth(path)
    np.testing.assert_array_equal(truth["a.gaze_x"], table["a.gaze_x"].astype(np.float32))


def test_muscle_columns() -> None:
    table = truth_table(np.random.default_rng(2), n=1)
    assert muscle_columns(table, "a") == ["jaw_open", "gaze_x"]
    assert muscle_columns(table, "a.") == ["jaw_open", "gaze_x"]
    assert muscle_columns(table, "q") == ["jaw_open"]
    assert muscle_columns(table, "x") == []
    assert muscle_columns(pd.DataFrame(columns=["a.", "ab.c"]), "a") == []


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("truth_missing_columns.csv", "truth needs column\\(s\\) timestamp"),
        ("truth_no_activations.csv", "no activation \\(a\\.\\*\\) columns"),
        ("truth_non_numeric.csv", "'a.jaw_open' needs finite numbers; data row 2 has 'x'"),
        ("states_no_frame.csv", "no 'frame' column"),
    ],
)
def test_bad_truth_files_are_refused(fixtures_dir: Path, name: str, problem: str) -> None:
    path = fixtures_dir / "bad" / name
    with pytest.raises(FacetrackError, match=problem) as info:
        read_truth(path)
    assert str(info.value).startswith(f"{path}: ") and info.value.exit_code == 1


def test_nan_activation_and_missing_file(tmp_path: Path) -> None:
    table = truth_table(np.random.default_rng(3), n=4)
    table.loc[2, "a.jaw_open"] = np.nan
    table.to_csv(tmp_path / "truth.csv", index=False)
    with pytest.raises(FacetrackError, match="data row 3 has 'nan'"):
        read_truth(tmp_path / "truth.csv")
    with pytest.raises(UsageProblem, match="no such truth file"):
        read_truth(tmp_path / "missing.csv")
