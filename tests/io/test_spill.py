"""spill_states / spill_truth: a file read a piece at a time holds the values read_states reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from facetrack_cli.io import states as states_io
from facetrack_cli.io.spill import SpilledTable
from facetrack_cli.io.states import read_states, spill_states, write_states
from facetrack_cli.io.truth import read_truth, spill_truth


def table(n: int = 50, seed: int = 3) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    f = np.arange(n)
    df = pd.DataFrame({"frame": f, "timestamp": f / 30.0, "success": (rng.random(n) > 0.1)
                       .astype(np.int64)})
    for prefix in ("x", "y", "a", "q", "score"):
        for m in ("jaw_open", "gaze_x", "corrugator_l"):
            df[f"{prefix}.{m}"] = rng.normal(size=n)
    df.loc[7, "x.gaze_x"] = np.nan  # a value the tracker did not give
    return df


def scored(column: str) -> bool:
    return column.split(".", 1)[0] in ("timestamp", "success", "x", "y", "a", "q")


@pytest.mark.parametrize("suffix", [".csv", ".exr"])
def test_pieces_hold_what_the_whole_table_holds(
    tmp_path: Path, suffix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # chunks of 7 rows and passes of 3 channels: boundaries inside every column
    monkeypatch.setattr(states_io, "SPILL_CSV_ROWS", 7)
    monkeypatch.setattr(states_io, "SPILL_EXR_CHANNELS", 3)
    path = tmp_path / f"states{suffix}"
    write_states(path, table(), {"fps": 30.0})
    whole = read_states(path, columns=scored)
    (tmp_path / "spill").mkdir()
    spilled = spill_states(path, tmp_path / "spill", scored)
    assert spilled is not None
    assert spilled.columns == list(whole.columns) and len(spilled) == len(whole)
    assert spilled.attrs == whole.attrs
    for column in whole.columns:
        values = spilled.values(column)
        assert values.dtype == whole[column].dtype, column
        np.testing.assert_array_equal(values, whole[column].to_numpy(), err_msg=column)


def test_truth_in_pieces_is_the_checked_truth(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(states_io, "SPILL_CSV_ROWS", 9)
    path = tmp_path / "truth.csv"
    table().drop(columns="success").to_csv(path, index=False)
    whole = read_truth(path, columns=lambda c: c.startswith(("a.", "q.")))
    (tmp_path / "spill").mkdir()
    spilled = spill_truth(path, tmp_path / "spill", lambda c: c.startswith(("a.", "q.")))
    assert spilled is not None and spilled.columns == list(whole.columns)
    for column in whole.columns:
        np.testing.assert_array_equal(spilled.values(column), whole[column].to_numpy())


@pytest.mark.parametrize("change", ["text", "fractional frame", "no frame", "no rows"])
def test_what_read_states_must_judge_is_left_to_it(tmp_path: Path, change: str) -> None:
    df = table().astype({"x.jaw_open": object})
    if change == "text":
        df.loc[30, "x.jaw_open"] = "high"
    elif change == "fractional frame":
        df["frame"] = df["frame"] + 0.5
    elif change == "no frame":
        df = df.drop(columns="frame")
    else:
        df = df.iloc[:0]
    path = tmp_path / "states.csv"
    df.to_csv(path, index=False)
    (tmp_path / "spill").mkdir()
    assert spill_states(path, tmp_path / "spill", scored) is None


def test_a_non_finite_truth_is_left_to_read_truth(tmp_path: Path) -> None:
    df = table()
    df.loc[40, "a.gaze_x"] = np.inf
    path = tmp_path / "truth.csv"
    df.to_csv(path, index=False)
    (tmp_path / "spill").mkdir()
    assert spill_truth(path, tmp_path / "spill") is None


def test_columns_added_whole_or_by_rows_read_back(tmp_path: Path) -> None:
    spilled = SpilledTable(tmp_path)
    spilled.add_column("frame", np.arange(4))
    spilled.add_column("x.jaw_open", np.array([0.5, 0.25, 0.0, 1.0], np.float32))
    assert spilled.values("x.jaw_open").dtype == np.float32
    with pytest.raises(ValueError, match="3 rows"):
        spilled.add_column("y.jaw_open", np.zeros(3))
    with pytest.raises(KeyError):
        spilled.values("y.jaw_open")
